"""The study engine's Dask worker plugin, in a module of its own so that importing
:mod:`helixcosim.studies.engine` (and with it the command line) does not import ``distributed``:
only an engine on a Dask cluster loads this module (when it opens its client).  It imports nothing
of the project at its top: the engine passes what the plugin reports (its snapshot function, the
event topic, the period)."""
from __future__ import annotations

import os
import time as _time
from collections.abc import Callable
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin as _DaskWorkerPlugin

__all__ = ["WorkerPlugin"]


class WorkerPlugin(_DaskWorkerPlugin):  # type: ignore[misc,valid-type]
    """On each worker: report the runs in progress twice a second, keep extracted FMUs in the
    worker's own scratch folder (removed with it), free the pooled FMU instances at close."""

    name = "helixcosim-engine"

    def __init__(self, snapshot: Callable[[], list[dict[str, Any]]], topic: str, report_ms: int):
        """``snapshot()``: the runs in progress in the worker's process, logged as events on
        ``topic`` every ``report_ms`` [ms] when they change (and at least every 2 s)."""
        self.snapshot, self.topic, self.report_ms = snapshot, topic, report_ms

    def setup(self, worker) -> None:  # noqa: D401 - Dask hook
        import tempfile
        scratch = os.path.join(worker.local_directory, "helixcosim-tmp")
        os.makedirs(scratch, exist_ok=True)
        tempfile.tempdir = scratch
        from tornado.ioloop import PeriodicCallback
        last: list[Any] = [None, 0.0]

        def report() -> None:
            snap = self.snapshot()
            now = _time.monotonic()
            key = [(s["token"], s["i"], tuple(s["where"])) for s in snap]
            if key == last[0] and now - last[1] < 2.0:
                return
            last[0], last[1] = key, now
            if snap or last[0]:
                worker.log_event(self.topic, {"worker": worker.address, "pid": os.getpid(),
                                              "running": snap})

        pc = PeriodicCallback(report, self.report_ms)
        worker.periodic_callbacks["helixcosim-engine"] = pc
        pc.start()

    def teardown(self, worker) -> None:  # noqa: D401 - Dask hook
        from helixcosim.studies.pools import close_pools
        close_pools()
