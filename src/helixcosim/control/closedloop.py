"""The closed-loop study: run a path-following scenario closed loop and open loop side by side.

``helixcosim closed-loop [SCENARIO] [--controller pid|lqr|mpc|module:attr] [--out DIR] [--stop T]
[--inprocess] [--quiet]`` writes into ``DIR`` (default ``results/closed-loop/NAME``):
``metrics.json`` (closed and open loop, see :func:`helixcosim.control.controllers.path_metrics`; SI units
named in its ``units`` table, figures rounded to 4 significant digits, and a ``summary`` in mm),
``closed/`` and ``open/`` (``RunResult.write``), and ``path.png`` (the robot's path over the
reference and the oil/gel interface), ``error.png`` (the distance to the path over time),
``commands.png`` (the field axis the plan produces against the path's tangent, the magnet's
velocity commands).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from helixcosim.control.controllers import ControllerError, import_controller, path_metrics
from helixcosim.cosim.fmufiles import ensure_built
from helixcosim.cosim.fileio import write_atomic
from helixcosim.cosim.master import RunResult, run_scenario
from helixcosim.cosim.scenario import Scenario, ScenarioError, parse_scenario, raw_scenario

__all__ = ["controller_fmu", "closed_and_open", "closed_and_open_scenarios", "controller_name", "main_closed_loop",
           "metrics_document", "plot_study", "summary_text", "compare_loops", "reference_of", "interface_of"]

_BUILTIN = {"pid": "python:helixcosim.control.controllers:PidUnit", "lqr": "python:helixcosim.control.controllers:LqrUnit",
            "mpc": "python:helixcosim.control.controllers:MpcUnit"}
#: the unit that runs a user's ``--controller module:attr`` (named by its parameter ``controller``)
_USER_UNIT = "python:helixcosim.control.controllers:UserUnit"


def controller_fmu(controller: str | None) -> str | None:
    """The component ``fmu`` string for ``pid``, ``lqr``, ``mpc`` or ``module:attr`` (None: keep
    the scenario's).  ``module:attr`` is run by ``UserUnit``, whose parameter ``controller``
    :func:`closed_and_open_scenarios` sets to it."""
    if controller is None:
        return None
    if controller in _BUILTIN:
        return _BUILTIN[controller]
    if ":" not in controller:
        raise ScenarioError(f"--controller: {controller!r} must be {', '.join(_BUILTIN)} or module:attr")
    return _USER_UNIT


def reference_of(data: dict) -> dict[str, Any]:
    """The reference path of a raw scenario (``raw_scenario``): its controller's path parameters
    (:func:`helixcosim.control.refpath.ref_from_params`), what the path metrics are taken against."""
    from helixcosim.control.refpath import ref_from_params
    return ref_from_params(data["components"]["controller"].get("parameters", {}))


def interface_of(data: dict) -> float | None:
    """The plant's oil/gel interface x [m] in a raw scenario when its medium 2 is the gel
    (``medium2_model = 1``), else None."""
    pp = data["components"].get("plant", {}).get("parameters", {})
    if int(pp.get("medium2_model", 0)) != 1:
        return None
    return float(pp.get("interface_x", 0.048))


def closed_and_open(spec: str = "line", controller: str | None = None, stop: float | None = None,
                    inprocess: bool = True, overrides: dict[str, Any] | None = None,
                    progress=None) -> tuple[RunResult, RunResult, dict[str, Any]]:
    """Run a scenario closed loop and open loop (``controller.closed_loop = false``).

    Parameters
    ----------
    spec : str
        Built-in scenario name or TOML path; it must have a component ``controller``.
    controller : str, optional
        ``pid``, ``lqr`` or ``module:attr``.
    stop : float, optional
        Override of the experiment's stop time [s].
    overrides : dict, optional
        ``{"unit.parameter": value}`` applied to both runs.
    progress : callable(label) -> callable(done, total), optional
        A progress display per run (e.g. :class:`helixcosim.studies.engine.Progress`).

    Returns
    -------
    closed, open : RunResult
    metrics : dict
        ``{"closed": ..., "open": ..., "rms_ratio": open/closed}``.
    """
    scenarios, data = closed_and_open_scenarios(spec, controller, stop, overrides)
    ensure_built(scenarios.values(), inprocess=inprocess)  # before the runs (announced on stderr)
    runs = {label: run_scenario(sc, inprocess=inprocess,
                                progress=None if progress is None else progress(sc.name))
            for label, sc in scenarios.items()}
    ref = reference_of(data)
    xi = interface_of(data)
    metrics: dict[str, Any] = {"scenario": str(spec), "controller": controller or data["components"]["controller"]["fmu"],
                               "reference": ref, "interface_x": xi}
    metrics.update(compare_loops(runs, ref, xi))
    pc = data["components"]["controller"].get("parameters", {})
    metrics["plan_bias"] = {"yaw": float(pc.get("bias_yaw", 0.0)), "pitch": float(pc.get("bias_pitch", 0.0))}
    metrics["controller_name"] = controller_name(metrics["controller"], pc.get("controller"))
    metrics["stop"] = float(data["experiment"]["stop"])
    metrics["tracker_seed"] = data["components"].get("tracker", {}).get("parameters", {}).get("seed")
    metrics["paper_open_loop_wobble_box_m"] = [0.0221, 0.0072]
    return runs["closed"], runs["open"], metrics


def _ratios(closed: dict, open_: dict, xi: float | None) -> dict[str, Any]:
    c, o = closed.get("rms_error"), open_.get("rms_error")
    out = {"rms_ratio": (o / c) if c and o else None}
    if xi is not None:
        cg, og = closed.get("rms_error_gel"), open_.get("rms_error_gel")
        out["rms_ratio_gel"] = (og / cg) if cg and og else None
    return out


def compare_loops(runs: dict[str, RunResult], ref: dict[str, Any], xi: float | None = None) -> dict[str, Any]:
    """The path metrics of the ``closed`` and ``open`` runs and their open/closed ratios, scored
    only where both runs are physics (units/OUTCOMES.md).

    Each loop's metrics cover its physics rows (:meth:`RunResult.physics_mask`) and carry its
    ``complete``, ``error`` and outcome fields.  When both runs are scorable the ratios compare
    the whole runs (``comparable`` True).  When one terminated or left its model, the ratios
    compare both runs up to the earlier event, ``rms_ratio_until`` [s], flagged in
    ``ratio_note`` ("up to t = ... s only: ..."); when a run failed or has fewer than two physics
    rows before that time, the ratios are None and ``ratio_note`` says "not comparable: <reason>"."""
    out: dict[str, Any] = {}
    why, failed = [], False
    masks = {}
    for label, r in runs.items():
        ok, reason = r.scorable()
        if not ok:
            why.append(reason.replace("the run", f"the {label}-loop run", 1))
            failed = failed or r.outcome == "failed"
        masks[label] = r.physics_mask() if r.columns else np.zeros(0, bool)
        cols = {k: v[masks[label]] for k, v in r.columns.items()}
        out[label] = path_metrics(cols, ref, interface_x=xi) if int(masks[label].sum()) >= 1 else {}
        out[label].update(complete=r.complete, error=r.error, **r.outcome_fields())
    if not why:
        out.update(_ratios(out["closed"], out["open"], xi), comparable=True, rms_ratio_until=None, ratio_note=None)
        return out
    none = {"rms_ratio": None, **({"rms_ratio_gel": None} if xi is not None else {})}
    reason = "; ".join(why)
    ends = [float(runs[k].columns["time"][m][-1]) for k, m in masks.items() if m.any()]
    if failed or len(ends) < len(runs):
        out.update(none, comparable=False, rms_ratio_until=None, ratio_note=f"not comparable: {reason}")
        return out
    t_cut = min(ends)
    cut = {}
    for label, r in runs.items():
        sel = masks[label] & (r.columns["time"] <= t_cut + 1e-12)
        if sel.sum() < 2:
            out.update(none, comparable=False, rms_ratio_until=None,
                       ratio_note=f"not comparable: fewer than two samples before t = {t_cut:.6g} s ({reason})")
            return out
        cut[label] = path_metrics({k: v[sel] for k, v in r.columns.items()}, ref, interface_x=xi)
    out.update(_ratios(cut["closed"], cut["open"], xi), comparable=False, rms_ratio_until=t_cut,
               ratio_note=f"up to t = {t_cut:.6g} s only: {reason}", until_event=cut)
    return out


def closed_and_open_scenarios(spec: str = "line", controller: str | None = None, stop: float | None = None,
                              overrides: dict[str, Any] | None = None) -> tuple[dict[str, Scenario], dict]:
    """The closed-loop scenario and its open-loop twin (``controller.closed_loop = false``) of
    :func:`closed_and_open`, and the raw scenario they were parsed from."""
    data = json.loads(json.dumps(raw_scenario(spec)))
    if "controller" not in data.get("components", {}):
        raise ScenarioError(f"components: scenario {spec!r} has no component 'controller' (a "
                            "closed-loop scenario extends line or curve, or declares one)")
    fmu = controller_fmu(controller)
    if fmu:
        data["components"]["controller"]["fmu"] = fmu
    if fmu == _USER_UNIT:  # the user's system travels in the scenario (to every worker), imported here
        try:                # (a usage error); the unit calls a factory at initialize (a failed run)
            import_controller(controller)
        except ControllerError as exc:
            raise ScenarioError(f"--controller: {exc}") from None
        data["components"]["controller"].setdefault("parameters", {})["controller"] = controller
    if stop is not None:
        data["experiment"]["stop"] = float(stop)
    for k, v in (overrides or {}).items():
        unit, par = k.split(".", 1)
        data["components"][unit].setdefault("parameters", {})[par] = v
    scenarios = {}
    for label, closed in (("closed", True), ("open", False)):
        d = json.loads(json.dumps(data))
        d["components"]["controller"].setdefault("parameters", {})["closed_loop"] = closed
        d["name"] = f"{d.get('name', Path(spec).stem)}-{label}"
        scenarios[label] = parse_scenario(d, str(spec))
    return scenarios, data


def controller_name(fmu: str, user: str | None = None) -> str:
    """A reader's name for a controller: ``LqrUnit``, ``PidUnit``, or for the ``UserUnit`` its
    parameter ``controller`` (``user``, the user's ``module:attr``; "UserUnit" when not given)."""
    if fmu in _BUILTIN:
        fmu = _BUILTIN[fmu]
    if fmu.endswith(":UserUnit"):
        return user or "UserUnit"
    return fmu.rsplit(":", 1)[-1]


#: units of the metrics (``metrics.json``'s ``units`` table)
UNITS = {"rms_error": "m", "max_error": "m", "rms_error_y": "m", "rms_error_z": "m", "final_error": "m",
         "band": "m", "wobble_box": "m", "distance_x": "m", "progress": "m", "interface_x": "m",
         "rms_error_oil": "m", "rms_error_gel": "m", "rms_error_y_gel": "m", "max_error_gel": "m",
         "time_in_gel": "s", "settling_time": "s", "rms_yaw": "rad", "max_yaw": "rad", "rms_pitch": "rad",
         "max_pitch": "rad", "rms_vel": "m/s", "max_vel": "m/s", "saturations": "1", "saturation_fraction": "1",
         "rms_ratio": "1", "rms_ratio_gel": "1", "stop": "s", "plan_bias": "rad", "rms_ratio_until": "s",
         "outcome_time": "s"}


def _round(v: Any, digits: int = 4) -> Any:
    """``v`` with every float rounded to ``digits`` significant digits (containers recursively)."""
    if isinstance(v, float) and np.isfinite(v) and v != 0.0:
        return float(f"{v:.{digits}g}")
    if isinstance(v, dict):
        return {k: _round(x, digits) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_round(x, digits) for x in v]
    return v


def metrics_document(metrics: dict[str, Any]) -> dict[str, Any]:
    """What ``metrics.json`` holds: ``metrics`` rounded (4 significant digits, SI units), their
    ``units``, and a ``summary`` in mm / s a reader can compare at a glance."""
    doc = _round(dict(metrics))
    doc["units"] = UNITS

    def mm(m, k):
        v = m.get(k)
        return None if v is None else round(v * 1e3, 3)
    summary = {}
    for k in ("closed", "open"):
        m = metrics.get(k) or {}
        summary[k] = {"rms_error_mm": mm(m, "rms_error"), "max_error_mm": mm(m, "max_error"),
                      "rms_cross_track_mm": mm(m, "rms_error_y"), "rms_depth_mm": mm(m, "rms_error_z"),
                      "settling_time_s": None if m.get("settling_time") is None else round(m["settling_time"], 1)}
        if metrics.get("interface_x") is not None:
            summary[k].update(rms_error_oil_mm=mm(m, "rms_error_oil"), rms_error_gel_mm=mm(m, "rms_error_gel"))
    for k in ("rms_ratio", "rms_ratio_gel"):
        if metrics.get(k) is not None:
            summary[k] = round(metrics[k], 2)
    summary["comparable"] = metrics.get("comparable", True)
    if metrics.get("ratio_note"):
        summary["ratio_note"] = metrics["ratio_note"]
    doc["summary"] = summary
    return doc


def summary_text(metrics: dict[str, Any], out: Path | None = None) -> str:
    """The printed summary: per loop the RMS and maximum distance to the path [mm] (cross-track,
    depth, in the gel), the settling time [s], and the open/closed ratios."""
    seed = metrics.get("tracker_seed")
    lines = [f"{metrics.get('scenario')}: {metrics.get('controller_name')}, {metrics.get('stop', 0):g} s"
             + (f", tracker seed {seed}" if seed is not None else "")]
    for k in ("closed", "open"):
        m = metrics.get(k) or {}
        if not m.get("rms_error"):
            lines.append(f"  {k:6s} loop: failed, no metrics")
            continue
        st = m.get("settling_time")
        gel = (f"; in the gel {m['rms_error_gel'] * 1e3:.2f} mm RMS (oil {m['rms_error_oil'] * 1e3:.2f} mm)"
               if m.get("rms_error_gel") is not None and m.get("rms_error_oil") is not None else "")
        lines.append(f"  {k:6s} loop: RMS {m['rms_error'] * 1e3:.2f} mm (cross-track {m['rms_error_y'] * 1e3:.2f} mm, "
                     f"depth {m['rms_error_z'] * 1e3:.2f} mm), max {m['max_error'] * 1e3:.2f} mm, settling "
                     + (f"{st:.1f} s" if isinstance(st, (int, float)) else "not reached") + gel)
    for k in ("closed", "open"):
        m = metrics.get(k) or {}
        if m.get("outcome") not in (None, "completed") or m.get("valid") is False:
            lines.append(f"  {k:6s} loop: {_outcome_line(m)}")
    ratio = metrics.get("rms_ratio")
    note = metrics.get("ratio_note")
    if note and ratio is None:
        text = f"  open/closed RMS ratio: {note}"
    else:
        text = "  open/closed RMS ratio: " + (f"{ratio:.1f}x" if ratio else "not defined")
        if metrics.get("rms_ratio_gel"):
            text += f" (in the gel {metrics['rms_ratio_gel']:.1f}x)"
        if note:
            text += f", {note}"
    lines.append(text + (f"; wrote {out}" if out is not None else ""))
    return "\n".join(lines)


def _outcome_line(m: dict[str, Any]) -> str:
    """One loop's outcome for the printed summary: how it ended and whether it stayed valid."""
    parts = []
    t = m.get("outcome_time")
    at = f" at t = {t:.6g} s" if isinstance(t, (int, float)) else ""
    if m.get("outcome") == "terminated":
        parts.append(f"terminated{at} ({m.get('outcome_unit')}: {m.get('outcome_reason')})")
    elif m.get("outcome") == "failed":
        parts.append(f"failed{at}")
    inv = m.get("invalid")
    if inv:
        parts.append(f"invalid from t = {inv['time']:.6g} s ({inv['unit']}: {inv['reason']})")
    return "; ".join(parts)


def plot_study(closed: RunResult, open_: RunResult, ref: dict[str, Any], out: Path,
               metrics: dict[str, Any] | None = None) -> list[Path]:
    """Write ``path.png`` (the robot's path from above and its depth, over the reference path and
    the oil/gel interface, titled with the scenario, the controller and the RMS figures),
    ``error.png`` (distance to the path's nearest point over time) and ``commands.png`` (the
    field axis the plan produces, bias included, against the path's tangent at the robot's
    nearest point, in both loops; the magnet velocity commands)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from helixcosim.control.pathmetrics import path_errors
    from helixcosim.control.refpath import path_from_ref
    metrics = metrics or {}
    out = Path(out)
    paths = []
    runs = ((closed, "closed loop", "C0"), (open_, "open loop", "C1"))
    path = path_from_ref(ref)  # built once for every figure
    err = {name: path_errors(r.columns["plant.x"], r.columns["plant.y"], r.columns["plant.z"], path)
           for r, name, _ in runs}
    title = _plot_title(metrics)
    for fname, draw in (("path.png", lambda: _path_figure(runs, path, err, metrics, title)),
                        ("error.png", lambda: _error_figure(runs, err, metrics, title)),
                        ("commands.png", lambda: _commands_figure(runs, err, metrics))):
        fig = draw()
        FigureCanvasAgg(fig)
        paths.append(write_atomic(out / fname, lambda p, fig=fig: fig.savefig(p, format="png", dpi=120)))
    return paths


def _plot_title(metrics: dict[str, Any]) -> str:
    """The figures' title: the scenario, the controller, both loops' RMS distance [mm] and their ratio."""
    name = metrics.get("controller_name", "controller")
    ratio = metrics.get("rms_ratio")
    return (f"{metrics.get('scenario', '')}: {name}, RMS distance to the path "
            f"{(metrics.get('closed') or {}).get('rms_error', float('nan')) * 1e3:.2f} mm closed, "
            f"{(metrics.get('open') or {}).get('rms_error', float('nan')) * 1e3:.2f} mm open"
            + (f" ({ratio:.1f}x" + (f" up to t = {metrics['rms_ratio_until']:.4g} s" if metrics.get("rms_ratio_until")
                                    else "") + ")" if ratio else "")
            + (" [not comparable]" if metrics.get("ratio_note", "") and not ratio else ""))


def _path_figure(runs, path, err, metrics: dict[str, Any], title: str):
    """``path.png``: the robot's path from above over the reference, and its depth over progress."""
    from matplotlib.figure import Figure
    from helixcosim.control.refpath import path_points
    (closed, _, _), (open_, _, _) = runs
    xi = metrics.get("interface_x")
    name = metrics.get("controller_name", "controller")
    fig = Figure(figsize=(8, 8))
    fig.suptitle(title, fontsize=10)
    ax = fig.add_subplot(2, 1, 1)
    xs = np.concatenate([closed.columns["plant.x"], open_.columns["plant.x"]])
    ys = np.concatenate([closed.columns["plant.y"], open_.columns["plant.y"]])
    for r, lab, col in runs:
        ax.plot(r.columns["plant.x"] * 1e3, r.columns["plant.y"] * 1e3, color=col, label=f"{lab} ({name})"
                if lab == "closed loop" else lab)
    pts = path_points(path, (float(xs.min()), float(xs.max())))
    ax.plot(pts[:, 0] * 1e3, pts[:, 1] * 1e3, "k--", label="reference path")
    pad = 0.1 * max(np.ptp(xs), np.ptp(ys), 1e-3)
    ax.set_xlim((xs.min() - pad) * 1e3, (xs.max() + pad) * 1e3)
    ax.set_ylim((ys.min() - pad) * 1e3, (ys.max() + pad) * 1e3)
    if xi is not None:
        ax.axvline(xi * 1e3, color="tab:brown", ls=":", label=f"oil | gel interface (x = {xi * 1e3:g} mm)")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title("from above", fontsize=9)
    ax.legend(fontsize=8)
    ax = fig.add_subplot(2, 1, 2)
    for r, lab, col in runs:
        ax.plot(err[lab]["s"] * 1e3, r.columns["plant.z"] * 1e3, color=col, label=lab)
    zr = path.z_ref
    ax.axhline(zr * 1e3, color="k", ls="--", label="reference depth")
    if xi is not None and np.any(closed.columns["plant.x"] >= xi):
        i = int(np.argmax(closed.columns["plant.x"] >= xi))
        ax.axvline(err["closed loop"]["s"][i] * 1e3, color="tab:brown", ls=":",
                   label="closed loop enters the gel")
    ax.set_xlabel("progress along the path [mm]")
    ax.set_ylabel("z [mm]")
    ax.legend(fontsize=8)
    return fig


def _error_figure(runs, err, metrics: dict[str, Any], title: str):
    """``error.png``: both loops' distance to the path over time, and when each enters the gel."""
    from matplotlib.figure import Figure
    xi = metrics.get("interface_x")
    fig = Figure(figsize=(8, 4))
    ax = fig.add_subplot(1, 1, 1)
    for r, lab, col in runs:
        ax.plot(r.columns["time"], err[lab]["distance"] * 1e3, color=col, label=lab)
    if xi is not None:
        for r, lab, col in runs:
            x = r.columns["plant.x"]
            if np.any(x >= xi):
                ax.axvline(r.columns["time"][np.argmax(x >= xi)], color=col, ls=":", lw=0.8,
                           label=f"{lab} enters the gel")
    ax.axhline(1.0, color="k", ls=":", label="1 mm band")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance to the path [mm]")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    return fig


def _commands_figure(runs, err, metrics: dict[str, Any]):
    """``commands.png``: the field axis produced against the path's tangent, the magnet's velocity commands."""
    from matplotlib.figure import Figure
    from helixcosim.control.refpath import wrap_angle
    (closed, _, _), (open_, _, _) = runs
    name = metrics.get("controller_name", "controller")
    bias = metrics.get("plan_bias") or {"yaw": 0.0, "pitch": 0.0}
    fig = Figure(figsize=(8, 7))
    fig.suptitle(f"{metrics.get('scenario', '')}: commands ({name} closed loop; open loop = the plan)", fontsize=10)
    ax = fig.add_subplot(2, 1, 1)
    for r, lab, col in runs:
        t = r.columns["time"]
        dyaw = wrap_angle(r.columns["controller.u_yaw"] + bias["yaw"] - err[lab]["heading"])
        ax.plot(t, np.degrees(dyaw), color=col, label=f"{lab}: field-axis yaw - path tangent")
        ax.plot(t, np.degrees(r.columns["controller.u_pitch"] + bias["pitch"]), color=col, ls="--",
                label=f"{lab}: field-axis elevation")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_ylabel("field-axis error [deg]")
    ax.set_title("the field axis produced (plan bias included) against the path at the robot's nearest point",
                 fontsize=8)
    ax.legend(fontsize=7)
    ax = fig.add_subplot(2, 1, 2)
    for c in "xyz":
        ax.plot(closed.columns["time"], closed.columns[f"controller.vel_cmd_{c}"] * 1e3, label=f"v_{c} (closed)")
    ax.plot(open_.columns["time"], np.hypot(open_.columns["controller.vel_cmd_x"],
                                            open_.columns["controller.vel_cmd_y"]) * 1e3, "k:",
            label="|v_xy| (open: v_ff along the plan)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("magnet velocity command [mm/s]")
    ax.legend(fontsize=7)
    return fig


def main_closed_loop(args: argparse.Namespace) -> int:
    """Run the study for parsed ``args``: 0 on success, 1 if a run failed (its error on
    stderr), 2 for a usage or scenario error (nothing written)."""
    import sys
    prog = "helixcosim closed-loop"
    from helixcosim.cosim.fileio import check_output_folder
    out = Path(args.out) if args.out else Path("results") / "closed-loop" / Path(args.scenario).stem
    check_output_folder(out)  # before the runs (a usage error: exit 2, nothing written)
    from helixcosim.studies.engine import Progress
    closed, open_, metrics = closed_and_open(args.scenario, args.controller, args.stop,
                                             inprocess=not getattr(args, "cosim", False),
                                             progress=lambda label: Progress(label, args.quiet))
    out.mkdir(parents=True, exist_ok=True)
    closed.write(out / "closed")
    open_.write(out / "open")
    doc = metrics_document(metrics)
    write_atomic(out / "metrics.json",
                 lambda p: p.write_text(json.dumps(doc, indent=2, default=float)))
    if closed.columns and open_.columns:
        plot_study(closed, open_, metrics["reference"], out, metrics)
    failed = [(k, r) for k, r in (("closed", closed), ("open", open_)) if r.outcome == "failed"]
    for k, r in failed:
        first = str(r.error).strip().splitlines()[0] if r.error else "no reason given"
        print(f"{prog}: the {k}-loop run failed: {first} (rows until then kept in {out / k}; the "
              "full error in its summary.json)", file=sys.stderr)
    for k, r in (("closed", closed), ("open", open_)):
        ok, why = r.scorable()
        if not ok and r.outcome != "failed":  # ended early or left its model: said, not an error
            print(f"{prog}: {why.replace('the run', f'the {k}-loop run', 1)}", file=sys.stderr)
    if not args.quiet:
        print(summary_text(metrics, out))
    return 0 if not failed else 1

