"""The reproduction's report: the rows of :mod:`helixcosim.paper.quantities` rendered as report.md
and written with the rest of the document as report.json.

:func:`_markdown` renders ``report.md`` (the table, the explanations, the scenarios as run, the
open-loop check, the parallel grid, the figures, errors and notes); :func:`write_report` writes both
files atomically (:func:`helixcosim.cosim.fileio.write_atomic`); :func:`fig3_panel_metrics` gives
the Fig. 3 panels' titles from the table's own quantities.
"""
from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from helixcosim.cosim.fileio import jsonable, write_atomic
from helixcosim.paper.measure import phase_value
from helixcosim.paper.quantities import format_mm, format_mm_s, format_value

__all__ = ["fig3_panel_metrics", "write_report"]


def fig3_panel_metrics(quantities: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    """The Fig. 3 spectra titles: the report table's own quantities for each frequency."""
    by = {q["key"]: q for q in quantities}

    def val(key: str) -> str:
        q = by.get(key) or {}
        return "n/a" if q.get("ours") is None else format_value(q["ours"], q["show"])

    out = {"f = 3 Hz": f"mean ω_r/ω_h {val('fig3.sync_3hz_eta1')} in eta1, {val('fig3.sync_3hz_eta2')} in eta2 "
                       "(paper: 1, 1)"}
    for f in (5, 7, 10):
        key = f"fig3.spectra_{f}hz"
        if key in by:
            out[f"f = {f} Hz"] = f"S_r below S_h by {val(key)} (paper: {format_value(by[key]['paper'], '%')})"
    return out


# ---------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------
def _verdict_cell(q: Mapping[str, Any]) -> str:
    v, why = q.get("verdict", ""), q.get("verdict_reason") or ""
    if v == "agrees" and q.get("tolerance"):
        return f"agrees (within {q['tolerance']:.0%})"
    return f"{v}: {why}" if why and v in ("differs", "not comparable") else v


def _markdown(doc: dict[str, Any]) -> str:
    lines = ["# Reproduction of Venezian & Khalil: paper vs ours", ""]
    if doc["quick"]:
        lines += ["**QUICK RUN** (`quick=True`): every run is shortened and the Fig. 4 grid is shrunk; the "
                  "numbers below test the machinery, they are not the reproduction. Run "
                  "`helixcosim reproduce` without `--quick` for the real comparison.", ""]
    lines += [f"Generated {doc['created']} in {doc['wall_time_s']:.1f} s wall time "
              f"({doc['jobs']} worker processes for the sweeps). Units: the table prints mm, mm/s, %, Hz "
              "and rad/s; report.json holds the same numbers in SI.", "",
              "| figure | key | quantity | paper | ours | ours/paper | verdict |",
              "|---|---|---|---|---|---|---|"]
    for q in doc["quantities"]:
        lines.append(f"| {q['figure']} | `{q['key']}` | {q['quantity']} | {format_value(q['paper'], q['show'])} | "
                     f"{format_value(q['ours'], q['show'])} | "
                     f"{'n/a' if q['ratio'] is None else format(q['ratio'], '.2f')} | "
                     f"{_verdict_cell(q)} |")
    lines += ["", "## Why ours differs, quantity by quantity", ""]
    for q in doc["quantities"]:
        lines += [f"- **`{q['key']}`** ({q['figure']}, paper: {q['source']}). {q['explanation']}"]
    lines += ["", "## Scenarios", ""]
    for name, s in doc["scenarios"].items():
        lines += [f"### {name}", "", f"- actuation: {s['actuation']}",
                  f"- runs: {s['runs']} ({s['complete']} complete), {s['stop']:g} s simulated each, "
                  f"{s['wall_time_s']:.1f} s wall"]
        if s.get("changed"):
            lines.append(f"- changed for this report: {s['changed']}")
        for e in s.get("errors", []):
            lines.append(f"- run error: {e}")
        lines += ["", s["description"].strip(), ""]
    ol = doc.get("openloop_check") or {}
    if ol:
        lines += ["## Open-loop check (Figs. 7, 8)", "",
                  "The experiments moved the magnet open-loop; fig7 and fig8 use ideal radial control. Each "
                  "was rerun with open-loop radial travel (actuator mode 1) at the robot's mean oil speed "
                  "under ideal radial control:", "",
                  "| run | travel | gel speed | spin/field in gel | magnet ahead at end | field start -> end "
                  "| box dy x dz | rise at crossing |", "|---|---|---|---|---|---|---|---|"]
        outcomes = [f"- {name} open-loop: {m['outcome']}." for name, m in ol.items() if m.get("outcome")]
        for name, m in ol.items():
            ri, bx = m.get("rise") or {}, m.get("box") or {}
            so = (m.get("step_out") or {}).get("medium2") or {}
            fs, fe = ri.get("field_start"), ri.get("field_end")
            lines.append(
                f"| {name} open-loop | {format_mm_s(m.get('travel_speed'))} | "
                f"{format_mm_s(phase_value(m.get('speed'), 'medium2', 'speed_x'))} | "
                f"{'n/a' if so.get('ratio') is None else format(so['ratio'], '.2f')} | "
                f"{format_mm(ri.get('magnet_ahead_end'))} | "
                f"{'n/a' if fs is None or fe is None else f'{fs * 1e3:.1f} -> {fe * 1e3:.1f} mT'} | "
                f"{format_mm(bx.get('dy_box'))} x {format_mm(bx.get('dz_box'))} | {format_mm(ri.get('rise'))} |")
        lines += [""] + outcomes + ([""] if outcomes else []) + [
            "Open-loop travel at a constant speed keeps the robot in the oil but not in the gel, where the "
            "robot slows fivefold: the magnet runs on (the field fades), or, with the head leading and pulled "
            "towards the magnet, the robot climbs to it; ideal radial control is the reproducible stand-in for "
            "the experimenters' hand-adjusted magnet speed.", ""]
    f4 = doc.get("fig4_parallel") or {}
    lines += ["## Fig. 4 grid in parallel", "",
              f"{f4.get('n_runs')} runs with jobs = {f4.get('jobs')}: worker processes "
              f"{f4.get('worker_pids')}, {f4.get('wall_time_s', 0):.1f} s wall for "
              f"{f4.get('sum_run_wall_time_s', 0):.1f} s of run time.", ""]
    if doc.get("figures"):
        lines += ["## Figures", ""]
        lines += [f"- {k}: ![{k}]({v})" for k, v in doc["figures"].items()]
        lines.append("")
    if doc.get("errors"):
        lines += ["## Errors", ""] + [f"- {e}" for e in doc["errors"]] + [""]
    if doc.get("measurement_notes"):
        lines += ["## Measurements that could not be taken", ""] + \
            [f"- {e}" for e in doc["measurement_notes"]] + [""]
    lines += ["## Not covered", "",
              "- Fig. 5 (sensitivity functions, f vs p) is not part of this comparison.", ""]
    return "\n".join(lines)


def write_report(out: Path, doc: dict[str, Any], t_wall: float) -> dict[str, Any]:
    """Write ``report.json`` and ``report.md`` of ``doc`` into ``out``, atomically.

    ``doc`` is made JSON-safe (:func:`helixcosim.cosim.fileio.jsonable`, large arrays dropped) and its
    ``wall_time_s`` set to the time since ``t_wall`` (:func:`time.perf_counter`); returns that
    document (the content of ``report.json``)."""
    doc = jsonable(doc, max_array=16)
    doc["wall_time_s"] = time.perf_counter() - t_wall
    text = json.dumps(doc, indent=2, allow_nan=False)
    write_atomic(out / "report.json", lambda p: p.write_text(text))
    md = _markdown(doc)
    write_atomic(out / "report.md", lambda p: p.write_text(md))
    return doc
