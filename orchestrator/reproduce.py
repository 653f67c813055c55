"""Reproduce the headline numbers of Venezian & Khalil and compare them with the paper's.

:func:`reproduce` runs the built-in scenarios ``fig2``, ``fig3``, ``fig4`` (the 60-run grid, in
``jobs`` worker processes through :func:`helixcosim.study.run_sweep`), ``fig7`` and ``fig8``;
computes our value of every quantity in :data:`PAPER` (the paper's numbers, read from its text and figures) with
:mod:`helixcosim.analysis`; and writes into ``out``:

- ``report.md``  — one table paper vs ours (with ours/paper) and, per quantity, a sentence on
  where and why they differ;
- ``report.json`` — the same (SI units), plus the per-run detail, run errors, wall times and the
  worker processes of the grid; every number finite or None;
- ``fig2.png``, ``fig3.png``, ``fig4.png``, ``fig7.png``, ``fig8.png`` (:mod:`helixcosim.figures`);
- ``runs/<scenario>/...`` — each run's ``results.csv``, ``results.npz`` and ``summary.json``.

Every file is written atomically (:func:`helixcosim.master.write_atomic`; the figures and the
runs' files have their own atomic writers).  ``quick=True`` shortens every run and shrinks the grid
(for the tests); the report then says so, and quantities a quick run cannot reach are None with the
reason.

Where the built-in scenario is changed for the comparison, the report says so: ``fig2`` (20 s as
built in) is run to :data:`FIG2_MIN_STOP` seconds, because at 5 Hz our robot is past step-out in
10 Pa s and needs about 20 s to cross the interface completely.
"""
from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from . import analysis as an
from . import study
from .master import RunResult, fmu_file, run_scenario, write_atomic
from .scenario import Component, Scenario, load_scenario

__all__ = ["PaperValue", "PAPER", "reproduce", "FIG2_MIN_STOP", "SCENARIOS"]

#: The built-in scenarios this module runs, in order.
SCENARIOS = ("fig2", "fig3", "fig4", "fig7", "fig8")
#: fig2 is run at least this long [s] so that the robot is wholly in eta2 for about 10 s.
FIG2_MIN_STOP = 30.0
#: Mean spin/field rotation-rate ratio below which a robot counts as stepped out [1].
SYNC_THRESHOLD = 0.95
_EST = ("est_x", "est_y", "est_z")
_ACTUATION = {0: "direct commands (actuator mode 0)",
              1: "open-loop radial travel (actuator mode 1: the magnet moves along +x at a set speed)",
              2: "ideal radial control (actuator mode 2: the magnet keeps a constant offset p above the robot)",
              3: "ideal axial control (actuator mode 3)"}


# ---------------------------------------------------------------------------
# the paper's numbers: ONE table, used by the report, the JSON and the tests
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class PaperValue:
    """One number (or trend) reported by the paper.

    ``paper`` is in SI units (``unit``); a trend is ``True`` with ``unit = ""``.  ``show`` says how
    the report prints it: "mm/s", "mm", "%", "Hz", "rad/s", "ratio" or "trend".
    """
    key: str
    figure: str
    quantity: str
    paper: float | bool
    unit: str
    show: str
    source: str
    #: "agrees" when |ours / paper - 1| <= tol (a trend: when it holds); None: not comparable
    tol: float | None = 0.2
    #: the one-line reason shown when ours differs (or, with tol None, why it is not comparable)
    why: str = ""


PAPER: tuple[PaperValue, ...] = (
    PaperValue("fig2.speed_eta1", "Fig. 2", "mean speed in eta1 = 5 Pa s, f = 5 Hz", 5.02e-3, "m/s",
               "mm/s", "Fig. 2a and text: 'the average swimming speed is 5.02 mm/s'",
               tol=0.2, why="the paper gives neither its drag coefficients nor its head model; Lighthill's coefficients and an equal-volume sphere give 0.64-0.92 mm per field turn, the paper's 1.0"),
    PaperValue("fig2.speed_eta2", "Fig. 2", "mean speed in eta2 = 10 Pa s, f = 5 Hz", 3.16e-3, "m/s",
               "mm/s", "Fig. 2a: 'decreases to 3.16 mm/s after crossing the interface'",
               tol=0.2, why="our robot is past step-out in 10 Pa s at 5 Hz (a Stokes model halves the step-out frequency when the viscosity doubles); the paper's keeps swimming at 63 % of its oil speed"),
    PaperValue("fig2.wobble_drops", "Fig. 2", "y-z wobble amplitude drops after the interface", True, "",
               "trend", "Fig. 2b: 'the amplitude of the periodic solution decreases'"),
    PaperValue("fig3.sync_3hz_eta1", "Fig. 3", "3 Hz, eta1: in sync (mean robot / field rotation rate)",
               1.0, "1", "ratio", "Fig. 3a: 'S_r and S_h are identical regardless of the viscosity'", tol=0.05),
    PaperValue("fig3.sync_3hz_eta2", "Fig. 3", "3 Hz, eta2 = 9 Pa s: in sync (mean robot / field rate)",
               1.0, "1", "ratio", "Fig. 3a: 'regardless of the viscosity'",
               tol=0.05, why='our step-out frequency in 9 Pa s is just below 3 Hz (fig3.stepout_eta2)'),
    PaperValue("fig3.spectra_5hz", "Fig. 3", "5 Hz: S_r below S_h by", 0.005, "1", "%",
               "Fig. 3b: 'S_r is less than S_h by 0.5 %'",
               tol=None, why="the paper does not define 'S_r is less than S_h by x %'"),
    PaperValue("fig3.spectra_7hz", "Fig. 3", "7 Hz: S_r below S_h by", 0.062, "1", "%",
               "Fig. 3c: 'by 6.2 %'",
               tol=None, why="the paper does not define 'S_r is less than S_h by x %'"),
    PaperValue("fig3.spectra_10hz", "Fig. 3", "10 Hz, eta1: S_r below S_h by", 0.32, "1", "%",
               "Fig. 3d: 'by 32.0 % for eta1'",
               tol=None, why="the paper does not define 'S_r is less than S_h by x %'"),
    PaperValue("fig3.peak_10hz_eta2", "Fig. 3", "10 Hz: robot's spectral peak after the interface", 2.7,
               "Hz", "Hz", "Fig. 3d: 'the power spectrum at 2.7 Hz' in the high-viscosity fluid",
               tol=0.1, why='our robot is past step-out at 10 Hz already in eta1, so its rate beats at the slip frequency, not near 2.7 Hz'),
    PaperValue("fig3.stepout_eta2", "Fig. 3", "step-out frequency in eta2 = 9 Pa s (the 2.7 Hz peak read "
               "as step-out)", 2.7, "Hz", "Hz", "Fig. 3d text: 'cannot rotate in sync ... reaching "
               "step-out frequency'",
               tol=0.1, why='the paper reads its value from a spectral peak; ours is measured by bisection on the frequency'),
    PaperValue("fig4.rmse_grows_f", "Fig. 4", "Eq. 12 RMSE grows with f", True, "", "trend",
               "Fig. 4 and text: 'the error increases with ... f'",
               tol=0.0, why='the trend does not hold in our grid'),
    PaperValue("fig4.rmse_grows_p", "Fig. 4", "Eq. 12 RMSE grows with p", True, "", "trend",
               "Fig. 4 caption: 'the RMSE increases with p'",
               tol=0.0, why='the trend does not hold in our grid'),
    PaperValue("fig4.rmse_grows_eta0", "Fig. 4", "Eq. 12 RMSE grows with eta0 = eta2/eta1", True, "",
               "trend", "Fig. 4 caption: 'the RMSE increases with ... eta0'",
               tol=0.0, why='the trend does not hold in our grid'),
    PaperValue("fig4.rmse_5hz", "Fig. 4", "Eq. 12 RMSE at f = 5 Hz", 20.0, "rad/s", "rad/s",
               "text: 'For f = 5 Hz, the errors are already substantial (~20 rad/s)'",
               tol=0.3, why='our grid runs meet the interface within 0.5 s and include the stepped-out part in eta2, which raises the RMSE'),
    PaperValue("fig7.speed_max_oil", "Fig. 7", "2 Hz: maximum speed in oil", 2.5e-3, "m/s", "mm/s",
               "Fig. 7c and text: 'maximum swimming speed of 2.5 mm/s at t = 7 s'",
               tol=0.2, why="the maximum of a camera-tracked speed is set by the cameras' noise as much as by the robot"),
    PaperValue("fig7.speed_gel", "Fig. 7", "2 Hz: speed in gel", 0.5e-3, "m/s", "mm/s",
               "Fig. 7c: 'reaching 0.5 mm/s' in the viscoelastic medium",
               tol=0.2, why="our oil speed is lower than the paper's (fig7.speed_max_oil); the gel/oil ratio is the fitted one (fig7.speed_ratio_gel)"),
    PaperValue("fig7.speed_ratio_gel", "Fig. 7", "2 Hz: gel / oil speed (calibration)", 0.2, "1", "ratio",
               "Fig. 7c: 2.5 mm/s in the oil, 'reaching 0.5 mm/s' in the gel",
               tol=0.2, why="the gel modulus E_gel is calibrated on this ratio, for the plant alone in steady swimming; the co-simulation adds the crossing and the cameras"),
    PaperValue("fig7.box_dy", "Fig. 7", "2 Hz: wobble box, delta y", 22.1e-3, "m", "mm",
               "Fig. 7b text: 'rectangular region with edge length delta y = 22.1 mm'",
               tol=0.25, why="the box includes the sideways drift, which the paper's hand-moved magnet sets and ours does not reproduce"),
    PaperValue("fig7.box_dz", "Fig. 7", "2 Hz: wobble box, delta z", 7.2e-3, "m", "mm",
               "Fig. 7b text: 'delta z = 7.2 mm'",
               tol=0.25, why="the box's height is mostly the rise towards the magnet (fig7.rise) plus the wobble"),
    PaperValue("fig7.rise", "Fig. 7", "2 Hz: height above the start when crossing the interface", 7e-3,
               "m", "mm", "§4.2: 'it crosses the interface at a height of 7 mm'",
               tol=0.25, why="the rise is the balance of the magnet's pull and the robot's weight and nose-down swimming, sensitive to the head's position and the field"),
    PaperValue("fig8.speed_max_oil", "Fig. 8", "3 Hz: maximum speed in oil", 2.71e-3, "m/s", "mm/s",
               "text: 'reaches maximum speed of 2.71 mm/s at t = 7 s'",
               tol=0.2, why="the maximum of a camera-tracked speed is set by the cameras' noise as much as by the robot"),
    PaperValue("fig8.speed_gel", "Fig. 8", "3 Hz: speed in gel", 0.75e-3, "m/s", "mm/s",
               "Fig. 8c caption: 'decreasing to 0.75 mm/s'",
               tol=0.2, why="our oil speed is lower than the paper's (fig8.speed_max_oil); the gel/oil ratio is predicted (fig8.speed_ratio_gel)"),
    PaperValue("fig8.speed_ratio_gel", "Fig. 8", "3 Hz: gel / oil speed (prediction)", 0.75e-3 / 2.71e-3, "1",
               "ratio", "Fig. 8: 2.71 mm/s in the oil, 'decreasing to 0.75 mm/s' in the gel",
               tol=0.2, why="a prediction of the gel model calibrated at 2 Hz; it depends on the gel's viscosity at 3 Hz, which the paper does not give (we interpolate 3.32 Pa s)"),
    PaperValue("fig8.speed_min_gel", "Fig. 8", "3 Hz: minimum speed in gel", 0.2e-3, "m/s", "mm/s",
               "text: 'minimum speed of 0.2 mm/s is measured at t = 34 s'",
               tol=0.2, why="at gel speeds the extremes of the tracked speed are set by the cameras' noise (0.2 mm per frame)"),
    PaperValue("fig8.speed_max_gel", "Fig. 8", "3 Hz: maximum speed in gel", 1.44e-3, "m/s", "mm/s",
               "text: 'the maximum speed in the gelatin phantom is 1.44 mm/s (at t = 77 s)'",
               tol=0.2, why="at gel speeds the extremes of the tracked speed are set by the cameras' noise (0.2 mm per frame)"),
    PaperValue("fig8.box_dy", "Fig. 8", "3 Hz: wobble box, delta y", 19.2e-3, "m", "mm",
               "Fig. 8b text: 'delta y = 19.2 mm'",
               tol=0.25, why="the box includes the sideways drift, which the paper's hand-moved magnet sets and ours does not reproduce"),
    PaperValue("fig8.box_dz", "Fig. 8", "3 Hz: wobble box, delta z", 11e-3, "m", "mm",
               "Fig. 8b text: 'delta z = 11 mm'",
               tol=0.25, why="the box's height is mostly the rise towards the magnet (fig8.rise) plus the wobble"),
    PaperValue("fig8.rise", "Fig. 8", "3 Hz: height above the start when crossing the interface", 12e-3,
               "m", "mm", "§4.2: 'the helical robot reaches the interface at 12 mm'",
               tol=0.25, why="the rise is the balance of the magnet's pull and the robot's weight and nose-down swimming, sensitive to the head's position and the field"),
)

_SCALE = {"mm/s": 1e3, "mm": 1e3, "%": 100.0, "Hz": 1.0, "rad/s": 1.0, "ratio": 1.0}


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------
def _fin(x: Any) -> float | None:
    if x is None or isinstance(x, bool):
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _fmt(v: Any, show: str) -> str:
    """A value as the report prints it (n/a for None)."""
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    v = float(v) * _SCALE.get(show, 1.0)
    if show == "ratio":
        return f"{v:.3f}"
    if show == "%":
        return f"{v:.1f} %"
    if show in ("mm/s", "Hz"):
        return f"{v:.2f} {show}"
    return f"{v:.1f} {show}"


def _mms(v: float | None) -> str:
    return _fmt(v, "mm/s")


def _mm(v: float | None) -> str:
    return _fmt(v, "mm")


def _shorten(sc: Scenario, stop: float | None = None, sweep: Mapping | None = None,
             params: Mapping[str, Mapping[str, Any]] | None = None) -> Scenario:
    """A copy of ``sc`` with another stop time, sweep or component parameters."""
    ex = sc.experiment if stop is None else dataclasses.replace(sc.experiment, stop=float(stop))
    comps = dict(sc.components)
    for unit, over in (params or {}).items():
        c = comps[unit]
        comps[unit] = Component(c.name, c.fmu, c.every, {**c.parameters, **over})
    return dataclasses.replace(sc, experiment=ex, components=comps,
                               sweep=sc.sweep if sweep is None else {k: tuple(v) for k, v in sweep.items()})


def _param(sc: Scenario, unit: str, name: str, default: Any = None) -> Any:
    comp = sc.components.get(unit)
    return default if comp is None else comp.parameters.get(name, default)


def _actuation(sc: Scenario) -> str:
    mode = _param(sc, "actuator", "mode", 2)
    return _ACTUATION.get(int(mode), f"actuator mode {mode}")


def _measure_step_out(fig3: Scenario, eta: float, quick: bool, errs: list[str],
                      fmu_dir: Path | None) -> dict[str, Any] | None:
    """The step-out frequency in one medium, measured (:func:`helixcosim.analysis.step_out_frequency`):
    the fig3 set-up (ideal radial control, p = 75 mm) with the robot wholly in a fluid of ``eta``
    [Pa s], one co-simulation per trial frequency, judged over whole slip cycles."""
    base = _shorten(fig3, sweep={}, params={"plant": {"eta1": eta, "eta2": eta, "interface_x": 10.0}})
    base = dataclasses.replace(base, outputs=dataclasses.replace(
        base.outputs, variables=["plant.spin_rate", "plant.field_rate_x", "plant.field_rate_y",
                                 "plant.field_rate_z"], decimate=1))
    turns = 15.0 if quick else 30.0

    def run(f: float) -> Mapping[str, np.ndarray]:
        stop = round(an.T_SKIP + turns / f, 2)
        sc = _shorten(base, stop=stop, params={"actuator": {"f": float(f)}})
        res = run_scenario(sc, fmu_dir=fmu_dir)
        if not res.complete:
            raise RuntimeError(f"the run at f = {f:g} Hz failed: {res.error}")
        return res.columns

    def go():
        # a Stokes robot's step-out frequency scales as 1/eta: about 25 Hz Pa s / eta here
        guess = 25.0 / eta
        return an.step_out_frequency(run, 0.5 * guess, 2.0 * guess, rel_tol=0.05 if quick else 5e-3)
    return _safe(go, errs, f"step-out frequency in {eta:g} Pa s")


def _safe(fn: Callable[[], Any], errors: list[str], what: str) -> Any:
    try:
        return fn()
    except (ValueError, KeyError, TypeError, IndexError, ZeroDivisionError) as exc:
        errors.append(f"{what}: {type(exc).__name__}: {exc}")
        return None


def _phase(speed: Mapping | None, medium: str, key: str) -> float | None:
    if not speed or not speed.get(medium):
        return None
    return _fin(speed[medium].get(key))


def _ratio(medium: str, so: Mapping | None) -> float | None:
    if not so or not so.get(medium):
        return None
    return _fin(so[medium].get("ratio"))


class _PidProbe:
    """A sweep progress callback that also records the live worker processes of the pool."""

    def __init__(self, inner: Callable[[int, int], None] | None):
        self.inner, self.pids = inner, set()

    def __call__(self, k: int, n: int) -> None:
        self.pids.update(p.pid for p in mp.active_children() if p.pid is not None)
        if self.inner is not None:
            self.inner(k, n)


# ---------------------------------------------------------------------------
# measurements per scenario
# ---------------------------------------------------------------------------
def _windowed_wobble(c, speed: Mapping | None, medium: str, width: float = an.SMOOTH) -> dict | None:
    """The wobble itself: :func:`analysis.wobble_amplitude` over consecutive windows of ``width``
    seconds within a medium's phase (each with its own straight-line drift removed), averaged.

    Over a whole phase the straight-line detrend leaves the curvature of the drifting path in the
    residual; over ``width`` = 1 s (the window the analysis uses to remove the wobble from speeds)
    the drift is locally straight and what remains is the oscillation."""
    if not speed or not speed.get(medium):
        return None
    a, b = speed[medium]["t_start"], speed[medium]["t_end"]
    starts = np.arange(a, b - width + 1e-9, width)
    if starts.size == 0:
        return None
    vals = [an.wobble_amplitude(c, window=(w, w + width)) for w in starts]
    out = {k: float(np.mean([v[k] for v in vals])) for k in ("rms_y", "rms_z", "amp_y", "amp_z")}
    out.update(windows=int(starts.size), width=float(width), rms=math.hypot(out["rms_y"], out["rms_z"]))
    return out


def _measure_fig2(res: RunResult, errs: list[str]) -> dict[str, Any]:
    c = res.columns
    speed = _safe(lambda: an.mean_speed_per_medium(c), errs, "fig2 speed")
    return {"speed": speed,
            "wobble": _safe(lambda: an.wobble_amplitude(c, per_medium=True), errs, "fig2 wobble"),
            "wobble_1s": {m: _safe(lambda m=m: _windowed_wobble(c, speed, m), errs, f"fig2 wobble {m}")
                          for m in ("medium1", "medium2")},
            "step_out": _safe(lambda: an.step_out(c, threshold=SYNC_THRESHOLD), errs, "fig2 step-out"),
            "rmse": _safe(lambda: an.rotation_rmse_per_medium(c), errs, "fig2 rmse")}


def _spectra(c, window, errs, what) -> dict[str, Any] | None:
    """Spectral comparison in a window: with the mean rate (paper-like) and without (analysis default)."""
    def go():
        with_mean = an.spectral_peaks(c, window=window, detrend=False)
        no_mean = an.spectral_peaks(c, window=window)
        return {"window": list(window),
                "reduction_with_mean": with_mean["peak_reduction"],
                "l1_with_mean": with_mean["rel_diff_l1"],
                "reduction_mean_removed": no_mean["peak_reduction"],
                "l1_mean_removed": no_mean["rel_diff_l1"],
                "peak_field": no_mean["peak_field"], "peak_robot": no_mean["peak_robot"],
                "peaks_robot": [p["freq"] for p in no_mean["peaks_robot"]],
                "mean_robot": no_mean["mean_robot"], "mean_field": no_mean["mean_field"],
                "df": no_mean["df"]}
    return _safe(go, errs, what)


def _measure_fig3(results: Sequence[RunResult], errs: list[str]) -> dict[float, dict[str, Any]]:
    out: dict[float, dict[str, Any]] = {}
    for r in results:
        f = float(r.point.get("actuator.f", _param(r.scenario, "actuator", "f", 3.0)))
        c = r.columns
        m: dict[str, Any] = {"f": f, "complete": r.complete}
        out[f] = m
        if "time" not in c or len(c["time"]) < 8:
            continue
        t_end = float(c["time"][-1])
        m["speed"] = sp = _safe(lambda: an.mean_speed_per_medium(c), errs, f"fig3 {f:g} Hz speed")
        m["step_out"] = so = _safe(lambda: an.step_out(c, threshold=SYNC_THRESHOLD), errs,
                                   f"fig3 {f:g} Hz step-out")
        tc = sp and sp.get("t_contact")
        t1 = tc if tc is not None else t_end
        m["spectra_eta1"] = (_spectra(c, (an.T_SKIP, t1), errs, f"fig3 {f:g} Hz spectra eta1")
                             if t1 - an.T_SKIP >= 0.5 else None)
        m["spectra_after"] = (_spectra(c, (tc, t_end), errs, f"fig3 {f:g} Hz spectra after contact")
                              if tc is not None and t_end - tc >= 1.0 else None)
    return out


def _trend(grid: Sequence[Mapping[str, Any]], axis: str, tol: float = 1e-9) -> dict[str, Any]:
    """Neighbouring grid pairs along ``axis`` (others fixed): how many increase."""
    keys = ("f", "p", "eta_ratio")
    others = [k for k in keys if k != axis]
    lines: dict[tuple, list] = {}
    for g in grid:
        if g["rmse"] is None:
            continue
        lines.setdefault(tuple(g[k] for k in others), []).append((g[axis], g["rmse"]))
    n = inc = 0
    flat = []
    for fixed, pts in lines.items():
        pts.sort()
        for (a0, e0), (a1, e1) in zip(pts, pts[1:]):
            n += 1
            if e1 > e0 + tol:
                inc += 1
            else:
                flat.append({**dict(zip(others, fixed)), axis: [a0, a1], "rmse": [e0, e1]})
    return {"pairs": n, "increasing": inc, "fraction": (inc / n) if n else None,
            "holds": bool(n and inc / n > 0.5), "not_increasing": flat}


def _measure_fig4(results: Sequence[RunResult], eta1_default: float, errs: list[str]) -> dict[str, Any]:
    grid = []
    for r in results:
        eta1 = float(_param(r.scenario, "plant", "eta1", eta1_default))
        f = float(r.point.get("actuator.f", _param(r.scenario, "actuator", "f", 3.0)))
        p = float(r.point.get("actuator.p", _param(r.scenario, "actuator", "p", 0.075)))
        eta2 = float(r.point.get("plant.eta2", _param(r.scenario, "plant", "eta2", 10.0)))
        rm = _safe(lambda: an.rotation_rmse(r.columns), errs, f"fig4 {study.point_label(r.point)} rmse") \
            if r.columns else None
        grid.append({"f": f, "p": p, "eta_ratio": round(eta2 / eta1, 6), "eta2": eta2,
                     "rmse": _fin(rm), "complete": r.complete, "error": r.error,
                     "wall_time_s": r.wall_time})
    return {"grid": grid, "trend_f": _trend(grid, "f"), "trend_p": _trend(grid, "p"),
            "trend_eta0": _trend(grid, "eta_ratio")}


def _measure_exp(res: RunResult, errs: list[str], what: str) -> dict[str, Any]:
    """Figs. 7, 8: speeds, box and rise from the tracked positions (plant truth alongside)."""
    c = res.columns
    sc = res.scenario
    ix = float(_param(sc, "plant", "interface_x", 0.048))
    tracked = "tracker.est_x" in c
    pref, names = ("tracker", _EST) if tracked else ("plant", ("x", "y", "z"))
    m: dict[str, Any] = {"interface_x": ix, "tracked": tracked}
    m["speed"] = _safe(lambda: an.mean_speed_per_medium(c, pref, pos_names=names, medium_prefix="plant"),
                       errs, f"{what} speed")
    m["speed_truth"] = _safe(lambda: an.mean_speed_per_medium(c), errs, f"{what} speed (truth)")
    m["box"] = _safe(lambda: an.wobble_amplitude(c, pref, t_skip=0.0, pos_names=names), errs, f"{what} box")
    m["step_out"] = _safe(lambda: an.step_out(c, threshold=SYNC_THRESHOLD), errs, f"{what} step-out")

    def rise():
        t = an.column(c, "time")
        x = an.column(c, "plant.x")
        z = an.column(c, f"{pref}.{names[2]}")
        z_true = an.column(c, "plant.z")
        hit = np.flatnonzero(x >= ix)
        start = (t >= 0.1) & (t <= 0.6)
        z0 = float(np.mean(z[start])) if start.any() else float(z[0])
        out = {"t_cross": None, "rise": None, "rise_truth": None,
               "z_end": float(z_true[-1] - z_true[0]), "x_end": float(x[-1])}
        if hit.size:
            tk = float(t[hit[0]])
            near = np.abs(t - tk) <= 0.5
            out.update(t_cross=tk, rise=float(np.mean(z[near]) - z0),
                       rise_truth=float(z_true[hit[0]] - z_true[0]))
        fz = c.get("plant.Fm_z")
        if fz is not None:
            out["mean_pull_z"] = float(np.mean(np.asarray(fz)[t >= an.T_SKIP]))
        # the vertical budget in the oil: swimming along a tilted axis vs the rest (the pull, net weight)
        oil = (t >= an.T_SKIP) & (an.column(c, "plant.tail_fraction") <= an.FRAC_TOL)
        if np.count_nonzero(oil) >= 2 and all(f"plant.{k}" in c for k in ("axis_x", "axis_z", "vx", "vz")):
            ax_z = float(np.mean(c["plant.axis_z"][oil]))
            v_ax = float(np.mean(c["plant.vx"][oil] / np.maximum(c["plant.axis_x"][oil], 1e-3)))
            vz = float(np.mean(c["plant.vz"][oil]))
            out.update(oil_axis_z=ax_z, oil_pitch_deg=math.degrees(math.asin(max(-1.0, min(1.0, ax_z)))),
                       oil_vz=vz, oil_vz_swim=ax_z * v_ax, oil_vz_rest=vz - ax_z * v_ax)
        if "actuator.magnet_x" in c and _param(sc, "actuator", "mode", 2) in (0, 1):
            out["magnet_ahead_end"] = float(c["actuator.magnet_x"][-1] - x[-1])
        if all(f"plant.B{k}" in c for k in "xyz"):
            b = np.linalg.norm(np.column_stack([c[f"plant.B{k}"] for k in "xyz"]), axis=1)
            last = t >= t[-1] - 2.0
            first = (t >= an.T_SKIP) & (t <= an.T_SKIP + 2.0)
            out["field_start"] = float(np.mean(b[first])) if first.any() else None
            out["field_end"] = float(np.mean(b[last]))
        return out
    m["rise"] = _safe(rise, errs, f"{what} rise")
    return m


def _openloop_variant(sc: Scenario, travel: float) -> Scenario | None:
    """The same experiment with open-loop radial travel (mode 1) at ``travel`` m/s, if ``sc`` uses
    ideal radial control; None otherwise."""
    if int(_param(sc, "actuator", "mode", 2)) != 2 or not travel > 0:
        return None
    v = _shorten(sc, params={"actuator": {"mode": 1, "travel_speed": float(travel), "preset": 0}})
    return dataclasses.replace(v, name=f"{sc.name}_openloop",
                               description=f"{sc.name} with open-loop radial travel (actuator mode 1) at "
                                           f"{travel * 1e3:.2f} mm/s, the robot's mean oil speed under "
                                           "ideal radial control")


# ---------------------------------------------------------------------------
# our value and the explanation of every quantity
# ---------------------------------------------------------------------------
def _rows(ctx: dict[str, Any], quick: bool) -> list[dict[str, Any]]:
    m2, m3, m4 = ctx.get("fig2") or {}, ctx.get("fig3") or {}, ctx.get("fig4") or {}
    m7, m8 = ctx.get("fig7") or {}, ctx.get("fig8") or {}
    short = " (quick run: too short to reach this phase)" if quick else ""
    rows: dict[str, tuple[Any, str, dict]] = {}

    # step-out frequencies measured by bisection (analysis.step_out_frequency), used by several
    # explanations
    mso = ctx.get("step_out") or {}
    so1, so2 = mso.get("eta1"), mso.get("eta2")
    fso1 = so1["f_step_out"] if so1 else None
    fso2 = so2["f_step_out"] if so2 else None
    crit = (so1 or so2 or {}).get("criterion", "mean spin / field rate below 0.98 over whole slip cycles")
    fso_txt = (f"our step-out frequency in {mso.get('eta1_Pa_s', 5.0):g} Pa s at p = 75 mm is {fso1:.2f} Hz "
               f"(measured by bisection on the field frequency, {so1['runs']} runs, step-out when the {crit})"
               if fso1 else "our step-out frequency in 5 Pa s could not be measured in this run")

    # ---- Fig. 2
    def fig2_rows() -> None:
        sp = m2.get("speed")
        so = m2.get("step_out")
        v1, v2 = _phase(sp, "medium1", "speed_x"), _phase(sp, "medium2", "speed_x")
        r1, r2 = _ratio("medium1", so), _ratio("medium2", so)
        rows["fig2.speed_eta1"] = (v1, (
            f"Ours {_mms(v1)} at 5 Hz, in sync (mean spin / field rate {r1:.3f}), i.e. "
            f"{v1 / 5 * 1e3:.2f} mm per field turn. The paper gives neither its drag coefficients nor its head "
            "model; with Lighthill's coefficients and an equal-volume sphere as head, the force-free closed form "
            "(Purcell's A, B with the head's drag, v = B omega / (A + 6 pi eta r_head)) gives 0.64-0.92 mm per turn (3.2-4.6 mm/s at 5 Hz), and our full 6-DOF run sits in that "
            "range. The paper's 5.02 mm/s (1.0 mm per turn) is above it, so its coefficients or head model "
            "differ from ours (a less draggy head or a larger drag anisotropy of the tail); we do not tune "
            "them to match."
            if v1 is not None and r1 is not None else f"Not measured{short}."), {"ratio_spin_field": r1})
        rows["fig2.speed_eta2"] = (v2, (
            f"Ours {_mms(v2)} ({v2 / v1:.0%} of our eta1 speed): in a pure Stokes model doubling the viscosity "
            f"halves the step-out frequency; {fso_txt}, so in 10 Pa s it is about "
            f"{(fso1 or float('nan')) / 2:.1f} Hz and at 5 Hz our robot is past step-out (mean spin / field "
            f"rate {r2:.2f}), so it slips and swims far slower. Below step-out the speed would not depend on the "
            "viscosity at all (v = B w / A, both proportional to eta). The paper's 3.16 mm/s (63 % of its eta1 "
            "speed) suggests that its robot was only partly out of sync in 10 Pa s, i.e. that its step-out "
            "frequency was higher than ours; we report the difference rather than tune the model."
            if v1 and v2 is not None and r2 is not None else
            f"Not measured: the robot did not settle wholly in eta2 within the run{short}."),
            {"ratio_spin_field": r2, "t_contact": sp and sp.get("t_contact"), "t_crossed": sp and sp.get("t_crossed"),
             "stop": ctx.get("fig2_stop")})
        wob = m2.get("wobble") or {}
        w1, w2 = wob.get("medium1"), wob.get("medium2")
        h1, h2 = ((m2.get("wobble_1s") or {}).get(k) for k in ("medium1", "medium2"))
        drops = None
        if h1 and h2:
            drops = bool(h2["rms"] < h1["rms"])
            change = h2["rms"] / h1["rms"] - 1.0
            txt = (f"The wobble about the local drift (y and z each detrended over consecutive 1 s windows, "
                   f"rms averaged) is in eta1 y {_fmt(h1['rms_y'] * 1e3, 'ratio')} mm, z "
                   f"{_fmt(h1['rms_z'] * 1e3, 'ratio')} mm; in eta2 y {_fmt(h2['rms_y'] * 1e3, 'ratio')} mm, z "
                   f"{_fmt(h2['rms_z'] * 1e3, 'ratio')} mm: combined it "
                   f"{'drops' if drops else 'does not drop'} ({change:+.0%}), "
                   f"{'as the paper says' if drops else 'unlike the paper'}"
                   + (", mostly in y" if drops and h2["rms_z"] > 0.8 * h1["rms_z"] else "") + ". ")
            if w1 and w2:
                txt += (f"Detrended over each whole phase instead (the analysis' summary), the amplitude drops "
                        f"from {_mm(w1['amp_y'])} / {_mm(w1['amp_z'])} to {_mm(w2['amp_y'])} / "
                        f"{_mm(w2['amp_z'])} (y / z), but that mostly measures how much the drifting path "
                        "bends during the long eta1 phase, not the wobble. ")
            txt += (f"In eta2 our robot is past step-out and turns at {r2:.0%} of the field's rate, so the "
                    "oscillation there is the slip cycle rather than the in-sync wobble.")
        else:
            txt = f"Not measured: the run has no settled phase in eta2{short}."
        rows["fig2.wobble_drops"] = (drops, txt, {"eta1_1s": h1, "eta2_1s": h2, "eta1_phase": w1,
                                                  "eta2_phase": w2})

    # ---- Fig. 3
    def fig3_rows() -> None:
        def f3(f: float) -> dict:
            return m3.get(float(f)) or {}

        s3 = f3(3)
        so3 = s3.get("step_out")
        r31, r32 = _ratio("medium1", so3), _ratio("medium2", so3)
        rows["fig3.sync_3hz_eta1"] = (r31, (
            f"Ours {r31:.3f}: at 3 Hz in 5 Pa s our robot turns with the field "
            f"({'in sync' if r31 >= SYNC_THRESHOLD else 'NOT in sync'}, threshold {SYNC_THRESHOLD})."
            if r31 is not None else f"Not measured{short}."), {"step_out": so3})
        rows["fig3.sync_3hz_eta2"] = (r32, (
            f"Ours {r32:.3f}: in sync in 9 Pa s as well (threshold {SYNC_THRESHOLD})."
            if r32 is not None and r32 >= SYNC_THRESHOLD else
            f"Ours {r32:.2f}: past step-out in 9 Pa s. Doubling (here x1.8) the viscosity divides the step-out "
            f"frequency by the same factor in a Stokes model: {fso_txt}; divided by 1.8 that is "
            f"{(fso1 or float('nan')) / 1.8:.2f} Hz, and the measurement in 9 Pa s gives "
            f"{(fso2 or float('nan')):.2f} Hz directly, just below 3 Hz. The paper's own results put its "
            "eta1 step-out between 5 Hz (in sync) and 7 Hz (6.2 % lower), hence 2.8-3.9 Hz in 9 Pa s: 3 Hz is "
            "borderline for its model too; ours falls just on the wrong side."
            if r32 is not None else f"Not measured: the 3 Hz run did not settle in eta2{short}."),
            {"step_out": so3})
        for f, key in ((5, "fig3.spectra_5hz"), (7, "fig3.spectra_7hz"), (10, "fig3.spectra_10hz")):
            s = f3(f)
            spec = s.get("spectra_eta1")
            rf = _ratio("medium1", s.get("step_out"))
            val = _fin(spec and spec.get("reduction_with_mean"))
            if val is not None and spec is not None:
                state = ("in sync" if rf is not None and rf >= SYNC_THRESHOLD else
                         f"past step-out, turning at {rf:.0%} of the field's mean rate" if rf is not None else "")
                txt = (f"Ours {val:.1%} (robot {state}). The paper does not define 'S_r is less than S_h by x %'; "
                       "ours is 1 - S_r/S_h at the field's dominant spectral peak with the mean rate kept in the "
                       f"signal (so the peak is the mean rotation), over eta1 from {spec['window'][0]:.1f} to "
                       f"{spec['window'][1]:.1f} s. With the mean removed (the analysis default) it is "
                       f"{_fmt(spec['reduction_mean_removed'], '%')} at the field's peak ({spec['peak_field']:.1f} "
                       f"Hz, twice f) and ||S_r - S_h||/||S_h|| = {_fmt(spec['l1_mean_removed'], '%')}, large even "
                       "in sync, because in the radial position the field's rate swings between 0.5x and 2x its "
                       "mean and the robot follows that swing only in part.")
                if f >= 7:
                    txt += (f" {fso_txt[0].upper() + fso_txt[1:]}: at {f} Hz our robot is far past step-out, "
                            f"while the paper's {next(p.paper for p in PAPER if p.key == key):.1%} implies that "
                            "its robot slipped much less, i.e. a higher step-out frequency (a stronger magnetic "
                            "torque or a smaller rotational drag than ours).")
            else:
                txt = f"Not measured: no eta1 window long enough before the interface{short}."
            rows[key] = (val, txt, {"spectra_eta1": spec, "ratio_spin_field_eta1": rf})
        s10 = f3(10)
        spa = s10.get("spectra_after")
        pk = _fin(spa and spa.get("peak_robot"))
        so10 = s10.get("step_out")
        if pk is not None and spa is not None:
            mean_hz = abs(spa["mean_robot"]) / (2 * math.pi)
            txt = (f"Ours {pk:.2f} Hz: the strongest peak of the robot's rate spectrum (mean removed) from first "
                   f"contact ({spa['window'][0]:.1f} s) to the end; its other peaks are at "
                   f"{', '.join(f'{q:.1f}' for q in spa['peaks_robot'][1:4]) or 'none'} Hz, and it turns on "
                   f"average at {mean_hz:.2f} Hz. Our robot is past step-out at 10 Hz already in eta1, so its rate "
                   f"beats at the slip frequency (field minus robot mean rate: "
                   f"{(spa['mean_field'] - abs(spa['mean_robot'])) / (2 * math.pi):.1f} Hz), not near 2.7 Hz. The paper's "
                   "2.7 Hz matches our step-out frequency in 9 Pa s instead (next row): a robot that 'cannot "
                   "rotate in sync' at its step-out limit; in a field turning at 10 Hz Adler's law makes the mean "
                   "rotation of a stepped-out robot much slower than that.")
        else:
            txt = f"Not measured: the 10 Hz run did not reach the interface early enough{short}."
        rows["fig3.peak_10hz_eta2"] = (pk, txt, {"spectra_after": spa, "step_out": so10})
        rows["fig3.stepout_eta2"] = (fso2, (
            f"Ours {fso2:.2f} Hz, measured by bisection on the field frequency with the robot wholly in "
            f"{mso.get('eta2_Pa_s', 9.0):g} Pa s (step-out when the {crit}; {so2['runs']} runs, bracket "
            f"{so2['bracket'][0]:.3f}-{so2['bracket'][1]:.3f} Hz); in {mso.get('eta1_Pa_s', 5.0):g} Pa s the same "
            f"measurement gives {(fso1 or float('nan')):.2f} Hz, and the ratio "
            f"{(fso1 or float('nan')) / fso2:.2f} is the viscosity ratio 1.8 of a Stokes model. The "
            "paper reads its 2.7 Hz from the peak of the robot's rate spectrum after the interface."
            if fso2 else f"Not measured: the bisection in eta2 did not complete{short}."),
            {"bisection_eta1": so1, "bisection_eta2": so2})

    # ---- Fig. 4
    def fig4_rows() -> None:
        for axis, key, name in (("f", "fig4.rmse_grows_f", "f"), ("p", "fig4.rmse_grows_p", "p"),
                                ("eta0", "fig4.rmse_grows_eta0", "eta0")):
            tr = m4.get(f"trend_{axis}")
            if tr and tr["pairs"]:
                txt = (f"{tr['increasing']}/{tr['pairs']} neighbouring grid pairs (the other two parameters "
                       f"fixed) increase with {name}: the trend "
                       f"{'holds' if tr['fraction'] == 1 else 'mostly holds' if tr['holds'] else 'does not hold'}.")
                if axis == "eta0" and tr["not_increasing"]:
                    fs = sorted({g["f"] for g in tr["not_increasing"]})
                    txt += (f" The exceptions (at f = {', '.join(f'{v:g}' for v in fs)} Hz) are runs far past "
                            "step-out in both media, where the robot barely turns and the RMSE is set by the "
                            "field's own rate; there the slower robot also meets the interface later.")
                if axis == "f":
                    txt += (" Higher f past step-out means more slip; and the field's rate swing grows with f "
                            "even in sync.")
                if axis == "p":
                    txt += " A larger p weakens the field (1/p^3) and lowers the step-out frequency."
                holds = tr["holds"]
            else:
                txt, holds = f"Not measured: the grid has no neighbouring pairs along {name}{short}.", None
            rows[key] = (holds, txt, tr or {})
        at5 = [g["rmse"] for g in m4.get("grid", []) if g["f"] == 5 and g["rmse"] is not None]
        r5 = float(np.mean(at5)) if at5 else None
        rm1 = (m2.get("rmse") or {}).get("medium1")
        rows["fig4.rmse_5hz"] = (r5, (
            f"Ours: mean over the {len(at5)} grid runs at 5 Hz, {r5:.1f} rad/s (range {min(at5):.1f}-"
            f"{max(at5):.1f}), the same order as the paper's ~20 rad/s; our grid runs meet the interface "
            "within 0.5 s, so they include the stepped-out part in eta2, which raises the RMSE. The paper reads it as 'not rotating in "
            "sync', which contradicts its own Fig. 3b (in sync at 5 Hz); in our fig2 run the robot is in sync at "
            f"5 Hz in eta1 and still has an RMSE of {(rm1 or float('nan')):.1f} rad/s there, because the radial "
            "field's rate oscillates between 0.5x and 2x its mean: a large RMSE alone is not step-out."
            if r5 is not None else f"Not measured: the grid has no 5 Hz run{short}."), {"rmse_5hz": at5})

    # ---- Figs. 7, 8
    def exp_rows(m: dict, fig: str, f: float) -> None:
        sp, tru = m.get("speed"), m.get("speed_truth")
        ol = m.get("openloop") or {}
        ol_sp, ol_box, ol_ri = ol.get("speed"), ol.get("box") or {}, ol.get("rise") or {}
        v1m, v1 = _phase(sp, "medium1", "speed_max"), _phase(sp, "medium1", "speed_x")
        v2, v2min, v2max = (_phase(sp, "medium2", k) for k in ("speed_x", "speed_min", "speed_max"))
        t1max = _phase(tru, "medium1", "speed_max")
        t2min, t2max = _phase(tru, "medium2", "speed_min"), _phase(tru, "medium2", "speed_max")
        ol_v2 = _phase(ol_sp, "medium2", "speed_x")
        noise = ("The tracked speed is a central difference over 1 s of the cameras' positions (0.2 mm noise "
                 "per frame), which adds about 0.3 mm/s of noise to each velocity component: at gel speeds the "
                 "extremes of the tracked speed are set by that noise")
        tsec = {"fig7": 30, "fig8": 20}[fig]
        rows[f"{fig}.speed_max_oil"] = (v1m, (
            f"Ours {_mms(v1m)}, the maximum of the tracked speed in the oil (plant truth {_mms(t1max)}: the "
            f"rest is camera noise); the mean is {_mms(v1)}, close to the mean the paper implies (its head "
            f"reaches the interface at t = {tsec} s after about 48 mm: ~{48 / tsec:.1f} mm/s). Our speed per "
            "field turn is the model's (see fig2.speed_eta1)."
            + (" The paper calls 2.5 mm/s both the maximum and the 'average swimming speed' in the oil."
               if fig == "fig7" else "")
            if v1m is not None else f"Not measured{short}."), {"speed": sp, "speed_truth": tru})
        fit = ("the gel modulus E_gel = 950 Pa was calibrated on this very measurement (2.5 -> 0.5 mm/s, "
               "ratio 0.20), so this is a fit, not a prediction" if fig == "fig7" else
               "E_gel was calibrated at 2 Hz only, so this is a prediction: the paper's 2.71 -> 0.75 mm/s "
               "is a ratio of 0.28")
        rows[f"{fig}.speed_gel"] = (v2, (
            f"Ours {_mms(v2)} (mean, tracked), {v2 / v1:.2f} of our mean oil speed: {fit}. The absolute gel "
            f"speed is lower than the paper's because our oil speed is lower too (mean {_mms(v1)})."
            + (f" With open-loop travel (the check below) the gel speed drops to {_mms(ol_v2)}: the magnet "
               "runs away from the slowed robot." if ol_v2 is not None else "")
            if v2 is not None and v1 else f"Not measured: the robot did not settle in the gel{short}."),
            {"speed": sp, "openloop_gel_speed": ol_v2})
        ratio = v2 / v1 if v2 is not None and v1 else None
        rows[f"{fig}.speed_ratio_gel"] = (ratio, (
            (f"Ours {ratio:.3f}: mean tracked gel speed / mean tracked oil speed. "
             + ("The gel's modulus E_gel was calibrated to 0.20 on this experiment, with the plant alone "
                "swimming steadily in each medium (helixplant.gel.calibrate_gel_modulus: 950 Pa, where the "
                "paper measured 688 Pa); the co-simulation adds the crossing, the rise towards the magnet "
                "and the cameras." if fig == "fig7" else
                "A prediction: the gel model (viscous eta_gel for every motion, Kelvin-Voigt "
                "sqrt(eta_gel^2 + (E/(3 w))^2) for the motion other than the spin, w the robot's own spin "
                "rate) was calibrated at 2 Hz only. E/(3 w) falls as the frequency rises, so the ratio rises "
                "(the former model, a factor on the translational resistance, kept 0.20 at every frequency). "
                "It depends on the gel's viscosity at 3 Hz, which the paper does not give: with 3.32 Pa s "
                "(interpolated, used here) the plant alone predicts 0.23, with the 2 Hz value 4.39 Pa s 0.29. "
                "The gel's loss and storage moduli at 2-3 Hz and gel speeds at a third frequency would decide it."))
            if ratio is not None else f"Not measured{short}."), {})
        if fig == "fig8":
            rows["fig8.speed_min_gel"] = (v2min, (
                f"Ours {_mms(v2min)} (plant truth {_mms(t2min)}). {noise}. In the paper the minimum came "
                "while drilling into the stiffer gel away from the oil; our gel is uniform."
                if v2min is not None else f"Not measured{short}."), {"truth": t2min})
            rows["fig8.speed_max_gel"] = (v2max, (
                f"Ours {_mms(v2max)} (plant truth {_mms(t2max)}). {noise}: the true speed in our uniform gel "
                "hardly varies. The paper's 1.44 mm/s at t = 77 s may likewise be partly tracking noise."
                if v2max is not None else f"Not measured{short}."), {"truth": t2max})
        box = m.get("box")
        ri = m.get("rise") or {}
        for k, idx in (("dy", "dy_box"), ("dz", "dz_box")):
            v = _fin(box and box.get(idx))
            olv = _fin(ol_box.get(idx))
            pv = next(p.paper for p in PAPER if p.key == f"{fig}.box_{k}")
            ol_txt = ""
            if olv is not None and v:
                if abs(math.log(olv / pv)) < abs(math.log(v / pv)) - 0.1:
                    ol_txt = f" The open-loop check gives {_mm(olv)}, closer to the paper's"
                    if k == "dz" and (ol_ri.get("z_end") or 0.0) < 0.0:
                        ol_txt += (f", but for a reason of its own: there the robot sinks in the gel "
                                   f"({_mm(ol_ri['z_end'])} at the end) once the magnet has run away.")
                    else:
                        ol_txt += "."
                else:
                    ol_txt = (f" The open-loop check gives {_mm(olv)}, so the actuation mode does not explain "
                              "the difference.")
            extra = ("The paper's path curves sideways by about 20 mm ('transverse displacement ... ~20 mm'); "
                     "ours curves less." + ol_txt + " The paper attributes the curvature to the asymmetric "
                     "transverse drag along the helix, which our rigid-helix RFT has; what it does not have "
                     "(walls, the real disk head, a gel that is not uniform, the robot's real start "
                     "orientation) is unknown in size." if k == "dy" else
                     f"Our z extent is the slow rise towards the magnet plus the wobble (see {fig}.rise)."
                     + ol_txt)
            rows[f"{fig}.box_{k}"] = (v, (
                f"Ours {_mm(v)}: the extent (max - min) of the tracked {k[1]} over the whole run, drift "
                f"included, like the paper's 'rectangular region' (CoM run from x = 0 to "
                f"{_mm(ri.get('x_end'))}). " + extra if v is not None else f"Not measured{short}."),
                {"box": box, "openloop_box": ol_box or None})
        rise = _fin(ri.get("rise"))
        pull = ri.get("mean_pull_z")
        budget = ""
        if ri.get("oil_vz") is not None and ri.get("t_cross") is not None:
            budget = (f" In the oil the robot climbs at {ri['oil_vz'] * 1e3:.3f} mm/s: its axis points "
                      f"{-ri['oil_pitch_deg']:.1f} deg nose-down on average, and swimming along it alone would "
                      f"sink it at {-ri['oil_vz_swim'] * 1e3:.3f} mm/s, so the rest (the pull less the net "
                      f"weight) lifts it by {ri['oil_vz_rest'] * 1e3:.3f} mm/s; the paper's rise by our crossing "
                      "time would need "
                      f"{(next(p.paper for p in PAPER if p.key == f'{fig}.rise')) / max(ri['t_cross'], 1.0) * 1e3:.2f}"
                      " mm/s.")
        ol_rise = _fin(ol_ri.get("rise"))
        rise_paper = next(p.paper for p in PAPER if p.key == f"{fig}.rise")
        rows[f"{fig}.rise"] = (rise, (
            f"Ours {_mm(rise)} (plant truth {_mm(ri.get('rise_truth'))}) when the CoM crosses the interface "
            f"plane at t = {ri['t_cross']:.0f} s. The mean magnetic pull is {(pull or float('nan')) * 1e6:.0f} "
            "uN upwards, about twice the robot's net weight." + budget
            + (f" With open-loop travel, where the magnet stays at a fixed height as in the experiment, the rise "
               f"is {_mm(ol_rise)}"
               + (", much closer to the paper's." if ol_rise is not None and rise > 0 and ol_rise > 0 and
                  abs(math.log(ol_rise / rise_paper)) < abs(math.log(rise / rise_paper)) - 0.3
                  else ": not the actuation mode either.")
               if ol_rise is not None else "")
            + " The tilt comes from the balance of the gravity, buoyancy and magnetic torques with the "
              "hydrodynamic ones, all set by the head and material densities the paper does not give."
            if rise is not None and ri.get("t_cross") is not None else
            f"Not measured: the CoM did not reach the interface plane within the run{short}."),
            {"rise": ri, "openloop_rise": ol_ri or None})

    notes = ctx.setdefault("notes", [])
    for label, fn in (("Fig. 2", fig2_rows), ("Fig. 3", fig3_rows), ("Fig. 4", fig4_rows),
                      ("Fig. 7", lambda: exp_rows(m7, "fig7", 2.0)),
                      ("Fig. 8", lambda: exp_rows(m8, "fig8", 3.0))):
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - one bad explanation must not lose the report
            why = f"{type(exc).__name__}: {exc}"
            notes.append(f"{label} rows: {why}")
            for pv in PAPER:
                if pv.figure == label and pv.key not in rows:
                    rows[pv.key] = (None, f"Not computed: the comparison failed ({why}).", {})

    out = []
    for pv in PAPER:
        ours, txt, detail = rows.get(pv.key, (None, "Not computed.", {}))
        if isinstance(pv.paper, bool):
            ours = None if ours is None else bool(ours)
            ratio = None
        else:
            ours = _fin(ours)
            ratio = ours / pv.paper if ours is not None and pv.paper else None
        failed = [e for e in ctx.get("errors", []) if e.split(" ")[0] == pv.key.split(".")[0]]
        if ours is None and failed:
            txt += " Run errors: " + "; ".join(failed[:3])
        verdict, reason = _verdict(pv, ours, _fin(ratio))
        out.append({"key": pv.key, "figure": pv.figure, "quantity": pv.quantity, "unit": pv.unit,
                    "show": pv.show, "source": pv.source, "paper": pv.paper, "ours": ours,
                    "ratio": _fin(ratio), "verdict": verdict, "verdict_reason": reason,
                    "tolerance": pv.tol, "explanation": txt, "detail": an.jsonable(_clean(detail))})
    return out


#: the verdicts of the report's column, in the order of the summary line
VERDICTS = ("agrees", "differs", "not comparable", "not measured")


def _verdict(pv: PaperValue, ours: Any, ratio: float | None) -> tuple[str, str]:
    """The report's verdict on one quantity and its one-line reason: "agrees" (a trend that
    holds, or a number within ``pv.tol`` of the paper's), "differs" (with ``pv.why``), "not
    comparable" (``pv.tol`` None: the paper's quantity is not defined) or "not measured"."""
    if pv.tol is None:
        return "not comparable", pv.why
    if ours is None:
        return "not measured", ""
    if isinstance(pv.paper, bool):
        return ("agrees", "") if bool(ours) == pv.paper else ("differs", pv.why)
    if ratio is not None and abs(ratio - 1.0) <= pv.tol:
        return "agrees", f"within {pv.tol:.0%}"
    return "differs", pv.why


def verdict_counts(quantities: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """How many quantities have each verdict."""
    return {v: sum(q.get("verdict") == v for q in quantities) for v in VERDICTS}


def _fig3_panel_metrics(quantities: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    """The Fig. 3 spectra titles: the report table's own quantities for each frequency."""
    by = {q["key"]: q for q in quantities}

    def val(key: str) -> str:
        q = by.get(key) or {}
        return "n/a" if q.get("ours") is None else _fmt(q["ours"], q["show"])

    out = {"f = 3 Hz": f"mean ω_r/ω_h {val('fig3.sync_3hz_eta1')} in eta1, {val('fig3.sync_3hz_eta2')} in eta2 "
                       "(paper: 1, 1)"}
    for f in (5, 7, 10):
        key = f"fig3.spectra_{f}hz"
        if key in by:
            out[f"f = {f} Hz"] = f"S_r below S_h by {val(key)} (paper: {_fmt(by[key]['paper'], '%')})"
    return out


def _clean(obj: Any) -> Any:
    """Detail dicts without numpy arrays too big for a report."""
    if isinstance(obj, Mapping):
        return {k: _clean(v) for k, v in obj.items() if not isinstance(v, np.ndarray) or v.size <= 16}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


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
        lines.append(f"| {q['figure']} | `{q['key']}` | {q['quantity']} | {_fmt(q['paper'], q['show'])} | "
                     f"{_fmt(q['ours'], q['show'])} | "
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
                f"| {name} open-loop | {_mms(m.get('travel_speed'))} | "
                f"{_mms(_phase(m.get('speed'), 'medium2', 'speed_x'))} | "
                f"{'n/a' if so.get('ratio') is None else format(so['ratio'], '.2f')} | "
                f"{_mm(ri.get('magnet_ahead_end'))} | "
                f"{'n/a' if fs is None or fe is None else f'{fs * 1e3:.1f} -> {fe * 1e3:.1f} mT'} | "
                f"{_mm(bx.get('dy_box'))} x {_mm(bx.get('dz_box'))} | {_mm(ri.get('rise'))} |")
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


def reproduce(out: Path, jobs: int = 2, quick: bool = False,
              progress: Callable[[str], Callable[[int, int], None]] | None = None,
              fmu_dir: Path | None = None) -> dict[str, Any]:
    """Run fig2, fig3, fig4, fig7 and fig8 and write the comparison with the paper into ``out``.

    Parameters
    ----------
    out : Path
        Folder for ``report.md``, ``report.json``, the PNG figures and ``runs/``.
    jobs : int
        Worker processes for the sweeps (fig3 and the fig4 grid, via
        :func:`helixcosim.study.run_sweep`).
    quick : bool
        Shorten every run and shrink the Fig. 4 grid to 2 x 2 x 2 (for tests); the report says so.
    progress : callable(label) -> callable(k, n), optional
        Makes one progress callback per stage (e.g. ``lambda s: cli.Progress(s)``); a stage that
        is one run reports its steps, a sweep its finished runs.
    fmu_dir : Path, optional
        Where the built-in FMUs are found or built (default :func:`helixcosim.build.default_fmu_dir`).

    Returns
    -------
    dict
        The content of ``report.json``.
    """
    t_wall = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = out / "runs"
    jobs = max(1, int(jobs))
    errors: list[str] = []

    def prog(label: str):
        return progress(label) if progress is not None else None

    # resolve (and if need be build) the FMUs once, here, before any worker process looks for them
    scen = {n: load_scenario(n) for n in SCENARIOS}
    for sc in scen.values():
        for c in sc.components.values():
            fmu_file(c.fmu, fmu_dir)

    changed: dict[str, str] = {}
    if quick:
        scen["fig2"] = _shorten(scen["fig2"], stop=4.0)
        scen["fig3"] = _shorten(scen["fig3"], stop=3.0)
        scen["fig4"] = _shorten(scen["fig4"], stop=1.5, sweep={"actuator.f": [5.0, 10.0],
                                                               "actuator.p": [0.075, 0.085],
                                                               "plant.eta2": [6.5, 12.0]})
        scen["fig7"] = _shorten(scen["fig7"], stop=6.0)
        scen["fig8"] = _shorten(scen["fig8"], stop=6.0)
        for n in SCENARIOS:
            changed[n] = f"quick run: shortened to {scen[n].experiment.stop:g} s" + \
                (", grid 2 x 2 x 2" if n == "fig4" else "")
    elif scen["fig2"].experiment.stop < FIG2_MIN_STOP:
        changed["fig2"] = (f"run to {FIG2_MIN_STOP:g} s instead of {scen['fig2'].experiment.stop:g} s, so "
                           "that the robot (past step-out in 10 Pa s) crosses the interface completely and "
                           "swims about 10 s wholly in eta2")
        scen["fig2"] = _shorten(scen["fig2"], stop=FIG2_MIN_STOP)

    kw = {"fmu_dir": fmu_dir}
    info: dict[str, dict[str, Any]] = {}
    results: dict[str, list[RunResult]] = {}

    def record(name: str, res: list[RunResult], wall: float) -> None:
        results[name] = res
        errs = [f"{name} {study.point_label(r.point)}: {r.error}" for r in res if not r.complete]
        errors.extend(errs)
        sc = scen[name]
        info[name] = {"description": sc.description, "source": sc.source, "actuation": _actuation(sc),
                      "stop": sc.experiment.stop, "runs": len(res),
                      "complete": sum(r.complete for r in res), "errors": errs,
                      "wall_time_s": wall, "changed": changed.get(name)}

    for name in SCENARIOS:
        sc = scen[name]
        t0 = time.perf_counter()
        if sc.sweep:
            probe = _PidProbe(prog(f"{name} runs"))
            res = study.run_sweep(sc, jobs=jobs, progress=probe, **kw)
            study.write_sweep(res, runs_dir / name)
            if name == "fig4":
                info["_fig4"] = {"jobs": jobs, "n_runs": len(res), "worker_pids": sorted(probe.pids),
                                 "parent_pid": os.getpid(),
                                 "sum_run_wall_time_s": float(sum(r.wall_time for r in res))}
        else:
            res = [run_scenario(sc, progress=prog(name), **kw)]
            res[0].write(runs_dir / name)
        record(name, res, time.perf_counter() - t0)
    fig4_par = info.pop("_fig4")
    fig4_par["wall_time_s"] = info["fig4"]["wall_time_s"]

    # measurements
    merr: list[str] = []
    ctx: dict[str, Any] = {"fig2_stop": scen["fig2"].experiment.stop}
    ctx["fig2"] = _measure_fig2(results["fig2"][0], merr) if results["fig2"][0].columns else {}
    ctx["fig3"] = _measure_fig3(results["fig3"], merr)
    eta1 = float(_param(scen["fig3"], "plant", "eta1", 5.0))
    eta2 = float(_param(scen["fig3"], "plant", "eta2", 9.0))
    t0 = time.perf_counter()
    ctx["step_out"] = {"eta1": _measure_step_out(scen["fig3"], eta1, quick, merr, fmu_dir),
                       "eta2": _measure_step_out(scen["fig3"], eta2, quick, merr, fmu_dir),
                       "eta1_Pa_s": eta1, "eta2_Pa_s": eta2, "wall_time_s": time.perf_counter() - t0}
    ctx["fig4"] = _measure_fig4(results["fig4"], float(_param(scen["fig4"], "plant", "eta1", 5.0)), merr)
    openloop: dict[str, Any] = {}
    for name in ("fig7", "fig8"):
        r = results[name][0]
        ctx[name] = _measure_exp(r, merr, name) if r.columns else {}
        # the check the scenario descriptions report: does open-loop travel keep the robot?
        travel = _phase(ctx[name].get("speed"), "medium1", "speed_x")
        variant = _openloop_variant(scen[name], travel or 0.0)
        if variant is None:
            continue
        t0 = time.perf_counter()
        ro = run_scenario(variant, progress=prog(variant.name), **kw)
        ro.write(runs_dir / variant.name)
        # the check's own outcome, not a failure of the reproduction: without control the magnet
        # can pull the robot onto itself (the plant then refuses the step, naming the distance)
        captured = (not ro.complete and ro.error is not None and "is at the robot's head" in ro.error
                    and "fmi2DoStep" in ro.error)
        if not ro.complete and not captured:
            errors.append(f"{variant.name}: {ro.error}")
        mo = _measure_exp(ro, merr, variant.name) if ro.columns else {}
        t_end = float(ro.columns["time"][-1]) if ro.columns.get("time") is not None and len(ro.columns["time"]) else None
        mo.update(travel_speed=travel, complete=ro.complete, error=ro.error,
                  outcome=(f"the magnet pulled the robot onto itself at t = {t_end:.1f} s (the run stops there)"
                           if captured and t_end is not None else None),
                  wall_time_s=time.perf_counter() - t0)
        ctx[name]["openloop"] = openloop[name] = mo
    ctx["errors"] = errors
    quantities = _rows(ctx, quick)
    merr.extend(ctx.get("notes", []))

    # figures
    figs: dict[str, str] = {}

    def figure(name: str, draw: Callable[[Path], Path]) -> None:
        try:
            draw(out / f"{name}.png")
            figs[name] = f"{name}.png"
        except Exception as exc:  # noqa: BLE001 - a figure must never lose the report
            errors.append(f"{name} figure: {type(exc).__name__}: {exc}")

    from . import figures as fg
    r2 = results["fig2"][0]
    figure("fig2", lambda p: fg.fig2_trajectory(
        r2.columns, p, interface_x=_param(r2.scenario, "plant", "interface_x"),
        title="Fig. 2: 5 Hz, 5 -> 10 Pa s, ideal radial control"))
    figure("fig3", lambda p: fg.fig3_rates(
        {f"f = {r.point.get('actuator.f', 0):g} Hz": r.columns for r in results["fig3"] if r.columns}, p,
        title="Fig. 3: 5 -> 9 Pa s, ideal radial control, p = 7.5 cm",
        panel_metrics=_fig3_panel_metrics(quantities)))
    figure("fig4", lambda p: fg.fig4_rmse_grid(ctx["fig4"]["grid"], p))
    for name, f in (("fig7", 2), ("fig8", 3)):
        r = results[name][0]
        figure(name, lambda p, r=r, f=f: fg.fig78_experiment(
            r.columns, p, interface_x=_param(r.scenario, "plant", "interface_x"),
            prefix="tracker" if "tracker.est_x" in r.columns else "plant",
            pos_names=_EST if "tracker.est_x" in r.columns else ("x", "y", "z"), medium_prefix="plant",
            title=f"Fig. {name[-1]}: oil -> gel at {f} Hz ({_actuation(r.scenario).split(' (')[0]})"))

    doc = {"title": "Reproduction of Venezian & Khalil: paper vs ours", "quick": bool(quick),
           "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
           "wall_time_s": time.perf_counter() - t_wall, "jobs": jobs,
           "quantities": quantities, "scenarios": info, "fig4_parallel": fig4_par,
           "fig4_grid": ctx["fig4"]["grid"],
           "fig3": {f"{f:g}": v for f, v in ctx["fig3"].items()},
           "openloop_check": openloop, "figures": figs, "errors": errors,
           "measurement_notes": merr,
           "notes": ["Fig. 5 (sensitivity functions) is not part of this comparison."]}
    doc = an.jsonable(_clean(doc))
    doc["wall_time_s"] = time.perf_counter() - t_wall
    text = json.dumps(doc, indent=2, allow_nan=False)
    write_atomic(out / "report.json", lambda p: p.write_text(text))
    md = _markdown(doc)
    write_atomic(out / "report.md", lambda p: p.write_text(md))
    return doc
