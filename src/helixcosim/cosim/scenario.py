"""Long file: one schema -- the scenario's types, its defaults and its validating parser, one table a function.

Scenario files: TOML read with tomllib into typed, frozen objects.

A scenario names its components (built-in FMUs or paths to ``.fmu`` files) and their
parameters, the experiment (start, stop, communication step, algorithm, order), the
connections (the built-in plant/actuator/tracker wiring unless ``default_wiring = false``),
timed events (set or ramp an input at a time), the outputs to record, and optionally a
sweep (a grid of parameter values, one run each).  ``extends = "NAME"`` starts from a
built-in scenario and overrides it key by key.

Unknown keys and bad values are refused with a :class:`ScenarioError` naming the full key
path and the value, e.g. ``components.plant.parameters.eta1: -1.0 ...``.

The built-in pairing of the units is here too, beside the default wiring: :func:`default_connections`
and :func:`start_values` (the plant's ``position_mode`` follows the actuator's ``mode``).
"""
from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from helixcosim.units.glue.tangents import N_TAN

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

__all__ = ["ScenarioError", "Experiment", "Component", "Connection", "Event", "Outputs",
           "Scenario", "load_scenario", "builtin_scenarios", "parse_scenario", "DEFAULT_SCENARIO",
           "default_connections", "raw_scenario", "start_values", "PLANT_FMUS"]

DEFAULT_SCENARIO = "fig2"
#: the most communication steps one run may take (a step far too small for the run is a typo)
MAX_STEPS = 1e8
#: the most runs a sweep may have unless its scenario sets ``experiment.max_runs``
MAX_RUNS = 1e5
ALGORITHMS = ("gauss-seidel", "jacobi")
MAGNET = ("x", "y", "z", "vx", "vy", "vz", "mx", "my", "mz", "wx", "wy", "wz")
STATES = ("x", "y", "z", "alpha", "beta", "gamma")


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the key path and the value."""


@dataclass(frozen=True)
class Experiment:
    """start, stop, step [s]; algorithm; the order units step in (Gauss-Seidel)."""
    start: float = 0.0
    stop: float = 1.0
    step: float = 0.01
    algorithm: str = "gauss-seidel"
    order: tuple[str, ...] = ("tracker", "plant", "actuator")
    timeout: float | None = None
    #: what connected inputs hold at the first macro step with Jacobi: "outputs" (the outputs
    #: after initialisation) or "zero" (0.0, as fmpy's SSP simulator and simple Jacobi masters do)
    initial_inputs: str = "outputs"
    #: the most macro steps a run may take (``experiment.max_steps``); a run beyond it is refused
    #: with the number before anything starts
    max_steps: float = MAX_STEPS

    @property
    def n_steps(self) -> int:
        return int(round((self.stop - self.start) / self.step))


def steps_bound(max_steps: float) -> str:
    """The end of the message that refuses a run of too many steps: the bound and how to raise it."""
    return (f"more than experiment.max_steps = {max_steps:.3g} (set experiment.max_steps in the "
            "scenario to allow a longer run)")


@dataclass(frozen=True)
class Component:
    """One unit: ``fmu`` is a built-in model name (HelixPlant, RpmActuator, Tracker) or a path."""
    name: str
    fmu: str
    every: int = 1
    parameters: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    src: str  # "unit.variable"
    dst: str

    @property
    def src_unit(self) -> str:
        return self.src.split(".", 1)[0]

    @property
    def src_var(self) -> str:
        return self.src.split(".", 1)[1]

    @property
    def dst_unit(self) -> str:
        return self.dst.split(".", 1)[0]

    @property
    def dst_var(self) -> str:
        return self.dst.split(".", 1)[1]


@dataclass(frozen=True)
class Event:
    """At ``time`` set ``target`` ("unit.variable") to ``value``; with ``ramp`` > 0 go there
    linearly over ``ramp`` seconds from the value it had at ``time``."""
    time: float
    target: str
    value: float
    ramp: float = 0.0


@dataclass(frozen=True)
class Outputs:
    """Recorded variables ("unit.variable"; None = every output of every unit), every Nth step."""
    variables: tuple[str, ...] | None = None
    decimate: int = 1


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    experiment: Experiment
    components: Mapping[str, Component]
    connections: tuple[Connection, ...]
    events: tuple[Event, ...] = ()
    outputs: Outputs = Outputs()
    sweep: Mapping[str, tuple[Any, ...]] = field(default_factory=dict)
    source: str = "<dict>"
    #: the study parameters "unit.parameter" carried as tangents along every connection, one
    #: direction each (units/TANGENTS.md; at most the glue's ``tangents.N_TAN``)
    tangents: tuple[str, ...] = ()

    def runs(self) -> list[tuple[dict[str, Any], "Scenario"]]:
        """The sweep's cartesian product: (point, scenario with those parameters) per run."""
        if not self.sweep:
            return [({}, self)]
        keys = list(self.sweep)
        out = []
        for values in itertools.product(*(self.sweep[k] for k in keys)):
            point = dict(zip(keys, values))
            comps = {n: c for n, c in self.components.items()}
            for key, val in point.items():
                unit, var = key.split(".", 1)
                c = comps[unit]
                comps[unit] = Component(c.name, c.fmu, c.every, {**c.parameters, var: val})
            out.append((point, Scenario(self.name, self.description, self.experiment, comps,
                                        self.connections, self.events, self.outputs, {},
                                        self.source, self.tangents)))
        return out


def default_connections(components: Mapping[str, Component]) -> tuple[Connection, ...]:
    """The built-in wiring between units named plant, actuator and tracker (those present)."""
    have = set(components)
    conns = []
    if {"actuator", "plant"} <= have:
        conns += [Connection(f"actuator.magnet_{m}", f"plant.magnet_{m}") for m in MAGNET]
        conns += [Connection(f"plant.{c}", f"actuator.robot_{c}") for c in ("x", "y", "z")]
    if {"plant", "tracker"} <= have:
        conns += [Connection(f"plant.{s}", f"tracker.{s}") for s in STATES]
    return tuple(conns)


#: the built-in plant FMUs (the pythonfmu one and the native C one: the same variables)
PLANT_FMUS = ("HelixPlant", "HelixPlantNative")


def start_values(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """The start values per unit: each component's parameters, and the built-in pairing of the
    plant with the actuator -- the plant's ``position_mode`` follows the actuator's ``mode`` (1 for
    modes 2 and 3, which move the magnet, else 0) unless it is given, when the two must agree.

    Raises
    ------
    ScenarioError
        ``components.plant.parameters.position_mode`` contradicts the actuator's mode.
    """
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


# ---------------------------------------------------------------------- parsing
#: a component (FMU instance) name: ASCII letters, digits and underscores
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _fail(path: str, value: Any, why: str) -> ScenarioError:
    return ScenarioError(f"{path}: {value!r} {why}")


def _check_keys(table: Mapping, allowed: set[str], path: str) -> None:
    if not isinstance(table, Mapping):
        raise _fail(path, table, "must be a table")
    for k in table:
        if k not in allowed:
            raise ScenarioError(f"{path + '.' if path else ''}{k}: unknown key "
                                f"(allowed: {', '.join(sorted(allowed))})")


def _number(v: Any, path: str, *, positive=False, nonneg=False, integer=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _fail(path, v, "must be a number")
    if not math.isfinite(v):
        raise _fail(path, v, "must be finite")
    if integer and (not isinstance(v, int)):
        raise _fail(path, v, "must be an integer")
    if positive and not v > 0:
        raise _fail(path, v, "must be > 0")
    if nonneg and v < 0:
        raise _fail(path, v, "must be >= 0")
    return v


def _ref(v: Any, path: str, units: Mapping[str, Component]) -> str:
    if not isinstance(v, str) or v.count(".") < 1:
        raise _fail(path, v, "must be 'unit.variable'")
    unit = v.split(".", 1)[0]
    if unit not in units:
        raise _fail(path, v, f"names unit {unit!r}, not one of {sorted(units)}")
    return v


def _array_of_tables(data: Mapping, key: str) -> list:
    """``data[key]``, which must be an array of tables (``[[key]]`` in TOML)."""
    v = data.get(key, [])
    if not isinstance(v, list) or not all(isinstance(x, Mapping) for x in v):
        raise _fail(key, v, f"must be an array of tables ([[{key}]] entries)")
    return v


def _merge(base: dict, over: Mapping) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), dict) else v
    return out


def parse_scenario(data: Mapping[str, Any], source: str = "<dict>", _depth: int = 0) -> Scenario:
    """Build a :class:`Scenario` from a TOML-like mapping (validated; see the module doc).

    The tables are read in a fixed order (the top keys and ``extends``, ``name``, ``experiment``,
    ``components``, ``experiment.order``, the connections, events, outputs, sweep, tangents), so a
    scenario with several faults is refused for the first of them."""
    top = {"name", "description", "extends", "experiment", "components", "default_wiring",
           "connections", "events", "outputs", "sweep", "tangents"}
    _check_keys(data, top, "")
    if "extends" in data:
        if _depth > 5:
            raise _fail("extends", data["extends"], "nests too deeply")
        base = _raw_of(data["extends"], source, "extends")
        data = _merge(base, {k: v for k, v in data.items() if k != "extends"})
        if "extends" not in base:
            data.pop("extends", None)
        return parse_scenario(data, source, _depth + 1)

    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise _fail("name", name, "must be a non-empty string")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise _fail("description", desc, "must be a string")
    ex_raw = data.get("experiment", {})
    ex = _parse_experiment(ex_raw)
    comps = _parse_components(data.get("components"))
    ex = replace(ex, order=_parse_order(ex_raw, comps))
    conns = _parse_connections(data, comps)
    events = _parse_events(data, comps, ex.start, ex.stop)
    outputs = _parse_outputs(data.get("outputs", {}), comps)
    sweep = _parse_sweep(data.get("sweep", {}), comps)
    tangents = _parse_tangents(data.get("tangents", []), comps)
    _check_runs(sweep, ex_raw)
    return Scenario(name, desc, ex, comps, conns, events, outputs, sweep, source, tangents)


def _parse_experiment(ex: Any) -> Experiment:
    """``[experiment]`` without its ``order`` (:func:`_parse_order`, once the components are known)."""
    _check_keys(ex, {"start", "stop", "step", "algorithm", "order", "timeout", "initial_inputs",
                     "max_steps", "max_runs"}, "experiment")
    start = _number(ex.get("start", 0.0), "experiment.start")
    stop = _number(ex.get("stop", 1.0), "experiment.stop")
    step = _number(ex.get("step", 0.01), "experiment.step", positive=True)
    if stop <= start:
        raise _fail("experiment.stop", stop, f"must be greater than experiment.start = {start!r}")
    max_steps = _number(ex.get("max_steps", MAX_STEPS), "experiment.max_steps", positive=True)
    n = (stop - start) / step
    if not math.isfinite(n) or n > max_steps:
        raise _fail("experiment.step", step, f"gives {n:.3g} steps over stop - start = {stop - start!r} "
                                             f"s, {steps_bound(max_steps)}")
    if abs(n - round(n)) > 1e-6 * max(1.0, n):
        raise _fail("experiment.step", step, f"must divide stop - start = {stop - start!r} into whole steps")
    algo = ex.get("algorithm", "gauss-seidel")
    if algo not in ALGORITHMS:
        raise _fail("experiment.algorithm", algo, f"must be one of {ALGORITHMS}")
    timeout = ex.get("timeout")
    if timeout is not None:
        timeout = _number(timeout, "experiment.timeout", positive=True)
    initial_inputs = ex.get("initial_inputs", "outputs")
    if initial_inputs not in ("outputs", "zero"):
        raise _fail("experiment.initial_inputs", initial_inputs, "must be 'outputs' or 'zero'")
    if initial_inputs == "zero" and algo != "jacobi":
        raise _fail("experiment.initial_inputs", initial_inputs, "needs experiment.algorithm = 'jacobi'")
    return Experiment(start, stop, step, algo, Experiment.order, timeout, initial_inputs, max_steps)


def _parse_components(comps_raw: Any) -> dict[str, Component]:
    """``[components.NAME]``: each one's fmu, every and parameters."""
    if not isinstance(comps_raw, Mapping) or not comps_raw:
        raise _fail("components", comps_raw, "must be a table with at least one component")
    comps: dict[str, Component] = {}
    for cname, c in comps_raw.items():
        path = f"components.{cname}"
        if not _NAME.fullmatch(cname):
            # the component name is the FMU's instance name: pythonfmu's C++ wrapper crashes the
            # process in fmi2Instantiate on a non-ASCII one, so it is refused before any FMU loads
            raise _fail(path, cname, "must be an ASCII name: letters, digits and _ (starting "
                        "with a letter or _; it becomes the FMU instance name)")
        _check_keys(c, {"fmu", "every", "parameters"}, path)
        fmu = c.get("fmu")
        if not isinstance(fmu, str) or not fmu:
            raise _fail(f"{path}.fmu", fmu, "must be a built-in model name or a path to an .fmu")
        every = _number(c.get("every", 1), f"{path}.every", positive=True, integer=True)
        params = c.get("parameters", {})
        if not isinstance(params, Mapping):
            raise _fail(f"{path}.parameters", params, "must be a table")
        for k, v in params.items():
            _check_parameter(v, f"{path}.parameters.{k}", fmu)
        comps[cname] = Component(cname, fmu, int(every), dict(params))
    return comps


def _check_parameter(v: Any, path: str, fmu: str) -> None:
    """A parameter value: a boolean, a finite number, or a string of a Python unit."""
    if isinstance(v, bool):
        return
    if isinstance(v, (int, float)):
        if not math.isfinite(v):
            raise _fail(path, v, "must be finite")
        return
    if isinstance(v, str) and fmu.startswith("python:"):
        return  # a Python unit's String parameter (its type is checked against the unit's)
    raise _fail(path, v, "must be a number or a boolean"
                + (" (strings only for a Python unit's String parameters)" if isinstance(v, str) else ""))


def _parse_order(ex: Mapping, comps: Mapping[str, Component]) -> tuple[str, ...]:
    """``experiment.order``: every component once (default: tracker, plant, controller, actuator)."""
    order = ex.get("order", [n for n in ("tracker", "plant", "controller", "actuator") if n in comps])
    if not isinstance(order, list) or not all(isinstance(n, str) for n in order) \
            or sorted(order) != sorted(comps):
        raise _fail("experiment.order", order, f"must list every component once: {sorted(comps)}")
    return tuple(order)


def _parse_connections(data: Mapping, comps: Mapping[str, Component]) -> tuple[Connection, ...]:
    """The default wiring (unless ``default_wiring = false``) and ``[[connections]]``; a later
    connection to the same input replaces the earlier one."""
    wiring = data.get("default_wiring", True)
    if not isinstance(wiring, bool):
        raise _fail("default_wiring", wiring, "must be true or false")
    conns = list(default_connections(comps)) if wiring else []
    for i, c in enumerate(_array_of_tables(data, "connections")):
        path = f"connections[{i}]"
        _check_keys(c, {"from", "to"}, path)
        conns.append(Connection(_ref(c.get("from"), f"{path}.from", comps),
                                _ref(c.get("to"), f"{path}.to", comps)))
    seen: dict[str, str] = {}
    for c in conns:  # a later connection to the same input replaces the default one
        seen[c.dst] = c.src
    return tuple(Connection(s, d) for d, s in seen.items())


def _parse_events(data: Mapping, comps: Mapping[str, Component], start: float,
                  stop: float) -> tuple[Event, ...]:
    """``[[events]]`` inside the experiment [start, stop] s, sorted by time."""
    events = []
    for i, e in enumerate(_array_of_tables(data, "events")):
        path = f"events[{i}]"
        _check_keys(e, {"time", "target", "value", "ramp"}, path)
        t = _number(e.get("time"), f"{path}.time")
        if not start <= t <= stop:
            raise _fail(f"{path}.time", t, f"is outside the experiment [{start!r}, {stop!r}] s")
        events.append(Event(t, _ref(e.get("target"), f"{path}.target", comps),
                            _number(e.get("value"), f"{path}.value"),
                            _number(e.get("ramp", 0.0), f"{path}.ramp", nonneg=True)))
    return tuple(sorted(events, key=lambda e: e.time))


def _parse_outputs(outs: Any, comps: Mapping[str, Component]) -> Outputs:
    """``[outputs]``: the recorded variables and the decimation."""
    _check_keys(outs, {"variables", "decimate"}, "outputs")
    variables = outs.get("variables")
    if variables is not None:
        if not isinstance(variables, list):
            raise _fail("outputs.variables", variables, "must be a list of 'unit.variable'")
        variables = tuple(_ref(v, f"outputs.variables[{i}]", comps) for i, v in enumerate(variables))
    decimate = int(_number(outs.get("decimate", 1), "outputs.decimate", positive=True, integer=True))
    return Outputs(variables, decimate)


def _parse_sweep(sweep_raw: Any, comps: Mapping[str, Component]) -> dict[str, tuple]:
    """``[sweep]``: 'unit.parameter' = [values]."""
    if not isinstance(sweep_raw, Mapping):
        raise _fail("sweep", sweep_raw, "must be a table of 'unit.parameter' = [values]")
    sweep = {}
    for k, vals in sweep_raw.items():
        _ref(k, f"sweep.{k}", comps)
        if not isinstance(vals, list) or not vals:
            raise _fail(f"sweep.{k}", vals, "must be a non-empty list of values")
        for j, v in enumerate(vals):
            _number(v, f"sweep.{k}[{j}]")
        sweep[k] = tuple(vals)
    return sweep


def _parse_tangents(tangents: Any, comps: Mapping[str, Component]) -> tuple[str, ...]:
    """``tangents``: at most ``N_TAN`` distinct 'unit.parameter' names."""
    if not isinstance(tangents, list) or len(tangents) > N_TAN:
        raise _fail("tangents", tangents, f"must be a list of at most {N_TAN} 'unit.parameter' names")
    for i, ref in enumerate(tangents):
        _ref(ref, f"tangents[{i}]", comps)
    if len(set(tangents)) != len(tangents):
        raise _fail("tangents", tangents, "names a parameter twice")
    return tuple(tangents)


def _check_runs(sweep: Mapping[str, tuple], ex: Mapping) -> None:
    """A sweep of at most ``experiment.max_runs`` runs."""
    n_runs = math.prod(len(v) for v in sweep.values())
    max_runs = _number(ex.get("max_runs", MAX_RUNS), "experiment.max_runs", positive=True)
    if sweep and n_runs > max_runs:
        raise _fail("sweep", f"{' x '.join(str(len(v)) for v in sweep.values())} values",
                    f"gives {n_runs} runs, more than experiment.max_runs = {max_runs:.3g} (set "
                    "experiment.max_runs in the scenario to allow a larger sweep)")


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped with the orchestrator."""
    folder = resources.files("helixcosim") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _raw_builtin(name: str, path: str = "scenario") -> dict:
    if name not in builtin_scenarios():
        raise _fail(path, name, f"is not a built-in scenario ({', '.join(builtin_scenarios())}) "
                                "nor an existing .toml file")
    text = (resources.files("helixcosim") / "scenarios" / f"{name}.toml").read_text()
    return tomllib.loads(text)


def _read_toml(p: Path, path: str) -> dict:
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise _fail(path, str(p), f"is not UTF-8 text, as TOML must be ({exc})") from None
    except OSError as exc:
        raise _fail(path, str(p), f"cannot be read: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: malformed TOML: {exc}") from None


def _raw_of(ref: Any, source: str, path: str = "extends") -> dict:
    """The raw mapping ``extends = ref`` names: a built-in scenario, or a ``.toml`` file (a
    relative path is relative to the folder of the file that names it).  A file's own relative
    ``extends`` is made relative to that file's folder in turn."""
    if not isinstance(ref, str) or not ref:
        raise _fail(path, ref, "must be a built-in scenario name or the path of a .toml file")
    p = Path(ref)
    if p.suffix != ".toml" and ref in builtin_scenarios():
        return _raw_builtin(ref, path)
    if p.suffix != ".toml" and not p.is_file():
        return _raw_builtin(ref, path)  # names the built-ins in its refusal
    if not p.is_absolute() and source and not source.startswith(("builtin:", "<")):
        p = Path(source).parent / p
    if not p.is_file():
        raise _fail(path, ref, f"is not a built-in scenario nor an existing .toml file ({p} "
                               + ("is a directory)" if p.is_dir() else "does not exist)"))
    data = _read_toml(p, path)
    e = data.get("extends")
    if isinstance(e, str) and Path(e).suffix == ".toml" and not Path(e).is_absolute():
        data["extends"] = str(p.parent / e)
    return data


def raw_scenario(spec: str | Path) -> dict:
    """The scenario's mapping as written, with every ``extends`` merged in (not validated:
    :func:`parse_scenario` does that), for tools that edit a scenario before running it."""
    p = Path(spec)
    if p.suffix == ".toml" or p.is_file():
        if not p.is_file():
            raise _fail("scenario", str(spec), "is a directory, not a file" if p.is_dir() else "does not exist")
        data, source = _read_toml(p, "scenario"), str(p)
    else:
        data, source = _raw_builtin(str(spec)), f"builtin:{spec}"
    for _ in range(7):
        if "extends" not in data:
            return data
        base = _raw_of(data["extends"], source, "extends")
        merged = _merge(base, {k: v for k, v in data.items() if k != "extends"})
        if "extends" not in base:
            merged.pop("extends", None)
        data = merged
    raise _fail("extends", data.get("extends"), "nests too deeply")


def load_scenario(spec: str | Path | None = None) -> Scenario:
    """Load a scenario by built-in name or from a TOML file (default: :data:`DEFAULT_SCENARIO`)."""
    spec = DEFAULT_SCENARIO if spec is None else spec
    p = Path(spec)
    if p.suffix == ".toml" or p.is_file():
        if not p.is_file():
            raise _fail("scenario", str(spec), "is a directory, not a file" if p.is_dir() else "does not exist")
        return parse_scenario(_read_toml(p, "scenario"), str(p))
    return parse_scenario(_raw_builtin(str(spec)), f"builtin:{spec}")
