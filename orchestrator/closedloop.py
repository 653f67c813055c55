"""The closed-loop study: run a path-following scenario closed loop and open loop side by side.

``helixcosim closed-loop [SCENARIO] [--controller pid|lqr|module:attr] [--out DIR] [--stop T]
[--inprocess] [--quiet]`` writes into ``DIR`` (default ``results/closed-loop/NAME``):
``metrics.json`` (closed and open loop, see :func:`helixcosim.control.path_metrics`),
``closed/`` and ``open/`` (``RunResult.write``), and ``path.png``, ``error.png``,
``commands.png``.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from .control import ENV_CONTROLLER, path_metrics
from .master import RunResult, run_scenario, write_atomic
from .scenario import Scenario, ScenarioError, parse_scenario, raw_scenario

__all__ = ["controller_fmu", "closed_and_open", "main_closed_loop", "plot_study"]

_BUILTIN = {"pid": "python:helixcosim.control:PidUnit", "lqr": "python:helixcosim.control:LqrUnit"}


def controller_fmu(controller: str | None) -> str | None:
    """The component ``fmu`` string for ``pid``, ``lqr`` or ``module:attr`` (None: keep the
    scenario's).  ``module:attr`` sets :data:`~helixcosim.control.ENV_CONTROLLER`."""
    if controller is None:
        return None
    if controller in _BUILTIN:
        return _BUILTIN[controller]
    if ":" not in controller:
        raise ScenarioError(f"--controller: {controller!r} must be pid, lqr or module:attr")
    os.environ[ENV_CONTROLLER] = controller
    return "python:helixcosim.control:UserUnit"


def _raw(spec: str) -> dict:
    """The scenario as written, ``extends`` merged in (a closed-loop file may extend ``line``)."""
    return raw_scenario(spec)


def _ref_of(data: dict) -> dict[str, Any]:
    pc = data["components"]["controller"].get("parameters", {})
    ref = {"kind": int(pc.get("ref_kind", 0)), "y0": float(pc.get("y_ref", 0.0)),
           "z_ref": float(pc.get("z_ref", 0.0))}
    for k in ("amplitude", "wavelength", "x_start", "radius", "sweep"):
        if k in pc:
            ref[k] = float(pc[k])
    if "waypoints" in pc:
        ref["waypoints"] = str(pc["waypoints"])
    return ref


def _interface_of(data: dict) -> float | None:
    """The plant's oil/gel interface x [m] when its medium 2 is the gel (``medium2_model = 1``)."""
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
        A progress display per run (e.g. :class:`helixcosim.engine.Progress`).

    Returns
    -------
    closed, open : RunResult
    metrics : dict
        ``{"closed": ..., "open": ..., "rms_ratio": open/closed}``.
    """
    scenarios, data = closed_and_open_scenarios(spec, controller, stop, overrides)
    runs = {label: run_scenario(sc, inprocess=inprocess,
                                progress=None if progress is None else progress(sc.name))
            for label, sc in scenarios.items()}
    ref = _ref_of(data)
    xi = _interface_of(data)
    metrics: dict[str, Any] = {"scenario": str(spec), "controller": controller or data["components"]["controller"]["fmu"],
                               "reference": ref, "interface_x": xi}
    for label, r in runs.items():
        metrics[label] = path_metrics(r.columns, ref, interface_x=xi) if r.columns else {}
        metrics[label]["complete"] = r.complete
        metrics[label]["error"] = r.error
    c, o = metrics["closed"].get("rms_error"), metrics["open"].get("rms_error")
    metrics["rms_ratio"] = (o / c) if c and o else None
    if xi is not None:
        cg, og = metrics["closed"].get("rms_error_gel"), metrics["open"].get("rms_error_gel")
        metrics["rms_ratio_gel"] = (og / cg) if cg and og else None
    metrics["paper_open_loop_wobble_box_m"] = [0.0221, 0.0072]
    return runs["closed"], runs["open"], metrics


def closed_and_open_scenarios(spec: str = "line", controller: str | None = None, stop: float | None = None,
                              overrides: dict[str, Any] | None = None) -> tuple[dict[str, Scenario], dict]:
    """The closed-loop scenario and its open-loop twin (``controller.closed_loop = false``) of
    :func:`closed_and_open`, and the raw scenario they were parsed from."""
    data = json.loads(json.dumps(_raw(spec)))
    if "controller" not in data.get("components", {}):
        raise ScenarioError(f"components: scenario {spec!r} has no component 'controller' (a "
                            "closed-loop scenario extends line or curve, or declares one)")
    fmu = controller_fmu(controller)
    if fmu:
        data["components"]["controller"]["fmu"] = fmu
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


def plot_study(closed: RunResult, open_: RunResult, ref: dict[str, Any], out: Path) -> list[Path]:
    """Write ``path.png`` (y and z against x with the reference), ``error.png`` (cross-track
    distance over time) and ``commands.png`` (yaw/pitch and magnet velocity commands)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from .control import reference
    out = Path(out)
    paths = []

    def save(fig, name):
        FigureCanvasAgg(fig)
        paths.append(write_atomic(out / name, lambda p: fig.savefig(p, format="png", dpi=120)))

    fig = Figure(figsize=(8, 6))
    for i, (c, lab) in enumerate((("y", "y [mm]"), ("z", "z [mm]"))):
        ax = fig.add_subplot(2, 1, i + 1)
        for r, name in ((closed, "closed loop"), (open_, "open loop")):
            ax.plot(r.columns["plant.x"] * 1e3, r.columns[f"plant.{c}"] * 1e3, label=name)
        x = closed.columns["plant.x"]
        yr, zr, _ = reference(x, **ref)
        ax.plot(x * 1e3, (yr if c == "y" else zr) * 1e3, "k--", label="reference")
        ax.set_ylabel(lab)
        ax.legend(fontsize=8)
    ax.set_xlabel("x [mm]")
    save(fig, "path.png")

    fig = Figure(figsize=(8, 4))
    ax = fig.add_subplot(1, 1, 1)
    for r, name in ((closed, "closed loop"), (open_, "open loop")):
        yr, zr, head = reference(r.columns["plant.x"], **ref)
        d = np.hypot((r.columns["plant.y"] - yr) * np.cos(head), r.columns["plant.z"] - zr)
        ax.plot(r.columns["time"], d * 1e3, label=name)
    ax.axhline(1.0, color="k", ls=":", label="1 mm band")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("cross-track distance [mm]")
    ax.legend(fontsize=8)
    save(fig, "error.png")

    fig = Figure(figsize=(8, 6))
    ax = fig.add_subplot(2, 1, 1)
    for r, name in ((closed, "closed"), (open_, "open")):
        ax.plot(r.columns["time"], r.columns["controller.u_yaw"], label=f"yaw ({name})")
        ax.plot(r.columns["time"], r.columns["controller.u_pitch"], label=f"pitch ({name})")
    ax.set_ylabel("field-axis angle [rad]")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(2, 1, 2)
    for c in "xyz":
        ax.plot(closed.columns["time"], closed.columns[f"controller.vel_cmd_{c}"] * 1e3, label=f"v_{c} (closed)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("magnet velocity command [mm/s]")
    ax.legend(fontsize=8)
    save(fig, "commands.png")
    return paths


def main_closed_loop(args: argparse.Namespace) -> int:
    """Run the study for parsed ``args``: 0 on success, 1 if a run failed (its error on
    stderr), 2 for a usage or scenario error (nothing written)."""
    import sys
    prog = "helixcosim closed-loop"
    from .fileio import check_output_folder
    out = Path(args.out) if args.out else Path("results") / "closed-loop" / Path(args.scenario).stem
    check_output_folder(out)  # before the runs (a usage error: exit 2, nothing written)
    try:
        from .engine import Progress
        closed, open_, metrics = closed_and_open(args.scenario, args.controller, args.stop,
                                                 inprocess=not getattr(args, "cosim", False),
                                                 progress=lambda label: Progress(label, args.quiet))
    except ScenarioError as exc:
        print(f"{prog}: scenario error: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    closed.write(out / "closed")
    open_.write(out / "open")
    write_atomic(out / "metrics.json",
                 lambda p: p.write_text(json.dumps(metrics, indent=2, default=float)))
    if closed.columns and open_.columns:
        plot_study(closed, open_, metrics["reference"], out)
    failed = [(k, r) for k, r in (("closed", closed), ("open", open_)) if not r.complete]
    for k, r in failed:
        first = str(r.error).strip().splitlines()[0] if r.error else "no reason given"
        print(f"{prog}: the {k}-loop run failed: {first} (rows until then kept in {out / k}; the "
              "full error in its summary.json)", file=sys.stderr)
    if not args.quiet:
        for k in ("closed", "open"):
            m = metrics[k]
            if not m.get("rms_error") and not metrics[k].get("complete"):
                print(f"{k:6s}: failed, no metrics")
                continue
            st = m.get("settling_time")
            print(f"{k:6s}: RMS {m.get('rms_error', float('nan')) * 1e3:.2f} mm, max "
                  f"{m.get('max_error', float('nan')) * 1e3:.2f} mm, settling "
                  + (f"{st:.1f} s" if isinstance(st, (int, float)) else "not reached"))
        ratio = metrics["rms_ratio"]
        print("open/closed RMS ratio: " + (f"{ratio:.1f}" if ratio else "not defined") + f"; wrote {out}")
    return 0 if not failed else 1

