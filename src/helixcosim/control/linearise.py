"""Linearisation of plant + actuator about steady swimming along +x, for controller design.

:func:`linearise` gives the period-averaged linear model, :func:`steady_state` the steady
swimming it is taken about, :class:`ActuatorSettings` the actuator settings it is taken at.
Re-exported by :mod:`helixcosim.control.controllers`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["ActuatorSettings", "steady_state", "linearise", "plant_model", "spin_axis"]


@dataclass(frozen=True)
class ActuatorSettings:
    """Actuator settings for the linearisation: f [Hz], p [m], moment [A m^2], axis_tau [s]."""

    f: float = 2.0
    p: float = 0.082
    moment: float = 18.89
    axis_tau: float = 0.1


def plant_model(eta1: float, eta_gel: float | None = None, E_gel: float | None = None):
    """The plant in oil of viscosity ``eta1`` [Pa s], or (``eta_gel`` [Pa s] given) wholly in the
    gel of modulus ``E_gel`` [Pa] (default: the plant's calibrated one): the interface 1 m behind."""
    from helixcosim.units.plant.helixplant import PlantModel, PlantParams
    if eta_gel is None:
        return PlantModel(PlantParams(eta1=eta1, position_mode=1))
    kw = {} if E_gel is None else {"E_gel": float(E_gel)}
    return PlantModel(PlantParams(eta1=eta1, position_mode=1, medium2_model="gel", eta_gel=float(eta_gel),
                                  interface_point=(-1.0, 0.0, 0.0), interface_normal=(1.0, 0.0, 0.0), **kw))


@lru_cache(maxsize=8)
def steady_state(eta1: float = 5.0, f: float = 2.0, p: float = 0.082, moment: float = 18.89,
                 t_settle: float = 15.0, h: float = 0.01, eta_gel: float | None = None,
                 E_gel: float | None = None) -> tuple[np.ndarray, float]:
    """Steady swimming under ideal radial control (offset p above, field turning about +x), in
    the oil (``eta1`` [Pa s]) or, ``eta_gel`` [Pa s] given, wholly in the gel (``E_gel`` [Pa]).

    Returns
    -------
    x : ndarray, shape (6,)
        Plant state after ``t_settle`` [s] from rest at the origin.
    phase_time : float
        Time [s] of that state (the magnet's phase is 2π f t).
    """
    from helixcosim.units.plant.helixplant import radial_magnet
    from helixcosim.units.plant.helixplant import PlantIntegrator
    model = plant_model(eta1, eta_gel, E_gel)
    mag0 = radial_magnet(f, p, moment, sense=-1.0, offset_mode=True)
    integ = PlantIntegrator(model, np.zeros(6))
    n = int(round(t_settle / h))
    for k in range(n):
        integ.advance(h, mag0.advanced(k * h, derivatives=False))
    return integ.x.copy(), n * h


def _field_axis(yaw: float, pitch: float) -> np.ndarray:
    """The unit field axis of yaw ψ (about +z) and elevation θ [rad]: (cos θ cos ψ, cos θ sin ψ, sin θ)."""
    return np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])


def spin_axis(yaw: float, pitch: float, p: float) -> np.ndarray:
    """Eq. 3: the magnet's unit spin axis for the wanted field axis of ``yaw`` and ``pitch``
    [rad] at the robot, the magnet a distance ``p`` [m] straight above it (+z)."""
    r = np.array([0.0, 0.0, -1.0])  # from the magnet to the robot
    H = 3 * np.outer(r, r) - np.eye(3)
    a = H @ _field_axis(yaw, pitch)
    return a / np.linalg.norm(a)


def linearise(eta1: float = 5.0, actuator: ActuatorSettings = ActuatorSettings(), n_samples: int = 48,
              t_settle: float = 15.0, include_actuator: bool = True, eta_gel: float | None = None,
              E_gel: float | None = None):
    """Period-averaged linear model of plant + actuator about steady swimming along +x, in the
    oil or in the gel.

    By symmetry about z it is also the model in a path's frame (the cross-track error along
    the horizontal normal for y, the heading about the path's tangent for gamma).

    The plant's exact Jacobian J = ∂g/∂z (``PlantModel.rhs(jac=True)``, position_mode 1, the
    magnet ``p`` above the robot) is sampled at ``n_samples`` instants over one field rotation
    (1/f) along the steady trajectory (:func:`steady_state`) and averaged.  The inputs are the
    field-axis angles: a change (δψ, δθ) turns the magnet's spin axis â (Eq. 3) rigidly with
    its moment, so the chain rule uses dΩ = δe × Ω and dM = δe × M with δe = â × dâ.
    The actuator's axis lag is added as ψ̇_a = (ψ_cmd - ψ_a)/τ (same for θ).

    Parameters
    ----------
    eta1 : float
        Viscosity [Pa s].
    actuator : ActuatorSettings
    n_samples : int
        Samples over the period.
    t_settle : float
        Time of steady swimming before the averaging period [s].
    include_actuator : bool
        Append the two actuator lag states.
    eta_gel, E_gel : float, optional
        Given ``eta_gel`` [Pa s]: the robot wholly in the gel (the plant's ``medium2_model =
        1``) of modulus ``E_gel`` [Pa] (default: the plant's calibrated one), ``eta1`` unused.

    Returns
    -------
    control.StateSpace
        Continuous.  States (y [m], z [m], beta [rad], gamma [rad][, psi_a, theta_a [rad]]),
        inputs (yaw, pitch) [rad] of the commanded field axis, outputs (y, z, beta, gamma): what
        the tracker measures (positions y, z and the axis's pitch and yaw).
    """
    import control as ct
    a0 = actuator
    x_ss, t0 = steady_state(eta1, a0.f, a0.p, a0.moment, t_settle, eta_gel=eta_gel, E_gel=E_gel)
    from helixcosim.units.plant.helixplant import radial_magnet
    model = plant_model(eta1, eta_gel, E_gel)
    mag0 = radial_magnet(a0.f, a0.p, a0.moment, sense=-1.0, offset_mode=True)
    T = 1.0 / abs(a0.f)
    # d(spin axis)/d(yaw, pitch) at (0, 0) from Eq. 3 (a closed-form map: central differences)
    eps = 1e-6
    da = np.column_stack([(spin_axis(eps, 0, a0.p) - spin_axis(-eps, 0, a0.p)) / (2 * eps),
                          (spin_axis(0, eps, a0.p) - spin_axis(0, -eps, a0.p)) / (2 * eps)])
    ahat = spin_axis(0.0, 0.0, a0.p)
    de = np.cross(ahat[:, None].T, da.T).T  # rotation vector per unit input, shape (3, 2)
    idx = [1, 2, 4, 5]
    A = np.zeros((4, 4))
    B = np.zeros((4, 2))
    from helixcosim.units.plant.helixplant import PlantIntegrator
    integ = PlantIntegrator(model, x_ss)
    h = T / n_samples
    for k in range(n_samples):
        mag = mag0.advanced(t0 + k * h, derivatives=False)
        _, J, _ = model.rhs(integ.x, mag.pos, mag.moment, mag.spin, jac=True)
        dM = np.cross(de.T, mag.moment).T
        dW = np.cross(de.T, mag.spin).T
        Bk = J[:, 9:12] @ dM + J[:, 12:15] @ dW
        A += J[np.ix_(idx, idx)] / n_samples
        B += Bk[idx] / n_samples
        integ.advance(h, mag)
    names = ["y", "z", "beta", "gamma"]
    if include_actuator:
        tau = a0.axis_tau
        Af = np.block([[A, B], [np.zeros((2, 4)), -np.eye(2) / tau]])
        Bf = np.vstack([np.zeros((4, 2)), np.eye(2) / tau])
        Cf = np.hstack([np.eye(4), np.zeros((4, 2))])
        return ct.ss(Af, Bf, Cf, np.zeros((4, 2)), inputs=["yaw", "pitch"], outputs=names,
                     states=names + ["psi_a", "theta_a"], name="helix_linear")
    return ct.ss(A, B, np.eye(4), np.zeros((4, 2)), inputs=["yaw", "pitch"], outputs=names,
                 states=names, name="helix_linear")
