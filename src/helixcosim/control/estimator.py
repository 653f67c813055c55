"""A steady-state Kalman filter between the tracker and any controller unit's core system.

The filter runs on the linearised plant + actuator (:func:`helixcosim.control.linearise.linearise`,
states y [m], z [m], beta [rad], gamma [rad], psi_a [rad], theta_a [rad]; inputs the field-axis
angles yaw, pitch [rad] about the path's heading; outputs y, z, beta, gamma), sampled (ZOH) at
the camera period ``dt`` [s] and augmented with

* **input-disturbance states** w (2, [rad]), a random walk added to the commanded angles: they
  absorb a constant misalignment of the field axis (``bias_yaw``/``bias_pitch``) and the heading
  drift of a curved path (left out when ``kalman_q_bias = 0``);
* **delay states**: the tracker delivers a frame ``kalman_latency`` [s] late, i.e.
  d = round(latency / dt) camera periods; the measurement at step n is C x_{n-d}, modelled by a
  chain of d copies of the four outputs (d_1[n+1] = C x[n], d_j[n+1] = d_{j-1}[n]).

The gain is ``control.dlqe`` on that augmented model (process noise on y, z, beta, gamma and on
w; measurement noise from the tracker's per-camera sigma: y is fused from two cameras, variance
sigma^2 / 2, z from one, sigma^2; the axis angles axis_sigma^2).  dlqe gives the predictor gain
L = A P C^T (C P C^T + R)^-1 with P the a-priori covariance solving the discrete Riccati
equation; the filter uses the current-estimate (corrector) gain M = P C^T (C P C^T + R)^-1
(so L = A M), so that the signals handed to the controller at step n are the estimate of the
state NOW (the latency predicted across), not of the delayed frame:

    x_f[n]   = x_p[n] + M (m[n] - C x_p[n])   = F x_p[n] + M m[n],   F = I - M C
    s[n]     = H x_f[n]                        (e_y, e_z, beta, gamma_err of the present)
    x_p[n+1] = A x_f[n] + B u[n]               (u: the angles applied, after the unit's clip)

Every step is linear with constant matrices, so tangents go through it exactly
(:meth:`SteadyKalman.update_tangent`, :meth:`SteadyKalman.predict_tangent`); a seed that
changes the design (``kalman_*`` noise levels, ``kalman_eta1``, ``kalman_f``, ``p``) adds
dF x_p + dM m and dA x_f + dB u, with dF ... dB by central differences of the whole design
(:func:`helixcosim.control.tangents.design_derivatives`).

The unit-side hook (:class:`helixcosim.control.controllers.ControllerUnit`) is the Boolean parameter
``kalman``: with it on, the four signals e_y, e_z, beta, gamma_err (the errors at the path's
nearest point) are replaced by the filtered ones before any core system sees them; est_x, est_y,
est_z stay the tracker's fixes.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Any, Mapping

import numpy as np

from helixcosim.control.linearise import ActuatorSettings, linearise
from helixcosim.control.refpath import ControllerError

__all__ = ["PARAMS", "OUTPUTS", "FILTERED", "NOT_SEEDS", "delay_frames", "augmented_model",
           "kalman_design", "design_from_values", "design_derivatives", "SteadyKalman"]

#: the signals the filter replaces (in this order: its measurement and output vector)
FILTERED = ("e_y", "e_z", "beta", "gamma_err")

#: parameters the base controller unit gains (default, FMI type, description)
PARAMS: dict[str, tuple[Any, str, str]] = {
    "kalman": (False, "Boolean", "true: feed the core system the steady-state Kalman filter's estimates of e_y, "
                      "e_z, beta, gamma_err (helixcosim.control.estimator) instead of the raw camera signals"),
    "kalman_sigma_pos": (2.0e-4, "Real", "tracker position noise per camera coordinate the filter assumes [m] "
                                 "(y is fused from two cameras: variance sigma^2/2)"),
    "kalman_sigma_angle": (0.025, "Real", "tracker axis-angle noise the filter assumes [rad]"),
    "kalman_q_pos": (4.0e-6, "Real", "process noise of y and z per camera period [m]"),
    "kalman_q_angle": (2.0e-3, "Real", "process noise of beta and gamma per camera period [rad]"),
    "kalman_q_bias": (4.0e-3, "Real", "random walk of the field-axis disturbance states per camera period "
                              "[rad] (0: no disturbance states)"),
    "kalman_harmonics": (2, "Integer", "wobble harmonics of the field frequency the filter tracks per signal [1] "
                            "(0: the period-averaged model only)"),
    "kalman_q_wobble": (1.0, "Real", "process noise of the wobble oscillators per camera period, as a fraction "
                             "of kalman_q_pos / kalman_q_angle [1]"),
    "kalman_latency": (1 / 60, "Real", "tracker latency the filter predicts across [s] (a whole number of dt)"),
    "kalman_eta1": (5.0, "Real", "viscosity the filter's model is linearised at [Pa s]"),
    "kalman_f": (2.0, "Real", "field frequency the filter's model is linearised at [Hz]"),
}
#: outputs the base unit gains
OUTPUTS = {"sig_e_y": "cross-track error fed to the core system (filtered with kalman) [m]",
           "sig_e_z": "depth error fed to the core system (filtered with kalman) [m]",
           "sig_beta": "pitch of the helix axis fed to the core system (filtered with kalman) [rad]",
           "sig_gamma_err": "yaw error of the helix axis fed to the core system (filtered with kalman) [rad]",
           "meas_beta": "measured (raw) pitch of the helix axis [rad]",
           "meas_gamma_err": "measured (raw) yaw of the helix axis minus the path's heading [rad]"}
#: estimator parameters that cannot seed a tangent direction, and why
NOT_SEEDS = {"kalman_latency": "a choice (the number of delay states)"}
#: the parameters the design depends on
DESIGN = ("kalman_sigma_pos", "kalman_sigma_angle", "kalman_q_pos", "kalman_q_angle", "kalman_q_bias",
          "kalman_latency", "kalman_eta1", "kalman_f", "p", "dt", "kalman_harmonics", "kalman_q_wobble")


def delay_frames(latency: float, dt: float) -> int:
    """The latency as a whole number of camera periods.

    Parameters
    ----------
    latency : float
        Tracker latency [s], >= 0.
    dt : float
        Camera period [s], > 0.

    Returns
    -------
    int
        round(latency / dt).

    Raises
    ------
    ControllerError
        The latency is negative, not finite, above 60 periods, or not a whole number of periods
        (within 1e-6 of one).
    """
    if not (isinstance(latency, (int, float)) and math.isfinite(latency) and latency >= 0):
        raise ControllerError(f"kalman_latency = {latency!r} must be a finite number >= 0 [s]")
    d = latency / dt
    n = int(round(d))
    if abs(d - n) > 1e-6 * max(1.0, d):
        raise ControllerError(f"kalman_latency = {latency!r} s is {d:.6g} camera periods of dt = {dt!r} s: "
                              "the filter's delay states need a whole number")
    if n > 60:
        raise ControllerError(f"kalman_latency = {latency!r} s is {n} camera periods (at most 60)")
    return n


def augmented_model(sysd, delay: int, bias: bool, harmonics: int = 0, f: float = 2.0):
    """The discrete model with disturbance, wobble and delay states.

    Parameters
    ----------
    sysd : control.StateSpace
        Discrete model (n states, 2 inputs, 4 outputs), e.g. :func:`linearise` sampled at
        ``sysd.dt`` [s].
    delay : int
        Measurement delay [camera periods], >= 0.
    bias : bool
        Add two input-disturbance states (random walks on the commanded angles [rad]).
    harmonics : int
        Wobble harmonics per output: the period-averaged model leaves out the robot's wobble at
        the field frequency and its multiples (about 0.08 mm and 0.03 rad at 2 Hz); each
        harmonic h = 1 .. harmonics adds per output an oscillator pair (c, s) turned by
        2 pi h f dt per step, whose c is added to the output.
    f : float
        Field frequency [Hz] of the wobble.

    Returns
    -------
    A, B, C, G : ndarray
        x[n+1] = A x[n] + B u[n] + G w[n], m[n] = C x[n] + v[n]; the state is (plant n,
        disturbance 2 if ``bias``, oscillators 8 * harmonics, delay 4 * delay); G maps the
        process noise (y, z, beta, gamma[, w_yaw, w_pitch][, per harmonic the four outputs'
        oscillators, on both components]) onto it.
    H : ndarray
        The present outputs (y, z, beta, gamma) = H x (plant outputs plus wobble).
    """
    A0, B0, C0 = (np.asarray(m, float) for m in (sysd.A, sysd.B, sysd.C))
    dt = float(sysd.dt)
    n, m, p = A0.shape[0], B0.shape[1], C0.shape[0]
    nb = m if bias else 0
    nw = 2 * p * harmonics
    N = n + nb + nw + p * delay
    A = np.zeros((N, N))
    B = np.zeros((N, m))
    A[:n, :n] = A0
    B[:n] = B0
    if bias:
        A[:n, n:n + nb] = B0
        A[n:n + nb, n:n + nb] = np.eye(nb)
    ow = n + nb
    Cw_now = np.zeros((p, N))     # the wobble's present value
    Cw_late = np.zeros((p, N))    # its value ``delay`` steps ago (an oscillator's past: R^-delay)
    for h in range(harmonics):
        w = 2 * math.pi * (h + 1) * f * dt
        R = np.array([[math.cos(w), -math.sin(w)], [math.sin(w), math.cos(w)]])
        for j in range(p):
            i = ow + 2 * (p * h + j)
            A[i:i + 2, i:i + 2] = R
            Cw_now[j, i] = 1.0
            Cw_late[j, i:i + 2] = (math.cos(delay * w), math.sin(delay * w))
    o = ow + nw
    for j in range(delay):
        rows = slice(o + p * j, o + p * (j + 1))
        if j == 0:
            A[rows, :n] = C0
        else:
            A[rows, o + p * (j - 1):o + p * j] = np.eye(p)
    C = Cw_late.copy()
    if delay:
        C[:, o + p * (delay - 1):] += np.eye(p)
    else:
        C[:, :n] += C0
    G = np.zeros((N, p + nb + nw))
    G[:p, :p] = np.eye(p)          # the linearised outputs are the first four states
    if bias:
        G[n:n + nb, p:p + nb] = np.eye(nb)
    G[ow:ow + nw, p + nb:] = np.eye(nw)
    H = Cw_now
    H[:, :n] += C0
    return A, B, C, G, H


def kalman_design(sysd, delay: int, sigma_pos: float, sigma_angle: float, q_pos: float, q_angle: float,
                  q_bias: float, harmonics: int = 0, f: float = 2.0, q_wobble: float = 0.0) -> dict[str, np.ndarray]:
    """The steady-state filter (``control.dlqe``) on :func:`augmented_model`.

    Parameters
    ----------
    sysd : control.StateSpace
        Discrete linearised model at the camera period.
    delay : int
        Measurement delay [camera periods].
    sigma_pos, sigma_angle : float
        Tracker noise [m] per camera coordinate, [rad] per axis angle.
    q_pos, q_angle, q_bias : float
        Process noise standard deviations per camera period: y, z [m]; beta, gamma [rad]; the
        disturbance random walk [rad] (0: no disturbance states).
    harmonics, f : int, float
        Wobble harmonics and the field frequency [Hz] (:func:`augmented_model`).
    q_wobble : float
        The wobble oscillators' process noise per camera period, as a fraction of ``q_pos``
        (positions) and ``q_angle`` (angles) [1].

    Returns
    -------
    dict
        A, B, C, G, H (:func:`augmented_model`), QN, RN, L (dlqe's predictor gain), P (a-priori
        covariance), M (current-estimate gain), F = I - M C, and Init (x_p at the first frame
        from the first measurement: every copy of the outputs set to it, the rest 0).
    """
    import control as ct
    A, B, C, G, H = augmented_model(sysd, delay, q_bias > 0, harmonics, f)
    nb = 2 if q_bias > 0 else 0
    qw = [(q_wobble * q) ** 2 for _ in range(harmonics) for q in (q_pos, q_pos, q_angle, q_angle) for _ in "cs"]
    QN = np.diag([q_pos ** 2, q_pos ** 2, q_angle ** 2, q_angle ** 2] + [q_bias ** 2] * nb + qw)
    RN = np.diag([sigma_pos ** 2 / 2, sigma_pos ** 2, sigma_angle ** 2, sigma_angle ** 2])
    L, P, _ = ct.dlqe(A, G, C, QN, RN)
    L, P = np.asarray(L, float), np.asarray(P, float)
    M = P @ C.T @ np.linalg.inv(C @ P @ C.T + RN)
    F = np.eye(A.shape[0]) - M @ C
    Init = np.zeros((A.shape[0], 4))
    Init[:4] = np.eye(4)
    o = A.shape[0] - 4 * delay
    for j in range(delay):
        Init[o + 4 * j:o + 4 * (j + 1)] = np.eye(4)
    return {"A": A, "B": B, "C": C, "G": G, "H": H, "QN": QN, "RN": RN, "L": L, "P": P, "M": M, "F": F,
            "Init": Init}


def _check(values: Mapping[str, Any]) -> None:
    for k in ("kalman_sigma_pos", "kalman_sigma_angle", "kalman_q_pos", "kalman_q_angle", "kalman_eta1",
              "kalman_f"):
        v = values[k]
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
            raise ControllerError(f"{k} = {v!r} must be a finite number > 0 (SI units: {PARAMS[k][2]})")
    v = values["kalman_harmonics"]
    if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and 0 <= v <= 8):
        raise ControllerError(f"kalman_harmonics = {v!r} must be an integer from 0 to 8 [1]")
    v = values["kalman_q_wobble"]
    if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
        raise ControllerError(f"kalman_q_wobble = {v!r} must be a finite number >= 0 [1]")
    v = values["kalman_q_bias"]
    if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
        raise ControllerError(f"kalman_q_bias = {v!r} must be a finite number >= 0 [rad]")


@lru_cache(maxsize=16)
def _design_cached(key: tuple) -> dict[str, np.ndarray]:
    import control as ct
    sp, sa, qp, qa, qb, lat, eta1, f, p, dt, nh, qw = key
    G = linearise(eta1=eta1, actuator=ActuatorSettings(f=f, p=p))
    sysd = ct.sample_system(G, dt, method="zoh")
    return kalman_design(sysd, delay_frames(lat, dt), sp, sa, qp, qa, qb, int(nh), f, qw)


def design_from_values(values: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """:func:`kalman_design` for a controller unit's parameter values (checked; cached).

    Raises
    ------
    ControllerError
        A ``kalman_*`` parameter out of range, naming it and its value.
    """
    _check(values)
    key = tuple(float(values[k]) for k in DESIGN)
    return _design_cached(key)


def design_derivatives(values: Mapping[str, Any], name: str) -> dict[str, np.ndarray] | None:
    """d(F, M, Init, A, B)/dλ of :func:`design_from_values` along the parameter ``name``.

    The model's dA, dB and the noise's dQ, dR are central differences of the design at a
    relative step of 1e-6 (1e-6 where λ = 0; Q and R are quadratic in the noise levels, so theirs
    are exact to rounding); the Riccati solution is differentiated in closed form: with
    Ā = A - L C and P_f = (I - M C) P,

        dP = Ā dP Āᵀ + dA P_f Aᵀ + A P_f dAᵀ + G dQ Gᵀ + L dR Lᵀ   (a discrete Lyapunov equation)
        dM = (dP Cᵀ - M (C dP Cᵀ + dR)) S⁻¹,  S = C P Cᵀ + R;   dF = -dM C

    (differences of the Riccati solution itself would only be as good as its solver, about
    1e-10 relative, divided by the step).  Returns None when the design does not depend on it.

    Raises
    ------
    ControllerError
        The design changes its size with ``name`` (``kalman_q_bias`` at 0 switches the
        disturbance states on), naming the parameter and its value.
    """
    from scipy.linalg import solve_discrete_lyapunov
    if name not in DESIGN:
        return None
    lam = float(values[name])
    d = 1e-6 * (abs(lam) if lam != 0.0 else 1.0)
    d = (lam + d) - lam
    plus = design_from_values({**values, name: lam + d})
    minus = design_from_values({**values, name: lam - d}) if lam - d > 0 or name != "kalman_q_bias" else None
    if minus is None or any(plus[k].shape != minus[k].shape for k in ("A", "QN")):
        raise ControllerError(f"{name} = {lam!r}: the state estimator's size changes with it (the "
                              "disturbance states are switched on above 0): it cannot seed a tangent "
                              "direction here")
    dA, dB, dQ, dR = ((plus[k] - minus[k]) / (2 * d) for k in ("A", "B", "QN", "RN"))
    if not any(np.any(m) for m in (dA, dB, dQ, dR)):
        return None
    D = design_from_values(values)
    A, C, G, P, L, M, R = (D[k] for k in ("A", "C", "G", "P", "L", "M", "RN"))
    Pf = P - M @ C @ P
    rhs = dA @ Pf @ A.T + A @ Pf @ dA.T + G @ dQ @ G.T + L @ dR @ L.T
    dP = solve_discrete_lyapunov(A - L @ C, (rhs + rhs.T) / 2)
    S = C @ P @ C.T + R
    dM = np.linalg.solve(S.T, (dP @ C.T - M @ (C @ dP @ C.T + dR)).T).T
    return {"F": -dM @ C, "M": dM, "Init": np.zeros_like(D["Init"]), "A": dA, "B": dB}


class SteadyKalman:
    """The steady-state filter stepped by a controller unit (see the module docstring).

    Parameters
    ----------
    design : dict
        From :func:`kalman_design`.
    """

    def __init__(self, design: Mapping[str, np.ndarray]):
        self.d = design
        self.xp: np.ndarray | None = None      # a-priori estimate x_p[n]
        self.xf: np.ndarray | None = None      # current estimate x_f[n]
        self.m: np.ndarray | None = None       # measurement of the step
        self.xp_before: np.ndarray | None = None
        self.u: np.ndarray | None = None

    @property
    def started(self) -> bool:
        return self.xp is not None

    def update(self, m: np.ndarray) -> np.ndarray:
        """Take the measurement ``m`` = (e_y [m], e_z [m], beta [rad], gamma_err [rad]) of this step
        (the first one also initialises the estimate); return the present signals H x_f."""
        d = self.d
        m = np.asarray(m, float)
        if self.xp is None:
            self.xp = d["Init"] @ m
            self.first = True
        else:
            self.first = False
        self.xp_before, self.m = self.xp, m
        self.xf = d["F"] @ self.xp + d["M"] @ m
        return d["H"] @ self.xf

    def predict(self, u: np.ndarray) -> None:
        """Propagate to the next step with the applied angles ``u`` = (yaw, pitch) [rad]."""
        self.u = np.asarray(u, float)
        self.xp = self.d["A"] @ self.xf + self.d["B"] @ self.u

    # -- tangents (all linear: exact)
    def update_tangent(self, tx: np.ndarray | None, tm: np.ndarray,
                       dd: Mapping[str, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
        """Tangent of :meth:`update`.

        Parameters
        ----------
        tx : ndarray or None
            Tangent of x_p (None at the first frame: it is Init t_m).
        tm : ndarray
            Tangent of the measurement.
        dd : dict or None
            Derivatives of the design matrices (F, M, Init, A, B) along the seed.

        Returns
        -------
        t_xf, t_s : ndarray
            Tangents of the current estimate and of the signals.
        """
        d = self.d
        if tx is None:
            tx = d["Init"] @ tm + (dd["Init"] @ self.m if dd is not None else 0.0)
        txf = d["F"] @ tx + d["M"] @ tm
        if dd is not None:
            txf = txf + dd["F"] @ self.xp_before + dd["M"] @ self.m
        return txf, d["H"] @ txf

    def predict_tangent(self, txf: np.ndarray, tu: np.ndarray,
                        dd: Mapping[str, np.ndarray] | None) -> np.ndarray:
        """Tangent of :meth:`predict`: t_xp+ = A t_xf + B t_u (+ dA x_f + dB u)."""
        d = self.d
        t = d["A"] @ txf + d["B"] @ tu
        if dd is not None:
            t = t + dd["A"] @ self.xf + dd["B"] @ self.u
        return t


#: the recorded columns :func:`estimate_errors` reads (beside plant.x/y/z/beta/gamma)
COLUMNS = ("controller.sig_e_y", "controller.sig_e_z", "controller.sig_beta", "controller.sig_gamma_err",
           "controller.err_y", "controller.err_z", "controller.meas_beta", "controller.meas_gamma_err",
           "controller.active")


def estimate_errors(columns: Mapping[str, np.ndarray], ref: Mapping[str, Any], dt: float,
                    t_from: float = 0.0) -> dict[str, dict[str, float]]:
    """RMS errors of the signals a controller was fed and of the raw camera signals, against the
    plant's true states at the time of the controller's step.

    The run must record every camera period (``outputs.decimate`` = every of the controller,
    the rows dt [s] apart): the controller's outputs in the row at T were computed at its step
    at T - dt from the frame it had then, so they are compared with the plant's row at T - dt.
    The raw camera signals are compared with the same present state: their error is noise
    plus latency (what a controller without estimator acts on).

    Parameters
    ----------
    columns : mapping
        Recorded columns (``time``, ``plant.x/y/z/beta/gamma`` and :data:`COLUMNS`).
    ref : mapping
        The reference path (keywords of :func:`helixcosim.control.refpath.path_from_ref`).
    dt : float
        Camera period [s].
    t_from : float
        Count only steps at t >= t_from [s] (and after the first frame).

    Returns
    -------
    dict
        ``{"fed": {signal: rms}, "raw": {signal: rms}, "ratio": {signal: raw/fed}, "n": steps}``
        with signals e_y, e_z [m], beta, gamma_err [rad].
    """
    from helixcosim.control.pathmetrics import path_errors
    from helixcosim.control.refpath import wrap_angle
    t = np.asarray(columns["time"], float)
    if len(t) < 3 or not math.isclose(t[1] - t[0], dt, rel_tol=1e-6):
        raise ControllerError(f"estimate_errors: the rows are {t[1] - t[0] if len(t) > 1 else None!r} s apart, "
                              f"not the camera period dt = {dt!r} s (record with decimate = every)")
    i = np.arange(1, len(t))
    j = i - 1
    keep = (t[j] >= t_from) & (np.asarray(columns["controller.active"])[i] > 0)
    if not keep.any():
        raise ControllerError(f"estimate_errors: no controller step at t >= {t_from!r} s")
    i, j = i[keep], j[keep]
    # the truth as the controller measures it: the errors at the path's nearest point
    err = path_errors(*(np.asarray(columns[f"plant.{c}"])[j] for c in "xyz"), ref)
    true = {"e_y": err["e_n"], "e_z": err["e_z"], "beta": np.asarray(columns["plant.beta"])[j],
            "gamma_err": wrap_angle(np.asarray(columns["plant.gamma"])[j] - err["heading"])}
    fed = {n: np.asarray(columns[f"controller.sig_{n}"])[i] for n in FILTERED}
    raw = {"e_y": columns["controller.err_y"], "e_z": columns["controller.err_z"],
           "beta": columns["controller.meas_beta"], "gamma_err": columns["controller.meas_gamma_err"]}
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    out = {"fed": {n: rms(fed[n] - true[n]) for n in FILTERED},
           "raw": {n: rms(np.asarray(raw[n])[i] - true[n]) for n in FILTERED}, "n": int(keep.sum())}
    out["ratio"] = {n: out["raw"][n] / out["fed"][n] if out["fed"][n] else math.inf for n in FILTERED}
    return out
