"""Local sensitivities: the plant's analytic S = ∂x/∂λ (Eqs. 13–18, integrated with the state)
checked against central differences of whole co-simulations, with the normalised sensitivities
of Eq. 19 and a ranking of the parameters per state (the paper's Fig. 5).

The analytic run carries one tangent direction per parameter (``units/TANGENTS.md``): the unit that
owns the parameter seeds it, and every connection carries its tangent, so the plant's state
tangents are the sensitivities, open loop (the actuator's parameters f, p, moment reach the plant
through the magnet-state tangents: the chain rule) and closed loop alike.  More parameters than a
unit's :data:`~helixcosim.units.glue.tangents.N_TAN` directions take several analytic runs.
Each perturbed run sets the parameter on the FMU that owns it, with a step that is never zero,
``δ = (λ + ε max(|λ|, floor)) − λ`` (exactly representable), at two relative steps ε as a noise
check.  The perturbed runs go in parallel processes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from helixcosim.cosim.master import RunResult
from helixcosim.control.pathtangents import max_error_tangent, rms_error_tangent
from helixcosim.cosim.scenario import Component, Scenario, ScenarioError
from helixcosim.units.glue.tangents import N_TAN
from helixcosim.studies.study import run_many

__all__ = ["PARAMETERS", "STATES", "SensitivityStudy", "local_sensitivity", "start_values", "parameter_info",
           "with_parameter", "difference_step", "without_pixel_rounding", "compare", "path_sensitivities"]

# the study's outputs (sensitivity.json, sensitivities.npz, report.md, fig5.png) are written by
# helixcosim.studies.sensitivity_report

#: sensitivity parameter -> (unit owning it, its variable, floor of the difference step)
PARAMETERS: dict[str, tuple[str, str, float]] = {
    "f": ("actuator", "f", 1.0), "p": ("actuator", "p", 0.01), "moment": ("actuator", "moment", 1.0),
    "eta1": ("plant", "eta1", 1.0), "eta2": ("plant", "eta2", 1.0), "eta_gel": ("plant", "eta_gel", 1.0),
    "E_gel": ("plant", "E_gel", 100.0), "m_head": ("plant", "m_head", 1e-4),
}
STATES = ("x", "y", "z", "alpha", "beta", "gamma")
UNITS = {"f": "Hz", "p": "m", "moment": "A m^2", "eta1": "Pa s", "eta2": "Pa s", "eta_gel": "Pa s",
         "E_gel": "Pa", "m_head": "A m^2"}


@dataclass
class SensitivityStudy:
    """Everything a local study produced (arrays over time; see :func:`local_sensitivity`)."""

    scenario: Scenario
    params: tuple[str, ...]
    nominal: dict[str, float]
    steps: dict[float, dict[str, float]]      # eps -> parameter -> δ
    time: np.ndarray                          # (n,)
    states: np.ndarray                        # (n, 6)
    analytic: np.ndarray                      # (n, 6, k)
    fd: dict[float, np.ndarray]               # eps -> (n, 6, k)
    comparison: list[dict[str, Any]]
    ranking: dict[str, list[dict[str, Any]]]
    step_out: dict[str, Any]
    tolerance: float
    failures: list[str]
    #: closed-loop studies: value connections the tangents are not carried across
    tangent_breaks: list[str] = ()
    #: scenarios with a controller: the path metrics' sensitivities (:func:`path_sensitivities`)
    path: list[dict[str, Any]] | None = None

    @property
    def normalised(self) -> np.ndarray:
        from helixcosim.analysis import normalised_sensitivity
        return normalised_sensitivity(self.analytic)


def start_values(model: str) -> dict[str, Any]:
    """The start values of a built-in FMU's or a Python unit's variables."""
    from helixcosim.cosim.units import PYTHON_PREFIX, load_python_unit, load_slave_class
    if model.startswith(PYTHON_PREFIX):
        return {n: v.start for n, v in load_python_unit(model, "probe").variables.items()}
    return {v.name: v.start for v in load_slave_class(model).VARIABLES}


def without_pixel_rounding(scenario: Scenario) -> Scenario:
    """The scenario with every Tracker's pixel rounding off (``cam*_resolution = inf``): rounding
    has derivative 0 (units/tracker/README.md), so a tangent check runs without it."""
    for n, c in scenario.components.items():
        if c.fmu == "Tracker":
            for cam in ("cam1", "cam2"):
                scenario = with_parameter(scenario, n, f"{cam}_resolution", math.inf)
    return scenario


def parameter_info(q: str) -> tuple[str, str, float]:
    """(unit, variable, floor of the difference step) of a study parameter: a name of
    :data:`PARAMETERS`, or 'unit.parameter' (floor 1e-3 in the parameter's unit)."""
    if q in PARAMETERS:
        return PARAMETERS[q]
    if "." in q:
        unit, var = q.split(".", 1)
        return unit, var, 1e-3
    raise ScenarioError(f"params: {q!r} is not one of {', '.join(PARAMETERS)} nor 'unit.parameter'")


def with_parameter(sc: Scenario, unit: str, var: str, value: float) -> Scenario:
    """A copy of ``sc`` with the parameter ``var`` of the component ``unit`` set to ``value``."""
    c = sc.components[unit]
    comps = dict(sc.components)
    comps[unit] = Component(c.name, c.fmu, c.every, {**c.parameters, var: value})
    return replace(sc, components=comps)


def difference_step(value: float, eps: float, floor: float) -> float:
    """δ = (v + ε max(|v|, floor)) − v: never zero, and v ± δ exactly representable."""
    return (value + eps * max(abs(value), floor)) - value


def _states(res: RunResult) -> np.ndarray:
    return np.column_stack([res.columns[f"plant.{s}"] for s in STATES])


def local_sensitivity(scenario: Scenario, params: Sequence[str], *, jobs: int | None = None,
                      eps: tuple[float, float] = (1e-4, 1e-5), tol: float = 1e-5,
                      inprocess: bool = False, fmu_dir: Path | None = None,
                      progress: Callable[[int, int], None] | None = None,
                      workers: int | None = None, scheduler: str | None = None,
                      timeout: float | None = None, engine=None, out: Path | None = None,
                      resume: bool = False) -> SensitivityStudy:
    """Analytic sensitivities of the plant's states to ``params`` and their central-difference
    check (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        With a ``plant`` (HelixPlant) and, for f, p, moment, an ``actuator`` (RpmActuator).
    params : sequence of str
        Names from :data:`PARAMETERS`.
    eps : (float, float)
        The two relative difference steps.
    tol : float
        Largest allowed max_t |S_an − S_fd| / max_t |S_fd| per state and parameter.
    jobs, workers, scheduler, timeout, engine
        Where the runs go: the study engine's options (see :func:`helixcosim.studies.study.run_many`).
    out, resume : Path, bool, optional
        Checkpoint the runs in ``out/runs/`` (each run's results and ``checkpoint.jsonl``);
        ``resume`` continues an interrupted study there.

    Returns
    -------
    SensitivityStudy
    """
    params = tuple(params)
    info = _checked_params(scenario, params, tol, eps)
    # a short name of PARAMETERS or "unit.parameter" (any Real parameter of any unit): each is
    # one tangent direction carried along every connection (units/TANGENTS.md)
    refs = {q: f"{info[q][0]}.{info[q][1]}" for q in params}
    nominal = _nominal_values(scenario, params, info)
    scenario = _recording_states(scenario)
    groups = [params[i:i + N_TAN] for i in range(0, len(params), N_TAN)]
    runs = _analytic_runs(scenario, groups, refs)
    ref = _controller_reference(scenario)
    if ref is not None:  # a closed loop: its open-loop twin too, for the robustness figure
        twin = with_parameter(scenario, "controller", "closed_loop", False)
        runs += [({**point, "run": "analytic-open-loop"}, sc) for point, sc in _analytic_runs(twin, groups, refs)]
    n_analytic = len(runs)
    steps, fd_runs = _difference_runs(scenario, params, info, nominal, eps)
    results = run_many(runs + fd_runs, jobs=jobs, progress=progress, inprocess=inprocess, fmu_dir=fmu_dir,
                       workers=workers, scheduler=scheduler, timeout=timeout, engine=engine,
                       out=None if out is None else Path(out) / "runs", resume=resume)
    failures = [f"{r.point}: {r.error}" for r in results if r.outcome == "failed"]
    bases = results[:len(groups)]
    for b in bases:
        if b.outcome == "failed":
            raise RuntimeError(f"the analytic run failed: {b.error}")
    base = bases[0]
    t = base.columns["time"]
    analytic = np.stack([np.column_stack([b.columns[f"plant.tan{j}_{s}"] for s in STATES])
                         for b, group in zip(bases, groups) for j in range(len(group))], axis=-1)
    breaks = sorted({c for b in bases for c in b.tangent_breaks})
    by_key = {(r.point.get("eps"), r.point.get("param"), r.point.get("sign")): r
              for r in results[n_analytic:] if r.outcome != "failed" and len(r.columns["time"]) >= len(t)}
    fd = _central_differences(by_key, params, steps, len(t))
    comparison = _comparison(t, analytic, fd, params, tol, breaks, _not_scorable(results))
    path = None
    if ref is not None:
        opens = results[len(groups):n_analytic]
        _check_open_loop_twin(opens)
        fine = min(eps)
        path = path_sensitivities(params, groups, refs, steps[fine], ref, bases, opens,
                                  {q: (by_key.get((fine, q, 1)), by_key.get((fine, q, -1)))
                                   for q in params})
    return SensitivityStudy(scenario, params, nominal, steps, t, _states(base), analytic, fd,
                            comparison, _ranking(analytic, params, nominal), _step_out(base), tol,
                            failures, breaks, path)


def _checked_params(scenario: Scenario, params: tuple[str, ...], tol: float,
                    eps: tuple[float, float]) -> dict[str, tuple[str, str, float]]:
    """The study's parameters, tolerance and steps checked against the scenario (a
    :class:`ScenarioError` names the bad one); returns :func:`parameter_info` of each parameter."""
    if not params:
        raise ScenarioError("params: at least one parameter is needed")
    if len(set(params)) != len(params):
        raise ScenarioError(f"params: {list(params)!r} names a parameter twice")
    info = {q: parameter_info(q) for q in params}
    if len({f"{info[q][0]}.{info[q][1]}" for q in params}) != len(params):
        raise ScenarioError(f"params: {list(params)!r} names a parameter twice")
    for q in params:
        unit = info[q][0]
        if unit not in scenario.components:
            raise ScenarioError(f"params: {q!r} belongs to the unit {unit!r}, which the scenario "
                                f"{scenario.name!r} does not have")
    from helixcosim.cosim.scenario import PLANT_FMUS
    if "plant" not in scenario.components or scenario.components["plant"].fmu not in PLANT_FMUS:
        raise ScenarioError("components.plant: a local study needs the HelixPlant (or "
                            "HelixPlantNative) as 'plant'")
    act = scenario.components.get("actuator")
    if act is not None and act.parameters.get("preset", 0) and any(info[q][0] == "actuator" for q in params):
        raise ScenarioError(f"components.actuator.parameters.preset: {act.parameters['preset']!r} "
                            "overrides f and p; perturbing them would change nothing")
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (0 < tol < 1):
        raise ScenarioError(f"tol: {tol!r} must be a relative tolerance in (0, 1)")
    for e in eps:
        if not (0 < e < 0.1):
            raise ScenarioError(f"eps: {e!r} must be in (0, 0.1)")
    return info


def _nominal_values(scenario: Scenario, params: tuple[str, ...],
                    info: dict[str, tuple[str, str, float]]) -> dict[str, float]:
    """Each parameter's value in the scenario (its unit's start value when the scenario sets none)."""
    nominal: dict[str, float] = {}
    for q in params:
        unit, var, _ = info[q]
        comp = scenario.components[unit]
        defaults = start_values(comp.fmu)
        if var not in defaults:
            raise ScenarioError(f"params: {q!r}: {comp.fmu} has no parameter {var!r}")
        nominal[q] = float(comp.parameters.get(var, defaults[var]))
    return nominal


def _recording_states(scenario: Scenario) -> Scenario:
    """The scenario as every run of the study runs it: recording the plant's states, without a
    tracker's pixel rounding."""
    outs = scenario.outputs
    if outs.variables is not None:  # every run records the plant's states
        more = tuple(f"plant.{st}" for st in STATES if f"plant.{st}" not in outs.variables)
        scenario = replace(scenario, outputs=replace(outs, variables=tuple(outs.variables) + more))
    return without_pixel_rounding(scenario)


def _analytic_runs(scenario: Scenario, groups: list[tuple[str, ...]],
                   refs: dict[str, str]) -> list[tuple[dict[str, Any], Scenario]]:
    """One (point, scenario) per group of at most N_TAN parameters, each a tangent direction."""
    return [({"run": "analytic", **({"group": g} if len(groups) > 1 else {})},
             replace(scenario, tangents=tuple(refs[q] for q in group)))
            for g, group in enumerate(groups)]


def _difference_runs(scenario: Scenario, params: tuple[str, ...], info: dict[str, tuple[str, str, float]],
                     nominal: dict[str, float], eps: tuple[float, float]
                     ) -> tuple[dict[float, dict[str, float]], list[tuple[dict[str, Any], Scenario]]]:
    """The difference steps (eps -> parameter -> δ) and the perturbed runs, λ ± δ at each eps."""
    steps: dict[float, dict[str, float]] = {}
    runs: list[tuple[dict[str, Any], Scenario]] = []
    for e in eps:
        steps[e] = {}
        for q in params:
            unit, var, floor = info[q]
            d = difference_step(nominal[q], e, floor)
            steps[e][q] = d
            for sign in (+1, -1):
                runs.append(({"run": "fd", "eps": e, "param": q, "sign": sign},
                             with_parameter(scenario, unit, var, nominal[q] + sign * d)))
    return steps, runs


def _not_scorable(results: Sequence[RunResult]) -> dict[str | None, list[str]]:
    """The runs that ended early or left their model (units/OUTCOMES.md), by the parameter they
    perturb (None: an analytic run): the rows resting on them are flagged "not comparable" in the
    comparison table, never scored as if they were valid."""
    not_scorable: dict[str | None, list[str]] = {}
    for r in results:
        ok, why = r.scorable()
        if not ok and r.outcome != "failed":
            not_scorable.setdefault(r.point.get("param"), []).append(f"{r.point}: {why}")
    return not_scorable


def _central_differences(by_key: dict[tuple, RunResult], params: tuple[str, ...],
                         steps: dict[float, dict[str, float]], n: int) -> dict[float, np.ndarray]:
    """eps -> the central differences of the states, shape (n, 6, k); NaN where a perturbed run
    is missing."""
    fd: dict[float, np.ndarray] = {e: np.full((n, 6, len(params)), np.nan) for e in steps}
    for e in steps:
        for j, q in enumerate(params):
            plus, minus = by_key.get((e, q, 1)), by_key.get((e, q, -1))
            if plus is None or minus is None:
                continue
            fd[e][:, :, j] = (_states(plus)[:n] - _states(minus)[:n]) / (2.0 * steps[e][q])
    return fd


def _step_out(base: RunResult) -> dict[str, Any]:
    """:func:`helixcosim.analysis.step_out` of the analytic run, or why it cannot be computed."""
    from helixcosim.analysis import step_out
    try:
        return step_out(base.columns)
    except ValueError as exc:
        return {"step_out": None, "reason": str(exc)}


def _comparison(t: np.ndarray, analytic: np.ndarray, fd: dict[float, np.ndarray], params: tuple[str, ...],
                tol: float, breaks: list[str], not_scorable: dict[str | None, list[str]]) -> list[dict[str, Any]]:
    """One row per parameter and state: :func:`compare`'s verdict, qualified where the tangents
    are not carried across a connection or the row rests on runs that are not scorable."""
    comparison = []
    fine, coarse_eps = min(fd), max(fd)
    for j, q in enumerate(params):
        for i, s in enumerate(STATES):
            row: dict[str, Any] = {"state": s, "param": q, "tolerance": tol}
            row.update(compare(t, analytic[:, i, j], fd[fine][:, i, j], fd[coarse_eps][:, i, j],
                               coarse_eps / fine, tol))
            if breaks and row["verdict"] == "fail":
                row.update(verdict="not applicable",
                           reason="the tangents are not carried across " + ", ".join(breaks)
                                  + " (a unit without tangent directions): the analytic value is a "
                                    "partial derivative there")
            rests_on = not_scorable.get(None, []) + not_scorable.get(q, [])
            row["scorable"] = not rests_on
            if rests_on:
                row.update(verdict="not comparable", not_scorable=rests_on,
                           reason=f"rests on {len(rests_on)} run(s) that are not scorable: {rests_on[0]}")
            comparison.append(row)
    return comparison


def _ranking(analytic: np.ndarray, params: tuple[str, ...], nominal: dict[str, float]
             ) -> dict[str, list[dict[str, Any]]]:
    """The parameters per state, ranked by the scaled sensitivity max_t |S λ| (state change per
    relative change of the parameter)."""
    ranking = {}
    for i, s in enumerate(STATES):
        rows = [{"param": q, "scaled": float(np.max(np.abs(analytic[:, i, j])) * abs(nominal[q]))}
                for j, q in enumerate(params)]
        ranking[s] = sorted(rows, key=lambda r: -r["scaled"])
    return ranking


def _check_open_loop_twin(opens: Sequence[RunResult]) -> None:
    """The open-loop twin's analytic runs must have run and be scorable (a RuntimeError says why)."""
    for o in opens:
        o.require_scorable("the open-loop twin's analytic run")


#: the controller's reference parameters -> the path keywords of helixcosim.control.refpath.path_from_ref
_REF_KEYS = {"y_ref": "y0", "z_ref": "z_ref", "amplitude": "amplitude", "wavelength": "wavelength",
             "x_start": "x_start", "radius": "radius", "sweep": "sweep"}


def _controller_reference(scenario: Scenario) -> dict[str, Any] | None:
    """The reference path of the scenario's controller unit (``controller``, one of
    :mod:`helixcosim.control.controllers`'s), as :func:`helixcosim.control.refpath.reference` keywords; None
    without one (an open-loop scenario: no path metrics)."""
    comp = scenario.components.get("controller")
    if comp is None or not comp.fmu.startswith("python:"):
        return None
    values = {**start_values(comp.fmu), **comp.parameters}
    if "closed_loop" not in values or "ref_kind" not in values:
        return None
    from helixcosim.control.refpath import ref_from_params
    return ref_from_params(values)


def path_sensitivities(params, groups, refs, steps, ref, closed, opens, fd_runs) -> list[dict[str, Any]]:
    """Per parameter: the RMS and maximum cross-track errors' derivatives from the
    closed loop's tangents, checked against central differences of the same metric over the
    perturbed whole runs, beside the open-loop twin's (its tangents), and the reduction
    |open| / |closed| (the robustness figure, as in :mod:`helixcosim.studies.robustness`)."""
    rows = []
    for g, group in enumerate(groups):
        for k, q in enumerate(group):
            row: dict[str, Any] = {"param": q}
            for label, res in (("closed", closed[g]), ("open", opens[g])):
                rms, drms = rms_error_tangent(res.columns, ref, k, refs[q])
                mx, dmx = max_error_tangent(res.columns, ref, k, refs[q])
                row[label] = {"rms_error_m": rms, "d_rms": drms, "max_error_m": mx, "d_max": dmx}
            plus, minus = fd_runs[q]
            if plus is not None and minus is not None:
                unit, var = refs[q].split(".", 1)
                key = _REF_KEYS.get(var) if unit == "controller" else None
                metric = []
                for res, sgn in ((plus, 1.0), (minus, -1.0)):
                    r = dict(ref) if key is None else {**ref, key: ref[key] + sgn * steps[q]}
                    # direction 0 with zero tangents: the metric of the perturbed run alone
                    cols = {**res.columns, **{f"plant.tan0_{c}": np.zeros_like(res.columns["plant.x"])
                                              for c in "xyz"}}
                    metric.append((rms_error_tangent(cols, r, 0)[0], max_error_tangent(cols, r, 0)[0]))
                d = 2.0 * steps[q]
                row["closed"].update(d_rms_fd=(metric[0][0] - metric[1][0]) / d,
                                     d_max_fd=(metric[0][1] - metric[1][1]) / d)
                for m in ("rms", "max"):
                    an_, fd_ = row["closed"][f"d_{m}"], row["closed"][f"d_{m}_fd"]
                    row["closed"][f"rel_diff_{m}"] = (abs(an_ - fd_) / abs(fd_) if fd_ else
                                                     (0.0 if an_ == 0 else None))
                if key not in (None, "y0", "z_ref"):
                    row["note"] = (f"{refs[q]} changes the reference's shape, which the analytic "
                                   "derivative leaves out (it moves the path, not only the robot)")
            c, o = row["closed"]["d_rms"], row["open"]["d_rms"]
            row["reduction"] = abs(o) / abs(c) if c else None
            rows.append(row)
    return rows


def compare(t: np.ndarray, an: np.ndarray, fine: np.ndarray, coarse: np.ndarray, ratio: float,
            tol: float) -> dict[str, Any]:
    """Judge one analytic sensitivity ``an(t)`` against its central differences at two steps.

    ``fine`` and ``coarse`` are the differences at steps ε and ``ratio``·ε.  Their difference
    bounds the error of ``fine``, whichever dominates it: truncation (O(ε²): the error is then
    ``|coarse − fine| / (ratio² − 1)``, reported as ``fd_truncation``) or rounding (O(1/ε): then
    about ``|coarse − fine| · ratio / (ratio − 1)``).  The larger, ``fd_error`` (relative to
    max_t |fine|), is what the check can resolve.  The verdict is

    - ``pass`` when max_t |an − fine| / max_t |fine| ≤ ``tol``;
    - ``fail`` when it is larger and the differences resolve S (``fd_error`` below ``tol``): the
      analytic S is wrong;
    - ``not applicable`` when it is larger but the differences are not that good, so this check
      cannot tell (the reason gives the numbers);
    - ``failed`` when a perturbed run failed.
    """
    if not np.all(np.isfinite(fine)) or not np.all(np.isfinite(coarse)):
        return {"verdict": "failed", "reason": "a perturbed run failed"}
    scale = float(np.max(np.abs(fine)))
    diff = np.abs(an - fine)
    imax = int(np.argmax(diff))
    row: dict[str, Any] = {"max_abs_diff": float(diff[imax]), "at_time": float(t[imax]), "scale": scale}
    if scale < 1e-14:
        ok = bool(diff[imax] < 1e-14) and bool(np.max(np.abs(coarse)) < 1e-14)
        row.update(max_rel_diff=0.0 if ok else None, fd_step_agreement=0.0, fd_truncation=0.0,
                   fd_error=0.0, verdict="pass" if ok else "fail", reason="the sensitivity is zero")
        return row
    agreement = float(np.max(np.abs(coarse - fine)) / scale)
    truncation = agreement / (ratio * ratio - 1.0)
    fd_error = agreement * ratio / (ratio - 1.0)
    rel = float(diff[imax] / scale)
    row.update(max_rel_diff=rel, fd_step_agreement=agreement, fd_truncation=truncation, fd_error=fd_error)
    if rel <= tol:
        row["verdict"] = "pass"
    elif fd_error < tol:
        row["verdict"] = "fail"
    else:
        row.update(verdict="not applicable",
                   reason=f"the differences at the two steps differ by {agreement:.1e} (relative), so "
                          f"they resolve S only to about {fd_error:.1e}, coarser than the tolerance "
                          f"{tol:g}: this check cannot judge S here (a larger --eps lowers rounding "
                          "noise, a smaller one truncation)")
    return row
