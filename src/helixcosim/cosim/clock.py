"""A run's wall-clock budgets: the load budget, then the run's timeout from the first step.

Loading and initialising the units has its own budget (``load_timeout``, a cold start must not eat
the run's time); the run's ``timeout`` counts from the first step.  Both are a SIGALRM
(:class:`Alarm`) that interrupts a call running Python code where that is allowed, and a check after
every call (:meth:`RunClock.check_alarm`) and every macro step (:meth:`RunClock.overran`) for calls
that cannot be interrupted.
"""
from __future__ import annotations

import signal
import threading
import time as _time

from helixcosim.cosim.units import CosimError

__all__ = ["RunTimeout", "Alarm", "RunClock"]


class RunTimeout(Exception):
    """Raised by the wall-clock alarm inside the call that overran ``experiment.timeout``.

    An ``Exception`` (not a ``BaseException``) on purpose: inside an FMU built on the project's
    glue it becomes a failed, logged step (fmi2Discard), never an fmi2Fatal."""


class Alarm:
    """The run's wall-clock timeout as a SIGALRM that interrupts the call in progress.

    Only armed in the main thread, on a platform with ``setitimer``, and when no other alarm or
    SIGALRM handler is installed (pytest-timeout, a host's own).  Python code running in a call
    (a Python unit, the slave code of a pythonfmu FMU) is interrupted; compiled code that never
    returns to the interpreter (the plant's C kernels, any C library) cannot be, and is caught when the call
    returns, or by :func:`helixcosim.studies.study.run_many`, which kills the worker process."""

    def __init__(self, timeout: float | None, what: str = "wall-clock timeout"):
        self.timeout, self.armed, self.fired, self.what = timeout, False, False, what
        self._prev = None
        if (timeout is None or not hasattr(signal, "setitimer")
                or threading.current_thread() is not threading.main_thread()):
            return
        try:
            if signal.getitimer(signal.ITIMER_REAL) != (0.0, 0.0):
                return
            prev = signal.getsignal(signal.SIGALRM)
            if prev not in (signal.SIG_DFL, signal.SIG_IGN, None):
                return
            self._prev = prev
            signal.signal(signal.SIGALRM, self._fire)
            signal.setitimer(signal.ITIMER_REAL, timeout)
            self.armed = True
        except (ValueError, OSError):  # not allowed here: the between-step check remains
            self.armed = False

    def _fire(self, signum, frame) -> None:
        if self.armed:
            self.fired = True
            raise RunTimeout(f"{self.what} of {self.timeout} s exceeded (interrupted)")

    def disarm(self) -> None:
        """Stop the timer and put the previous SIGALRM handler back (safe to call twice)."""
        if self.armed:
            self.armed = False
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, self._prev if self._prev is not None else signal.SIG_DFL)


class RunClock:
    """The load budget from construction, then the run's timeout from :meth:`start_run`.

    Parameters
    ----------
    timeout : float or None
        The run's wall-clock limit [s] from the first step (None: no limit).
    load_timeout : float or None
        The budget of loading and initialising the units [s] (None: no limit).
    """

    def __init__(self, timeout: float | None, load_timeout: float | None):
        self.timeout, self.load_timeout = timeout, load_timeout
        self.t_wall = _time.perf_counter()
        self.t_run: float | None = None  # the run clock: started at the first step
        self.alarm = Alarm(load_timeout, "load budget (loading and initialising the units)")

    def start_run(self, t0: float) -> None:
        """End the load budget (a RunTimeout or a CosimError at simulated time ``t0`` [s] if it was
        exceeded) and start the run's clock and alarm."""
        self.alarm.disarm()
        if self.alarm.fired:  # the load alarm's exception was swallowed inside a call
            raise RunTimeout(f"load budget of {self.load_timeout} s exceeded")
        took = _time.perf_counter() - self.t_wall
        if self.load_timeout is not None and took > self.load_timeout:  # no alarm here (not the main thread)
            raise CosimError("master", "load", t0, f"load budget of {self.load_timeout} s (loading and "
                             f"initialising the units) exceeded: they took {took:.3g} s")
        self.alarm = Alarm(self.timeout)
        self.t_run = _time.perf_counter()

    def check_alarm(self) -> None:
        """A RunTimeout if the alarm fired during the last call (its exception swallowed there)."""
        if self.alarm.fired:
            raise RunTimeout(f"wall-clock timeout of {self.timeout} s exceeded")

    def overran(self) -> bool:
        """The run has taken longer than its timeout."""
        return self.timeout is not None and _time.perf_counter() - self.t_run > self.timeout

    def run_seconds(self) -> float:
        """Wall-clock seconds since the first step."""
        return _time.perf_counter() - self.t_run

    def wall_time(self) -> float:
        """Wall-clock seconds since the clock was made (loading included)."""
        return _time.perf_counter() - self.t_wall

    def stop(self) -> None:
        """Disarm the alarm in force."""
        self.alarm.disarm()

    def timeout_error(self, exc: BaseException, unit: str, call: str, t: float) -> CosimError | None:
        """The error of a call (``unit``, ``call`` at ``t`` [s]) that a budget ended, or None when
        ``exc`` is not a timeout: the load budget before the first step, the run's timeout after."""
        if not (isinstance(exc, RunTimeout) or self.alarm.fired):
            return None
        if isinstance(exc, CosimError):
            unit, call, t = exc.unit, exc.call, exc.time
        if self.t_run is None:
            return CosimError(unit, call, t, f"load budget of {self.load_timeout} s (loading and initialising "
                                             f"the units) exceeded during this call "
                                             f"({_time.perf_counter() - self.t_wall:.3g} s after the start)")
        elapsed = _time.perf_counter() - self.t_run
        return CosimError(unit, call, t, f"wall-clock timeout of {self.timeout} s exceeded during this "
                                         f"call ({elapsed:.3g} s into the run)")
