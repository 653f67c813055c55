"""The reproduction's measurements: our value of every paper quantity, computed from the runs.

One ``measure_*`` function per built-in scenario (fig2, fig3, fig4, and figs. 7/8 as
``measure_exp``) turns a scenario's :class:`~helixcosim.cosim.master.RunResult` into a plain dict of
numbers with :mod:`helixcosim.analysis`; :func:`measure_step_out` runs its own co-simulations (a
bisection on the field frequency) and :func:`openloop_variant` makes the open-loop check's
scenario.  A measurement that cannot be taken is None, its reason appended to ``errs``.  The driver
(:func:`helixcosim.paper.reproduce.reproduce`) calls these; the report's texts
(:mod:`helixcosim.paper.quantities`) read their dicts, with :func:`phase_value` and
:func:`sync_ratio`.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from helixcosim.cosim.fileio import finite_or_none

from helixcosim import analysis as an
from helixcosim.studies import study
from helixcosim.cosim.master import RunResult, run_scenario
from helixcosim.cosim.scenario import Component, Scenario

__all__ = ["SYNC_THRESHOLD", "TRACKED_POSITIONS", "scenario_variant", "scenario_param", "phase_value",
           "sync_ratio", "measure_fig2", "measure_fig3", "measure_fig4", "measure_exp", "measure_step_out",
           "openloop_variant"]

#: Mean spin/field rotation-rate ratio below which a robot counts as stepped out [1].
SYNC_THRESHOLD = 0.95
#: The tracker's position estimates (Figs. 7, 8 are measured on them when they are recorded).
TRACKED_POSITIONS = ("est_x", "est_y", "est_z")


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------
def scenario_variant(sc: Scenario, stop: float | None = None, sweep: Mapping | None = None,
             params: Mapping[str, Mapping[str, Any]] | None = None) -> Scenario:
    """A copy of ``sc`` with another stop time, sweep or component parameters."""
    ex = sc.experiment if stop is None else dataclasses.replace(sc.experiment, stop=float(stop))
    comps = dict(sc.components)
    for unit, over in (params or {}).items():
        c = comps[unit]
        comps[unit] = Component(c.name, c.fmu, c.every, {**c.parameters, **over})
    return dataclasses.replace(sc, experiment=ex, components=comps,
                               sweep=sc.sweep if sweep is None else {k: tuple(v) for k, v in sweep.items()})


def scenario_param(sc: Scenario, unit: str, name: str, default: Any = None) -> Any:
    """The parameter ``name`` of the component ``unit`` as the scenario sets it, else ``default``."""
    comp = sc.components.get(unit)
    return default if comp is None else comp.parameters.get(name, default)


def measure_step_out(fig3: Scenario, eta: float, quick: bool, errs: list[str],
                      fmu_dir: Path | None) -> dict[str, Any] | None:
    """The step-out frequency in one medium, measured (:func:`helixcosim.analysis.step_out_frequency`):
    the fig3 set-up (ideal radial control, p = 75 mm) with the robot wholly in a fluid of ``eta``
    [Pa s], one co-simulation per trial frequency, judged over whole slip cycles."""
    base = scenario_variant(fig3, sweep={}, params={"plant": {"eta1": eta, "eta2": eta, "interface_x": 10.0}})
    base = dataclasses.replace(base, outputs=dataclasses.replace(
        base.outputs, variables=["plant.spin_rate", "plant.field_rate_x", "plant.field_rate_y",
                                 "plant.field_rate_z"], decimate=1))
    turns = 15.0 if quick else 30.0

    def run(f: float) -> Mapping[str, np.ndarray]:
        stop = round(an.T_SKIP + turns / f, 2)
        sc = scenario_variant(base, stop=stop, params={"actuator": {"f": float(f)}})
        res = run_scenario(sc, fmu_dir=fmu_dir)
        res.require_scorable(f"the run at f = {f:g} Hz")  # ended early or left its model: not measured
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


def phase_value(speed: Mapping | None, medium: str, key: str) -> float | None:
    """``speed[medium][key]`` of a :func:`helixcosim.analysis.mean_speed_per_medium` result, finite
    or None (also when the medium was not visited)."""
    if not speed or not speed.get(medium):
        return None
    return finite_or_none(speed[medium].get(key))


def sync_ratio(medium: str, so: Mapping | None) -> float | None:
    """The spin/field rate ratio in ``medium`` of a :func:`helixcosim.analysis.step_out` result,
    finite or None."""
    if not so or not so.get(medium):
        return None
    return finite_or_none(so[medium].get("ratio"))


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


def measure_fig2(res: RunResult, errs: list[str]) -> dict[str, Any]:
    """Fig. 2: speeds, wobble (per phase and over 1 s windows), step-out and RMSE per medium."""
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


def measure_fig3(results: Sequence[RunResult], errs: list[str]) -> dict[float, dict[str, Any]]:
    """Fig. 3, per field frequency [Hz]: speeds, step-out and the spectra in eta1 and after contact."""
    out: dict[float, dict[str, Any]] = {}
    for r in results:
        f = float(r.point.get("actuator.f", scenario_param(r.scenario, "actuator", "f", 3.0)))
        c = r.columns
        m: dict[str, Any] = {"f": f, "complete": r.complete, "valid": r.valid, "outcome": r.outcome}
        out[f] = m
        if "time" not in c or len(c["time"]) < 8:
            continue
        t_end = float(c["time"][-1])
        m["speed"] = sp = _safe(lambda: an.mean_speed_per_medium(c), errs, f"fig3 {f:g} Hz speed")
        m["step_out"] = _safe(lambda: an.step_out(c, threshold=SYNC_THRESHOLD), errs,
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


def measure_fig4(results: Sequence[RunResult], eta1_default: float, errs: list[str]) -> dict[str, Any]:
    """Fig. 4: the Eq. 12 RMSE of every grid run and its trends along f, p and the viscosity ratio."""
    grid = []
    for r in results:
        eta1 = float(scenario_param(r.scenario, "plant", "eta1", eta1_default))
        f = float(r.point.get("actuator.f", scenario_param(r.scenario, "actuator", "f", 3.0)))
        p = float(r.point.get("actuator.p", scenario_param(r.scenario, "actuator", "p", 0.075)))
        eta2 = float(r.point.get("plant.eta2", scenario_param(r.scenario, "plant", "eta2", 10.0)))
        rm = _safe(lambda: an.rotation_rmse(r.columns), errs, f"fig4 {study.point_label(r.point)} rmse") \
            if r.columns else None
        grid.append({"f": f, "p": p, "eta_ratio": round(eta2 / eta1, 6), "eta2": eta2,
                     "rmse": finite_or_none(rm), "complete": r.complete, "error": r.error,
                     "valid": r.valid, "outcome": r.outcome,
                     "wall_time_s": r.wall_time})
    return {"grid": grid, "trend_f": _trend(grid, "f"), "trend_p": _trend(grid, "p"),
            "trend_eta0": _trend(grid, "eta_ratio")}


def measure_exp(res: RunResult, errs: list[str], what: str) -> dict[str, Any]:
    """Figs. 7, 8: speeds, box and rise from the tracked positions (plant truth alongside)."""
    c = res.columns
    sc = res.scenario
    ix = float(scenario_param(sc, "plant", "interface_x", 0.048))
    tracked = "tracker.est_x" in c
    pref, names = ("tracker", TRACKED_POSITIONS) if tracked else ("plant", ("x", "y", "z"))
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
        if "actuator.magnet_x" in c and scenario_param(sc, "actuator", "mode", 2) in (0, 1):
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


def openloop_variant(sc: Scenario, travel: float) -> Scenario | None:
    """The same experiment with open-loop radial travel (mode 1) at ``travel`` m/s, if ``sc`` uses
    ideal radial control; None otherwise."""
    if int(scenario_param(sc, "actuator", "mode", 2)) != 2 or not travel > 0:
        return None
    v = scenario_variant(sc, params={"actuator": {"mode": 1, "travel_speed": float(travel), "preset": 0}})
    return dataclasses.replace(v, name=f"{sc.name}_openloop",
                               description=f"{sc.name} with open-loop radial travel (actuator mode 1) at "
                                           f"{travel * 1e3:.2f} mm/s, the robot's mean oil speed under "
                                           "ideal radial control")

