"""Study designs and their analysis: the varied parameters, Sobol' and Morris samples and
indices (SALib's sample/analyze pairs), the study definition and its digest.

A sweep's grid is :meth:`helixcosim.cosim.scenario.Scenario.runs` and the finite differences are
:mod:`helixcosim.studies.sensitivity`'s; this module is the global designs of ``helixcosim gsa``.
"""
from __future__ import annotations

import hashlib
import json
import math
from collections import Counter
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["GsaError", "RunFailure", "METHODS", "ParamRange", "parse_params", "Study", "sample",
           "digest", "analyse", "failure_summary", "is_int", "ISHIGAMI_S1", "ISHIGAMI_ST"]

METHODS = ("sobol", "morris")
#: Analytic Ishigami indices for a = 7, b = 0.1 (x1, x2, x3).
ISHIGAMI_S1 = (0.3139, 0.4424, 0.0)
ISHIGAMI_ST = (0.5576, 0.4424, 0.2437)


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


def is_int(v: Any) -> bool:
    """Whether ``v`` is an integer (Python's or numpy's), and not a bool."""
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
        if not is_int(self.n) or self.n < 2:
            raise GsaError(f"--n {self.n!r} must be an integer >= 2")
        if self.method == "sobol" and self.n & (self.n - 1):
            raise GsaError(f"--n {self.n!r}: Sobol' sampling needs a power of two "
                           f"(e.g. {1 << (int(self.n).bit_length() - 1)} or {1 << int(self.n).bit_length()})")
        if not is_int(self.seed) or self.seed < 0:
            raise GsaError(f"--seed {self.seed!r} must be an integer >= 0")
        if self.second_order and (self.method != "sobol" or len(self.params) < 2):
            raise GsaError(f"second_order = True needs the Sobol' method and at least 2 parameters "
                           f"(method {self.method!r}, {len(self.params)} parameter(s))")
        if not is_int(self.num_levels) or self.num_levels < 2 or self.num_levels % 2:
            raise GsaError(f"--levels {self.num_levels!r} must be an even integer >= 2")
        if not 0.0 < self.conf_level < 1.0:
            raise GsaError(f"conf_level = {self.conf_level!r} must lie in (0, 1)")
        if not is_int(self.num_resamples) or self.num_resamples < 2:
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

    def definition(self, evaluator: Any = None) -> dict[str, Any]:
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
# analysis
# ---------------------------------------------------------------------------
def failure_summary(study: Study, X: np.ndarray, reasons: Mapping[int, str], n_examples: int = 10
                    ) -> dict[str, Any]:
    """The failed runs of a study, for its outputs and messages: ``count``, ``indices`` (sorted),
    ``examples`` (up to ``n_examples``: index, parameters, reason) and ``reasons`` (the most
    common, with their counts)."""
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


