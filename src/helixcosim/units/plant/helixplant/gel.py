"""The gel model's calibration and predictions: steady swimming speeds in one medium under ideal
radial control, the gel/oil speed ratio, and the gel modulus that reproduces a measured ratio.

The gel (``medium2_model = "gel"``, see the C kernels and the README) resists every motion of
each segment with its viscosity η_gel, and the motion other than the spin about the robot's own
axis also with the Kelvin-Voigt magnitude |η*| = sqrt(η_gel² + (E/(3ω))²) at the robot's spin
rate ω.  In step with the field the speed per turn then scales by about η_gel / |η*(ω)|, which
falls with the modulus E and rises with the frequency: calibrated at one frequency, the model
predicts the others.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .model import PlantModel, PlantParams
from .simulate import radial_magnet, simulate

__all__ = ["MAGNET_MOMENT", "steady_speed", "gel_speed_ratio", "calibrate_gel_modulus"]

#: the actuator magnet's dipole moment [A m^2] (the paper's 35 x 20 mm N52 cylinder)
MAGNET_MOMENT = 18.89


def steady_speed(params: PlantParams, f: float, p: float, *, medium: int, t_settle: float = 3.0,
                 turns: int = 8, h: float = 0.01, moment: float = MAGNET_MOMENT) -> float:
    """The mean speed along +x [m/s] of the robot wholly in medium 1 or 2, under ideal radial
    control (the magnet ``p`` [m] above the robot's CoM, turning at ``f`` [Hz] so that the
    robot swims towards +x), over ``turns`` whole field turns after ``t_settle`` [s].

    The interface is moved 1 m behind (``medium = 2``) or ahead (``medium = 1``) of the robot.
    """
    if medium not in (1, 2):
        raise ValueError(f"medium = {medium!r} must be 1 or 2")
    if not (math.isfinite(f) and f > 0 and math.isfinite(p) and p > 0):
        raise ValueError(f"f = {f!r} Hz and p = {p!r} m must be positive finite numbers")
    plane = (-1.0 if medium == 2 else 1.0, 0.0, 0.0)
    model = PlantModel(replace(params, interface_point=plane, interface_normal=(1.0, 0.0, 0.0),
                               position_mode=1))
    n_avg = int(round(turns / f / h))
    n_settle = int(math.ceil(t_settle / h))
    res = simulate(model, np.zeros(6), radial_magnet(f, p, moment, sense=-1.0, offset_mode=True),
                   t_end=(n_settle + n_avg) * h, h=h)
    x = res["x"][:, 0]
    return float((x[-1] - x[n_settle]) / (n_avg * h))


def gel_speed_ratio(params: PlantParams, f: float, p: float, **kw) -> dict:
    """The steady speeds in medium 1 (the oil, ``eta1``) and in the gel, and their ratio, at
    frequency ``f`` [Hz] and magnet offset ``p`` [m] (keywords go to :func:`steady_speed`)."""
    gel = replace(params, medium2_model="gel")
    v1 = steady_speed(gel, f, p, medium=1, **kw)
    v2 = steady_speed(gel, f, p, medium=2, **kw)
    return {"f": float(f), "p": float(p), "speed_oil": v1, "speed_gel": v2,
            "ratio": v2 / v1 if v1 != 0 else float("nan")}


def calibrate_gel_modulus(target_ratio: float, f: float, p: float,
                          params: PlantParams | None = None, *, bracket=(1.0, 1.0e5),
                          rtol: float = 1e-4, **kw) -> dict:
    """The gel modulus E [Pa] whose gel/oil speed ratio at ``f`` [Hz], ``p`` [m] is
    ``target_ratio``: a root of ratio(E) - target (the ratio falls monotonically with E) by
    Brent's method in log E.  ``params`` default: the paper's robot (:class:`PlantParams`).

    Returns a dict with ``E_gel`` [Pa], the ratio it gives, and the oil and gel speeds [m/s].
    """
    from scipy.optimize import brentq

    if not 0 < target_ratio < 1:
        raise ValueError(f"target_ratio = {target_ratio!r} must lie in (0, 1)")
    base = params or PlantParams()

    def miss(logE: float) -> float:
        return gel_speed_ratio(replace(base, E_gel=math.exp(logE)), f, p, **kw)["ratio"] - target_ratio

    lo, hi = (math.log(b) for b in bracket)
    m_lo, m_hi = miss(lo), miss(hi)
    if not (m_lo > 0 > m_hi):
        raise ValueError(f"the gel/oil ratio {target_ratio!r} at f = {f!r} Hz is not reached for "
                         f"E_gel in {bracket!r} Pa (ratios {m_lo + target_ratio:.4g} and "
                         f"{m_hi + target_ratio:.4g})")
    logE = brentq(miss, lo, hi, xtol=rtol, rtol=rtol)
    E = math.exp(logE)
    out = gel_speed_ratio(replace(base, E_gel=E), f, p, **kw)
    return {"E_gel": E, **out, "target_ratio": float(target_ratio)}
