"""The controller unit's core system: a python-control system stepped at the unit's sample time.

:func:`wrap_system` turns a ``StateSpace``, ``TransferFunction`` or ``NonlinearIOSystem`` into the
step function :class:`helixcosim.control.controllers.ControllerUnit` calls once per camera frame.
"""
from __future__ import annotations

import math

import numpy as np

from helixcosim.control.refpath import ControllerError

__all__ = ["wrap_system"]


def wrap_system(sys, dt: float, name: str):
    """A python-control system as a stepper at sample time ``dt`` [s].

    Parameters
    ----------
    sys : StateSpace, TransferFunction or NonlinearIOSystem
        The core system.  A continuous LTI system (or one with states and no timebase) is
        sampled with ZOH at ``dt``; a static gain without timebase is used as it is; a discrete
        one must have ``dt`` (or ``True``).  A nonlinear one is stepped with its update/output
        functions when discrete, with RK4 over the step when continuous.
    dt : float
        The unit's step [s].
    name : str
        The unit's name, for the messages.

    Returns
    -------
    step : callable(u) -> y
        One step: the output at the current state and input ``u``, then the state advanced.  For
        an LTI system ``step.state`` holds ``x``, ``x_before``, ``u`` and the discrete
        ``matrices`` (A, B, C, D) (gain scheduling and the tangents use them).
    reset : callable()
        Back to the zero state.
    nstates : int

    Raises
    ------
    ControllerError
        A discrete timebase other than ``dt``, or not a python-control system.
    """
    import control as ct
    label = getattr(sys, "name", None) or type(sys).__name__
    if isinstance(sys, ct.TransferFunction):
        sys = ct.ss(sys)
    if isinstance(sys, ct.StateSpace):
        if sys.dt is None and sys.nstates:  # an unspecified timebase: taken as continuous
            sys = ct.ss(sys.A, sys.B, sys.C, sys.D, 0)
        if sys.dt is None:  # a static gain (python-control leaves its timebase unspecified)
            pass
        elif sys.isctime(strict=True):
            sys = ct.sample_system(sys, dt, method="zoh")
        elif sys.dt is not True and not math.isclose(float(sys.dt), dt, rel_tol=1e-9, abs_tol=1e-12):
            raise ControllerError(f"controller {name!r}: system {label!r} is discrete with dt = {sys.dt!r} s, "
                                  f"but the unit steps every {dt!r} s (set the component's every so that "
                                  "every * h = dt, or give a continuous system)")
        A, B, C, D = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
        state = {"x": np.zeros(A.shape[0]), "matrices": (A, B, C, D)}

        def step(u: np.ndarray) -> np.ndarray:
            x = state["x"]
            A, B, C, D = state["matrices"]  # (gain scheduling swaps them)
            state["x_before"], state["u"] = x, u
            y = C @ x + D @ u
            state["x"] = A @ x + B @ u
            return y

        step.state = state
        return step, lambda: state.update(x=np.zeros(A.shape[0])), A.shape[0]
    if isinstance(sys, ct.NonlinearIOSystem):
        n = sys.nstates
        x0 = np.zeros(n)
        state = {"x": x0.copy(), "t": 0.0}
        # an unspecified timebase (dt None): continuous when it has states, else either
        if sys.isctime(strict=True) or (sys.dt is None and n):
            def step(u):
                x, t = state["x"], state["t"]
                y = np.atleast_1d(np.asarray(sys._out(t, x, u), float))
                f = lambda tt, xx: np.asarray(sys._rhs(tt, xx, u), float)  # noqa: E731
                if n:
                    k1 = f(t, x); k2 = f(t + dt / 2, x + dt / 2 * k1)  # noqa: E702
                    k3 = f(t + dt / 2, x + dt / 2 * k2); k4 = f(t + dt, x + dt * k3)  # noqa: E702
                    state["x"] = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                state["t"] = t + dt
                return y
        else:
            if sys.dt not in (True, None) and not math.isclose(float(sys.dt), dt, rel_tol=1e-9,
                                                               abs_tol=1e-12):
                raise ControllerError(f"controller {name!r}: system {label!r} is discrete with dt = {sys.dt!r} s, "
                                      f"but the unit steps every {dt!r} s")

            def step(u):
                x, t = state["x"], state["t"]
                y = np.atleast_1d(np.asarray(sys._out(t, x, u), float))
                if n:
                    state["x"] = np.asarray(sys._rhs(t, x, u), float)
                state["t"] = t + dt
                return y
        return step, lambda: state.update(x=x0.copy(), t=0.0), n
    raise ControllerError(f"controller {name!r}: {label!r} of type {type(sys).__name__} is not a python-control "
                          "StateSpace, TransferFunction or NonlinearIOSystem")
