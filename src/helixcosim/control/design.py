"""Built-in controller designs as python-control systems: the cascaded PID and the LQR servo.

:func:`pid_controller` with its :func:`heading_decoupler`, and :func:`lqr_controller`, both
designed on the linearised model (:mod:`helixcosim.control.linearise`); the units that run them are in
:mod:`helixcosim.control.controllers`, which re-exports these.
"""
from __future__ import annotations

import numpy as np

from helixcosim.control.linearise import ActuatorSettings, linearise

__all__ = ["pid_controller", "heading_decoupler", "lqr_controller"]


def pid_controller(kp: float = 60.0, ki: float = 2.0, kd: float = 0.0, tf: float = 1.0,
                   kh: float = 2.0, decoupler: np.ndarray | None = None):
    """Cascaded PID: cross-track and depth (outer) over heading (inner), to the field-axis angles.

    Outer loop, per channel: the wanted headings γ* = −C(s) e_y (a robot off the path to +y
    turns towards −y) and β* = +C(s) e_z (a robot above the path pitches nose down), with
    C(s) = kp + ki/s + kd s/(tf s + 1) [rad/m] (derivative filtered by ``tf`` [s] against the
    tracker's 0.2 mm noise).  Inner loop: the heading command h = h* + kh (h* − h_meas) [rad]
    with h_meas = (β, γ_err) from the tracked axis.  The headings become field-axis commands
    through ``decoupler`` (2 x 2; default yaw = γ, pitch = −β), the inverse of the static map
    from (yaw, pitch) to the steady heading of the linearised model (:func:`heading_decoupler`).

    Returns
    -------
    control.StateSpace
        4 inputs (e_y, e_z, beta, gamma_err), 2 outputs (yaw, pitch).
    """
    import control as ct
    s = ct.tf("s")
    c = kp + ki / s + (kd * s / (tf * s + 1) if kd else 0)
    pi = ct.append(ct.ss(c), ct.ss(c))  # (C e_y, C e_z)
    to_heading = np.array([[0.0, 1.0], [-1.0, 0.0]])  # (beta*, gamma*) = (C e_z, -C e_y)
    D = np.array([[0.0, 1.0], [-1.0, 0.0]]) if decoupler is None else np.asarray(decoupler, float)
    Tout = (1.0 + kh) * D @ to_heading
    A, B = np.asarray(pi.A), np.hstack([np.asarray(pi.B), np.zeros((pi.nstates, 2))])
    C = Tout @ np.asarray(pi.C)
    Dm = np.hstack([Tout @ np.asarray(pi.D), -kh * D])
    return ct.ss(A, B, C, Dm, inputs=["e_y", "e_z", "beta", "gamma_err"], outputs=["yaw", "pitch"],
                 name="pid")


def heading_decoupler(plant=None, **lin) -> np.ndarray:
    """M with (yaw, pitch) = M (β*, γ*): the inverse of the static gain from the field-axis angles
    to the steady heading (β, γ) of the linearised model (its heading rows and actuator-lag
    columns, :func:`linearise`)."""
    G = plant if plant is not None else linearise(**lin)
    A = np.asarray(G.A)
    Ahh, Ahu = A[2:4, 2:4], A[2:4, 4:6]
    gain = -np.linalg.solve(Ahh, Ahu)  # steady (beta, gamma) per (psi_a, theta_a)
    return np.linalg.inv(gain)



def lqr_controller(plant=None, q_pos: float = 1.0 / 0.0005 ** 2, q_int: float = 0.02 / 0.0005 ** 2,
                   q_ang: float = 1.0 / 0.2 ** 2, r: float = 1.0 / 0.1 ** 2, **lin):
    """LQR servo on the linearised model, with integral action on the position errors.

    Augmented state (y, z, beta, gamma, psi_a, theta_a, ∫e_y, ∫e_z); ``control.lqr`` with
    Q = diag(q_pos, q_pos, q_ang, q_ang, 0, 0, q_int, q_int) [1/m², 1/rad², 1/(m² s²)] and
    R = r I [1/rad²].  The controller uses the measurements (e_y, e_z, beta, gamma_err) for the
    first four states, its own replica of the actuator lag for psi_a, theta_a, and integrators:

    Returns
    -------
    control.StateSpace
        Continuous, 4 states (∫e_y, ∫e_z, psi_a, theta_a), inputs (e_y, e_z, beta, gamma_err),
        outputs (yaw, pitch) [rad]; the unit discretises it (ZOH) at the camera rate.
    """
    import control as ct
    G = plant if plant is not None else linearise(**lin)
    A, B = np.asarray(G.A), np.asarray(G.B)
    n = A.shape[0]
    Cp = np.zeros((2, n))
    Cp[0, 0] = Cp[1, 1] = 1.0
    Aa = np.block([[A, np.zeros((n, 2))], [Cp, np.zeros((2, 2))]])
    Ba = np.vstack([B, np.zeros((2, 2))])
    Q = np.diag([q_pos, q_pos, q_ang, q_ang] + [0.0] * (n - 4) + [q_int, q_int])
    K, _, _ = ct.lqr(Aa, Ba, Q, r * np.eye(2))
    Km, Ka, Ki = K[:, :4], K[:, 4:n], K[:, n:]
    tau = ActuatorSettings().axis_tau if "actuator" not in lin else lin["actuator"].axis_tau
    # controller states c = (xi (2), a (2)); u = -Km m - Ka a - Ki xi
    Ac = np.block([[np.zeros((2, 2)), np.zeros((2, 2))], [-Ki / tau, -(np.eye(2) + Ka) / tau]])
    Bc = np.vstack([np.hstack([np.eye(2), np.zeros((2, 2))]), -Km / tau])
    Cc = np.hstack([-Ki, -Ka])
    Dc = -Km
    return ct.ss(Ac, Bc, Cc, Dc, inputs=["e_y", "e_z", "beta", "gamma_err"], outputs=["yaw", "pitch"],
                 name="lqr")
