"""The co-simulation master: wires units by name and steps them on a fixed grid.

Time is ``t_k = start + k h`` with an integer step counter (never ``t += h``).  Each unit
steps every ``every`` base steps (multi-rate: the tracker at its frame rate), in the
scenario's order.  With Gauss-Seidel (default) a unit's inputs are read from the other
units' outputs as they are when it steps; with Jacobi every input is read from the
outputs at the start of the macro step.  The default order (tracker, plant, [controller],
actuator) gives every link its natural time: the plant takes the magnet state at the start
of its step (it extrapolates it within the step), the tracker sees the plant at the start
of its step, and the actuator sees the robot at the end of the plant's step.

A failing call stops the run with a :class:`~helixcosim.cosim.units.CosimError` naming the unit,
the call, the simulated time and the logged reason; the results recorded until then are
kept and marked incomplete; every instance is freed in all cases.  A failing call is an error
status or an exception of any call on a unit, a NaN or infinite value in an output the run uses
(checked where the run reads it, before it reaches a connected input or a row), or the run's wall-clock
timeout, counted from the first step (a call still running then is interrupted when it runs Python
code, see :class:`helixcosim.cosim.clock.Alarm`; :func:`helixcosim.studies.study.run_many` also kills a worker whose call never
returns); loading and initialising the units has its own budget (:data:`LOAD_TIMEOUT`).  Result
files are written as one set, never half (:func:`helixcosim.cosim.fileio.write_atomic_set`).

A unit that declares the outcome outputs (units/OUTCOMES.md) is read after each of its steps
(:class:`helixcosim.cosim.outcomes.OutcomeWatch`): a terminated unit ends the run after that step's row
(not a failure: ``complete`` False, ``error`` None, ``outcome`` "terminated"), an invalid one
marks the run invalid from its event; :meth:`RunResult.scorable` is what studies ask.

:func:`run_scenario` is a short composition: the units loaded (:func:`_load_units`), the names and the
tangent wiring checked (:mod:`helixcosim.cosim.wiring`), the units initialised, then the run loop's
parts (:mod:`helixcosim.cosim.loop`: links, output guard, events, recorder, stepping loop) under the
run's clock (:mod:`helixcosim.cosim.clock`), every unit freed at the end.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from helixcosim.cosim.build import FMUS
from helixcosim.cosim.clock import RunClock
from helixcosim.cosim.fileio import jsonable, write_atomic_set
from helixcosim.cosim.fmufiles import built_fmu
from helixcosim.cosim.loop import (C_FREE, C_INIT, C_LOAD, EventSchedule, LinkTable, OutputGuard, Recorder,
                                   SteppingLoop, call_name)
from helixcosim.cosim.scenario import Scenario, ScenarioError, start_values, steps_bound
from helixcosim.cosim.units import PYTHON_PREFIX, CosimError, FmuUnit, InProcessUnit, UnitPool, load_python_unit
from helixcosim.cosim.outcomes import OutcomeWatch
from helixcosim.cosim.wiring import check_names, tangent_wiring

__all__ = ["RunResult", "run_scenario", "INCOMPLETE_MARKER", "LOAD_TIMEOUT", "OUTCOMES", "check_step"]

#: written next to the results of a run that failed (its text is the error); a run that a unit
#: terminated (units/OUTCOMES.md) gets none: nothing failed, its summary.json says why it ended
INCOMPLETE_MARKER = "INCOMPLETE"
#: seconds a run may take to load and initialise its units (a fresh worker extracting and
#: instantiating its FMUs) before its run clock starts at the first step; only with a timeout
#: (here and in the engine's kill timer, :mod:`helixcosim.studies.engine`)
LOAD_TIMEOUT = 120.0
#: the values of a run's ``outcome`` (summary.json, :attr:`RunResult.outcome`)
OUTCOMES = ("completed", "terminated", "failed")
#: "unit: call failed at t = 1.5 s: reason" (:class:`~helixcosim.cosim.units.CosimError`)
_ERROR = re.compile(r"^(?P<unit>[^:\s]+): .*? failed(?: at t = (?P<t>[-+0-9.eE]+|nan|inf) s)?:")


@dataclass
class RunResult:
    """Recorded columns ("time" and "unit.variable"), completeness, the failure if any, and the
    outcome and validity of the run (units/OUTCOMES.md).

    ``complete``: the run reached its stop time without a failure (False for a run a unit
    terminated); ``error``: the failure (None for a completed or a terminated run);
    ``events``: the first event of each unit that reported one, {unit, time [s], code, reason};
    ``invalid``: the first unit that left its model, {unit, time [s], code, reason}, or None;
    ``terminated``: the unit that ended the run, {unit, time [s], code, reason}, or None.
    Studies ask :meth:`scorable` before they score a run."""

    scenario: Scenario
    columns: dict[str, np.ndarray]
    complete: bool
    error: str | None = None
    wall_time: float = 0.0
    mode: str = "cosim"
    point: dict[str, Any] = field(default_factory=dict)
    #: value connections across which the scenario's tangents are not carried (a unit without
    #: tangent directions): the tangents after them are partial derivatives, not total ones
    tangent_breaks: list[str] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    invalid: dict[str, Any] | None = None
    terminated: dict[str, Any] | None = None

    @property
    def valid(self) -> bool:
        """No unit left its model during the recorded run."""
        return self.invalid is None

    @property
    def outcome(self) -> str:
        """"completed", "terminated" (a unit ended the run, nothing failed) or "failed"."""
        if self.error is not None or (not self.complete and self.terminated is None):
            return "failed"
        return "terminated" if self.terminated is not None else "completed"

    def _failure(self) -> tuple[str | None, float | None]:
        m = _ERROR.match(self.error or "")
        if m is None:
            return None, None
        return m["unit"], (float(m["t"]) if m["t"] else None)

    @property
    def outcome_reason(self) -> str | None:
        """Why the run ended early: the terminating unit's logged reason, or the error (None
        for a completed run)."""
        out = self.outcome
        if out == "terminated":
            return self.terminated["reason"]
        return (self.error or "incomplete (no reason given)") if out == "failed" else None

    @property
    def outcome_time(self) -> float | None:
        """Simulated time the run ended [s]: the terminating event's time, the failed call's
        time, or the last recorded time of a completed run."""
        out = self.outcome
        if out == "terminated":
            return float(self.terminated["time"])
        if out == "failed":
            t = self._failure()[1]
            if t is not None:
                return t
        ts = self.columns.get("time")
        return float(ts[-1]) if ts is not None and len(ts) else None

    @property
    def outcome_unit(self) -> str | None:
        """The unit that ended the run (terminated it, or whose call failed); None when it completed."""
        out = self.outcome
        if out == "terminated":
            return self.terminated["unit"]
        return self._failure()[0] if out == "failed" else None

    def scorable(self) -> tuple[bool, str]:
        """(True, "") for a run a study may score as it is: complete and valid.  Otherwise
        (False, the reason naming the outcome), e.g. "the run terminated at t = 47.1 s (plant:
        the robot reached the magnet ...)" or "the run is invalid from t = 3 s (plant: ...)"."""
        out = self.outcome
        if out == "failed":
            return False, f"the run failed: {_first_line(self.outcome_reason)}"
        if out == "terminated":
            return False, (f"the run terminated at t = {self.outcome_time:.6g} s "
                           f"({self.outcome_unit}: {_first_line(self.outcome_reason)})")
        if not self.valid:
            return False, (f"the run is invalid from t = {self.invalid['time']:.6g} s "
                           f"({self.invalid['unit']}: {_first_line(self.invalid['reason'])})")
        return True, ""

    def require_scorable(self, what: str) -> None:
        """Raise RuntimeError unless a study may score this run: "<what> failed: <error>" for a
        failed run, "<what> cannot be scored: <reason>" (:meth:`scorable`) for one that ended early
        or left its model."""
        if self.outcome == "failed":
            raise RuntimeError(f"{what} failed: {self.error}")
        ok, why = self.scorable()
        if not ok:
            raise RuntimeError(f"{what} cannot be scored: {why}")

    def physics_mask(self) -> np.ndarray:
        """The recorded rows that are physics (a prefix): every row of a valid run (a terminated
        run's rows up to the event are physics; a failed run's rows before the failed call), the
        rows before the first time a unit left its model in an invalid one."""
        ts = np.asarray(self.columns.get("time", np.zeros(0)), float)
        if self.invalid is None:
            return np.ones(ts.shape, bool)
        return ts < float(self.invalid["time"]) - 1e-12

    def outcome_fields(self) -> dict[str, Any]:
        """What summary.json (and a study's index) says of the run's outcome and validity."""
        inv = self.invalid
        return {"valid": self.valid,
                "invalid": None if inv is None else {"unit": inv["unit"], "time": inv["time"],
                                                     "reason": inv["reason"]},
                "outcome": self.outcome, "outcome_reason": self.outcome_reason,
                "outcome_time": self.outcome_time, "outcome_unit": self.outcome_unit}

    def write(self, out: Path, summary: dict | None = None) -> dict[str, Path]:
        """Write ``results.csv``, ``results.npz`` (binary, one array per column) and
        ``summary.json`` into ``out`` as one set (:func:`write_atomic_set`, the summary last).

        ``summary.json`` carries ``complete``, ``error`` and the outcome fields of
        :meth:`outcome_fields` (``valid``, ``invalid``, ``outcome``, ``outcome_reason``,
        ``outcome_time``, ``outcome_unit``) and ``events``.  A failed run's folder gets a file
        :data:`INCOMPLETE_MARKER` holding the error; a completed or terminated run (nothing
        failed) removes a stale one.  Everything is serialised before the first file is written."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        names = list(self.columns)
        data = np.column_stack([self.columns[n].astype(float) for n in names]) if names else np.zeros((0, 0))

        def csv(p: Path) -> None:
            np.savetxt(p, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")

        def npz(p: Path) -> None:
            with open(p, "wb") as fh:
                np.savez(fh, **{n: self.columns[n] for n in names})

        meta = {"scenario": self.scenario.name, "source": self.scenario.source, "mode": self.mode,
                "complete": self.complete, "error": self.error, "wall_time_s": self.wall_time,
                **self.outcome_fields(), "events": self.events,
                "point": self.point, "n_samples": int(len(self.columns.get("time", [])))}
        if self.scenario.tangents:
            meta.update(tangents=list(self.scenario.tangents), tangent_breaks=self.tangent_breaks)
        if summary is None:
            try:
                from helixcosim.analysis import summary as _summary
                summary = _summary(self.columns)
            except Exception as exc:  # noqa: BLE001 - a summary must never lose the results
                summary = {"error": f"summary not computed: {type(exc).__name__}: {exc}"}
        text = json.dumps(jsonable({**meta, "summary": summary}, default=str), indent=2, allow_nan=False)
        files = [(out / "results.csv", csv), (out / "results.npz", npz)]
        marker = out / INCOMPLETE_MARKER
        failed = self.outcome == "failed"
        if failed:
            error = self.error or "incomplete"
            files.append((marker, lambda p: p.write_text(f"incomplete run: {error}\n")))
        files.append((out / "summary.json", lambda p: p.write_text(text)))
        paths = write_atomic_set(files)
        if not failed:  # only once the new summary says so (a failed write keeps the old pair)
            marker.unlink(missing_ok=True)
        res = {"csv": paths[0], "npz": paths[1], "summary": paths[-1]}
        if failed:
            res["incomplete"] = marker
        return res


def _first_line(text: str | None) -> str:
    return str(text).strip().splitlines()[0] if text and str(text).strip() else "no reason given"


def check_step(scenario: Scenario, step: float | None = None) -> int:
    """The number of macro steps of ``scenario`` with the communication step ``step`` (default
    ``experiment.step``); a :class:`ScenarioError` naming the step if it is not a positive finite
    number, does not divide the run, or gives more than ``experiment.max_steps`` steps."""
    ex = scenario.experiment
    h = ex.step if step is None else step
    label = "experiment.step" if step is None else "step"
    if isinstance(h, bool) or not isinstance(h, (int, float)) or not (math.isfinite(h) and h > 0):
        raise ScenarioError(f"{label}: {h!r} must be a positive finite number [s]")
    n_float = (ex.stop - ex.start) / h
    if not math.isfinite(n_float) or n_float > ex.max_steps:
        raise ScenarioError(f"{label}: {h!r} gives {n_float:.3g} steps, {steps_bound(ex.max_steps)}")
    n_steps = int(round(n_float))
    if n_steps <= 0 or abs(n_steps * h - (ex.stop - ex.start)) > 1e-9 * max(1.0, ex.stop):
        raise ScenarioError(f"{label}: {h!r} must divide the experiment into whole steps")
    return n_steps


class _Units:
    """The run's units by component name (filled as they load) and the call in progress: ``where``,
    [unit index, call code, step index] (the monitor's, if it has one)."""

    def __init__(self, scenario: Scenario, inprocess: bool, monitor: Any):
        self.unames = list(scenario.components)
        self.uindex = {n: i for i, n in enumerate(self.unames)}
        #: per unit index: an FMU (the error messages name FMI calls); set again once loaded
        self.is_fmu = [not (inprocess or c.fmu.startswith(PYTHON_PREFIX)) for c in scenario.components.values()]
        self.where = monitor.where if monitor is not None else [0, 0, 0]
        self.units: dict[str, Any] = {}

    def failure(self, exc: BaseException, clock: RunClock, start: float, h: float) -> CosimError:
        """The error of the call in progress (``where``) that raised ``exc``."""
        i, code, k = self.where[0], self.where[1], self.where[2]
        unit = self.unames[i] if 0 <= i < len(self.unames) else "master"
        fmu = self.is_fmu[i] if 0 <= i < len(self.unames) else False
        t = start + k * h
        err = clock.timeout_error(exc, unit, call_name(code, fmu), t)
        if err is not None:
            return err
        if isinstance(exc, CosimError):
            return exc
        return CosimError(unit, call_name(code, fmu), t, f"{type(exc).__name__}: {exc}")


def _load_unit(name: str, fmu: str, inprocess: bool, fmu_dir: Path | None, pool: UnitPool | None):
    """Component ``name``'s unit: from the pool, a Python unit, an in-process slave or an FMU."""
    is_python = fmu.startswith(PYTHON_PREFIX)
    if inprocess and fmu not in FMUS and not is_python:
        raise ScenarioError(f"components.{name}.fmu: {fmu!r} has no in-process model")
    if pool is not None:
        return pool.get(name, fmu)
    if is_python:
        try:
            return load_python_unit(fmu, name)
        except ValueError as exc:
            raise ScenarioError(f"components.{name}.fmu: {exc}") from None
    if inprocess:
        return InProcessUnit(fmu, name)
    try:
        path = built_fmu(fmu, fmu_dir)  # built before the run (helixcosim.cosim.fmufiles.ensure_built)
    except ScenarioError as exc:
        raise ScenarioError(f"components.{name}.{exc}") from None
    try:
        return FmuUnit(path, name)
    except CosimError:
        raise
    except Exception as exc:  # noqa: BLE001 - not an FMU fmpy can read
        raise ScenarioError(f"components.{name}.fmu: {fmu!r} cannot be loaded as an FMU: "
                            f"{type(exc).__name__}: {exc}") from None


def _load_units(scenario: Scenario, us: _Units, inprocess: bool, fmu_dir: Path | None,
                pool: UnitPool | None) -> None:
    """Load every component into ``us.units`` (in the scenario's order; ``where`` names each)."""
    for n, c in scenario.components.items():
        us.where[0], us.where[1], us.where[2] = us.uindex[n], C_LOAD, 0
        us.units[n] = _load_unit(n, c.fmu, inprocess, fmu_dir, pool)
        us.is_fmu[us.uindex[n]] = isinstance(us.units[n], FmuUnit)


def _initialise(scenario: Scenario, us: _Units, starts: dict[str, dict[str, Any]]) -> OutcomeWatch:
    """Initialise every unit with its start values; the watch on their outcome outputs."""
    ex = scenario.experiment
    for n, u in us.units.items():
        us.where[0], us.where[1], us.where[2] = us.uindex[n], C_INIT, 0
        u.initialize(starts[n], ex.start, ex.stop)
    try:
        return OutcomeWatch([us.units[n] for n in us.unames])
    except ValueError as exc:
        raise ScenarioError(f"components: {exc}") from None


def _free_units(us: _Units, pool: UnitPool | None, healthy: bool) -> None:
    """Free every loaded unit (or give it back to the pool); a failure to free is not reported."""
    for n, u in us.units.items():
        us.where[0], us.where[1] = us.uindex[n], C_FREE
        try:
            if pool is not None:
                pool.release(u, healthy=healthy)
            else:
                u.free()
        except Exception:  # noqa: BLE001 - freeing must not hide the run's own error
            pass


def _run_limits(scenario: Scenario, step: float | None, timeout: float | None,
                load_timeout: float | None) -> tuple[float, int, float | None, float | None]:
    """The step [s], the number of steps, the timeout and the load budget [s] of a run, checked."""
    if scenario.sweep:
        raise ScenarioError("sweep: run_scenario runs one point; use helixcosim.studies.study.run_sweep")
    ex = scenario.experiment
    h = ex.step if step is None else step
    n_steps = check_step(scenario, step)
    timeout = ex.timeout if timeout is None else timeout
    if timeout is not None and not (isinstance(timeout, (int, float)) and timeout > 0):
        raise ScenarioError(f"timeout: {timeout!r} must be a positive number of seconds")
    if load_timeout is None and timeout is not None:
        load_timeout = LOAD_TIMEOUT
    if load_timeout is not None and not (isinstance(load_timeout, (int, float)) and load_timeout > 0):
        raise ScenarioError(f"load_timeout: {load_timeout!r} must be a positive number of seconds")
    return h, n_steps, timeout, load_timeout


def _stepping_loop(scenario: Scenario, us: _Units, links: tuple, clock: RunClock, watch: OutcomeWatch,
                   h: float, n_steps: int, progress, sink) -> SteppingLoop:
    """The run's parts composed: links, output guard, events, recorder, the stepping loop."""
    ex, units = scenario.experiment, us.units
    every = {n: scenario.components[n].every for n in units}
    guard = OutputGuard(us.unames, every, us.is_fmu, ex.start, h)
    table = LinkTable(units, scenario.connections + links, guard)
    # the rows: the first, every decimate-th step, the last and the step a unit ended the run
    recorder = Recorder(scenario, units, guard, us.where, sink, n_steps // scenario.outputs.decimate + 3)
    events = EventSchedule(scenario.events, us.unames, ex.start, h)
    return SteppingLoop(units, ex.order, every, table, guard, events, recorder, watch, clock, us.where, ex,
                        h, n_steps, scenario.outputs.decimate, progress)


def run_scenario(scenario: Scenario, *, inprocess: bool = False, fmu_dir: Path | None = None,
                 step: float | None = None, progress: Callable[[int, int], None] | None = None,
                 point: dict[str, Any] | None = None, pool: UnitPool | None = None,
                 timeout: float | None = None, monitor: Any = None,
                 load_timeout: float | None = None) -> RunResult:
    """Run one scenario (no sweep) and return its recorded results.

    Parameters
    ----------
    scenario : Scenario
    inprocess : bool
        Run the same slave classes directly in this process instead of the FMUs.
    step : float, optional
        Override the communication step [s] (must divide the experiment).
    progress : callable(k, n), optional
        Called after each macro step.
    pool : UnitPool, optional
        Take the units from this pool (reset, not freed, between runs: a study's worker).
    timeout : float, optional
        Wall-clock limit of the run [s] (default ``experiment.timeout``; None: no limit), counted
        from the first step (after the units are loaded and initialised).  Checked after every
        call; in the main thread a call still running at the limit is interrupted when it runs
        Python code (see :class:`~helixcosim.cosim.clock.Alarm`).  Loading and initialising the units has its own budget,
        ``load_timeout`` (default :data:`LOAD_TIMEOUT`, only when ``timeout``
        is set): a cold start (a fresh worker extracting its FMUs on a loaded machine) does not
        eat the run's time.
    monitor : optional
        For a study's worker process: an object with ``where``, a mutable sequence of 3 ints set
        to (unit index in ``scenario.components``, call code of :data:`~helixcosim.cosim.loop.CALLS`, step index k)
        before each call on a unit, and ``row(names, row)``, called with each recorded row (or
        None), so that a parent process can name a call that never returns and keep the rows;
        ``started()``, if it has one, is called when the run clock starts (the first step).

    Units that declare the outcome outputs (units/OUTCOMES.md) are read after each of their steps:
    the first event of each is recorded (``events``), the first that turns invalid is the run's
    ``invalid``, and one that terminates ends the run after the row of that step (``complete``
    False, ``error`` None, ``outcome`` "terminated").

    A failing call -- a unit's error status or exception, a non-finite value in an output the
    run uses (where it is read), the timeout -- ends the run with an error naming the unit, the call
    and the simulated time; the rows recorded until then are kept (``complete`` False).
    Scenario errors (names, values) are raised as :class:`ScenarioError`.
    """
    h, n_steps, timeout, load_timeout = _run_limits(scenario, step, timeout, load_timeout)
    starts = start_values(scenario)
    clock = RunClock(timeout, load_timeout)
    us = _Units(scenario, inprocess, monitor)
    error, watch, loop, breaks = None, None, None, []
    try:
        _load_units(scenario, us, inprocess, fmu_dir, pool)
        check_names(scenario, us.units)
        links, breaks = tangent_wiring(scenario, us.units, starts)
        watch = _initialise(scenario, us, starts)
        loop = _stepping_loop(scenario, us, links, clock, watch, h, n_steps, progress,
                              getattr(monitor, "row", None) if monitor is not None else None)
        clock.start_run(scenario.experiment.start)  # loading and initialisation had their own budget
        if monitor is not None and hasattr(monitor, "started"):
            monitor.started()
        loop.run()
    except ScenarioError:
        clock.stop()
        raise
    except Exception as exc:  # noqa: BLE001 - every failure of a unit ends the run, reported
        clock.stop()
        error = str(us.failure(exc, clock, scenario.experiment.start, h))
    finally:
        clock.stop()
        _free_units(us, pool, healthy=error is None)
    terminated = watch.terminated if watch is not None else None
    return RunResult(scenario, loop.recorder.columns() if loop is not None else {},
                     error is None and terminated is None, error, clock.wall_time(),
                     "inprocess" if inprocess else "cosim", dict(point or {}), breaks,
                     events=list(watch.events) if watch is not None else [],
                     invalid=watch.invalid if watch is not None else None, terminated=terminated)
