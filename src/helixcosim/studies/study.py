"""Sweeps and lists of scenario runs, through the study engine (:mod:`helixcosim.studies.engine`).

A run that fails is a result with ``complete = False`` and its error; the study goes on with the
other runs.  On the engine's workers a run can also be stopped from outside: a run still going
after its wall-clock timeout (``timeout`` of :func:`run_many`, or the scenario's
``experiment.timeout``, counted from the run's first step: loading has its own budget,
:data:`~helixcosim.cosim.master.LOAD_TIMEOUT`) plus :data:`~helixcosim.studies.engine.KILL_GRACE` and 10 % -- a call that never
returns, e.g. in compiled code no signal reaches -- is failed and its worker restarted, and a
worker that dies (a crash in an FMU's native code) fails its run the same way.  Its result then
names the unit, the call and the simulated time the worker was in (from the worker's last
report) and keeps the rows it had recorded when the worker still answers.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Callable

import numpy as np

from helixcosim.cosim import interrupts
from helixcosim.studies.engine import KILL_GRACE, Engine
from helixcosim.cosim.loop import call_name
from helixcosim.cosim.fmufiles import ensure_built, fmu_file
from helixcosim.cosim.fileio import write_json
from helixcosim.cosim.master import RunResult, run_scenario
from helixcosim.cosim.scenario import Scenario, ScenarioError
from helixcosim.cosim.units import PYTHON_PREFIX, CosimError

__all__ = ["run_sweep", "run_many", "point_label", "write_sweep", "read_run", "KILL_GRACE"]


def point_label(point: dict[str, Any]) -> str:
    """A folder-safe label of a sweep point, e.g. ``actuator.f=3_plant.eta2=9``."""
    if not point:
        return "run"

    def fmt(v: Any) -> str:
        return f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)
    return re.sub(r"[^A-Za-z0-9_.=-]", "_", "_".join(f"{k}={fmt(v)}" for k, v in point.items()))


def _labels(points) -> list[str]:
    """One folder name per run: its point's label, made unique with the run's index if need be."""
    labels = [point_label(pt) for pt, _ in points]
    if len(set(labels)) < len(labels):
        labels = [f"{lab}_{i}" for i, lab in enumerate(labels)]
    return labels


def read_run(folder: Path, scenario: Scenario, point: dict[str, Any]) -> RunResult:
    """A run written by :meth:`RunResult.write` (``results.npz`` and ``summary.json``), read back."""
    import json
    folder = Path(folder)
    meta = json.loads((folder / "summary.json").read_text())
    with np.load(folder / "results.npz") as z:
        cols = {k: z[k] for k in z.files}
    events = list(meta.get("events") or [])
    inv = meta.get("invalid")
    if inv is not None:  # its code from the unit's first event, when that made it invalid
        code = next((e.get("code") for e in events if e.get("unit") == inv.get("unit")
                     and e.get("time") == inv.get("time")), 0)
        inv = {**inv, "code": code}
    term = None
    if meta.get("outcome") == "terminated":
        code = next((e.get("code") for e in events if e.get("unit") == meta.get("outcome_unit")), 0)
        term = {"unit": meta.get("outcome_unit"), "time": meta.get("outcome_time"), "code": code,
                "reason": meta.get("outcome_reason")}
    return RunResult(scenario, cols, bool(meta["complete"]), meta.get("error"),
                     float(meta.get("wall_time_s") or 0.0), meta.get("mode", "cosim"), dict(point),
                     events=events, invalid=inv, terminated=term)


def _checkpointed(points, out: Path, resume: bool, kwargs):
    """Open the run list's checkpoint in ``out`` (a new one unless ``resume``) and read back the
    runs it records: (checkpoint, labels, {index: RunResult})."""
    import dataclasses
    from helixcosim.studies.checkpoint import CHECKPOINT, Checkpoint
    from helixcosim.cosim.fileio import jsonable
    labels = _labels(points)
    runs = []
    for (pt, sc), lab in zip(points, labels):
        d = dataclasses.asdict(sc)
        d.pop("source", None)  # where it was read from does not change the run
        runs.append({"folder": lab, "point": pt, "scenario": d})
    definition = jsonable({"runs": runs, "inprocess": bool(kwargs.get("inprocess")),
                           "step": kwargs.get("step")}, default=str)
    out = Path(out)
    if not resume and (out / CHECKPOINT).exists():
        (out / CHECKPOINT).unlink()  # a new run list replaces the folder's results

    def check(rec: dict) -> str | None:
        i = rec["i"]
        if rec.get("folder") != labels[i]:
            return f"run {i} is recorded in folder {rec.get('folder')!r}, not {labels[i]!r}"
        return None

    ck = Checkpoint.open(out, definition, resume=resume, kind="helixcosim-runs-checkpoint",
                         n_runs=len(points), check=check)
    have: dict[int, RunResult] = {}
    for i, rec in ck.records.items():
        pt, sc = points[i]
        try:
            have[i] = read_run(out / labels[i], sc, pt)
        except (OSError, ValueError, KeyError):
            pass  # its files are gone or torn: run it again
    return ck, labels, have


def run_sweep(scenario: Scenario, jobs: int | None = None,
              progress: Callable[[int, int], None] | None = None, **kwargs) -> list[RunResult]:
    """Run every point of ``scenario.runs()`` through the engine (``jobs`` local worker
    processes, or ``scheduler``, see :func:`run_many`; ``out`` and ``resume`` checkpoint it).
    Results come back in grid order; a failed point is a result with ``complete = False`` and
    its error, never an exception."""
    return run_many(scenario.runs(), jobs, progress, **kwargs)


class _ScenarioFailure:
    """A ScenarioError raised on a worker (the scenario itself is wrong): re-raised here."""

    def __init__(self, message: str):
        self.message = message


def _scenario_task(payload, monitor) -> RunResult | _ScenarioFailure:
    """One run on an engine worker: its units from the worker's pool."""
    point, scenario, kwargs, paths = payload
    from helixcosim.studies.pools import count_run, worker_pool
    pool = None
    if paths is not None:
        pool = worker_pool(paths, bool(kwargs.get("inprocess")),
                           str(kwargs["fmu_dir"]) if kwargs.get("fmu_dir") else None)
        count_run()
    try:
        res = run_scenario(scenario, point=point, pool=pool, monitor=monitor, **kwargs)
    except ScenarioError as exc:
        return _ScenarioFailure(str(exc))
    if paths is not None:
        res.scenario = None  # the client has it: not sent back with every result
    return res


def run_many(points: list[tuple[dict[str, Any], Scenario]], jobs: int | None = None,
             progress: Callable[[int, int], None] | None = None, *, timeout: float | None = None,
             workers: int | None = None, scheduler: str | None = None, engine: Engine | None = None,
             out: Path | None = None, resume: bool = False, **kwargs) -> list[RunResult]:
    """Run a list of (point, scenario) pairs and return their results in the same order.

    Parameters
    ----------
    jobs, workers : int, optional
        Local worker processes (the same option; default: the usable CPUs); with 1 and no
        ``scheduler`` the runs go one after the other in this process.
    scheduler : str, optional
        Run on this Dask cluster instead.
    engine : Engine, optional
        Use this engine (and its cluster) instead of starting one.
    out : Path, optional
        Write each run into ``out/<its label>/`` as it completes and record it in
        ``out/checkpoint.jsonl`` (fsync'd), so that an interrupted list can be continued.
    resume : bool
        With ``out``: read back the runs the checkpoint records (if it belongs to the same runs;
        another list's is refused) and run only the others.  Without it a new list replaces
        the folder's checkpoint.
    timeout : float, optional
        Per-run wall-clock limit [s] (default: each scenario's ``experiment.timeout``), checked
        after every call; on the engine's workers a run that overstays it by
        :data:`KILL_GRACE` + 10 % is failed and its worker restarted.
    **kwargs
        Passed to :func:`~helixcosim.cosim.master.run_scenario` (``inprocess``, ``step``, ``fmu_dir``).

    A :class:`ScenarioError` (the scenario itself is wrong) is raised; any other failure of a
    run is that run's result (``complete = False``) and the others go on.
    """
    if jobs is not None and workers is not None and jobs != workers:
        raise ValueError(f"jobs = {jobs!r} and workers = {workers!r} are the same option")
    n_workers = workers if workers is not None else jobs
    if timeout is not None and not (isinstance(timeout, (int, float)) and timeout > 0):
        raise ValueError(f"timeout = {timeout!r} must be a positive number of seconds")
    n = len(points)
    results: list[RunResult | None] = [None] * n
    if n == 0:
        return []
    if resume and out is None:
        raise ValueError("resume needs out (the folder that holds the checkpoint)")
    own = engine is None
    eng = engine if engine is not None else Engine(
        workers=min(n_workers, n) if isinstance(n_workers, int) and not isinstance(n_workers, bool)
        and scheduler is None else n_workers, scheduler=scheduler)
    ck, labels, have = (None, None, {})
    if out is not None:
        try:
            ck, labels, have = _checkpointed(points, Path(out), resume, kwargs)
        except BaseException:
            if own:
                eng.close()
            raise
    for i, r in have.items():
        results[i] = r
    todo = [i for i in range(n) if i not in have]
    limits = [timeout if timeout is not None else points[i][1].experiment.timeout for i in todo]
    paths = None if eng.serial else _resolve([points[i] for i in todo], kwargs)
    ensure_built([points[i][1] for i in todo], kwargs.get("fmu_dir"), inprocess=bool(kwargs.get("inprocess")))
    tasks = [_task_of(points[i], kwargs, lim, paths) for i, lim in zip(todo, limits)]
    n_done = [len(have)]
    if progress:  # announced before the first run: 0/N (or what a resumed study has)
        progress(n_done[0], n)

    def done(j: int, res) -> None:
        if isinstance(res, _ScenarioFailure):
            raise ScenarioError(res.message)
        i = todo[j]
        if not res.complete and interrupts.pending() is not None:
            interrupts.check()  # a run cut short by the signal is not recorded: it runs again
        if res.scenario is None:
            res.scenario = points[i][1]
        results[i] = res
        if ck is not None:
            res.write(Path(out) / labels[i])
            ck.append([{"i": i, "folder": labels[i], "complete": bool(res.complete),
                        "error": res.error, "outcome": res.outcome, "valid": res.valid}])
        n_done[0] += 1
        if progress:
            progress(n_done[0], n)

    def lost(j: int, where: list[int], why: str, rows) -> RunResult:
        point, sc = points[todo[j]]
        return _lost_run(point, sc, kwargs, where, why, rows)

    try:
        if tasks:
            eng.run(_scenario_task, tasks, limits=limits, done=done, lost=lost, keep_rows=True, chunking=True)
    finally:
        if own:
            eng.close()
        if ck is not None:
            ck.close()
    return results  # type: ignore[return-value]


def _task_of(point_scenario: tuple[dict[str, Any], Scenario], kwargs: dict[str, Any], limit: float | None,
             paths: dict[str, str] | None) -> tuple:
    """One engine task of :func:`_scenario_task`: (point, scenario, run_scenario's keywords with the
    run's ``timeout``, the resolved FMU paths)."""
    point, sc = point_scenario
    kw = dict(kwargs)
    if limit is not None:
        kw["timeout"] = limit
    return (point, sc, kw, paths)


def _lost_run(point: dict[str, Any], sc: Scenario, kwargs: dict[str, Any], where: list[int], why: str,
              rows) -> RunResult:
    """The failed result of a run whose worker died or was restarted: its error names the unit,
    the call and the simulated time ``where`` says it was in ([unit index, call code, step]), and
    it keeps the ``rows`` ((names, rows) or None) it had recorded."""
    unames = list(sc.components)
    ui, code, k = where
    if 0 <= ui < len(unames):
        c = sc.components[unames[ui]]
        fmu = not (kwargs.get("inprocess") or c.fmu.startswith(PYTHON_PREFIX))
        unit, call = unames[ui], call_name(code, fmu)
    else:
        unit, call = "master", "run"
    h = kwargs.get("step") or sc.experiment.step
    err = CosimError(unit, call, sc.experiment.start + k * h, why)
    cols = {}
    if rows:
        names, data = rows
        arr = np.array(data, dtype=float)
        if arr.size:
            cols = {nm: arr[:, j] for j, nm in enumerate(names)}
    return RunResult(sc, cols, False, str(err), 0.0,
                     "inprocess" if kwargs.get("inprocess") else "cosim", dict(point))


def _resolve(points, kwargs) -> dict[str, str]:
    """Build (or check) the FMUs once here, not concurrently in every worker, and resolve each
    component's ``fmu`` to an absolute path for the workers."""
    if kwargs.get("inprocess"):
        return {}
    paths: dict[str, str] = {}
    for _, sc in points:
        for c in sc.components.values():
            if c.fmu not in paths and not c.fmu.startswith(PYTHON_PREFIX):
                try:
                    paths[c.fmu] = str(Path(fmu_file(c.fmu, kwargs.get("fmu_dir"))).resolve())
                except ScenarioError:
                    pass  # reported by the run itself, with its key
    return paths


def write_sweep(results: list[RunResult], out: Path, written: bool = False) -> list[Path]:
    """Write each point's results into ``out/<point label>/`` (unless ``written``: a
    checkpointed run list wrote them as they completed) and an index ``out/runs.json`` (point,
    folder, complete, error and the outcome fields -- valid, invalid, outcome, outcome_reason,
    outcome_time, outcome_unit -- of every run: the failed, terminated and invalid ones are
    recorded too, and counted: ``failed``, ``terminated``, ``invalid``)."""
    out = Path(out)
    paths = [out / point_label(r.point) / "summary.json" if written
             else r.write(out / point_label(r.point))["summary"] for r in results]
    index = [{"point": r.point, "folder": point_label(r.point), "complete": r.complete, "error": r.error,
              **r.outcome_fields()} for r in results]
    write_json(out / "runs.json", {"runs": index, "complete": sum(r.complete for r in results),
                                   "failed": sum(r.outcome == "failed" for r in results),
                                   "terminated": sum(r.outcome == "terminated" for r in results),
                                   "invalid": sum(not r.valid for r in results)}, default=str)
    return paths
