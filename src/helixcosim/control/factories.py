"""The built-in controller units' core systems, designed on the linearised plant and cached.

:class:`helixcosim.control.controllers.PidUnit` and ``LqrUnit`` call these with the unit's sample
time ``dt`` [s] and its parameter values: :func:`pid_system` / :func:`lqr_system` for the oil,
:func:`pid_system_gel` / :func:`lqr_system_gel` for the gel (gain scheduling).  The linear models
(:func:`cached_model`) and the designs made on them are cached per design point: a study's runs
share them.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Any, Mapping

import numpy as np

from helixcosim.control.design import heading_decoupler, lqr_controller, pid_controller
from helixcosim.control.linearise import ActuatorSettings, linearise

__all__ = ["GEL_SETTLE", "cached_model", "speed_ratio", "pid_system", "pid_system_gel", "lqr_system",
           "lqr_system_gel"]

#: steady swimming in the gel is reached more slowly than in the oil: the time it is linearised after [s]
GEL_SETTLE = 40.0


@lru_cache(maxsize=8)
def cached_model(eta1: float, f: float, p: float, eta_gel: float | None = None, E_gel: float | None = None):
    """:func:`~helixcosim.control.linearise.linearise` at field frequency ``f`` [Hz] and magnet
    height ``p`` [m], in the oil of viscosity ``eta1`` [Pa s] or (``eta_gel`` [Pa s] given) wholly
    in the gel of modulus ``E_gel`` [Pa], settled for :data:`GEL_SETTLE`; cached."""
    kw = {} if eta_gel is None else {"eta_gel": eta_gel, "E_gel": E_gel, "t_settle": GEL_SETTLE}
    return linearise(eta1=eta1, actuator=ActuatorSettings(f=f, p=p), **kw)


def speed_ratio(oil, gel) -> float:
    """How much faster the cross-track error moves per heading angle in the oil than in the gel:
    the ratio of the linear models' ∂ẏ/∂γ [1] (6.4 at the defaults, where the steady swimming
    speeds differ 5.0x)."""
    return float(np.asarray(oil.A)[0, 3] / np.asarray(gel.A)[0, 3])


@lru_cache(maxsize=8)
def _cached_decoupler(eta1: float, f: float, p: float) -> np.ndarray:
    return heading_decoupler(eta1=eta1, actuator=ActuatorSettings(f=f, p=p))


@lru_cache(maxsize=8)
def _cached_lqr(eta1: float, f: float, p: float):
    return lqr_controller(eta1=eta1, actuator=ActuatorSettings(f=f, p=p))


@lru_cache(maxsize=8)
def _cached_lqr_gel(eta_gel: float, E_gel: float, f: float, p: float):
    return lqr_controller(cached_model(5.0, f, p, eta_gel, E_gel), actuator=ActuatorSettings(f=f, p=p))


def pid_system(dt: float, values: Mapping[str, Any]):
    """The PID for the oil (:func:`~helixcosim.control.design.pid_controller`): the gains ``kp``,
    ``ki``, ``kd``, ``tf``, ``kh``, and with ``decouple`` the heading decoupler of the linear model
    at ``design_eta1``, ``design_f``, ``p``."""
    D = (_cached_decoupler(float(values["design_eta1"]), float(values["design_f"]), float(values["p"]))
         if bool(values["decouple"]) else None)
    return pid_controller(values["kp"], values["ki"], values["kd"], values["tf"], values["kh"],
                          decoupler=D)


def pid_system_gel(dt: float, values: Mapping[str, Any]):
    """The PID for the gel: the decoupler of the gel's linear model, the outer gains scaled by
    :func:`speed_ratio` (the same cross-track loop gain as in the oil)."""
    f, p = float(values["design_f"]), float(values["p"])
    gel = cached_model(5.0, f, p, float(values["design_eta_gel"]), float(values["design_E_gel"]))
    r = speed_ratio(cached_model(float(values["design_eta1"]), f, p), gel)
    D = heading_decoupler(gel) if bool(values["decouple"]) else None
    return pid_controller(r * values["kp"], r * values["ki"], r * values["kd"], values["tf"], values["kh"],
                          decoupler=D)


def lqr_system(dt: float, values: Mapping[str, Any]):
    """The LQR servo (:func:`~helixcosim.control.design.lqr_controller`) designed on the linear
    model at ``design_eta1`` [Pa s], ``design_f`` [Hz] and ``p`` [m]."""
    return _cached_lqr(float(values["design_eta1"]), float(values["design_f"]), float(values["p"]))


def lqr_system_gel(dt: float, values: Mapping[str, Any]):
    """The LQR designed on the gel's linear model at ``design_eta_gel``, ``design_E_gel`` (same weights)."""
    f, p = float(values["design_f"]), float(values["p"])
    return _cached_lqr_gel(float(values["design_eta_gel"]), float(values["design_E_gel"]), f, p)
