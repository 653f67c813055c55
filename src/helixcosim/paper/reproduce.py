"""Reproduce the headline numbers of Venezian & Khalil and compare them with the paper's.

:func:`reproduce` runs the built-in scenarios ``fig2``, ``fig3``, ``fig4`` (the 60-run grid, in
``jobs`` worker processes through :func:`helixcosim.studies.study.run_sweep`), ``fig7`` and ``fig8``;
computes our value of every quantity in :data:`helixcosim.paper.paperdata.PAPER` (the paper's numbers,
read from its text and figures) with :mod:`helixcosim.analysis`; and writes into ``out``:

- ``report.md``  — one table paper vs ours (with ours/paper) and, per quantity, a sentence on
  where and why they differ;
- ``report.json`` — the same (SI units), plus the per-run detail, run errors, wall times and the
  worker processes of the grid; every number finite or None;
- ``fig2.png``, ``fig3.png``, ``fig4.png``, ``fig7.png``, ``fig8.png`` (:mod:`helixcosim.paper.figures`);
- ``runs/<scenario>/...`` — each run's ``results.csv``, ``results.npz`` and ``summary.json``.

Every file is written atomically (:func:`helixcosim.cosim.fileio.write_atomic`; the figures and the
runs' files have their own atomic writers).  ``quick=True`` shortens every run and shrinks the grid
(for the tests); the report then says so, and quantities a quick run cannot reach are None with the
reason.

Where the built-in scenario is changed for the comparison, the report says so: ``fig2`` (20 s as
built in) is run to :data:`FIG2_MIN_STOP` seconds, because at 5 Hz our robot is past step-out in
10 Pa s and needs about 20 s to cross the interface completely.

The work is split by what it is: the paper's numbers are data in :mod:`helixcosim.paper.paperdata`,
the measurements on the runs in :mod:`helixcosim.paper.measure`, the report's rows and verdicts
in :mod:`helixcosim.paper.quantities` and their rendering in :mod:`helixcosim.paper.report`; this
module is the driver (the scenarios as run, the runs, the figures).
"""
from __future__ import annotations

import dataclasses

import multiprocessing as mp
import os
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from helixcosim.studies import study
from helixcosim.studies.engine import Engine
from helixcosim.cosim.fmufiles import fmu_file
from helixcosim.cosim.master import RunResult, run_scenario
from helixcosim.cosim.scenario import Scenario, load_scenario
from helixcosim.paper.measure import (TRACKED_POSITIONS, measure_exp, measure_fig2, measure_fig3, measure_fig4,
                                      measure_step_out, openloop_variant, phase_value, scenario_param,
                                      scenario_variant)
from helixcosim.paper.quantities import quantity_rows
from helixcosim.paper.report import fig3_panel_metrics, write_report

__all__ = ["reproduce", "FIG2_MIN_STOP", "SCENARIOS"]

#: The built-in scenarios this module runs, in order.
SCENARIOS = ("fig2", "fig3", "fig4", "fig7", "fig8")
#: fig2 is run at least this long [s] so that the robot is wholly in eta2 for about 10 s.
FIG2_MIN_STOP = 30.0
_ACTUATION = {0: "direct commands (actuator mode 0)",
              1: "open-loop radial travel (actuator mode 1: the magnet moves along +x at a set speed)",
              2: "ideal radial control (actuator mode 2: the magnet keeps a constant offset p above the robot)",
              3: "ideal axial control (actuator mode 3)"}


def _actuation(sc: Scenario) -> str:
    mode = scenario_param(sc, "actuator", "mode", 2)
    return _ACTUATION.get(int(mode), f"actuator mode {mode}")


class _PidProbe:
    """A sweep progress callback that also records the live worker processes of the pool."""

    def __init__(self, inner: Callable[[int, int], None] | None):
        self.inner, self.pids = inner, set()

    def __call__(self, k: int, n: int) -> None:
        self.pids.update(p.pid for p in mp.active_children() if p.pid is not None)
        if self.inner is not None:
            self.inner(k, n)


def reproduce(out: Path, jobs: int | None = None, quick: bool = False,
              progress: Callable[[str], Callable[[int, int], None]] | None = None,
              fmu_dir: Path | None = None, *, workers: int | None = None,
              scheduler: str | None = None, timeout: float | None = None) -> dict[str, Any]:
    """Run fig2, fig3, fig4, fig7 and fig8 and write the comparison with the paper into ``out``.

    Parameters
    ----------
    out : Path
        Folder for ``report.md``, ``report.json``, the PNG figures and ``runs/``.
    jobs, workers : int, optional
        Local worker processes of the study engine for the sweeps (fig3 and the fig4 grid, via
        :func:`helixcosim.studies.study.run_sweep`); the same option (default: the usable CPUs).
    scheduler : str, optional
        Run the sweeps on this Dask cluster instead.
    timeout : float, optional
        Per-run wall-clock limit of the sweeps' runs [s].
    quick : bool
        Shorten every run and shrink the Fig. 4 grid to 2 x 2 x 2 (for tests); the report says so.
    progress : callable(label) -> callable(k, n), optional
        Makes one progress callback per stage (e.g. ``lambda s: helixcosim.studies.engine.Progress(s)``); a stage that
        is one run reports its steps, a sweep its finished runs.
    fmu_dir : Path, optional
        Where the built-in FMUs are found or built (default :func:`helixcosim.cosim.build.default_fmu_dir`).

    Returns
    -------
    dict
        The content of ``report.json``.
    """
    t_wall = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = out / "runs"
    if jobs is not None and workers is not None and jobs != workers:
        raise ValueError(f"jobs = {jobs!r} and workers = {workers!r} are the same option")
    engine = Engine(workers=workers if workers is not None else jobs, scheduler=scheduler)
    jobs = engine.workers

    def prog(label: str):
        return progress(label) if progress is not None else None

    scen, changed = _scenarios_as_run(quick, fmu_dir)
    kw = {"fmu_dir": fmu_dir}
    runs = _run_all(scen, changed, engine, prog, runs_dir, timeout, kw)
    errors = runs.errors
    merr: list[str] = []
    ctx, openloop = _measurements(scen, runs, quick, prog, runs_dir, kw, merr)
    quantities = quantity_rows(ctx, quick)
    merr.extend(ctx.get("notes", []))
    figs = _figures(out, runs.results, ctx, quantities, errors)
    doc = {"title": "Reproduction of Venezian & Khalil: paper vs ours", "quick": bool(quick),
           "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
           "wall_time_s": time.perf_counter() - t_wall, "jobs": jobs,
           "quantities": quantities, "scenarios": runs.info, "fig4_parallel": runs.fig4_parallel,
           "fig4_grid": ctx["fig4"]["grid"],
           "fig3": {f"{f:g}": v for f, v in ctx["fig3"].items()},
           "openloop_check": openloop, "figures": figs, "errors": errors,
           "measurement_notes": merr,
           "notes": ["Fig. 5 (sensitivity functions) is not part of this comparison."]}
    return write_report(out, doc, t_wall)


def _scenarios_as_run(quick: bool, fmu_dir: Path | None) -> tuple[dict[str, Scenario], dict[str, str]]:
    """The built-in scenarios as this comparison runs them, and what was changed in each (the
    FMUs resolved, and if need be built, once, here, before any worker process looks for them)."""
    scen = {n: load_scenario(n) for n in SCENARIOS}
    for sc in scen.values():
        for c in sc.components.values():
            fmu_file(c.fmu, fmu_dir)

    changed: dict[str, str] = {}
    if quick:
        scen["fig2"] = scenario_variant(scen["fig2"], stop=4.0)
        scen["fig3"] = scenario_variant(scen["fig3"], stop=3.0)
        scen["fig4"] = scenario_variant(scen["fig4"], stop=1.5, sweep={"actuator.f": [5.0, 10.0],
                                                                       "actuator.p": [0.075, 0.085],
                                                                       "plant.eta2": [6.5, 12.0]})
        scen["fig7"] = scenario_variant(scen["fig7"], stop=6.0)
        scen["fig8"] = scenario_variant(scen["fig8"], stop=6.0)
        for n in SCENARIOS:
            changed[n] = f"quick run: shortened to {scen[n].experiment.stop:g} s" + \
                (", grid 2 x 2 x 2" if n == "fig4" else "")
    elif scen["fig2"].experiment.stop < FIG2_MIN_STOP:
        changed["fig2"] = (f"run to {FIG2_MIN_STOP:g} s instead of {scen['fig2'].experiment.stop:g} s, so "
                           "that the robot (past step-out in 10 Pa s) crosses the interface completely and "
                           "swims about 10 s wholly in eta2")
        scen["fig2"] = scenario_variant(scen["fig2"], stop=FIG2_MIN_STOP)
    return scen, changed


@dataclasses.dataclass
class _Runs:
    """What the runs of :func:`_run_all` gave: each scenario's results, its entry of the report's
    ``scenarios`` section, the runs that are not scorable (per scenario), the run errors and the
    Fig. 4 grid's parallel run."""

    results: dict[str, list[RunResult]]
    info: dict[str, dict[str, Any]]
    unscorable: dict[str, list[str]]
    errors: list[str]
    fig4_parallel: dict[str, Any]


def _run_all(scen: dict[str, Scenario], changed: dict[str, str], engine: Engine, prog: Callable,
             runs_dir: Path, timeout: float | None, kw: dict[str, Any]) -> _Runs:
    """Run every scenario (a sweep through the engine, which is closed afterwards) and write its
    runs under ``runs_dir``."""
    info: dict[str, dict[str, Any]] = {}
    results: dict[str, list[RunResult]] = {}
    unscorable: dict[str, list[str]] = {}  # per scenario: its runs a row must not rest on silently
    errors: list[str] = []

    def record(name: str, res: list[RunResult], wall: float) -> None:
        results[name] = res
        errs = [f"{name} {study.point_label(r.point)}: {r.error}" for r in res if r.outcome == "failed"]
        errors.extend(errs)
        for r in res:
            ok, why = r.scorable()
            if not ok:
                unscorable.setdefault(name, []).append(f"{name} {study.point_label(r.point)}: {why}")
        sc = scen[name]
        info[name] = {"description": sc.description, "source": sc.source, "actuation": _actuation(sc),
                      "stop": sc.experiment.stop, "runs": len(res),
                      "complete": sum(r.complete for r in res), "errors": errs,
                      "not_scorable": unscorable.get(name, []),
                      "wall_time_s": wall, "changed": changed.get(name)}

    jobs = engine.workers
    try:
        for name in SCENARIOS:
            sc = scen[name]
            t0 = time.perf_counter()
            if sc.sweep:
                probe = _PidProbe(prog(f"{name} runs"))
                res = study.run_sweep(sc, jobs=jobs, progress=probe, engine=engine, timeout=timeout, **kw)
                study.write_sweep(res, runs_dir / name)
                if name == "fig4":
                    info["_fig4"] = {"jobs": jobs, "n_runs": len(res), "worker_pids": sorted(probe.pids),
                                     "parent_pid": os.getpid(),
                                     "sum_run_wall_time_s": float(sum(r.wall_time for r in res))}
            else:
                res = [run_scenario(sc, progress=prog(name), **kw)]
                res[0].write(runs_dir / name)
            record(name, res, time.perf_counter() - t0)
    finally:
        engine.close()
    fig4_par = info.pop("_fig4")
    fig4_par["wall_time_s"] = info["fig4"]["wall_time_s"]
    return _Runs(results, info, unscorable, errors, fig4_par)


def _measurements(scen: dict[str, Scenario], runs: _Runs, quick: bool, prog: Callable, runs_dir: Path,
                  kw: dict[str, Any], merr: list[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The measurements on the runs (the context of :func:`helixcosim.paper.quantities.quantity_rows`),
    the step-out bisections and the open-loop checks of Figs. 7 and 8 (run here); returns the
    context and the open-loop checks' measurements.  Measurements that cannot be taken are noted
    in ``merr``."""
    results, errors = runs.results, runs.errors
    ctx: dict[str, Any] = {"fig2_stop": scen["fig2"].experiment.stop}
    ctx["fig2"] = measure_fig2(results["fig2"][0], merr) if results["fig2"][0].columns else {}
    ctx["fig3"] = measure_fig3(results["fig3"], merr)
    eta1 = float(scenario_param(scen["fig3"], "plant", "eta1", 5.0))
    eta2 = float(scenario_param(scen["fig3"], "plant", "eta2", 9.0))
    t0 = time.perf_counter()
    ctx["step_out"] = {"eta1": measure_step_out(scen["fig3"], eta1, quick, merr, kw["fmu_dir"]),
                       "eta2": measure_step_out(scen["fig3"], eta2, quick, merr, kw["fmu_dir"]),
                       "eta1_Pa_s": eta1, "eta2_Pa_s": eta2, "wall_time_s": time.perf_counter() - t0}
    ctx["fig4"] = measure_fig4(results["fig4"], float(scenario_param(scen["fig4"], "plant", "eta1", 5.0)), merr)
    openloop: dict[str, Any] = {}
    for name in ("fig7", "fig8"):
        r = results[name][0]
        ctx[name] = measure_exp(r, merr, name) if r.columns else {}
        # the check the scenario descriptions report: does open-loop travel keep the robot?
        travel = phase_value(ctx[name].get("speed"), "medium1", "speed_x")
        variant = openloop_variant(scen[name], travel or 0.0)
        if variant is None:
            continue
        ctx[name]["openloop"] = openloop[name] = _openloop_check(variant, travel, prog, runs_dir, kw,
                                                                 errors, merr)
    ctx["errors"] = errors
    ctx["unscorable"] = runs.unscorable
    return ctx, openloop


def _openloop_check(variant: Scenario, travel: float | None, prog: Callable, runs_dir: Path,
                    kw: dict[str, Any], errors: list[str], merr: list[str]) -> dict[str, Any]:
    """Run the open-loop variant of Fig. 7 or 8 and measure it (on its physics rows only)."""
    t0 = time.perf_counter()
    ro = run_scenario(variant, progress=prog(variant.name), **kw)
    ro.write(runs_dir / variant.name)
    # the check's own outcome, not a failure of the reproduction: without control the magnet
    # can pull the robot onto itself (the plant ends the run: outcome "terminated"; an older
    # plant refused the step, naming the distance)
    captured = ro.outcome == "terminated" or (
        ro.outcome == "failed" and ro.error is not None and "is at the robot's head" in ro.error
        and "fmi2DoStep" in ro.error)
    if ro.outcome == "failed" and not captured:
        errors.append(f"{variant.name}: {ro.error}")
    # measured on the physics rows only: none after the run left its model
    mask = ro.physics_mask() if ro.columns else None
    phys = ro if mask is None or mask.all() else dataclasses.replace(
        ro, columns={k: v[mask] for k, v in ro.columns.items()})
    mo = measure_exp(phys, merr, variant.name) if mask is not None and mask.sum() > 1 else {}
    t_end = float(ro.columns["time"][-1]) if ro.columns.get("time") is not None and len(ro.columns["time"]) else None
    ok, why = ro.scorable()
    said = []
    if captured and t_end is not None:
        said.append(f"the magnet pulled the robot onto itself at t = {t_end:.1f} s (the run stops there)")
    if not ro.valid:
        inv = ro.invalid
        said.append(f"it left its model at t = {inv['time']:.2f} s ({inv['unit']}: {inv['reason']}); the "
                    "numbers above cover the run up to then")
    mo.update(travel_speed=travel, complete=ro.complete, error=ro.error, valid=ro.valid,
              run=ro.outcome_fields(), not_scorable=None if ok or captured else why,
              outcome="; ".join(said) or None, wall_time_s=time.perf_counter() - t0)
    return mo


def _figures(out: Path, results: dict[str, list[RunResult]], ctx: dict[str, Any],
             quantities: list[dict[str, Any]], errors: list[str]) -> dict[str, str]:
    """Draw the figures into ``out``: {name: file name} of those drawn; a figure that fails is an
    entry of ``errors``, never the report's loss."""
    figs: dict[str, str] = {}

    def figure(name: str, draw: Callable[[Path], Path]) -> None:
        try:
            draw(out / f"{name}.png")
            figs[name] = f"{name}.png"
        except Exception as exc:  # noqa: BLE001 - a figure must never lose the report
            errors.append(f"{name} figure: {type(exc).__name__}: {exc}")

    from helixcosim.paper import figures as fg
    r2 = results["fig2"][0]
    figure("fig2", lambda p: fg.fig2_trajectory(
        r2.columns, p, interface_x=scenario_param(r2.scenario, "plant", "interface_x"),
        title="Fig. 2: 5 Hz, 5 -> 10 Pa s, ideal radial control"))
    figure("fig3", lambda p: fg.fig3_rates(
        {f"f = {r.point.get('actuator.f', 0):g} Hz": r.columns for r in results["fig3"] if r.columns}, p,
        title="Fig. 3: 5 -> 9 Pa s, ideal radial control, p = 7.5 cm",
        panel_metrics=fig3_panel_metrics(quantities)))
    figure("fig4", lambda p: fg.fig4_rmse_grid(ctx["fig4"]["grid"], p))
    for name, f in (("fig7", 2), ("fig8", 3)):
        r = results[name][0]
        figure(name, lambda p, r=r, f=f: fg.fig78_experiment(
            r.columns, p, interface_x=scenario_param(r.scenario, "plant", "interface_x"),
            prefix="tracker" if "tracker.est_x" in r.columns else "plant",
            pos_names=TRACKED_POSITIONS if "tracker.est_x" in r.columns else ("x", "y", "z"),
            medium_prefix="plant",
            title=f"Fig. {name[-1]}: oil -> gel at {f} Hz ({_actuation(r.scenario).split(' (')[0]})"))
    return figs
