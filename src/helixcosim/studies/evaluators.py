"""Evaluators: one design row -> one number, a scenario run reduced to a quantity or a test
function, and the evaluation of a chunk of rows on a worker (failures recorded, never fatal)."""
from __future__ import annotations

import dataclasses
import math
import os
import socket
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from helixcosim.analysis import T_SKIP
from helixcosim.studies.designs import GsaError, ParamRange, RunFailure
from helixcosim.studies.pools import POOL_LOCK, count_run, pool_stats, worker_pool

__all__ = ["Evaluator", "IshigamiEvaluator", "ScenarioEvaluator", "ishigami_params", "QUANTITIES",
           "check_quantity", "quantity", "with_stop", "evaluate_chunk", "warm_up"]

#: Built-in output quantities (see the module doc) and their units.
QUANTITIES: dict[str, str] = {
    "mean_speed": "mean speed along x in medium 1 [m/s]",
    "rmse": "Eq. 12 rotation-rate RMSE about x [rad/s]",
    "lateral_drift": "lateral drift per unit x travelled, |(dy/dx, dz/dx)| [m/m]",
}
_SUMMARY_SECTIONS = ("prefix", "t_start", "t_end", "n_samples", "t_skip", "speed", "rmse",
                     "spectrum", "wobble", "step_out")


# ---------------------------------------------------------------------------
# evaluators
# ---------------------------------------------------------------------------
class Evaluator:
    """What a study evaluates: one design row -> one float, on a Dask worker.

    Subclasses implement :meth:`__call__` (raise :class:`RunFailure` for a run without an
    output) and :meth:`describe`; they must pickle (they are sent to the workers).

    Attributes
    ----------
    chunk : int
        Runs per Dask task (1 for simulations; larger for cheap functions, so the task
        overhead and the checkpoint's fsync are paid once per chunk).
    """

    chunk: int = 1

    def __call__(self, x: np.ndarray) -> float:
        """Evaluate one row ``x``, shape (D,), in the study's parameter order."""
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        """A JSON-able description of everything the outputs depend on (part of the study hash)."""
        raise NotImplementedError

    def check(self, params: Sequence[ParamRange]) -> None:
        """Refuse parameters this evaluator cannot vary (raise :class:`GsaError`)."""

    def prepare(self) -> None:
        """Client-side preparation before the runs are submitted (e.g. build the FMUs)."""


@dataclass(frozen=True)
class IshigamiEvaluator(Evaluator):
    """The Ishigami function f = sin x1 + a sin² x2 + b x3⁴ sin x1 (SALib.test_functions).

    With x1, x2, x3 uniform on [-π, π] (:func:`ishigami_params`) and a = 7, b = 0.1 its
    indices are :data:`ISHIGAMI_S1` and :data:`ISHIGAMI_ST`.
    """

    a: float = 7.0
    b: float = 0.1
    chunk: int = 1024

    def __call__(self, x: np.ndarray) -> float:
        from SALib.test_functions import Ishigami
        return float(Ishigami.evaluate(np.asarray(x, float).reshape(1, 3), A=self.a, B=self.b)[0])

    def describe(self) -> dict[str, Any]:
        return {"kind": "ishigami", "a": float(self.a), "b": float(self.b)}

    def check(self, params: Sequence[ParamRange]) -> None:
        if len(params) != 3:
            raise GsaError(f"the Ishigami function has 3 inputs, got {len(params)} parameters")


def ishigami_params() -> tuple[ParamRange, ...]:
    """x1, x2, x3 uniform on [-π, π]."""
    return tuple(ParamRange(f"x{i}", -math.pi, math.pi) for i in (1, 2, 3))


def check_quantity(output: str) -> str:
    """Refuse an output that is neither a built-in quantity nor a path into ``summary()``."""
    if output in QUANTITIES:
        return output
    head = output.split(".", 1)[0]
    if not output or head not in _SUMMARY_SECTIONS or any(not s for s in output.split(".")):
        raise GsaError(f"--output {output!r} must be one of {', '.join(QUANTITIES)} or a key path "
                       f"into the run summary starting with one of {', '.join(_SUMMARY_SECTIONS)} "
                       "(e.g. speed.medium1.speed_x)")
    return output


def quantity(cols: Mapping[str, np.ndarray], output: str, t_skip: float = T_SKIP,
             prefix: str = "plant") -> float:
    """One run's output (see the module doc for the definitions and units).

    Parameters
    ----------
    cols : mapping of str to ndarray, each shape (n,)
        The run's recorded columns ("time" [s] and "unit.variable").
    output : str
        ``mean_speed``, ``rmse``, ``lateral_drift`` or a key path into ``summary()``.
    t_skip : float
        Initial transient left out [s].
    prefix : str
        Component name of the plant.

    Returns
    -------
    float
        The value, finite.

    Raises
    ------
    RunFailure
        When the run has no such value (no medium-1 phase, no x travel, a None summary
        entry, a missing column, ...).
    """
    from helixcosim import analysis as an
    check_quantity(output)
    try:
        if output == "mean_speed":
            m1 = an.mean_speed_per_medium(cols, prefix, t_skip)["medium1"]
            if m1 is None:
                raise RunFailure(f"mean_speed: no medium-1 phase after t_skip = {t_skip:g} s")
            value: Any = m1["speed_x"]
        elif output == "rmse":
            value = an.rotation_rmse(cols, prefix, "x", t_skip)
        elif output == "lateral_drift":
            t = an.column(cols, "time")
            m = t >= t[0] + t_skip - 1e-12 * max(1.0, abs(t[0]))
            x, y, z = (an.column(cols, f"{prefix}.{k}")[m] for k in "xyz")
            if x.size < 2 or not np.ptp(x) > 0:
                raise RunFailure(f"lateral_drift: the robot did not travel along x after "
                                 f"t_skip = {t_skip:g} s ({x.size} samples)")
            xc = x - x.mean()
            den = float(xc @ xc)
            value = math.hypot(float(xc @ (y - y.mean())) / den, float(xc @ (z - z.mean())) / den)
        else:
            value = an.summary(cols, prefix, t_skip=t_skip)
            unavailable = value.get("unavailable", {})
            for i, key in enumerate(output.split(".")):
                here = ".".join(output.split(".")[:i + 1])
                if isinstance(value, Mapping):
                    if key not in value:
                        raise RunFailure(f"summary has no key {here!r} (has {', '.join(map(str, value))})")
                    value = value[key]
                elif isinstance(value, list):
                    if not key.isdigit() or int(key) >= len(value):
                        raise RunFailure(f"summary key {here!r}: {key!r} is not a position in a list "
                                         f"of {len(value)}")
                    value = value[int(key)]
                else:
                    raise RunFailure(f"summary key {here!r}: {value!r} is not a table")
                if value is None:
                    why = unavailable.get(output.split(".")[0])
                    raise RunFailure(f"summary key {here!r} is None for this run"
                                     + (f" ({why})" if why else ""))
    except ValueError as exc:  # analysis: a missing column or too few samples
        raise RunFailure(f"{output}: {exc}") from None
    if isinstance(value, bool):
        value = float(value)
    if isinstance(value, (Mapping, list, str)) or value is None:
        raise RunFailure(f"{output}: {value!r} is not a number")
    value = float(value)
    if not math.isfinite(value):
        raise RunFailure(f"{output} = {value!r} is not finite")
    return value


def with_stop(scenario, stop: float | None):
    """``scenario`` with its experiment's stop time replaced (None: unchanged).

    Raises
    ------
    GsaError
        If ``stop`` is not after the start or the step does not divide the new span.
    """
    if stop is None:
        return scenario
    ex = scenario.experiment
    if isinstance(stop, bool) or not isinstance(stop, (int, float)) or not math.isfinite(stop) \
            or not stop > ex.start:
        raise GsaError(f"--stop {stop!r} must be a finite time after the start, {ex.start!r} s")
    n = (stop - ex.start) / ex.step
    if abs(n - round(n)) > 1e-6 * max(1.0, n):
        raise GsaError(f"--stop {stop!r}: the step {ex.step!r} s must divide stop - start "
                       "into whole steps")
    return dataclasses.replace(scenario, experiment=dataclasses.replace(ex, stop=float(stop)))


@dataclass(frozen=True)
class ScenarioEvaluator(Evaluator):
    """One scenario run with the study's parameters set, reduced to one quantity.

    Parameters
    ----------
    scenario : Scenario
        The base scenario (no sweep); each run sets the varied parameters on top of it.
    names : tuple of str, length D
        The varied parameters, "unit.parameter", in design-column order.
    output : str
        See :func:`quantity`.
    t_skip : float
        Initial transient left out of the output [s].
    inprocess : bool
        Run the slave classes in the worker without the FMI layer.
    fmu_dir : str, optional
        Where built-in FMUs are found or built (default :func:`helixcosim.cosim.build.default_fmu_dir`).
    """

    scenario: Any
    names: tuple[str, ...]
    output: str = "mean_speed"
    t_skip: float = T_SKIP
    inprocess: bool = False
    fmu_dir: str | None = None
    paths: Mapping[str, str] = field(default_factory=dict)
    chunk: int = 1

    def __post_init__(self) -> None:
        check_quantity(self.output)
        if self.scenario.sweep:
            raise GsaError(f"scenario {self.scenario.name!r} has a [sweep] "
                           f"({', '.join(self.scenario.sweep)}); a study varies the parameters itself")
        for n in self.names:
            unit = n.split(".", 1)[0]
            if "." not in n or unit not in self.scenario.components:
                raise GsaError(f"--params {n}: names unit {unit!r}, not one of "
                               f"{sorted(self.scenario.components)} in scenario {self.scenario.name!r}")
        if not (math.isfinite(self.t_skip) and self.t_skip >= 0):
            raise GsaError(f"--t-skip {self.t_skip!r} must be a finite time >= 0 [s]")

    def resolved(self) -> "ScenarioEvaluator":
        """A copy with every built-in FMU resolved to an absolute path (built if needed)."""
        if self.inprocess:
            return self
        from helixcosim.cosim.fmufiles import fmu_file
        fdir = Path(self.fmu_dir) if self.fmu_dir else None
        paths = {c.fmu: str(Path(fmu_file(c.fmu, fdir)).resolve())
                 for c in self.scenario.components.values()}
        return dataclasses.replace(self, paths=paths)

    def check(self, params: Sequence[ParamRange]) -> None:
        from helixcosim.cosim.build import FMUS
        from helixcosim.cosim.contract import VarInfo
        from helixcosim.cosim.units import InProcessUnit
        if [p.name for p in params] != list(self.names):
            raise GsaError(f"evaluator names {list(self.names)} differ from the study's "
                           f"{[p.name for p in params]}")
        for p in params:
            unit, var = p.name.split(".", 1)
            comp = self.scenario.components[unit]
            if comp.fmu in FMUS:
                u = InProcessUnit(comp.fmu, unit)
                variables, model = u.variables, comp.fmu
                u.free()
            else:
                from fmpy import read_model_description
                md = read_model_description(self.paths.get(comp.fmu, comp.fmu))
                model = md.modelName
                variables = {v.name: VarInfo(v.name, v.valueReference, v.type, v.causality,
                                             v.variability, v.description or "", v.start)
                             for v in md.modelVariables}
            info = variables.get(var)
            if info is None:
                raise GsaError(f"--params {p.name}: {model} has no such variable")
            if info.causality not in ("parameter", "input"):
                raise GsaError(f"--params {p.name}: is an {info.causality} of {model}, "
                               "not a parameter or input")
            if info.type != "Real":
                raise GsaError(f"--params {p.name}: is an {info.type} of {model}; only Real "
                               "parameters can be varied continuously")

    def prepare(self) -> None:
        for c in self.scenario.components.values():
            if not self.inprocess and c.fmu not in self.paths:
                raise GsaError(f"components.{c.name}.fmu: {c.fmu!r} is not resolved; "
                               "use ScenarioEvaluator.resolved()")

    def describe(self) -> dict[str, Any]:
        sc = dataclasses.asdict(self.scenario)
        sc.pop("source", None)  # where it was read from does not change the runs
        return {"kind": "scenario", "scenario": sc, "names": list(self.names),
                "output": self.output, "t_skip": float(self.t_skip), "inprocess": bool(self.inprocess)}

    def scenario_at(self, x: np.ndarray):
        """The base scenario with the parameters of row ``x``, shape (D,)."""
        from helixcosim.cosim.scenario import Component
        comps = dict(self.scenario.components)
        for name, v in zip(self.names, np.asarray(x, float).tolist()):
            unit, var = name.split(".", 1)
            c = comps[unit]
            comps[unit] = Component(c.name, c.fmu, c.every, {**c.parameters, var: float(v)})
        return dataclasses.replace(self.scenario, components=comps)

    def __call__(self, x: np.ndarray) -> float:
        from helixcosim.cosim.master import run_scenario
        if len(x) != len(self.names):
            raise GsaError(f"x has {len(x)} values for {len(self.names)} parameters")
        sc = self.scenario_at(x)
        with POOL_LOCK:  # a pool is not thread-safe (and FMUs in one process share one GIL)
            pool = worker_pool(self.paths, self.inprocess, self.fmu_dir)
            res = run_scenario(sc, inprocess=self.inprocess, pool=pool,
                               fmu_dir=Path(self.fmu_dir) if self.fmu_dir else None)
            count_run()
        if res.outcome == "failed":
            raise RunFailure(res.error or "run incomplete (no reason given)")
        ok, why = res.scorable()
        if not ok:  # terminated or invalid: not scored, recorded as a failed point (units/OUTCOMES.md)
            raise RunFailure(why)
        return quantity(res.columns, self.output, self.t_skip)


def evaluate_chunk(evaluator: Evaluator, indices: Sequence[int],
                   rows: np.ndarray) -> list[dict[str, Any]]:
    """Evaluate design rows, shape (k, D), on a worker; one checkpoint record per row,
    failures included."""
    where = f"{socket.gethostname()}:{os.getpid()}"
    rows = np.asarray(rows, dtype=float)
    out = []
    for i, x in zip(indices, rows):
        t0 = _time.perf_counter()
        rec: dict[str, Any] = {"i": int(i), "x": x.tolist()}
        try:
            y = evaluator(x)
            if isinstance(y, bool) or not isinstance(y, (int, float, np.floating, np.integer)):
                raise RunFailure(f"output {y!r} is not a number")
            y = float(y)
            if not math.isfinite(y):
                raise RunFailure(f"output = {y!r} is not finite")
            rec["y"] = y
        except RunFailure as exc:
            rec["error"] = str(exc)
        except Exception as exc:  # noqa: BLE001 - a failing run is recorded, never fatal
            rec["error"] = f"{type(exc).__name__}: {exc}"
        rec["worker"] = where
        rec["wall_s"] = _time.perf_counter() - t0
        out.append(rec)
    return out


def _warm(evaluator: Evaluator, x: Sequence[float]) -> dict[str, Any]:
    evaluate_chunk(evaluator, [-1], np.asarray([x], dtype=float))
    return pool_stats()


def warm_up(client, evaluator: Evaluator, x: Sequence[float]) -> list[dict[str, Any]]:
    """Evaluate ``x`` once on every worker of ``client`` (loads the FMUs and compiled kernels
    into each worker's pool) and return each worker's :func:`pool_stats`."""
    try:  # recent distributed lists only 5 workers unless asked for all
        info = client.scheduler_info(n_workers=-1)
    except TypeError:
        info = client.scheduler_info()
    workers = list(info["workers"])
    futs = [client.submit(_warm, evaluator, list(map(float, x)), workers=[w],
                          allow_other_workers=False, pure=False) for w in workers]
    return client.gather(futs)


