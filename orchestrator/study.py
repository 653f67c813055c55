"""Sweeps: one run per point of a scenario's grid, in parallel worker processes.

A run that fails is a result with ``complete = False`` and its error; the study goes on with the
other runs.  In worker processes a run can also be stopped from outside: a run still going
after its wall-clock timeout (``timeout`` of :func:`run_many`, or the scenario's
``experiment.timeout``) plus a grace period -- a call that never returns, e.g. in compiled code
no signal reaches -- has its worker killed and replaced, and so does a worker that dies (a crash
in an FMU's native code).  Its result then names the unit, the call and the simulated time the
worker was in, and keeps the rows it had recorded (they are streamed to the parent as they are
recorded).
"""
from __future__ import annotations

import multiprocessing as mp
import re
import shutil
import tempfile
import time as _time
from collections import deque
from multiprocessing.connection import wait as _wait
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .master import RunResult, call_name, fmu_file, run_scenario, write_json
from .scenario import Scenario, ScenarioError
from .units import PYTHON_PREFIX, CosimError

__all__ = ["run_sweep", "run_many", "point_label", "write_sweep", "KILL_GRACE"]

#: seconds (plus 10 % of the timeout) a worker gets past a run's timeout before it is killed: the
#: run normally ends itself at the timeout (interrupting the call, or after it) and frees its units
KILL_GRACE = 2.0


def point_label(point: dict[str, Any]) -> str:
    """A folder-safe label of a sweep point, e.g. ``actuator.f=3_plant.eta2=9``."""
    if not point:
        return "run"
    return re.sub(r"[^A-Za-z0-9_.=-]", "_", "_".join(f"{k}={v:g}" for k, v in point.items()))


def _run_point(args) -> RunResult:
    point, scenario, kwargs = args
    return run_scenario(scenario, point=point, **kwargs)


def run_sweep(scenario: Scenario, jobs: int = 1, progress: Callable[[int, int], None] | None = None,
              **kwargs) -> list[RunResult]:
    """Run every point of ``scenario.runs()``; with ``jobs`` > 1 in that many processes (spawned,
    so no FMU is ever shared across a fork).  Results come back in grid order; a failed point is
    a result with ``complete = False`` and its error, never an exception."""
    return run_many(scenario.runs(), jobs, progress, **kwargs)


def run_many(points: list[tuple[dict[str, Any], Scenario]], jobs: int = 1,
             progress: Callable[[int, int], None] | None = None, *, timeout: float | None = None,
             **kwargs) -> list[RunResult]:
    """Run a list of (point, scenario) pairs and return their results in the same order.

    Parameters
    ----------
    jobs : int
        Worker processes (spawned); with 1 and no ``timeout`` the runs go in this process.
    timeout : float, optional
        Per-run wall-clock limit [s] (default: each scenario's ``experiment.timeout``).  Given,
        the runs always go in worker processes, so that a run that overstays it by
        :data:`KILL_GRACE` can be killed.
    **kwargs
        Passed to :func:`~helixcosim.master.run_scenario`.

    A :class:`ScenarioError` (the scenario itself is wrong) is raised; any other failure of a
    run is that run's result (``complete = False``) and the others go on.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs = {jobs!r} must be an integer >= 1")
    if timeout is not None and not (isinstance(timeout, (int, float)) and timeout > 0):
        raise ValueError(f"timeout = {timeout!r} must be a positive number of seconds")
    runs = [(point, sc, kwargs) for point, sc in points]
    out: list[RunResult] = []
    if timeout is None and (jobs <= 1 or len(runs) <= 1):
        for i, r in enumerate(runs):
            out.append(_run_point(r))
            if progress:
                progress(i + 1, len(runs))
        return out
    _prebuild(points, kwargs)
    return _Workers(min(jobs, len(runs)), timeout).run(runs, progress)


def _prebuild(points, kwargs) -> None:
    """Build (or check) the FMUs once here, not concurrently in every worker."""
    if kwargs.get("inprocess") or kwargs.get("pool") is not None:
        return
    seen = set()
    for _, sc in points:
        for c in sc.components.values():
            if c.fmu not in seen and not c.fmu.startswith(PYTHON_PREFIX):
                seen.add(c.fmu)
                try:
                    fmu_file(c.fmu, kwargs.get("fmu_dir"))
                except ScenarioError:
                    pass  # reported by the run itself, with its key


# ----------------------------------------------------------------------- workers
class _Monitor:
    """A worker's window for the parent: the call in progress and the recorded rows."""

    def __init__(self, where, conn, i: int, stream: bool):
        self.where, self._conn, self._i = where, conn, i
        self._names_sent = False
        if not stream:
            self.row = None

    def row(self, names, row) -> None:  # replaced by None when not streaming
        if not self._names_sent:
            self._conn.send(("names", self._i, list(names)))
            self._names_sent = True
        self._conn.send(("row", self._i, row))


def _worker(conn, where, tmpdir: str) -> None:
    """A worker process: run each task received until None (or the parent is gone)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the workers
    tempfile.tempdir = tmpdir  # extracted FMUs go here: removed by the parent even after a kill
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        i, point, scenario, kwargs, stream = task
        where[0], where[1], where[2] = -1, 0, 0
        conn.send(("start", i))
        try:
            res = run_scenario(scenario, point=point, monitor=_Monitor(where, conn, i, stream), **kwargs)
            conn.send(("done", i, res))
        except ScenarioError as exc:
            conn.send(("scenario", i, str(exc)))
        except Exception as exc:  # noqa: BLE001 - reported as the run's failure
            conn.send(("error", i, f"{type(exc).__name__}: {exc}"))


class _Worker:
    def __init__(self, ctx):
        self.tmpdir = tempfile.mkdtemp(prefix="helixcosim_worker_")
        self.conn, child = ctx.Pipe()
        self.where = ctx.RawArray("q", 3)
        self.where[0] = -1
        self.proc = ctx.Process(target=_worker, args=(child, self.where, self.tmpdir), daemon=True)
        self.proc.start()
        child.close()
        self.task: int | None = None
        self.started: float | None = None
        self.deadline: float | None = None

    def assign(self, i: int, payload) -> None:
        self.task, self.started, self.deadline = i, None, None
        self.conn.send(payload)

    def stop(self, kill: bool = False) -> None:
        if self.proc.is_alive() and not kill:
            try:
                self.conn.send(None)
            except (OSError, ValueError):
                pass
            self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5.0)
        self.conn.close()
        shutil.rmtree(self.tmpdir, ignore_errors=True)


class _Workers:
    def __init__(self, jobs: int, timeout: float | None):
        self.jobs, self.timeout = jobs, timeout
        self.ctx = mp.get_context("spawn")

    def run(self, runs, progress) -> list[RunResult]:
        n = len(runs)
        results: list[RunResult | None] = [None] * n
        limits = [self.timeout if self.timeout is not None else sc.experiment.timeout for _, sc, _ in runs]
        streams: dict[int, tuple[list[str], list[list[float]]]] = {}
        todo = deque(range(n))
        workers: list[_Worker] = []
        n_done = 0
        scenario_error: str | None = None

        def payload(i):
            point, sc, kw = runs[i]
            kw = dict(kw)
            if limits[i] is not None:
                kw["timeout"] = limits[i]
            return (i, point, sc, kw, limits[i] is not None)

        def finish(i: int, res: RunResult) -> None:
            nonlocal n_done
            results[i] = res
            streams.pop(i, None)
            n_done += 1
            if progress:
                progress(n_done, n)

        def lost(w: _Worker, why: str) -> RunResult:
            """The result of the run a worker was killed in or died in."""
            i = w.task
            point, sc, kw = runs[i]
            unames = list(sc.components)
            ui, code, k = w.where[0], w.where[1], w.where[2]
            if 0 <= ui < len(unames):
                c = sc.components[unames[ui]]
                fmu = not (kw.get("inprocess") or c.fmu.startswith(PYTHON_PREFIX))
                unit, call = unames[ui], call_name(code, fmu)
            else:
                unit, call = "master", "run"
            h = kw.get("step") or sc.experiment.step
            err = CosimError(unit, call, sc.experiment.start + k * h, why)
            names, rows = streams.get(i, ([], []))
            cols = {}
            if rows:
                arr = np.array(rows, dtype=float)
                cols = {nm: arr[:, j] for j, nm in enumerate(names)}
            wall = _time.monotonic() - w.started if w.started is not None else 0.0
            return RunResult(sc, cols, False, str(err), wall, "inprocess" if kw.get("inprocess") else "cosim",
                             dict(point))

        try:
            while n_done < n and scenario_error is None:
                for w in workers:
                    if w.task is None and todo:
                        i = todo.popleft()
                        w.assign(i, payload(i))
                while len(workers) < self.jobs and todo:
                    w = _Worker(self.ctx)
                    workers.append(w)
                    i = todo.popleft()
                    w.assign(i, payload(i))
                busy = [w for w in workers if w.task is not None]
                deadlines = [w.deadline for w in busy if w.deadline is not None]
                wait_for = max(0.0, min(deadlines) - _time.monotonic()) + 0.01 if deadlines else None
                _wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout=wait_for)
                for w in busy:
                    dead = False
                    try:
                        while w.task is not None and w.conn.poll():
                            msg = w.conn.recv()
                            kind, i = msg[0], msg[1]
                            if kind == "start":
                                w.started = _time.monotonic()
                                if limits[i] is not None:
                                    w.deadline = w.started + limits[i] * 1.1 + KILL_GRACE
                            elif kind == "names":
                                streams[i] = (msg[2], [])
                            elif kind == "row":
                                streams.setdefault(i, ([], []))[1].append(msg[2])
                            elif kind == "done":
                                w.task = None
                                finish(i, msg[2])
                            elif kind == "scenario":
                                w.task = None
                                scenario_error = msg[2]
                            else:  # "error": an exception outside the run's own reporting
                                w.task = None
                                point, sc, kw = runs[i]
                                finish(i, RunResult(sc, {}, False, msg[2], 0.0, "cosim", dict(point)))
                    except (EOFError, OSError):
                        dead = True
                    if w.task is None:
                        continue
                    if dead or not w.proc.is_alive():
                        w.proc.join(1.0)
                        code = w.proc.exitcode
                        finish(w.task, lost(w, f"the worker process died (exit code {code}) during this "
                                               "call; the rows recorded until then are kept"))
                        self._replace(workers, w)
                    elif w.deadline is not None and _time.monotonic() > w.deadline:
                        i = w.task
                        finish(i, lost(w, f"the run overstayed its wall-clock timeout of {limits[i]} s "
                                          f"by more than {KILL_GRACE:g} s + 10 % (this call never "
                                          "returned): its worker process was killed; the rows "
                                          "recorded until then are kept"))
                        self._replace(workers, w)
        finally:
            for w in workers:
                w.stop()
        if scenario_error is not None:
            raise ScenarioError(scenario_error)
        return results  # type: ignore[return-value]

    @staticmethod
    def _replace(workers: list[_Worker], w: _Worker) -> None:
        """Kill and forget a dead or stalled worker (a new one starts when there is work)."""
        w.task = None
        w.stop(kill=True)
        workers.remove(w)


def write_sweep(results: list[RunResult], out: Path) -> list[Path]:
    """Write each point's results into ``out/<point label>/`` and an index ``out/runs.json``
    (point, folder, complete, error of every run: the failed ones are recorded too)."""
    out = Path(out)
    paths = [r.write(out / point_label(r.point))["summary"] for r in results]
    index = [{"point": r.point, "folder": point_label(r.point), "complete": r.complete, "error": r.error}
             for r in results]
    write_json(out / "runs.json", {"runs": index, "complete": sum(r.complete for r in results),
                                   "failed": sum(not r.complete for r in results)}, default=str)
    return paths
