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
code, see :class:`_Alarm`; :func:`helixcosim.studies.study.run_many` also kills a worker whose call never
returns); loading and initialising the units has its own budget (:data:`LOAD_TIMEOUT`).  Result
files are written as one set, never half (:func:`helixcosim.cosim.fileio.write_atomic_set`).

A unit that declares the outcome outputs (units/OUTCOMES.md) is read after each of its steps
(:class:`helixcosim.cosim.outcomes.OutcomeWatch`): a terminated unit ends the run after that step's row
(not a failure: ``complete`` False, ``error`` None, ``outcome`` "terminated"), an invalid one
marks the run invalid from its event; :meth:`RunResult.scorable` is what studies ask.
"""
from __future__ import annotations

import json
import math
import re
import signal
import threading
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from helixcosim.cosim.build import FMUS, build_fmus, default_fmu_dir, stale, up_to_date
from helixcosim.cosim.fileio import jsonable, write_atomic, write_atomic_set, write_json
from helixcosim.cosim import interrupts
from helixcosim.cosim.scenario import Scenario, ScenarioError, steps_bound
from helixcosim.cosim.units import PYTHON_PREFIX, CosimError, FmuUnit, InProcessUnit, Unit, UnitPool, load_python_unit
from helixcosim.cosim.outcomes import OutcomeWatch
from helixcosim.units.glue.tangents import seed_name, tangent_name

# write_atomic, write_atomic_set and write_json live in helixcosim.cosim.fileio; re-exported here, where
# they used to be, so that ``from helixcosim.cosim.master import write_atomic`` keeps working
__all__ = ["RunResult", "run_scenario", "fmu_file", "write_atomic", "write_atomic_set", "write_json", "RunTimeout",
           "INCOMPLETE_MARKER", "CALLS", "LOAD_TIMEOUT", "OUTCOMES"]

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


def fmu_file(model_or_path: str, fmu_dir: Path | None = None) -> Path:
    """The FMU file for a built-in model name (built into ``fmu_dir``, default
    :func:`~helixcosim.cosim.build.default_fmu_dir`, if missing or not built from the installed
    sources; the build is announced on stderr with the folder) or the given path."""
    if model_or_path.startswith(PYTHON_PREFIX):
        raise ScenarioError(f"fmu: {model_or_path!r} is a Python unit, not an FMU file")
    if model_or_path in FMUS:
        folder = Path(fmu_dir) if fmu_dir else default_fmu_dir()
        path = FMUS[model_or_path].fmu_path(folder)
        if not up_to_date(FMUS[model_or_path], path):
            # every pythonfmu FMU of the folder (a run uses all three), and a native one when asked for
            todo = [s for s in stale(folder) if not s.native or s.model == model_or_path]
            import sys
            why = "not built yet" if not path.is_file() else "built from other sources"
            print(f"helixcosim: building {', '.join(s.model + '.fmu' for s in todo)} into "
                  f"{folder.resolve()} ({why}; about a second, once)", file=sys.stderr, flush=True)
            build_fmus(todo, folder)
        return path
    path = Path(model_or_path)
    if not path.is_file():
        raise ScenarioError(f"fmu: {model_or_path!r} is neither a built-in model "
                            f"({', '.join(FMUS)}) nor an existing .fmu file")
    return path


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


class _EventState:
    """An event while a run goes: applied from step ``k0``; a ramp interpolates linearly from
    the value the target had when the event began."""

    def __init__(self, event, var: str, k0: int):
        self.event, self.var, self.k0 = event, var, k0
        self.v0: float | None = None
        self.done = False

    def value_at(self, t: float, current: Callable[[], float]) -> float:
        e = self.event
        if self.v0 is None:
            self.v0 = float(current())
        frac = 1.0 if e.ramp == 0.0 else min(1.0, max(0.0, (t - e.time) / e.ramp))
        if frac >= 1.0:
            self.done = True
            return e.value  # exactly (v0 + (value - v0) * 1.0 need not be)
        return self.v0 + (e.value - self.v0) * frac


#: the built-in plant FMUs (the pythonfmu one and the native C one: the same variables)
PLANT_FMUS = ("HelixPlant", "HelixPlantNative")


def _link_position_mode(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """Start values per unit; the plant's position_mode follows the actuator's mode."""
    starts = {n: dict(c.parameters) for n, c in scenario.components.items()}
    comps = scenario.components
    if "actuator" in comps and "plant" in comps and comps["plant"].fmu in PLANT_FMUS \
            and comps["actuator"].fmu == "RpmActuator":
        mode = starts["actuator"].get("mode", 2)
        wanted = 1 if mode in (2, 3) else 0
        have = starts["plant"].get("position_mode")
        if have is None:
            starts["plant"]["position_mode"] = wanted
        elif have != wanted:
            raise ScenarioError(f"components.plant.parameters.position_mode: {have!r} does not match "
                                f"components.actuator.parameters.mode = {mode!r} (needs {wanted})")
    return starts


def _tangent_wiring(scenario: Scenario, units: dict[str, Unit],
                    starts: dict[str, dict[str, Any]]) -> tuple[tuple, list[str]]:
    """For ``scenario.tangents`` (units/TANGENTS.md): set ``tan<k>_param`` on the unit that owns
    parameter k (in ``starts``) and return the tangent connections ``tan<k>_<src>`` ->
    ``tan<k>_<dst>`` beside every value connection whose two ends both carry direction k, and
    the value connections that do not (they break the tangent chain: named in the results)."""
    from helixcosim.cosim.scenario import Connection
    if not scenario.tangents:
        return (), []
    links, breaks = [], []
    for k, ref in enumerate(scenario.tangents):
        unit, var = ref.split(".", 1)
        u = units[unit]
        info = u.variables.get(var)
        if info is None or info.causality != "parameter" or info.type != "Real":
            raise ScenarioError(f"tangents[{k}]: {ref!r}: {u.model} has no Real parameter {var!r}")
        if seed_name(k) not in u.variables:
            raise ScenarioError(f"tangents[{k}]: {ref!r}: {u.model} carries no tangent directions "
                                "(tan<k>_param; see units/TANGENTS.md)")
        starts.setdefault(unit, {})[seed_name(k)] = var
    for c in scenario.connections:
        if _TANGENT.match(c.src_var):
            continue
        src, dst = units[c.src_unit], units[c.dst_unit]
        ok = True
        for k in range(len(scenario.tangents)):
            s_name, d_name = tangent_name(k, c.src_var), tangent_name(k, c.dst_var)
            s_info, d_info = src.variables.get(s_name), dst.variables.get(d_name)
            if s_info is not None and s_info.causality == "output" and d_info is not None \
                    and d_info.causality == "input":
                links.append(Connection(f"{c.src_unit}.{s_name}", f"{c.dst_unit}.{d_name}"))
            elif src.variables[c.src_var].type == "Real" and dst.variables[c.dst_var].type == "Real":
                ok = False
        if not ok:
            breaks.append(f"{c.src} -> {c.dst}")
    return tuple(links), breaks


def _check_names(scenario: Scenario, units: dict[str, Unit]) -> None:
    for n, c in scenario.components.items():
        for k in c.parameters:
            info = units[n].variables.get(k)
            if info is None:
                raise ScenarioError(f"components.{n}.parameters.{k}: {units[n].model} has no such variable")
            if info.causality not in ("parameter", "input"):
                raise ScenarioError(f"components.{n}.parameters.{k}: {c.parameters[k]!r} cannot be set: "
                                    f"{k} is an {info.causality}, not a parameter or input")
            if (info.type == "String") != isinstance(c.parameters[k], str):
                raise ScenarioError(f"components.{n}.parameters.{k}: {c.parameters[k]!r} must be "
                                    + ("a string" if info.type == "String" else "a number or a boolean")
                                    + f" ({k} is a {info.type} {info.causality} of {units[n].model})")
    for c in scenario.connections:
        for ref, want in ((c.src, "output"), (c.dst, "input")):
            unit, var = ref.split(".", 1)
            info = units[unit].variables.get(var)
            if info is None:
                raise ScenarioError(f"connections: {ref!r}: {units[unit].model} has no variable {var!r}")
            if info.causality != want:
                raise ScenarioError(f"connections: {ref!r} is an {info.causality}, expected an {want}")
    for i, e in enumerate(scenario.events):
        unit, var = e.target.split(".", 1)
        info = units[unit].variables.get(var)
        if info is None or not (info.causality == "input" or info.variability == "tunable"):
            raise ScenarioError(f"events[{i}].target: {e.target!r} is not an input or tunable "
                                f"parameter of {units[unit].model}")
    for i, v in enumerate(scenario.outputs.variables or ()):
        unit, var = v.split(".", 1)
        if var not in units[unit].variables:
            raise ScenarioError(f"outputs.variables[{i}]: {v!r}: {units[unit].model} has no such variable")


class RunTimeout(Exception):
    """Raised by the wall-clock alarm inside the call that overran ``experiment.timeout``.

    An ``Exception`` (not a ``BaseException``) on purpose: inside an FMU built on the project's
    glue it becomes a failed, logged step (fmi2Discard), never an fmi2Fatal."""


class _Alarm:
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
        if self.armed:
            self.armed = False
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, self._prev if self._prev is not None else signal.SIG_DFL)


#: the calls the master makes on a unit, by code (see ``monitor`` of :func:`run_scenario`)
CALLS = ("load", "initialize", "set", "get", "do_step", "event", "record", "free")
_FMI_CALLS = {"load": "fmi2Instantiate", "initialize": "initialisation", "set": "fmi2SetReal",
              "get": "fmi2GetReal", "do_step": "fmi2DoStep", "event": "fmi2SetReal (event)",
              "record": "fmi2GetReal (recording)", "free": "fmi2FreeInstance"}
C_LOAD, C_INIT, C_SET, C_GET, C_STEP, C_EVENT, C_RECORD, C_FREE = range(len(CALLS))


def call_name(code: int, fmu: bool) -> str:
    """The name of call ``code`` (:data:`CALLS`) as the error messages give it."""
    name = CALLS[code] if 0 <= code < len(CALLS) else f"call {code}"
    return _FMI_CALLS.get(name, name) if fmu else name


def _nonfinite(names: list[str], values) -> tuple[str, Any] | None:
    """The first (name, value) of ``values`` that is not a finite number, or None."""
    try:
        if math.isfinite(sum(values)):  # the usual case, in one pass (an overflow falls through)
            return None
    except TypeError:  # a string among them
        pass
    for n, v in zip(names, values):
        if isinstance(v, (float, np.floating)) and not math.isfinite(v):
            return n, v
    return None


#: an output of a tangent direction, ``tan<k>_<variable>`` (units/TANGENTS.md)
_TANGENT = re.compile(r"tan\d+_")


def recorded_by_default(outputs: list[str]) -> list[str]:
    """The outputs a run records when the scenario names none: every output but the tangent
    directions (units/TANGENTS.md), which a study records by naming them in outputs.variables."""
    return [v for v in outputs if not _TANGENT.match(v)]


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
        Python code (see :class:`_Alarm`).  Loading and initialising the units has its own budget,
        ``load_timeout`` (default :data:`LOAD_TIMEOUT`, only when ``timeout``
        is set): a cold start (a fresh worker extracting its FMUs on a loaded machine) does not
        eat the run's time.
    monitor : optional
        For a study's worker process: an object with ``where``, a mutable sequence of 3 ints set
        to (unit index in ``scenario.components``, call code of :data:`CALLS`, step index k)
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
    starts = _link_position_mode(scenario)
    t_wall = _time.perf_counter()
    unames = list(scenario.components)
    uindex = {n: i for i, n in enumerate(unames)}
    is_fmu = [not (inprocess or c.fmu.startswith(PYTHON_PREFIX)) for c in scenario.components.values()]
    cur = monitor.where if monitor is not None else [0, 0, 0]
    sink = getattr(monitor, "row", None) if monitor is not None else None
    units: dict[str, Unit] = {}
    tangent_breaks: list[str] = []
    rows: list[list[float]] = []
    names: list[str] = []
    error = None
    watch: OutcomeWatch | None = None
    t_run = None  # the run clock: started at the first step
    alarm = _Alarm(load_timeout, "load budget (loading and initialising the units)")

    def fail(exc: BaseException) -> CosimError:
        """The error of the call in progress (``cur``) that raised ``exc``."""
        i, code, k = cur[0], cur[1], cur[2]
        unit = unames[i] if 0 <= i < len(unames) else "master"
        fmu = is_fmu[i] if 0 <= i < len(unames) else False
        t = ex.start + k * h
        if isinstance(exc, RunTimeout) or alarm.fired:
            if isinstance(exc, CosimError):
                unit, call, t = exc.unit, exc.call, exc.time
            else:
                call = call_name(code, fmu)
            if t_run is None:
                return CosimError(unit, call, t, f"load budget of {load_timeout} s (loading and initialising "
                                                 f"the units) exceeded during this call "
                                                 f"({_time.perf_counter() - t_wall:.3g} s after the start)")
            elapsed = _time.perf_counter() - t_run
            return CosimError(unit, call, t, f"wall-clock timeout of {timeout} s exceeded during this "
                                             f"call ({elapsed:.3g} s into the run)")
        if isinstance(exc, CosimError):
            return exc
        return CosimError(unit, call_name(code, fmu), t, f"{type(exc).__name__}: {exc}")

    try:
        for n, c in scenario.components.items():
            cur[0], cur[1], cur[2] = uindex[n], C_LOAD, 0
            is_python = c.fmu.startswith(PYTHON_PREFIX)
            if inprocess and c.fmu not in FMUS and not is_python:
                raise ScenarioError(f"components.{n}.fmu: {c.fmu!r} has no in-process model")
            if pool is not None:
                units[n] = pool.get(n, c.fmu)
            elif is_python:
                try:
                    units[n] = load_python_unit(c.fmu, n)
                except ValueError as exc:
                    raise ScenarioError(f"components.{n}.fmu: {exc}") from None
            elif inprocess:
                units[n] = InProcessUnit(c.fmu, n)
            else:
                try:
                    path = fmu_file(c.fmu, fmu_dir)
                except ScenarioError as exc:
                    raise ScenarioError(f"components.{n}.{exc}") from None
                try:
                    units[n] = FmuUnit(path, n)
                except CosimError:
                    raise
                except Exception as exc:  # noqa: BLE001 - not an FMU fmpy can read
                    raise ScenarioError(f"components.{n}.fmu: {c.fmu!r} cannot be loaded as an FMU: "
                                        f"{type(exc).__name__}: {exc}") from None
            is_fmu[uindex[n]] = isinstance(units[n], FmuUnit)
        _check_names(scenario, units)
        tangent_links, tangent_breaks = _tangent_wiring(scenario, units, starts)
        order = [units[n] for n in ex.order]
        every = {n: scenario.components[n].every for n in units}
        for n, u in units.items():
            cur[0], cur[1], cur[2] = uindex[n], C_INIT, 0
            u.initialize(starts[n], ex.start, ex.stop)
        try:
            watch = OutcomeWatch([units[n] for n in unames])
        except ValueError as exc:
            raise ScenarioError(f"components: {exc}") from None
        og = watch.getters

        # connections into each unit, grouped by source: (getter, setter)
        links: dict[str, list] = {n: [] for n in units}
        connections = scenario.connections + tangent_links
        for dst in units:
            by_src: dict[str, tuple[list[str], list[str]]] = {}
            for c in connections:
                if c.dst_unit == dst:
                    g = by_src.setdefault(c.src_unit, ([], []))
                    g[0].append(c.src_var)
                    g[1].append(c.dst_var)
            for src, (svars, dvars) in by_src.items():
                links[dst].append((uindex[src], units[src].getter(svars), units[dst].setter(dvars),
                                   svars))
        # what to record
        if scenario.outputs.variables is None:
            rec = {n: recorded_by_default(u.outputs()) for n, u in units.items()}
        else:
            rec = {}
            for ref in scenario.outputs.variables:
                unit, var = ref.split(".", 1)
                rec.setdefault(unit, []).append(var)
        for n, u in units.items():  # and the tangents of the directions the scenario asks for
            more = [v for v in u.outputs() if _TANGENT.match(v)
                    and int(v[3:v.index("_")]) < len(scenario.tangents) and v not in rec.get(n, ())]
            if more:
                rec.setdefault(n, []).extend(more)
        rec_get = [(uindex[n], units[n].getter(vs)) for n, vs in rec.items()]
        names = ["time"] + [f"{n}.{v}" for n, vs in rec.items() for v in vs]
        # where each unit's outputs come from: None (initialisation) or the step index its last
        # step ended at; a non-finite value is caught where the run reads it (connections,
        # recording), before it reaches an input or a row, and blamed on that call
        stepped_to: dict[str, int | None] = {n: None for n in units}
        # events per step index
        ev_by_unit: dict[str, list[_EventState]] = {n: [] for n in units}
        for e in scenario.events:
            unit, var = e.target.split(".", 1)
            ev_by_unit[unit].append(_EventState(e, var, int(math.ceil((e.time - ex.start) / h - 1e-9))))

        def checked(n: str, names_: list[str], vals: list) -> list:
            """``vals`` read from unit ``n``, or the error of the call that produced a non-finite one."""
            bad = _nonfinite(names_, vals)
            if bad is None:
                return vals
            kt = stepped_to[n]
            code, t_call = (C_INIT, ex.start) if kt is None else (C_STEP, ex.start + (kt - every[n]) * h)
            after = (f"initialisation at t = {ex.start:.9g} s" if kt is None
                     else f"step to t = {ex.start + kt * h:.9g} s")
            raise CosimError(n, call_name(code, is_fmu[uindex[n]]), t_call,
                             f"output {bad[0]} = {bad[1]!r} is not finite after the {after}")

        def record(k: int) -> None:
            row = [ex.start + k * h]
            cur[1], cur[2] = C_GET, k
            for (i, g), (n, vs) in zip(rec_get, rec.items()):
                cur[0] = i
                row.extend(checked(n, vs, g(row[0])))
            rows.append(row)
            if sink is not None:
                sink(names, row)

        # the run clock starts here: loading and initialisation had their own budget
        alarm.disarm()
        if alarm.fired:  # the load alarm's exception was swallowed inside a call
            raise RunTimeout(f"load budget of {load_timeout} s exceeded")
        took = _time.perf_counter() - t_wall
        if load_timeout is not None and took > load_timeout:  # no alarm here (not the main thread)
            raise CosimError("master", "load", ex.start, f"load budget of {load_timeout} s (loading and "
                             f"initialising the units) exceeded: they took {took:.3g} s")
        alarm = _Alarm(timeout)
        t_run = _time.perf_counter()
        if monitor is not None and hasattr(monitor, "started"):
            monitor.started()
        record(0)
        ended = False
        cur[1] = C_GET
        for i in range(len(unames)):  # a unit may start outside its model (or ended)
            if og[i] is not None:
                cur[0] = i
                ended = watch.check(i, ex.start) or ended
        decim = scenario.outputs.decimate
        jacobi = ex.algorithm == "jacobi"
        for k in range(0 if ended else n_steps):
            t = ex.start + k * h
            cur[2] = k
            if jacobi:
                cur[1] = C_GET
                snap = {}
                for dst, ls in links.items():
                    for i, (src, get, _, svars) in enumerate(ls):
                        cur[0] = src
                        snap[(dst, i)] = checked(unames[src], svars, get(t))
                if k == 0 and ex.initial_inputs == "zero":
                    snap = {key: [0.0] * len(vals) for key, vals in snap.items()}
            slow = (0.0, -1)
            for u in order:
                if k % every[u.name]:
                    continue
                ui = uindex[u.name]
                for i, (src, get, set_, svars) in enumerate(links[u.name]):
                    if jacobi:
                        vals = snap[(u.name, i)]
                    else:
                        cur[0], cur[1] = src, C_GET
                        vals = checked(unames[src], svars, get(t))
                    cur[0], cur[1] = ui, C_SET
                    set_(vals, t)
                cur[0], cur[1] = ui, C_EVENT
                for ev in ev_by_unit[u.name]:
                    if k >= ev.k0 and not ev.done:
                        u.set([ev.var], [ev.value_at(t, lambda: u.get([ev.var], t)[0])], t)
                cur[1] = C_STEP
                t0 = _time.perf_counter()
                u.do_step(t, every[u.name] * h)
                took = _time.perf_counter() - t0
                if took > slow[0]:
                    slow = (took, ui)
                if alarm.fired:  # the alarm's exception was swallowed inside the call
                    raise RunTimeout(f"wall-clock timeout of {timeout} s exceeded")
                stepped_to[u.name] = k + every[u.name]
                if og[ui] is not None:
                    cur[1] = C_GET
                    ended = watch.check(ui, ex.start + stepped_to[u.name] * h) or ended
            if ended or (k + 1) % decim == 0 or k + 1 == n_steps:
                record(k + 1)
            if progress is not None:
                cur[0], cur[1] = -1, C_RECORD
                progress(k + 1, n_steps)
            sig = interrupts.pending()
            if sig is not None:  # a signal: end here, the rows so far kept
                raise CosimError("master", "run", ex.start + (k + 1) * h,
                                 f"interrupted by {signal.Signals(sig).name}")
            if ended:  # a unit terminated: the run ends after this step's row (units/OUTCOMES.md)
                break
            if timeout is not None and _time.perf_counter() - t_run > timeout:
                took, ui = slow
                if ui < 0:
                    raise CosimError("master", "run", ex.start + (k + 1) * h,
                                     f"wall-clock timeout of {timeout} s exceeded")
                raise CosimError(unames[ui], call_name(C_STEP, is_fmu[ui]), t,
                                 f"wall-clock timeout of {timeout} s exceeded: this call took "
                                 f"{took:.3g} s, the run {_time.perf_counter() - t_run:.3g} s "
                                 "(the call could not be interrupted)")
    except ScenarioError:
        alarm.disarm()
        raise
    except Exception as exc:  # noqa: BLE001 - every failure of a unit ends the run, reported
        alarm.disarm()
        error = str(fail(exc))
    finally:
        alarm.disarm()
        for n, u in units.items():
            cur[0], cur[1] = uindex[n], C_FREE
            try:
                if pool is not None:
                    pool.release(u, healthy=error is None)
                else:
                    u.free()
            except Exception:  # noqa: BLE001 - freeing must not hide the run's own error
                pass
    cols = {}
    if rows:
        arr = np.array(rows, dtype=float)
        cols = {n: arr[:, i] for i, n in enumerate(names)}
    terminated = watch.terminated if watch is not None else None
    return RunResult(scenario, cols, error is None and terminated is None, error, _time.perf_counter() - t_wall,
                     "inprocess" if inprocess else "cosim", dict(point or {}), tangent_breaks,
                     events=list(watch.events) if watch is not None else [],
                     invalid=watch.invalid if watch is not None else None, terminated=terminated)
