"""How much a controller reduces the path error's sensitivity to each parameter:
the RMS cross-track error's derivative d(RMS)/dλ from the closed loop's tangents, beside the
open-loop twin's, and their ratio (the robustness figure).

The metrics' derivatives are :mod:`helixcosim.control.pathtangents`'.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence


from helixcosim.cosim.fmufiles import ensure_built
from helixcosim.cosim.master import run_scenario
from helixcosim.control.pathtangents import max_error_tangent, rms_error_tangent
from helixcosim.cosim.scenario import ScenarioError

__all__ = ["robustness", "robustness_markdown", "main_robustness"]


def robustness(spec: str = "line", params: Sequence[str] = ("plant.eta_gel", "plant.E_gel",
                                                             "actuator.moment", "controller.bias_yaw"),
               controller: str | None = None, stop: float | None = None, fmu_dir=None) -> dict[str, Any]:
    """Run ``spec`` closed loop and open loop with the tangents of ``params`` (at most 4) and
    return, per parameter, its value, d(RMS)/dλ in each loop, the normalised sensitivities
    (λ/RMS) d(RMS)/dλ and the ratio |open| / |closed| (how much the controller reduces it)."""
    from helixcosim.control.closedloop import closed_and_open_scenarios, reference_of
    from helixcosim.studies.sensitivity import start_values, without_pixel_rounding

    scenarios, data = closed_and_open_scenarios(spec, controller, stop)
    for k, q in enumerate(params):  # named before any FMU is built or loaded
        unit, _, var = q.partition(".")
        comp = scenarios["closed"].components.get(unit)
        if comp is None:
            raise ScenarioError(f"tangents[{k}]: {q!r}: the scenario has no unit {unit!r}")
        if not comp.fmu.endswith(".fmu") and var not in start_values(comp.fmu):
            raise ScenarioError(f"tangents[{k}]: {q!r}: {comp.fmu.rsplit(':', 1)[-1]} has no Real "
                                f"parameter {var!r}")
    ref = reference_of(data)
    out: dict[str, Any] = {"scenario": str(spec), "params": list(params), "reference": ref, "loops": {}}
    ensure_built(scenarios.values(), fmu_dir)
    for label, sc in scenarios.items():
        sc = dataclasses.replace(without_pixel_rounding(sc), tangents=tuple(params))
        res = run_scenario(sc, fmu_dir=fmu_dir)
        res.require_scorable(f"the {label}-loop run")  # ended early or left its model: not scored
        rows = {}
        for k, q in enumerate(params):
            unit, var = q.split(".", 1)
            comp = sc.components[unit]
            lam = float(comp.parameters.get(var, start_values(comp.fmu)[var]))
            rms, drms = rms_error_tangent(res.columns, ref, k, q)
            mx, dmx = max_error_tangent(res.columns, ref, k, q)
            rows[q] = {"value": lam, "rms_error_m": rms, "d_rms_d_param": drms,
                       "normalised": drms * lam / rms if rms > 0 and lam != 0 else None,
                       "max_error_m": mx, "d_max_d_param": dmx}
        out["loops"][label] = {"rows": rows, "tangent_breaks": res.tangent_breaks,
                               "controller": sc.components["controller"].fmu}
    table = []
    for q in params:
        c, o = out["loops"]["closed"]["rows"][q], out["loops"]["open"]["rows"][q]
        ratio = abs(o["d_rms_d_param"]) / abs(c["d_rms_d_param"]) if c["d_rms_d_param"] else None
        table.append({"param": q, "value": c["value"], "closed_d_rms": c["d_rms_d_param"],
                      "open_d_rms": o["d_rms_d_param"], "closed_normalised": c["normalised"],
                      "open_normalised": o["normalised"], "reduction": ratio,
                      "closed_d_max": c["d_max_d_param"], "open_d_max": o["d_max_d_param"]})
    out["table"] = table
    out["rms_error_m"] = {label: next(iter(v["rows"].values()))["rms_error_m"]
                          for label, v in out["loops"].items()}
    return out


def robustness_markdown(doc: Mapping[str, Any]) -> str:
    """The table of :func:`robustness` in Markdown."""
    rms = doc["rms_error_m"]
    lines = [f"RMS cross-track error: closed {rms['closed'] * 1e3:.3f} mm, open {rms['open'] * 1e3:.3f} mm.", "",
             "d/dλ in m per unit of the parameter.", "",
             "| parameter | value | d(RMS)/dλ closed | d(RMS)/dλ open | (λ/RMS) dRMS/dλ closed | open | "
             "open / closed | d(max)/dλ closed | d(max)/dλ open |",
             "|---|---|---|---|---|---|---|---|---|"]

    def g(v):
        return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.3g}"
    for r in doc["table"]:
        lines.append(f"| {r['param']} | {r['value']:g} | {g(r['closed_d_rms'])} | {g(r['open_d_rms'])} | "
                     f"{g(r['closed_normalised'])} | {g(r['open_normalised'])} | {g(r['reduction'])} | "
                     f"{g(r['closed_d_max'])} | {g(r['open_d_max'])} |")
    return "\n".join(lines) + "\n"


def main_robustness(args) -> int:
    """``closed-loop --robustness LIST``: the table of :func:`robustness`
    into ``out/robustness.json`` and ``robustness.md`` (through the FMUs)."""
    import sys
    from pathlib import Path

    from helixcosim.cosim.fileio import check_output_folder, write_atomic, write_json
    prog = "helixcosim closed-loop"
    out = Path(args.out) if args.out else Path("results") / "closed-loop" / Path(args.scenario).stem
    check_output_folder(out)  # before the runs (a usage error: exit 2, nothing written)
    params = [q.strip() for q in args.robustness.split(",") if q.strip()]
    bad = [q for q in params if "." not in q]
    if bad or not 1 <= len(params) <= 4:
        print(f"{prog}: error: --robustness {args.robustness!r}: give 1 to 4 'unit.parameter' names",
              file=sys.stderr)
        return 2
    try:
        doc = robustness(args.scenario, params, controller=args.controller, stop=args.stop)
    except RuntimeError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "robustness.json", doc)
    text = robustness_markdown(doc)
    write_atomic(out / "robustness.md", lambda p: p.write_text(text))
    if not args.quiet:
        print(text + f"wrote {out / 'robustness.md'}")
    return 0
