"""Signals: SIGINT, SIGTERM and SIGHUP turned into a flag that runs and studies check at safe points.

A command-line process installs :func:`handling` around its work.  A signal then only records
itself (never raising inside an FMU's callback into Python, where pythonfmu would turn it into a
fatal status); :func:`helixcosim.cosim.master.run_scenario` checks :func:`pending` after every macro
step and ends the run there, incomplete, with the rows so far ("interrupted by SIGTERM at
t = ..."), and the study engine checks it while it waits, cancelling the runs in flight and
closing its cluster (workers stopped, their folders removed).  The command then keeps what was
done, says so on one line and exits 128 + the signal's number (130 for SIGINT, 143 for SIGTERM).
Without :func:`handling` (a library user) nothing changes: SIGINT raises KeyboardInterrupt.
"""
from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["Interrupted", "handling", "pending", "check", "SIGNALS"]

SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP"))
                if s is not None)
_PENDING: list[int] = []


class Interrupted(KeyboardInterrupt):
    """A signal asked the command to stop (``signum``; exit status 128 + signum)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


def pending() -> int | None:
    """The first signal received under :func:`handling`, or None."""
    return _PENDING[0] if _PENDING else None


def check() -> None:
    """Raise :class:`Interrupted` if a signal was received under :func:`handling`."""
    if _PENDING:
        raise Interrupted(_PENDING[0])


@contextlib.contextmanager
def handling():
    """Record SIGINT/SIGTERM/SIGHUP instead of acting on them (main thread only; elsewhere a
    no-op).  A second SIGINT while the first is pending raises KeyboardInterrupt at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def record(signum, frame) -> None:
        if _PENDING and signum == signal.SIGINT:
            raise KeyboardInterrupt  # asked twice: stop now
        _PENDING.append(signum)

    old = {s: signal.getsignal(s) for s in SIGNALS}
    try:
        for s in SIGNALS:
            signal.signal(s, record)
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        _PENDING.clear()
