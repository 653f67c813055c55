"""The outputs of a local sensitivity study (:func:`helixcosim.studies.sensitivity.local_sensitivity`):
``sensitivity.json``, ``sensitivities.npz``, ``report.md`` (the comparison table, the ranking per
state, the paper's Fig. 5 claim checked, the path metrics of a closed loop) and ``fig5.png``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from helixcosim.cosim.fileio import write_atomic, write_json
from helixcosim.studies.sensitivity import STATES, UNITS, SensitivityStudy

__all__ = ["fig5_claim", "overall_verdict", "write_study"]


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
           "verdict": overall_verdict(study)}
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


def overall_verdict(study: SensitivityStudy) -> str:
    """The study's verdict: "fail", "not comparable: ...", "pass where judged; ..." or "pass"."""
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
