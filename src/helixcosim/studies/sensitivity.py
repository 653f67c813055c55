"""Local sensitivities: the plant's analytic S = ∂x/∂λ (Eqs. 13–18, integrated with the state)
checked against central differences of whole co-simulations, with the normalised sensitivities
of Eq. 19 and a ranking of the parameters per state (issue 5, the paper's Fig. 5).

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

from helixcosim.cosim.master import RunResult, write_atomic, write_json
from helixcosim.control.pathtangents import max_error_tangent, rms_error_tangent
from helixcosim.cosim.scenario import Component, Scenario, ScenarioError
from helixcosim.units.glue.tangents import N_TAN
from helixcosim.studies.study import run_many

__all__ = ["PARAMETERS", "STATES", "SensitivityStudy", "local_sensitivity", "write_study"]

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


def _defaults(model: str) -> dict[str, Any]:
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
                scenario = _with_param(scenario, n, f"{cam}_resolution", math.inf)
    return scenario


def _param_info(q: str) -> tuple[str, str, float]:
    """(unit, variable, floor of the difference step) of a study parameter: a name of
    :data:`PARAMETERS`, or 'unit.parameter' (floor 1e-3 in the parameter's unit)."""
    if q in PARAMETERS:
        return PARAMETERS[q]
    if "." in q:
        unit, var = q.split(".", 1)
        return unit, var, 1e-3
    raise ScenarioError(f"params: {q!r} is not one of {', '.join(PARAMETERS)} nor 'unit.parameter'")


def _with_param(sc: Scenario, unit: str, var: str, value: float) -> Scenario:
    c = sc.components[unit]
    comps = dict(sc.components)
    comps[unit] = Component(c.name, c.fmu, c.every, {**c.parameters, var: value})
    return replace(sc, components=comps)


def _difference_step(value: float, eps: float, floor: float) -> float:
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
    if not params:
        raise ScenarioError("params: at least one parameter is needed")
    if len(set(params)) != len(params):
        raise ScenarioError(f"params: {list(params)!r} names a parameter twice")
    # a short name of PARAMETERS or "unit.parameter" (any Real parameter of any unit): each is
    # one tangent direction carried along every connection (units/TANGENTS.md)
    info = {q: _param_info(q) for q in params}
    refs = {q: f"{info[q][0]}.{info[q][1]}" for q in params}
    if len(set(refs.values())) != len(params):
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

    nominal: dict[str, float] = {}
    for q in params:
        unit, var, _ = info[q]
        comp = scenario.components[unit]
        defaults = _defaults(comp.fmu)
        if var not in defaults:
            raise ScenarioError(f"params: {q!r}: {comp.fmu} has no parameter {var!r}")
        nominal[q] = float(comp.parameters.get(var, defaults[var]))
    outs = scenario.outputs
    if outs.variables is not None:  # every run records the plant's states
        more = tuple(f"plant.{st}" for st in STATES if f"plant.{st}" not in outs.variables)
        scenario = replace(scenario, outputs=replace(outs, variables=tuple(outs.variables) + more))
    scenario = without_pixel_rounding(scenario)
    groups = [params[i:i + N_TAN] for i in range(0, len(params), N_TAN)]
    runs: list[tuple[dict[str, Any], Scenario]] = [
        ({"run": "analytic", **({"group": g} if len(groups) > 1 else {})},
         replace(scenario, tangents=tuple(refs[q] for q in group)))
        for g, group in enumerate(groups)]
    ref = _controller_reference(scenario)
    if ref is not None:  # a closed loop: its open-loop twin too, for the robustness figure
        twin = _with_param(scenario, "controller", "closed_loop", False)
        runs += [({"run": "analytic-open-loop", **({"group": g} if len(groups) > 1 else {})},
                  replace(twin, tangents=tuple(refs[q] for q in group)))
                 for g, group in enumerate(groups)]
    n_analytic = len(runs)
    steps: dict[float, dict[str, float]] = {}
    for e in eps:
        steps[e] = {}
        for q in params:
            unit, var, floor = info[q]
            d = _difference_step(nominal[q], e, floor)
            steps[e][q] = d
            for sign in (+1, -1):
                runs.append(({"run": "fd", "eps": e, "param": q, "sign": sign},
                             _with_param(scenario, unit, var, nominal[q] + sign * d)))
    results = run_many(runs, jobs=jobs, progress=progress, inprocess=inprocess, fmu_dir=fmu_dir,
                       workers=workers, scheduler=scheduler, timeout=timeout, engine=engine,
                       out=None if out is None else Path(out) / "runs", resume=resume)
    failures = [f"{r.point}: {r.error}" for r in results if r.outcome == "failed"]
    bases = results[:len(groups)]
    for b in bases:
        if b.outcome == "failed":
            raise RuntimeError(f"the analytic run failed: {b.error}")
    # runs that ended early or left their model (units/OUTCOMES.md): the rows resting on them are
    # flagged "not comparable" in the comparison table, never scored as if they were valid
    not_scorable: dict[str | None, list[str]] = {}
    for r in results:
        ok, why = r.scorable()
        if not ok and r.outcome != "failed":
            not_scorable.setdefault(r.point.get("param"), []).append(f"{r.point}: {why}")
    base = bases[0]
    t = base.columns["time"]
    k = len(params)
    analytic = np.stack([np.column_stack([b.columns[f"plant.tan{j}_{s}"] for s in STATES])
                         for b, group in zip(bases, groups) for j in range(len(group))], axis=-1)
    breaks = sorted({c for b in bases for c in b.tangent_breaks})
    fd: dict[float, np.ndarray] = {e: np.full((len(t), 6, k), np.nan) for e in eps}
    by_key = {(r.point.get("eps"), r.point.get("param"), r.point.get("sign")): r
              for r in results[n_analytic:] if r.outcome != "failed" and len(r.columns["time"]) >= len(t)}
    for e in eps:
        for j, q in enumerate(params):
            plus, minus = by_key.get((e, q, 1)), by_key.get((e, q, -1))
            if plus is None or minus is None:
                continue
            fd[e][:, :, j] = (_states(plus)[:len(t)] - _states(minus)[:len(t)]) / (2.0 * steps[e][q])

    from helixcosim.analysis import step_out as _step_out
    try:
        so = _step_out(base.columns)
    except ValueError as exc:
        so = {"step_out": None, "reason": str(exc)}
    comparison = []
    fine, coarse_eps = min(eps), max(eps)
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

    # ranking per state: the scaled sensitivity max_t |S λ| (state change per relative change)
    ranking = {}
    for i, s in enumerate(STATES):
        rows = [{"param": q, "scaled": float(np.max(np.abs(analytic[:, i, j])) * abs(nominal[q]))}
                for j, q in enumerate(params)]
        ranking[s] = sorted(rows, key=lambda r: -r["scaled"])
    path = None
    if ref is not None:
        opens = results[len(groups):n_analytic]
        for o in opens:
            if o.outcome == "failed":
                raise RuntimeError(f"the open-loop twin's analytic run failed: {o.error}")
            ok, why = o.scorable()
            if not ok:
                raise RuntimeError(f"the open-loop twin's analytic run cannot be scored: {why}")
        path = path_sensitivities(params, groups, refs, steps[fine], ref, bases, opens,
                                  {q: (by_key.get((fine, q, 1)), by_key.get((fine, q, -1)))
                                   for q in params})
    return SensitivityStudy(scenario, params, nominal, steps, t, _states(base), analytic, fd,
                            comparison, ranking, so, tol, failures, breaks, path)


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
    values = {**_defaults(comp.fmu), **comp.parameters}
    if "closed_loop" not in values or "ref_kind" not in values:
        return None
    from helixcosim.control.refpath import ref_from_params
    return ref_from_params(values)


def path_sensitivities(params, groups, refs, steps, ref, closed, opens, fd_runs) -> list[dict[str, Any]]:
    """Per parameter: the RMS and maximum cross-track errors' derivatives (issue 17) from the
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


def fig5_claim(study: SensitivityStudy) -> dict[str, Any]:
    """The paper's claim for Fig. 5: the six states are more sensitive to f than to p, except
    yaw (β) and pitch (γ).  Compares the scaled sensitivities max_t |S λ| of f and p per state."""
    if not {"f", "p"} <= set(study.params):
        return {"checked": False, "reason": "needs both f and p"}
    per_state = {}
    for s in STATES:
        sc = {r["param"]: r["scaled"] for r in study.ranking[s]}
        per_state[s] = {"f": sc["f"], "p": sc["p"], "f_dominates": sc["f"] > sc["p"]}
    expected = {s: s not in ("beta", "gamma") for s in STATES}
    agree = {s: per_state[s]["f_dominates"] == expected[s] for s in STATES}
    return {"checked": True, "per_state": per_state, "paper_says_f_dominates": expected,
            "agrees": agree, "all_agree": all(agree.values())}


def write_study(study: SensitivityStudy, out: Path, figure: bool = True) -> dict[str, Path]:
    """Write sensitivity.json, sensitivities.npz, report.md (and fig5.png) into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    claim = fig5_claim(study)
    doc = {"scenario": study.scenario.name, "params": list(study.params), "nominal": study.nominal,
           "units": {q: UNITS.get(q, "") for q in study.params}, "tangent_breaks": study.tangent_breaks,
           "difference_steps": {str(e): v for e, v in study.steps.items()},
           "tolerance": study.tolerance, "step_out": study.step_out,
           "comparison": study.comparison, "ranking": study.ranking, "fig5_claim": claim,
           "failures": study.failures,
           "verdict": _overall(study)}
    if study.path is not None:
        doc["path_metrics"] = study.path
    paths = {}
    paths["json"] = write_json(out / "sensitivity.json", doc)

    def npz(p: Path) -> None:
        with open(p, "wb") as fh:
            np.savez(fh, time=study.time, states=study.states, analytic=study.analytic,
                     normalised=study.normalised, params=np.array(study.params),
                     **{f"fd_eps{e:g}": v for e, v in study.fd.items()})
    paths["npz"] = write_atomic(out / "sensitivities.npz", npz)
    if figure:
        from helixcosim.paper.figures import fig5_sensitivities
        paths["figure"] = fig5_sensitivities(study.time, study.states, study.normalised,
                                             list(study.params), out / "fig5.png",
                                             title=f"{study.scenario.name}: states and normalised sensitivities")
    paths["report"] = write_atomic(out / "report.md", lambda p: p.write_text(_report_md(study, doc)))
    return paths


def _path_md(rows: list[dict[str, Any]]) -> list[str]:
    """The path metrics' sensitivities as a Markdown table (closed loop beside open loop)."""
    def g(v):
        return "" if v is None else f"{v:.3g}"
    c0, o0 = rows[0]["closed"], rows[0]["open"]
    out = ["## Path metrics", "",
           f"RMS cross-track error: closed loop {c0['rms_error_m'] * 1e3:.3f} mm, open-loop twin "
           f"(`controller.closed_loop = false`) {o0['rms_error_m'] * 1e3:.3f} mm; maximum "
           f"{c0['max_error_m'] * 1e3:.3f} mm and {o0['max_error_m'] * 1e3:.3f} mm. Derivatives in m per "
           "unit of the parameter, from the tangents; the closed loop's checked against central "
           "differences of the metric over the perturbed whole runs. The reduction |open| / |closed| "
           "of d(RMS)/dλ is how much the controller makes the path robust to the parameter.", "",
           "| param | d(RMS)/dλ closed | central diff. | rel. diff. | d(max)/dλ closed | central diff. | "
           "d(RMS)/dλ open | d(max)/dλ open | reduction |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        c, o = r["closed"], r["open"]
        out.append(f"| {r['param']} | {g(c['d_rms'])} | {g(c.get('d_rms_fd'))} | {g(c.get('rel_diff_rms'))} | "
                   f"{g(c['d_max'])} | {g(c.get('d_max_fd'))} | {g(o['d_rms'])} | {g(o['d_max'])} | "
                   f"{g(r['reduction'])} |")
    notes = [f"- {r['param']}: {r['note']}" for r in rows if r.get("note")]
    return out + [""] + (notes + [""] if notes else [])


def _overall(study: SensitivityStudy) -> str:
    verdicts = {r["verdict"] for r in study.comparison}
    if "failed" in verdicts or "fail" in verdicts:
        return "fail"
    if "not comparable" in verdicts:
        n = sum(r["verdict"] == "not comparable" for r in study.comparison)
        return (f"not comparable: {n} of {len(study.comparison)} rows rest on runs that ended early or "
                "left their model (see each row's reason)")
    if "not applicable" in verdicts:
        n = sum(r["verdict"] == "not applicable" for r in study.comparison)
        return (f"pass where judged; {n} of {len(study.comparison)} not applicable (the central "
                "differences do not resolve S to the tolerance)")
    return "pass"


def _report_md(study: SensitivityStudy, doc: dict) -> str:
    lines = [f"# Local sensitivities: {study.scenario.name}", "",
             "Parameters: " + ", ".join(f"{q} = {study.nominal[q]:g} {UNITS.get(q, '')}".rstrip()
                                        for q in study.params) + ".",
             f"Analytic S (the plant's state tangents, the sensitivity ODE) against central differences of whole "
             f"co-simulations at relative steps {', '.join(f'{e:g}' for e in study.steps)}; "
             f"tolerance {study.tolerance:g} on max_t |S_an − S_fd| / max_t |S_fd|.", "",
             f"**Verdict: {doc['verdict']}**", ""]
    lines += ["Each parameter is a tangent direction carried along every connection "
              "(units/TANGENTS.md), in open and closed loops alike; a tracker's pixel rounding "
              "(derivative 0) is off in every run of the check.", ""]
    if study.tangent_breaks:
        lines += ["The tangents are **not** carried across: " + ", ".join(study.tangent_breaks)
                  + " (units without tangent directions); a mismatch there is reported as not "
                    "applicable.", ""]
    if study.path is not None:
        lines += _path_md(study.path)
    so = study.step_out
    if so.get("step_out"):
        lines += ["The robot is past step-out in this run: it slips behind the field, and its "
                  "sensitivities grow with time. The comparison is still judged wherever the central "
                  "differences at the two steps resolve S to the tolerance.", ""]
    lines += ["| state | param | max rel diff | at t [s] | FD step agreement | FD error (bound) | verdict |",
              "|---|---|---|---|---|---|---|"]
    for r in study.comparison:
        rel = r.get("max_rel_diff")
        lines.append(f"| {r['state']} | {r['param']} | {'' if rel is None else f'{rel:.2e}'} | "
                     f"{r.get('at_time', float('nan')):.3f} | {r.get('fd_step_agreement', float('nan')):.1e} | "
                     f"{r.get('fd_error', float('nan')):.1e} | {r['verdict']} |")
    reasons = sorted({r["reason"] for r in study.comparison if r["verdict"] in ("not applicable", "not comparable")})
    if reasons:
        lines += ["", "Not applicable: " + "; ".join(reasons) + "."]
    lines += ["", "## Ranking per state (scaled sensitivity max_t |S λ|, state units)", ""]
    for s, rows in study.ranking.items():
        lines.append(f"- {s}: " + " > ".join(f"{r['param']} ({r['scaled']:.3g})" for r in rows))
    claim = doc["fig5_claim"]
    if claim.get("checked"):
        lines += ["", "## The paper's claim (Fig. 5): more sensitive to f than to p, except yaw β and pitch γ", ""]
        for s, v in claim["per_state"].items():
            lines.append(f"- {s}: f {v['f']:.3g} vs p {v['p']:.3g} → f dominates: {v['f_dominates']} "
                         f"(paper: {claim['paper_says_f_dominates'][s]}; "
                         f"{'agrees' if claim['agrees'][s] else 'differs'})")
    if study.failures:
        lines += ["", "## Failed runs", ""] + [f"- {f}" for f in study.failures]
    return "\n".join(lines) + "\n"
