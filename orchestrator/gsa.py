"""Global sensitivity analysis of a scenario output: Sobol' and Morris designs run on Dask.

A study varies ``D`` scenario parameters ("unit.parameter", each uniform on [LOW, HIGH]),
samples them with SALib (Saltelli's extension of the Sobol' sequence, or Morris
trajectories), evaluates one scalar output per sample on a Dask cluster, and analyses the
outputs with SALib (Sobol' first-order, total and optionally second-order indices with
bootstrap confidence intervals; Morris μ, μ*, σ and the confidence interval of μ*).

The pieces, each usable alone:

- :func:`parse_params` reads ``NAME=LOW:HIGH,...``; :class:`Study` is the study
  definition (method, parameters, N, seed, output, ...), and :func:`sample` its design
  matrix, shape (n_runs, D);
- an *evaluator* (:class:`Evaluator`) maps one row of the design to one float: a
  scenario run reduced to a quantity (:class:`ScenarioEvaluator`) or a test function
  (:class:`IshigamiEvaluator`).  Both go through the same path (sampling, Dask
  evaluation, checkpoint, analysis), so the Ishigami function's analytic indices check
  the whole machinery;
- :func:`run_study` evaluates the design on Dask, appending every completed run to the
  checkpoint, then :func:`analyse` computes the indices and :func:`write_outputs`
  writes ``indices.json``, ``indices.png`` and ``samples.npz``.

Outputs (``--output``), all computed after the initial transient ``t_skip`` (default
:data:`helixcosim.analysis.T_SKIP` = 0.5 s):

``mean_speed``
    Mean speed along x in medium 1, Δx/Δt over the medium-1 phase
    (``mean_speed_per_medium()["medium1"]["speed_x"]``) [m/s].  Medium 1 only, not
    the whole run: the paper's Fig. 2 speeds are per medium, and a run that meets the
    interface would otherwise mix two media.  A run with no medium-1 phase fails.
``rmse``
    Eq. 12 rotation-rate RMSE about the lab x axis over all samples
    (:func:`helixcosim.analysis.rotation_rmse`) [rad/s].
``lateral_drift``
    Lateral drift per unit of x travelled: the least-squares slopes dy/dx and dz/dx of
    the centre-of-mass path, combined as sqrt((dy/dx)² + (dz/dx)²) [m/m].  Fitting the
    whole path (rather than taking end points) averages out the y–z wobble.  A run that
    does not travel along x fails.
any key path into :func:`helixcosim.analysis.summary`
    Dot-separated, list positions as integers, e.g. ``speed.medium1.speed_x`` or
    ``spectrum.peaks_robot.0.freq``; a run for which the value is None fails.

Failures.  A run that raises, that :func:`~helixcosim.master.run_scenario` reports
incomplete, or whose output is not a finite number is recorded with its parameters and
reason and never stops the study.  Sobol' estimators need every run of the Saltelli
design, so a Sobol' analysis with failed runs is *refused* (``indices.json`` then has
``"indices": null``, the reason naming the failed runs, and the failures); fix or narrow
the bounds and rerun with ``--resume --retry-failed``.  Morris trajectories are
independent, so a Morris analysis drops the trajectories that contain a failed run and
analyses the rest (at least 2), reporting how many were used.

Checkpoint.  ``checkpoint.jsonl`` in the output folder: one JSON header line (the study
definition and its SHA-256 digest), then one line per completed run
``{"i", "x", "y"}`` or ``{"i", "x", "error"}`` (and the worker and wall time), written,
flushed and fsync'd as each Dask task completes.  A later run with ``resume=True``
skips the runs already recorded; a checkpoint of a different study is refused naming the
keys that differ; a torn last line (a process killed while writing) is dropped and that
run evaluated again.  Floats are written with ``repr`` precision, so a resumed study's
indices equal an uninterrupted one's bit for bit.

Workers.  Each Dask worker process keeps one :class:`~helixcosim.units.UnitPool` per
(FMU files, mode) for its lifetime (:func:`worker_pool`), so the FMUs are extracted once
per worker and their instances reset between runs; a :class:`UnitPoolPlugin` frees them
when the worker closes (a fresh worker loads the FMUs in milliseconds: the plant's kernels
are compiled C inside the FMU).  Use process workers with one thread each: every pythonfmu FMU
in a process shares one interpreter, so threads would only serialise.  With an external
scheduler (``--scheduler``) the workers must see the same file system (the FMU paths are
resolved on the client; a worker that cannot see them builds its own copies) and have
helixcosim installed.
"""
from __future__ import annotations

import argparse
import atexit
import dataclasses
import hashlib
import itertools
import json
import math
import os
import socket
import sys
import threading
import time as _time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .analysis import T_SKIP

__all__ = ["GsaError", "RunFailure", "ParamRange", "parse_params", "Study", "sample",
           "Evaluator", "ScenarioEvaluator", "IshigamiEvaluator", "ISHIGAMI_S1", "ISHIGAMI_ST",
           "ishigami_params", "digest", "QUANTITIES", "check_quantity", "quantity", "with_stop",
           "Checkpoint", "CHECKPOINT", "StudyResult", "run_study", "analyse", "write_outputs",
           "worker_pool", "pool_stats", "close_pools", "UnitPoolPlugin", "warm_up",
           "add_parser", "main_gsa"]

METHODS = ("sobol", "morris")
#: Name of the checkpoint file in a study's output folder.
CHECKPOINT = "checkpoint.jsonl"
#: Built-in output quantities (see the module doc) and their units.
QUANTITIES: dict[str, str] = {
    "mean_speed": "mean speed along x in medium 1 [m/s]",
    "rmse": "Eq. 12 rotation-rate RMSE about x [rad/s]",
    "lateral_drift": "lateral drift per unit x travelled, |(dy/dx, dz/dx)| [m/m]",
}
_SUMMARY_SECTIONS = ("prefix", "t_start", "t_end", "n_samples", "t_skip", "speed", "rmse",
                     "spectrum", "wobble", "step_out")
#: Analytic Ishigami indices for a = 7, b = 0.1 (x1, x2, x3).
ISHIGAMI_S1 = (0.3139, 0.4424, 0.0)
ISHIGAMI_ST = (0.5576, 0.4424, 0.2437)
_FORMAT = 1  # checkpoint format version


class GsaError(ValueError):
    """A study that cannot be run or analysed; the message names the thing and its value."""


class RunFailure(RuntimeError):
    """One evaluation that produced no output (recorded with its reason, never fatal)."""


# ---------------------------------------------------------------------------
# parameters and the study definition
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ParamRange:
    """One varied parameter, uniform on [low, high] (in its own SI unit).

    ``name`` is "unit.parameter" for scenario studies (any label for test functions).
    """

    name: str
    low: float
    high: float

    def __post_init__(self) -> None:
        for what, v in (("low", self.low), ("high", self.high)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise GsaError(f"parameter {self.name!r}: {what} = {v!r} must be a finite number")
        if not self.low < self.high:
            raise GsaError(f"parameter {self.name!r}: low = {self.low!r} must be less than "
                           f"high = {self.high!r}")


def parse_params(text: str | Sequence[str]) -> tuple[ParamRange, ...]:
    """Read ``NAME=LOW:HIGH,NAME=LOW:HIGH,...`` (a string, or several such strings).

    Parameters
    ----------
    text : str or sequence of str
        Comma-separated entries; NAME is "unit.parameter" (e.g. ``plant.eta1``), LOW and
        HIGH are numbers with LOW < HIGH (e.g. ``plant.eta1=2:8,actuator.f=3e0:6``).

    Returns
    -------
    tuple of ParamRange, in the order given.

    Raises
    ------
    GsaError
        Naming the bad entry and the bad part of it.
    """
    parts = [text] if isinstance(text, str) else list(text)
    entries = [e.strip() for p in parts for e in p.split(",")]
    if not any(entries):
        raise GsaError(f"--params {','.join(parts)!r} names no parameter (expected NAME=LOW:HIGH,...)")
    out: list[ParamRange] = []
    seen: set[str] = set()
    for entry in entries:
        if not entry:
            raise GsaError(f"--params {','.join(parts)!r}: empty entry (a stray comma?)")
        if entry.count("=") != 1:
            raise GsaError(f"--params entry {entry!r}: expected NAME=LOW:HIGH")
        name, bounds = (s.strip() for s in entry.split("="))
        unit, _, var = name.partition(".")
        if not unit or not var or not all(s.replace("_", "").isalnum() for s in (unit, var)):
            raise GsaError(f"--params entry {entry!r}: name {name!r} must be 'unit.parameter' "
                           "(e.g. plant.eta1)")
        if name in seen:
            raise GsaError(f"--params entry {entry!r}: {name!r} is given twice")
        if bounds.count(":") != 1:
            raise GsaError(f"--params entry {entry!r}: bounds {bounds!r} must be LOW:HIGH")
        vals = []
        for what, s in zip(("LOW", "HIGH"), bounds.split(":")):
            try:
                v = float(s)
            except ValueError:
                raise GsaError(f"--params entry {entry!r}: {what} {s.strip()!r} is not a number") from None
            if not math.isfinite(v):
                raise GsaError(f"--params entry {entry!r}: {what} {s.strip()!r} must be finite")
            vals.append(v)
        if not vals[0] < vals[1]:
            raise GsaError(f"--params entry {entry!r}: LOW = {vals[0]!r} must be less than "
                           f"HIGH = {vals[1]!r}")
        seen.add(name)
        out.append(ParamRange(name, vals[0], vals[1]))
    return tuple(out)


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


@dataclass(frozen=True)
class Study:
    """What a global sensitivity study is (everything its results depend on).

    Parameters
    ----------
    method : {"sobol", "morris"}
    params : tuple of ParamRange, length D
    n : int
        Sobol': the base sample size N (a power of two), giving N (D + 2) runs, or
        N (2 D + 2) with ``second_order``.  Morris: the number of trajectories, giving
        N (D + 1) runs.
    output : str
        The evaluated quantity's name (recorded; the evaluator computes it).
    seed : int
        Seed of the sampling and of the bootstrap confidence intervals (0 is a seed).
    second_order : bool
        Sobol': also estimate the second-order indices S2.
    num_levels : int
        Morris: number of grid levels (even, >= 2).
    conf_level : float
        Confidence level of the intervals, in (0, 1).
    num_resamples : int
        Bootstrap resamples of the confidence intervals.
    """

    method: str
    params: tuple[ParamRange, ...]
    n: int
    output: str = "mean_speed"
    seed: int = 0
    second_order: bool = False
    num_levels: int = 4
    conf_level: float = 0.95
    num_resamples: int = 100

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise GsaError(f"--method {self.method!r} must be one of {', '.join(METHODS)}")
        if not self.params or not all(isinstance(p, ParamRange) for p in self.params):
            raise GsaError(f"params = {self.params!r} must be a non-empty tuple of ParamRange")
        names = [p.name for p in self.params]
        if len(set(names)) != len(names):
            raise GsaError(f"params: {names!r} names a parameter twice")
        if not _is_int(self.n) or self.n < 2:
            raise GsaError(f"--n {self.n!r} must be an integer >= 2")
        if self.method == "sobol" and self.n & (self.n - 1):
            raise GsaError(f"--n {self.n!r}: Sobol' sampling needs a power of two "
                           f"(e.g. {1 << (int(self.n).bit_length() - 1)} or {1 << int(self.n).bit_length()})")
        if not _is_int(self.seed) or self.seed < 0:
            raise GsaError(f"--seed {self.seed!r} must be an integer >= 0")
        if self.second_order and (self.method != "sobol" or len(self.params) < 2):
            raise GsaError(f"second_order = True needs the Sobol' method and at least 2 parameters "
                           f"(method {self.method!r}, {len(self.params)} parameter(s))")
        if not _is_int(self.num_levels) or self.num_levels < 2 or self.num_levels % 2:
            raise GsaError(f"--levels {self.num_levels!r} must be an even integer >= 2")
        if not 0.0 < self.conf_level < 1.0:
            raise GsaError(f"conf_level = {self.conf_level!r} must lie in (0, 1)")
        if not _is_int(self.num_resamples) or self.num_resamples < 2:
            raise GsaError(f"num_resamples = {self.num_resamples!r} must be an integer >= 2")

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.params]

    @property
    def problem(self) -> dict[str, Any]:
        """The SALib problem dict (``num_vars``, ``names``, ``bounds``)."""
        return {"num_vars": len(self.params), "names": self.names,
                "bounds": [[p.low, p.high] for p in self.params]}

    @property
    def n_runs(self) -> int:
        """Rows of the design (model evaluations)."""
        d = len(self.params)
        if self.method == "morris":
            return self.n * (d + 1)
        return self.n * (2 * d + 2 if self.second_order else d + 2)

    def definition(self, evaluator: "Evaluator | None" = None) -> dict[str, Any]:
        """A JSON-able description: the study's fields, ``n_runs`` and the evaluator's own."""
        d = {"method": self.method, "params": [[p.name, p.low, p.high] for p in self.params],
             "n": int(self.n), "n_runs": self.n_runs, "output": self.output, "seed": int(self.seed),
             "second_order": bool(self.second_order), "num_levels": int(self.num_levels),
             "conf_level": float(self.conf_level), "num_resamples": int(self.num_resamples)}
        if evaluator is not None:
            d["evaluator"] = evaluator.describe()
        return json.loads(json.dumps(d, allow_nan=False, default=_no_json))


def _no_json(obj: Any) -> Any:
    raise GsaError(f"study definition: {obj!r} ({type(obj).__name__}) is not JSON-serialisable")


def digest(definition: Mapping[str, Any]) -> str:
    """SHA-256 of a definition's canonical JSON (sorted keys, repr floats)."""
    text = json.dumps(definition, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def sample(study: Study) -> np.ndarray:
    """The study's design, deterministic for its seed.

    Returns
    -------
    ndarray, shape (study.n_runs, D)
        One row per run, the parameters in ``study.params`` order (their own units).
    """
    problem = study.problem
    if study.method == "sobol":
        from SALib.sample import sobol as sobol_sample
        X = sobol_sample.sample(problem, study.n, calc_second_order=study.second_order,
                                scramble=True, seed=int(study.seed))
    else:
        from SALib.sample import morris as morris_sample
        X = morris_sample.sample(problem, study.n, num_levels=study.num_levels, seed=int(study.seed))
    X = np.ascontiguousarray(X, dtype=float)
    if X.shape != (study.n_runs, len(study.params)):  # pragma: no cover - SALib contract
        raise GsaError(f"SALib returned a design of shape {X.shape}, expected "
                       f"{(study.n_runs, len(study.params))}")
    return X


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
    from . import analysis as an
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


# ------------------------------------------------------------- worker-side pools
_POOLS: dict[tuple, Any] = {}
_POOL_LOCK = threading.Lock()
_STATS: Counter = Counter()


class _Resolver:
    """The pool's ``fmu_file``: the client-resolved path if this worker sees it, else a
    build of its own; counts every FMU extraction (:func:`pool_stats`)."""

    def __init__(self, paths: Mapping[str, str], fmu_dir: str | None):
        self.paths, self.fmu_dir = dict(paths), fmu_dir

    def __call__(self, model: str) -> Path:
        _STATS["extractions"] += 1
        p = self.paths.get(model)
        if p is not None and Path(p).is_file():
            return Path(p)
        from .master import fmu_file
        return fmu_file(model, Path(self.fmu_dir) if self.fmu_dir else None)


def worker_pool(paths: Mapping[str, str], inprocess: bool = False, fmu_dir: str | None = None):
    """This process's :class:`~helixcosim.units.UnitPool` for these FMU files (created once).

    Parameters
    ----------
    paths : mapping of str to str
        Component ``fmu`` entry -> resolved ``.fmu`` path.
    inprocess : bool
        Pool in-process slave instances instead of FMUs.
    fmu_dir : str, optional
        Where a worker that cannot see ``paths`` builds the FMUs.
    """
    from .units import UnitPool
    key = (tuple(sorted(paths.items())), bool(inprocess), fmu_dir)
    pool = _POOLS.get(key)
    if pool is None:
        pool = _POOLS[key] = UnitPool(_Resolver(paths, fmu_dir), inprocess=inprocess)
        _STATS["pools"] += 1
    return pool


def pool_stats() -> dict[str, Any]:
    """This process's pools: ``pid``, ``pools`` created, FMU ``extractions``, ``runs``."""
    return {"pid": os.getpid(), "pools": _STATS["pools"], "extractions": _STATS["extractions"],
            "runs": _STATS["runs"], "live_pools": len(_POOLS)}


def close_pools() -> None:
    """Free every pooled unit of this process (worker teardown, interpreter exit)."""
    with _POOL_LOCK:
        for pool in _POOLS.values():
            pool.close()
        _POOLS.clear()


atexit.register(close_pools)

try:
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:  # pragma: no cover - distributed is needed only to run studies
    _WorkerPlugin = object  # type: ignore[assignment,misc]


class UnitPoolPlugin(_WorkerPlugin):  # type: ignore[misc,valid-type]
    """Dask worker plugin: frees the worker's pooled FMU instances when it closes."""

    name = "helixcosim-unitpool"

    def teardown(self, worker) -> None:  # noqa: D401 - Dask hook
        close_pools()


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
        Where built-in FMUs are found or built (default :func:`helixcosim.build.default_fmu_dir`).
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
        from .master import fmu_file
        fdir = Path(self.fmu_dir) if self.fmu_dir else None
        paths = {c.fmu: str(Path(fmu_file(c.fmu, fdir)).resolve())
                 for c in self.scenario.components.values()}
        return dataclasses.replace(self, paths=paths)

    def check(self, params: Sequence[ParamRange]) -> None:
        from .build import FMUS
        from .units import InProcessUnit, VarInfo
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
        from .scenario import Component
        comps = dict(self.scenario.components)
        for name, v in zip(self.names, np.asarray(x, float).tolist()):
            unit, var = name.split(".", 1)
            c = comps[unit]
            comps[unit] = Component(c.name, c.fmu, c.every, {**c.parameters, var: float(v)})
        return dataclasses.replace(self.scenario, components=comps)

    def __call__(self, x: np.ndarray) -> float:
        from .master import run_scenario
        if len(x) != len(self.names):
            raise GsaError(f"x has {len(x)} values for {len(self.names)} parameters")
        sc = self.scenario_at(x)
        with _POOL_LOCK:  # a pool is not thread-safe (and FMUs in one process share one GIL)
            pool = worker_pool(self.paths, self.inprocess, self.fmu_dir)
            res = run_scenario(sc, inprocess=self.inprocess, pool=pool,
                               fmu_dir=Path(self.fmu_dir) if self.fmu_dir else None)
            _STATS["runs"] += 1
        if not res.complete:
            raise RunFailure(res.error or "run incomplete (no reason given)")
        return quantity(res.columns, self.output, self.t_skip)


def _evaluate_chunk(evaluator: Evaluator, indices: Sequence[int],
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
    _evaluate_chunk(evaluator, [-1], np.asarray([x], dtype=float))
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


# ---------------------------------------------------------------------------
# checkpoint
# ---------------------------------------------------------------------------
class Checkpoint:
    """The append-only record of a study's completed runs (``checkpoint.jsonl``).

    Use :meth:`open`; then :meth:`append` a list of records as each task completes (written,
    flushed and fsync'd before it returns) and :meth:`close`.

    Attributes
    ----------
    path : Path
    records : dict of int to dict
        The runs recorded so far, by design index (the last record of an index wins).
    """

    def __init__(self, path: Path, records: dict[int, dict[str, Any]], fh):
        self.path, self.records, self._fh = path, records, fh

    @classmethod
    def open(cls, out: Path, definition: Mapping[str, Any], X: np.ndarray, *,
             resume: bool = False) -> "Checkpoint":
        """Create the checkpoint in ``out``, or with ``resume`` read and continue an existing one.

        Parameters
        ----------
        out : Path
            The study's output folder.
        definition : mapping
            :meth:`Study.definition` with the evaluator's description.
        X : ndarray, shape (n_runs, D)
            The design, to check recorded parameters against.
        resume : bool
            Continue an existing checkpoint (start a new one if there is none).

        Raises
        ------
        GsaError
            A checkpoint exists and ``resume`` is False; it belongs to a different study
            (the keys that differ are named); or it is corrupt (the line is named).
        """
        path = Path(out) / CHECKPOINT
        dig = digest(definition)
        records: dict[int, dict[str, Any]] = {}
        if path.exists():
            if not resume:
                raise GsaError(f"{path} already exists; pass --resume (resume=True) to continue "
                               "that study, or choose another --out")
            records, good_size = cls._read(path, definition, dig, X)
            fh = open(path, "r+b")
            fh.truncate(good_size)  # drop a torn last line
            fh.seek(0, os.SEEK_END)
        else:
            Path(out).mkdir(parents=True, exist_ok=True)
            fh = open(path, "xb")
            header = {"kind": "helixcosim-gsa-checkpoint", "format": _FORMAT, "digest": dig,
                      "study": definition, "salib": _version("SALib"),
                      "created": _time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            cls._write(fh, [header])
        return cls(path, records, fh)

    @staticmethod
    def _read(path: Path, definition: Mapping[str, Any], dig: str, X: np.ndarray
              ) -> tuple[dict[int, dict[str, Any]], int]:
        data = path.read_bytes()
        lines = data.split(b"\n")
        body = lines[:-1]  # a last line without its newline is torn: dropped, its run redone
        try:
            header = json.loads(body[0]) if body else None
        except json.JSONDecodeError:
            header = None
        if not isinstance(header, dict) or header.get("kind") != "helixcosim-gsa-checkpoint":
            raise GsaError(f"{path}: line 1 is not a helixcosim GSA checkpoint header")
        if header.get("digest") != dig:
            old = header.get("study", {})
            diff = sorted(k for k in set(old) | set(definition) if old.get(k) != definition.get(k))
            detail = "; ".join(f"{k}: checkpoint {_short(old.get(k))} vs now {_short(definition.get(k))}"
                               for k in diff[:4]) or "definitions hash differently"
            raise GsaError(f"{path} belongs to a different study ({detail}); use another --out "
                           "or delete the checkpoint")
        records: dict[int, dict[str, Any]] = {}
        good = len(body[0]) + 1
        n, d = X.shape
        for k, line in enumerate(body[1:], start=2):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise GsaError(f"{path}: line {k} is not valid JSON ({exc}); the checkpoint is "
                               "corrupt") from None
            i = rec.get("i") if isinstance(rec, dict) else None
            if not _is_int(i) or not 0 <= i < n or ("y" in rec) == ("error" in rec):
                raise GsaError(f"{path}: line {k}: {line[:120]!r} is not a run record of this study")
            if rec.get("x") != X[i].tolist():
                raise GsaError(f"{path}: line {k}: run {i} has parameters {rec.get('x')!r} but the "
                               f"design gives {X[i].tolist()!r} (was it sampled by another SALib "
                               f"version than {_version('SALib')}?)")
            records[i] = rec
            good += len(line) + 1
        return records, good

    @staticmethod
    def _write(fh, records: Sequence[Mapping[str, Any]]) -> None:
        payload = b"".join(json.dumps(r, allow_nan=False, separators=(",", ":")).encode() + b"\n"
                           for r in records)
        fh.write(payload)
        fh.flush()
        os.fsync(fh.fileno())

    def append(self, records: Sequence[Mapping[str, Any]]) -> None:
        """Append completed runs (durable on disk when this returns)."""
        self._write(self._fh, records)
        for r in records:
            self.records[int(r["i"])] = dict(r)

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> "Checkpoint":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _short(v: Any, n: int = 60) -> str:
    s = json.dumps(v, sort_keys=True, default=str)
    return s if len(s) <= n else s[:n - 3] + "..."


def _version(dist: str) -> str | None:
    try:
        from importlib.metadata import version
        return version(dist)
    except Exception:  # noqa: BLE001 - informational only
        return None


# ---------------------------------------------------------------------------
# analysis
# ---------------------------------------------------------------------------
def _failures(study: Study, X: np.ndarray, reasons: Mapping[int, str], n_examples: int = 10
              ) -> dict[str, Any]:
    idx = sorted(reasons)
    by_reason = Counter(reasons[i] for i in idx)
    return {"count": len(idx), "indices": idx,
            "examples": [{"index": i, "params": dict(zip(study.names, X[i].tolist())),
                          "reason": reasons[i]} for i in idx[:n_examples]],
            "reasons": [{"reason": r, "count": c} for r, c in by_reason.most_common(n_examples)]}


def analyse(study: Study, X: np.ndarray, y: np.ndarray, failed: np.ndarray) -> dict[str, Any]:
    """The study's indices from its outputs (SALib), or why they cannot be computed.

    Parameters
    ----------
    study : Study
    X : ndarray, shape (n_runs, D)
        The design.
    y : ndarray, shape (n_runs,)
        Outputs (the evaluated quantity's unit); entries where ``failed`` is True are ignored.
    failed : ndarray of bool, shape (n_runs,)

    Returns
    -------
    dict
        ``"indices"``: None when refused, else for Sobol' ``S1``, ``S1_conf``, ``ST``,
        ``ST_conf`` (lists of D, [1]) and with ``second_order`` ``S2`` (list of
        ``{"a", "b", "S2", "S2_conf"}`` for each pair); for Morris ``mu``, ``mu_star``,
        ``sigma``, ``mu_star_conf`` (lists of D, in the output's unit: SALib's elementary
        effects on the unit hypercube, i.e. the output change per full parameter range)
        and ``trajectories_used``;
        ``"refused"``: None or the reason.  Confidence intervals are at
        ``study.conf_level`` from ``study.num_resamples`` bootstrap resamples seeded by
        ``study.seed``.
    """
    X = np.asarray(X, float)
    y = np.asarray(y, float)
    failed = np.asarray(failed, bool)
    n, d = X.shape
    if y.shape != (n,) or failed.shape != (n,):
        raise GsaError(f"y (shape {y.shape}) and failed (shape {failed.shape}) must have shape ({n},)")
    if not np.all(np.isfinite(y[~failed])):
        raise GsaError("y has non-finite values at runs not marked failed: "
                       f"{np.flatnonzero(~np.isfinite(y) & ~failed)[:10].tolist()}")
    problem = study.problem
    if study.method == "sobol":
        if failed.any():
            bad = np.flatnonzero(failed)
            return {"indices": None, "refused": (
                f"{bad.size} of {n} runs failed (runs {', '.join(map(str, bad[:10]))}"
                f"{', ...' if bad.size > 10 else ''}); Sobol' estimators need every run of the "
                "Saltelli design. Fix or narrow the bounds and rerun with --resume --retry-failed")}
        if not np.ptp(y) > 0:
            return {"indices": None, "refused": f"the output {study.output!r} is constant "
                                                f"({y[0]!r}) over all {n} runs: no variance to apportion"}
        from SALib.analyze import sobol as sobol_analyze
        # A Generator, not the int: SALib's sobol.analyze ignores a seed of 0 (`if seed:`).
        S = sobol_analyze.analyze(problem, y, calc_second_order=study.second_order,
                                  num_resamples=study.num_resamples, conf_level=study.conf_level,
                                  seed=np.random.default_rng(int(study.seed)))
        ind: dict[str, Any] = {k: np.asarray(S[k], float).tolist()
                               for k in ("S1", "S1_conf", "ST", "ST_conf")}
        if study.second_order:
            ind["S2"] = [{"a": study.names[j], "b": study.names[k], "S2": float(S["S2"][j, k]),
                          "S2_conf": float(S["S2_conf"][j, k])}
                         for j in range(d) for k in range(j + 1, d)]
        values = [v for k in ("S1", "S1_conf", "ST", "ST_conf") for v in ind[k]] + \
            [p[k] for p in ind.get("S2", []) for k in ("S2", "S2_conf")]
    else:
        rows = d + 1
        traj_ok = ~failed.reshape(study.n, rows).any(axis=1)
        if traj_ok.sum() < 2:
            return {"indices": None, "refused": (
                f"only {int(traj_ok.sum())} of {study.n} Morris trajectories have no failed run; "
                "at least 2 are needed")}
        keep = np.repeat(traj_ok, rows)
        from SALib.analyze import morris as morris_analyze
        S = morris_analyze.analyze(problem, X[keep], y[keep], num_resamples=study.num_resamples,
                                   conf_level=study.conf_level, num_levels=study.num_levels,
                                   seed=int(study.seed))
        ind = {k: np.asarray(S[k], float).tolist() for k in ("mu", "mu_star", "sigma", "mu_star_conf")}
        ind["trajectories_used"] = int(traj_ok.sum())
        values = [v for k in ("mu", "mu_star", "sigma", "mu_star_conf") for v in ind[k]]
    bad = [v for v in values if not math.isfinite(v)]
    if bad:
        return {"indices": None, "refused": f"SALib returned non-finite indices ({bad[:4]}); "
                                            "too few runs for these bounds?"}
    return {"indices": ind, "refused": None}


# ---------------------------------------------------------------------------
# running a study
# ---------------------------------------------------------------------------
@dataclass
class StudyResult:
    """A study's state after :func:`run_study`.

    Attributes
    ----------
    study : Study
    X : ndarray, shape (n_runs, D)
        The design.
    y : ndarray, shape (n_runs,)
        Outputs; NaN where the run failed or is not done (see ``failed`` and ``done``).
    failed, done : ndarray of bool, shape (n_runs,)
    reasons : dict of int to str
        Failure reason per failed run.
    n_evaluated : int
        Runs evaluated by this call (the others came from the checkpoint).
    analysis : dict or None
        :func:`analyse`'s result once every run is done, else None.
    paths : dict of str to Path
        Files written (``checkpoint``, and when complete ``indices``, ``plot``, ``samples``).
    wall_time : float
        Seconds this call took.
    """

    study: Study
    X: np.ndarray
    y: np.ndarray
    failed: np.ndarray
    done: np.ndarray
    reasons: dict[int, str]
    n_evaluated: int
    analysis: dict[str, Any] | None
    paths: dict[str, Path]
    wall_time: float
    definition: dict[str, Any] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return bool(self.done.all())

    @property
    def indices(self) -> dict[str, Any] | None:
        return None if self.analysis is None else self.analysis["indices"]


def _arrays(n: int, records: Mapping[int, Mapping[str, Any]]):
    y = np.full(n, np.nan)
    done = np.zeros(n, bool)
    failed = np.zeros(n, bool)
    reasons: dict[int, str] = {}
    for i, r in records.items():
        done[i] = True
        if "error" in r:
            failed[i] = True
            reasons[i] = str(r["error"])
        else:
            y[i] = float(r["y"])
    return y, done, failed, reasons


def _open_client(client, scheduler: str | None, workers: int):
    """(client, things to close) — the given client, one connected to ``scheduler``, or a
    new LocalCluster of ``workers`` single-threaded worker processes."""
    if client is not None:
        return client, []
    from distributed import Client, LocalCluster
    if scheduler is not None:
        try:
            c = Client(scheduler)
        except (OSError, TimeoutError) as exc:
            raise GsaError(f"--scheduler {scheduler!r}: cannot connect ({exc})") from None
        return c, [c]
    if not _is_int(workers) or workers < 1:
        raise GsaError(f"--workers {workers!r} must be an integer >= 1")
    import logging
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    c = Client(cluster)
    return c, [c, cluster]


def _n_threads(client) -> int:
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:  # noqa: BLE001
        return 1


def run_study(study: Study, evaluator: Evaluator, out: str | Path, *, client=None,
              scheduler: str | None = None, workers: int = 2, batch: int | None = None,
              resume: bool = False, retry_failed: bool = False, max_runs: int | None = None,
              progress: Callable[[int, int, int], None] | None = None,
              write: bool = True) -> StudyResult:
    """Sample the study, evaluate the runs not yet in the checkpoint on Dask, and analyse.

    Parameters
    ----------
    study : Study
    evaluator : Evaluator
        Maps a design row to the output (see :class:`ScenarioEvaluator`; call its
        :meth:`~ScenarioEvaluator.resolved` first, or let this function do it).
    out : str or Path
        Output folder: ``checkpoint.jsonl``, and when complete ``indices.json``,
        ``indices.png``, ``samples.npz``.
    client : distributed.Client, optional
        Use this client (not closed here).
    scheduler : str, optional
        Else connect to this scheduler address, e.g. ``tcp://host:8786``.
    workers : int
        Else start a LocalCluster of this many single-threaded worker processes (default 2).
    batch : int, optional
        Dask tasks kept in flight (default 4 per worker thread); a new task is submitted as
        each one completes.  Each task evaluates ``evaluator.chunk`` runs.
    resume : bool
        Continue the study in ``out``'s checkpoint (a different study's is refused).
    retry_failed : bool
        With ``resume``, evaluate the runs recorded as failed again.
    max_runs : int, optional
        Evaluate at most this many new runs, then stop (the study stays incomplete and
        can be resumed).
    progress : callable(done, total, failed), optional
        Called as runs complete (done includes the checkpoint's).
    write : bool
        Write the outputs when the study is complete.

    Returns
    -------
    StudyResult
    """
    t0 = _time.perf_counter()
    out = Path(out)
    if isinstance(evaluator, ScenarioEvaluator) and not evaluator.inprocess and not evaluator.paths:
        evaluator = evaluator.resolved()
    ev_output = getattr(evaluator, "output", study.output)
    if ev_output != study.output:
        raise GsaError(f"the evaluator computes {ev_output!r} but the study's output is {study.output!r}")
    evaluator.check(study.params)
    evaluator.prepare()
    if max_runs is not None and (not _is_int(max_runs) or max_runs < 0):
        raise GsaError(f"max_runs = {max_runs!r} must be an integer >= 0")
    if batch is not None and (not _is_int(batch) or batch < 1):
        raise GsaError(f"--batch {batch!r} must be an integer >= 1")
    chunk = int(getattr(evaluator, "chunk", 1))
    if chunk < 1:
        raise GsaError(f"evaluator.chunk = {chunk!r} must be >= 1")
    X = sample(study)
    n = X.shape[0]
    definition = study.definition(evaluator)
    n_evaluated = 0
    with Checkpoint.open(out, definition, X, resume=resume) as ck:
        todo = [i for i in range(n) if i not in ck.records
                or (retry_failed and "error" in ck.records[i])]
        if max_runs is not None:
            todo = todo[:max_runs]
        redo = set(todo)
        n_done = sum(1 for i in ck.records if i not in redo)
        n_failed = sum(1 for i, r in ck.records.items() if "error" in r and i not in redo)
        if progress is not None:
            progress(n_done, n, n_failed)
        if todo:
            from distributed import as_completed
            cl, owned = _open_client(client, scheduler, workers)
            futures: dict[str, tuple[Any, list[int]]] = {}
            try:
                try:
                    cl.register_plugin(UnitPoolPlugin(), name=UnitPoolPlugin.name)
                except Exception:  # noqa: BLE001 - pools are then freed at worker exit
                    pass
                ev = cl.scatter(evaluator, broadcast=True, hash=False)
                chunks = [todo[k:k + chunk] for k in range(0, len(todo), chunk)]
                window = batch if batch is not None else 4 * _n_threads(cl)
                queue = iter(chunks)

                def submit(idx: list[int]):
                    # arrays, not lists: Dask would walk every element of a nested list
                    f = cl.submit(_evaluate_chunk, ev, np.asarray(idx, dtype=np.int64), X[idx],
                                  pure=False)
                    futures[f.key] = (f, idx)
                    return f

                ac = as_completed([submit(c) for c in itertools.islice(queue, window)])
                for fut in ac:
                    idx = futures[fut.key][1]
                    if fut.status == "error":
                        exc = fut.exception()
                        why = f"task failed on the cluster: {type(exc).__name__}: {exc}"
                        recs = [{"i": int(i), "x": X[i].tolist(), "error": why} for i in idx]
                    elif fut.status == "finished":
                        recs = fut.result()
                    else:
                        raise GsaError(f"Dask task for runs {idx[0]}..{idx[-1]} was {fut.status}; "
                                       "the cluster went away? Rerun with --resume")
                    ck.append(recs)
                    n_evaluated += len(recs)
                    n_done += len(recs)
                    n_failed += sum("error" in r for r in recs)
                    del futures[fut.key]
                    fut.release()
                    if progress is not None:
                        progress(n_done, n, n_failed)
                    nxt = next(queue, None)
                    if nxt is not None:
                        ac.add(submit(nxt))
            finally:
                if futures:
                    try:
                        cl.cancel([f for f, _ in futures.values()])
                    except Exception:  # noqa: BLE001 - cleaning up after an interruption
                        pass
                for thing in owned:
                    try:
                        thing.close()
                    except Exception:  # noqa: BLE001
                        pass
        y, done, failed, reasons = _arrays(n, ck.records)
        paths = {"checkpoint": ck.path}
    analysis = None
    if done.all():
        analysis = analyse(study, X, y, failed)
    res = StudyResult(study, X, y, failed, done, reasons, n_evaluated, analysis, paths,
                      _time.perf_counter() - t0, definition)
    if analysis is not None and write:
        res.paths.update(write_outputs(res, out))
    return res


# ---------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------
def write_outputs(res: StudyResult, out: str | Path) -> dict[str, Path]:
    """Write ``indices.json``, ``samples.npz`` and (when indices exist) ``indices.png``
    into ``out``, each atomically.

    ``indices.json``: the study (method, parameters with bounds, N, seed, output, n_runs,
    the evaluator), its digest, ``indices`` (see :func:`analyse`) or null and ``refused``,
    and ``failures`` (``count``, ``indices``, ``examples`` with parameters and reason,
    ``reasons`` with counts).  ``samples.npz``: ``X`` (n_runs, D), ``y`` (n_runs,) with
    NaN exactly where ``failed`` (n_runs,) is True, and ``names``.
    """
    from .master import write_atomic, write_json
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    st = res.study
    a = res.analysis or {"indices": None, "refused": "study incomplete"}
    doc = {"method": st.method, "output": st.output,
           "params": [{"name": p.name, "low": p.low, "high": p.high} for p in st.params],
           "N": st.n, "n_runs": st.n_runs, "seed": st.seed, "second_order": st.second_order,
           "num_levels": st.num_levels if st.method == "morris" else None,
           "conf_level": st.conf_level, "num_resamples": st.num_resamples,
           "digest": digest(res.definition) if res.definition else None,
           "evaluator": {k: v for k, v in res.definition.get("evaluator", {}).items() if k != "scenario"},
           "scenario": (res.definition.get("evaluator", {}).get("scenario") or {}).get("name"),
           "indices": a["indices"], "refused": a["refused"],
           "failures": _failures(st, res.X, res.reasons),
           "salib": _version("SALib")}
    paths = {"indices": write_json(out / "indices.json", doc)}

    def npz(p: Path) -> None:
        with open(p, "wb") as fh:
            np.savez(fh, X=res.X, y=res.y, failed=res.failed, names=np.array(st.names))
    paths["samples"] = write_atomic(out / "samples.npz", npz)
    if a["indices"] is not None:
        paths["plot"] = write_atomic(out / "indices.png", lambda p: _plot(res, p))
    return paths


def _plot(res: StudyResult, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    st, ind = res.study, res.indices
    d = len(st.params)
    pos = np.arange(d)
    conf = f"{100 * st.conf_level:g} % CI"
    if st.method == "sobol":
        fig = Figure(figsize=(max(4.0, 1.2 * d + 2), 3.6), dpi=150, layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        w = 0.38
        ax.bar(pos - w / 2, ind["S1"], w, yerr=ind["S1_conf"], capsize=4, label="S1 (first order)")
        ax.bar(pos + w / 2, ind["ST"], w, yerr=ind["ST_conf"], capsize=4, label="ST (total)")
        ax.axhline(0.0, color="0.3", lw=0.8)
        ax.set_ylabel("Sobol' index [1]")
        ax.set_title(f"Sobol' indices of {st.output} (N = {st.n}, {st.n_runs} runs; bars: {conf})",
                     fontsize=9)
        ax.legend(fontsize=8)
    else:
        fig = Figure(figsize=(max(7.0, 1.2 * d + 5), 3.6), dpi=150, layout="constrained")
        FigureCanvasAgg(fig)
        ax, ax2 = fig.subplots(1, 2)
        ax.bar(pos, ind["mu_star"], 0.6, yerr=ind["mu_star_conf"], capsize=4, label="μ*")
        ax.set_ylabel(f"μ* of {st.output}")
        ax.set_title(f"Morris μ* ({ind['trajectories_used']} of {st.n} trajectories; bars: {conf})",
                     fontsize=9)
        ax2.errorbar(ind["mu_star"], ind["sigma"], xerr=ind["mu_star_conf"], fmt="o", capsize=3)
        for name, xm, s in zip(st.names, ind["mu_star"], ind["sigma"]):
            ax2.annotate(name, (xm, s), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax2.set_xlabel("μ*")
        ax2.set_ylabel("σ")
        ax2.set_title("σ against μ* (non-linearity / interactions)", fontsize=9)
    ax.set_xticks(pos, st.names, rotation=20 if d > 3 else 0, fontsize=8)
    fig.savefig(path, format="png")


# ---------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------
class _RunProgress:
    """One line on stderr: runs done / total, failures (refreshed at most every 0.2 s)."""

    def __init__(self, quiet: bool):
        self.quiet, self._last = quiet, 0.0

    def __call__(self, done: int, total: int, failed: int) -> None:
        now = _time.monotonic()
        if self.quiet or (now - self._last < 0.2 and done < total):
            return
        self._last = now
        width = 30
        k = int(width * done / total) if total else width
        sys.stderr.write(f"\rgsa runs [{'#' * k}{'.' * (width - k)}] {done}/{total}"
                         + (f", {failed} failed" if failed else ""))
        if done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``gsa`` subcommand on ``subparsers`` (``ArgumentParser.add_subparsers()``)."""
    p = subparsers.add_parser(
        "gsa", help="global sensitivity analysis (Sobol', Morris) of a scenario output on Dask",
        description="Sample scenario parameters with SALib, run the scenario once per sample on a "
                    "Dask cluster (checkpointed; --resume continues), and write indices.json, "
                    "indices.png and samples.npz.",
        epilog="Outputs: mean_speed = mean speed along x in medium 1 [m/s]; rmse = Eq. 12 "
               "rotation-rate RMSE about x [rad/s]; lateral_drift = |(dy/dx, dz/dx)| of the path "
               "[m/m]; or a key path into the run summary, e.g. speed.medium1.speed_x. "
               "Example: helixcosim gsa fig2 --stop 2 --params actuator.f=3:7,plant.eta1=3:8 "
               "--n 32 --output mean_speed")
    p.add_argument("scenario", nargs="?", default=None,
                   help="built-in scenario name or path to a .toml file (default fig2)")
    p.add_argument("--method", choices=METHODS, default="sobol", help="design and analysis (default sobol)")
    p.add_argument("--params", required=True, action="append", metavar="NAME=LOW:HIGH,...",
                   help="varied parameters, uniform on [LOW, HIGH], e.g. plant.eta1=3:8,actuator.f=3:7")
    p.add_argument("--n", type=int, default=64, metavar="N",
                   help="sobol: base sample size, a power of two (N(D+2) runs); morris: trajectories "
                        "(N(D+1) runs) (default 64)")
    p.add_argument("--output", default="mean_speed", metavar="QUANTITY",
                   help=f"{', '.join(QUANTITIES)} or a summary key path (default mean_speed)")
    p.add_argument("--second-order", action="store_true", help="sobol: also estimate S2 (N(2D+2) runs)")
    p.add_argument("--levels", type=int, default=4, metavar="L", help="morris: grid levels (default 4)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of the sampling and the confidence intervals (default 0)")
    p.add_argument("--stop", type=float, default=None, metavar="T",
                   help="override the scenario's stop time [s] (shorter runs for studies)")
    p.add_argument("--t-skip", type=float, default=T_SKIP, metavar="T",
                   help=f"initial transient left out of the output [s] (default {T_SKIP:g})")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="existing Dask scheduler, e.g. tcp://host:8786 (default: a local cluster)")
    p.add_argument("--workers", type=int, default=2, metavar="K",
                   help="worker processes of the local cluster (default 2)")
    p.add_argument("--batch", type=int, default=None, metavar="B",
                   help="runs kept in flight on the cluster (default 4 per worker)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default results/gsa-NAME-METHOD)")
    p.add_argument("--resume", action="store_true",
                   help="continue the study checkpointed in DIR (skips completed runs)")
    p.add_argument("--retry-failed", action="store_true", help="with --resume: run failed runs again")
    p.add_argument("--inprocess", action="store_true",
                   help="run the physics in the workers without the FMI layer")
    p.add_argument("--fmu-dir", default=None, metavar="DIR",
                   help="where built-in FMUs are found or built (default $HELIXCOSIM_FMU_DIR, else helixcosim/fmus in the user's cache folder)")
    p.add_argument("--quiet", action="store_true", help="no progress display or table")
    p.set_defaults(func=main_gsa)
    return p


def _table(res: StudyResult) -> str:
    ind, st = res.indices, res.study
    w = max(len(n) for n in st.names) + 2
    if st.method == "sobol":
        lines = [f"{'parameter':{w}s} {'S1':>8s} {'± conf':>8s} {'ST':>8s} {'± conf':>8s}"]
        lines += [f"{n:{w}s} {a:8.4f} {b:8.4f} {c:8.4f} {e:8.4f}" for n, a, b, c, e in
                  zip(st.names, ind["S1"], ind["S1_conf"], ind["ST"], ind["ST_conf"])]
    else:
        lines = [f"{'parameter':{w}s} {'mu':>11s} {'mu*':>11s} {'± conf':>11s} {'sigma':>11s}"]
        lines += [f"{n:{w}s} {a:11.4g} {b:11.4g} {c:11.4g} {e:11.4g}" for n, a, b, c, e in
                  zip(st.names, ind["mu"], ind["mu_star"], ind["mu_star_conf"], ind["sigma"])]
    return "\n".join(lines)


def main_gsa(args: argparse.Namespace) -> int:
    """Run ``helixcosim gsa``: 0 = indices written, no failure; 1 = runs failed (Morris
    analysed the rest, or Sobol' refused); 2 = bad input; 130 = interrupted."""
    from .scenario import ScenarioError, load_scenario
    prog = "helixcosim gsa"
    out: Path | None = None
    study: Study | None = None
    try:
        if args.retry_failed and not args.resume:
            raise GsaError("--retry-failed needs --resume")
        params = parse_params(args.params)
        sc = with_stop(load_scenario(args.scenario), args.stop)
        study = Study(args.method, params, args.n, check_quantity(args.output), args.seed,
                      args.second_order, args.levels)
        out = Path(args.out) if args.out else Path("results") / f"gsa-{sc.name}-{args.method}"
        ev = ScenarioEvaluator(sc, tuple(study.names), study.output, args.t_skip, args.inprocess,
                               str(Path(args.fmu_dir).resolve()) if args.fmu_dir else None)
        if not args.quiet:
            print(f"{prog}: {study.method}, {len(params)} parameters, {study.n_runs} runs of "
                  f"{sc.name} ({sc.experiment.stop - sc.experiment.start:g} s each) -> {out}",
                  file=sys.stderr)
        res = run_study(study, ev, out, scheduler=args.scheduler, workers=args.workers,
                        batch=args.batch, resume=args.resume, retry_failed=args.retry_failed,
                        progress=_RunProgress(args.quiet))
    except (GsaError, ScenarioError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        ck = None if out is None else out / CHECKPOINT
        if ck is None or study is None or not ck.is_file():
            print(f"\n{prog}: interrupted before any run was recorded", file=sys.stderr)
        else:
            n_rec = max(0, len(ck.read_bytes().splitlines()) - 1)
            print(f"\n{prog}: interrupted; {n_rec} of {study.n_runs} runs are recorded in {ck}; "
                  "continue with --resume", file=sys.stderr)
        return 130
    a = res.analysis
    if a is None:  # pragma: no cover - run_study completes unless interrupted
        print(f"{prog}: study incomplete; continue with --resume", file=sys.stderr)
        return 1
    n_fail = int(res.failed.sum())
    if n_fail:
        ex = _failures(study, res.X, res.reasons, 3)["examples"]
        print(f"{prog}: {n_fail} of {study.n_runs} runs failed, e.g. "
              + "; ".join(f"run {e['index']} {e['params']}: {e['reason']}" for e in ex), file=sys.stderr)
    if a["refused"]:
        print(f"{prog}: no indices: {a['refused']}", file=sys.stderr)
    if not args.quiet:
        print(f"{study.n_runs} runs ({n_fail} failed, {res.n_evaluated} evaluated now) in "
              f"{res.wall_time:.1f} s; results in {out}")
        if a["indices"] is not None:
            print(_table(res))
    return 1 if (n_fail or a["refused"]) else 0
