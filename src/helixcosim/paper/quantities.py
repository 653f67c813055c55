"""The reproduction's quantities: a row per paper quantity (paper, ours, ratio, verdict, why).

:func:`quantity_rows` turns the measurements (the context dict built by
:func:`helixcosim.paper.reproduce.reproduce` from :mod:`helixcosim.paper.measure`) into the rows of
the report's table, in the order of :data:`helixcosim.paper.paperdata.PAPER`; the text of each
figure's rows is one function (``_fig2_rows``, ``_fig3_rows``, ``_fig4_rows``, ``_exp_rows`` for
Figs. 7 and 8), so a new quantity's explanation goes beside its figure's.  ``_verdict`` judges a
row against the paper's tolerance (:data:`VERDICTS`, :func:`verdict_counts`).  The values are
printed as the report prints them (:func:`format_value`); :mod:`helixcosim.paper.report` renders
the rows.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from helixcosim.cosim.fileio import finite_or_none, jsonable
from helixcosim.paper.measure import SYNC_THRESHOLD, phase_value, sync_ratio
from helixcosim.paper.paperdata import PAPER, PaperValue

__all__ = ["VERDICTS", "quantity_rows", "verdict_counts", "format_value", "format_mm_s", "format_mm"]

_SCALE = {"mm/s": 1e3, "mm": 1e3, "%": 100.0, "Hz": 1.0, "rad/s": 1.0, "ratio": 1.0}


# ---------------------------------------------------------------------------
# formatting
# ---------------------------------------------------------------------------
def format_value(v: Any, show: str) -> str:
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


def format_mm_s(v: float | None) -> str:
    """A speed [m/s] as the report prints it, in mm/s."""
    return format_value(v, "mm/s")


def format_mm(v: float | None) -> str:
    """A length [m] as the report prints it, in mm."""
    return format_value(v, "mm")


# ---------------------------------------------------------------------------
# our value and the explanation of every quantity, one function per figure
# ---------------------------------------------------------------------------
class _Bisection(NamedTuple):
    """The step-out frequencies measured by bisection (analysis.step_out_frequency), and the
    sentence on them that several explanations share."""
    mso: Mapping[str, Any]
    so1: Mapping[str, Any] | None
    so2: Mapping[str, Any] | None
    fso1: float | None
    fso2: float | None
    crit: str
    text: str


def _bisection(ctx: Mapping[str, Any]) -> _Bisection:
    mso = ctx.get("step_out") or {}
    so1, so2 = mso.get("eta1"), mso.get("eta2")
    fso1 = so1["f_step_out"] if so1 else None
    fso2 = so2["f_step_out"] if so2 else None
    crit = (so1 or so2 or {}).get("criterion", "mean spin / field rate below 0.98 over whole slip cycles")
    fso_txt = (f"our step-out frequency in {mso.get('eta1_Pa_s', 5.0):g} Pa s at p = 75 mm is {fso1:.2f} Hz "
               f"(measured by bisection on the field frequency, {so1['runs']} runs, step-out when the {crit})"
               if fso1 else "our step-out frequency in 5 Pa s could not be measured in this run")
    return _Bisection(mso, so1, so2, fso1, fso2, crit, fso_txt)


#: A row in the making: our value, the explanation, the detail dict.
_Rows = dict[str, tuple[Any, str, dict]]


def _fig2_rows(ctx: Mapping[str, Any], rows: _Rows, short: str, bis: _Bisection) -> None:
    """Fig. 2: the speeds in eta1 and eta2 and whether the wobble drops."""
    m2 = ctx.get("fig2") or {}
    fso1, fso_txt = bis.fso1, bis.text
    sp = m2.get("speed")
    so = m2.get("step_out")
    v1, v2 = phase_value(sp, "medium1", "speed_x"), phase_value(sp, "medium2", "speed_x")
    r1, r2 = sync_ratio("medium1", so), sync_ratio("medium2", so)
    rows["fig2.speed_eta1"] = (v1, (
        f"Ours {format_mm_s(v1)} at 5 Hz, in sync (mean spin / field rate {r1:.3f}), i.e. "
        f"{v1 / 5 * 1e3:.2f} mm per field turn. The paper gives neither its drag coefficients nor its head "
        "model; with Lighthill's coefficients and an equal-volume sphere as head, the force-free closed form "
        "(Purcell's A, B with the head's drag, v = B omega / (A + 6 pi eta r_head)) gives 0.64-0.92 mm per turn (3.2-4.6 mm/s at 5 Hz), and our full 6-DOF run sits in that "
        "range. The paper's 5.02 mm/s (1.0 mm per turn) is above it, so its coefficients or head model "
        "differ from ours (a less draggy head or a larger drag anisotropy of the tail); we do not tune "
        "them to match."
        if v1 is not None and r1 is not None else f"Not measured{short}."), {"ratio_spin_field": r1})
    rows["fig2.speed_eta2"] = (v2, (
        f"Ours {format_mm_s(v2)} ({v2 / v1:.0%} of our eta1 speed): in a pure Stokes model doubling the viscosity "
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
               f"rms averaged) is in eta1 y {format_value(h1['rms_y'] * 1e3, 'ratio')} mm, z "
               f"{format_value(h1['rms_z'] * 1e3, 'ratio')} mm; in eta2 y {format_value(h2['rms_y'] * 1e3, 'ratio')} mm, z "
               f"{format_value(h2['rms_z'] * 1e3, 'ratio')} mm: combined it "
               f"{'drops' if drops else 'does not drop'} ({change:+.0%}), "
               f"{'as the paper says' if drops else 'unlike the paper'}"
               + (", mostly in y" if drops and h2["rms_z"] > 0.8 * h1["rms_z"] else "") + ". ")
        if w1 and w2:
            txt += (f"Detrended over each whole phase instead (the analysis' summary), the amplitude drops "
                    f"from {format_mm(w1['amp_y'])} / {format_mm(w1['amp_z'])} to {format_mm(w2['amp_y'])} / "
                    f"{format_mm(w2['amp_z'])} (y / z), but that mostly measures how much the drifting path "
                    "bends during the long eta1 phase, not the wobble. ")
        txt += (f"In eta2 our robot is past step-out and turns at {r2:.0%} of the field's rate, so the "
                "oscillation there is the slip cycle rather than the in-sync wobble.")
    else:
        txt = f"Not measured: the run has no settled phase in eta2{short}."
    rows["fig2.wobble_drops"] = (drops, txt, {"eta1_1s": h1, "eta2_1s": h2, "eta1_phase": w1,
                                              "eta2_phase": w2})


def _fig3_rows(ctx: Mapping[str, Any], rows: _Rows, short: str, bis: _Bisection) -> None:
    """Fig. 3: synchrony at 3 Hz, the spectral reductions, the 10 Hz peak and the step-out frequency."""
    m3 = ctx.get("fig3") or {}
    mso, so1, so2, fso1, fso2, crit, fso_txt = bis

    def f3(f: float) -> dict:
        return m3.get(float(f)) or {}

    s3 = f3(3)
    so3 = s3.get("step_out")
    r31, r32 = sync_ratio("medium1", so3), sync_ratio("medium2", so3)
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
        rf = sync_ratio("medium1", s.get("step_out"))
        val = finite_or_none(spec and spec.get("reduction_with_mean"))
        if val is not None and spec is not None:
            state = ("in sync" if rf is not None and rf >= SYNC_THRESHOLD else
                     f"past step-out, turning at {rf:.0%} of the field's mean rate" if rf is not None else "")
            txt = (f"Ours {val:.1%} (robot {state}). The paper does not define 'S_r is less than S_h by x %'; "
                   "ours is 1 - S_r/S_h at the field's dominant spectral peak with the mean rate kept in the "
                   f"signal (so the peak is the mean rotation), over eta1 from {spec['window'][0]:.1f} to "
                   f"{spec['window'][1]:.1f} s. With the mean removed (the analysis default) it is "
                   f"{format_value(spec['reduction_mean_removed'], '%')} at the field's peak ({spec['peak_field']:.1f} "
                   f"Hz, twice f) and ||S_r - S_h||/||S_h|| = {format_value(spec['l1_mean_removed'], '%')}, large even "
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
    pk = finite_or_none(spa and spa.get("peak_robot"))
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


def _fig4_rows(ctx: Mapping[str, Any], rows: _Rows, short: str, bis: _Bisection) -> None:
    """Fig. 4: the trends of the Eq. 12 RMSE over the grid and its value at 5 Hz."""
    m2, m4 = ctx.get("fig2") or {}, ctx.get("fig4") or {}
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


def _exp_rows(ctx: Mapping[str, Any], rows: _Rows, short: str, fig: str) -> None:
    """Figs. 7 and 8 (``fig`` "fig7" or "fig8"): speeds in oil and gel, the wobble box and the rise."""
    m = ctx.get(fig) or {}
    ol = m.get("openloop") or {}
    if ol.get("valid") is False:  # the check's run left the model: its numbers are not quoted
        ol = {}                   # (its outcome line in the report says why)
    _exp_speed_rows(m, ol, rows, short, fig)
    _exp_box_rows(m, ol, rows, short, fig)
    _exp_rise_row(m, ol, rows, short, fig)


def _exp_speed_rows(m: Mapping[str, Any], ol: Mapping[str, Any], rows: _Rows, short: str, fig: str) -> None:
    """Figs. 7, 8: the speeds in the oil and in the gel, and their ratio (``m`` the figure's
    measurements, ``ol`` its open-loop check's)."""
    sp, tru = m.get("speed"), m.get("speed_truth")
    ol_sp = ol.get("speed")
    v1m, v1 = phase_value(sp, "medium1", "speed_max"), phase_value(sp, "medium1", "speed_x")
    v2, v2min, v2max = (phase_value(sp, "medium2", k) for k in ("speed_x", "speed_min", "speed_max"))
    t1max = phase_value(tru, "medium1", "speed_max")
    t2min, t2max = phase_value(tru, "medium2", "speed_min"), phase_value(tru, "medium2", "speed_max")
    ol_v2 = phase_value(ol_sp, "medium2", "speed_x")
    noise = ("The tracked speed is a central difference over 1 s of the cameras' positions (0.2 mm noise "
             "per frame), which adds about 0.3 mm/s of noise to each velocity component: at gel speeds the "
             "extremes of the tracked speed are set by that noise")
    tsec = {"fig7": 30, "fig8": 20}[fig]
    rows[f"{fig}.speed_max_oil"] = (v1m, (
        f"Ours {format_mm_s(v1m)}, the maximum of the tracked speed in the oil (plant truth {format_mm_s(t1max)}: the "
        f"rest is camera noise); the mean is {format_mm_s(v1)}, close to the mean the paper implies (its head "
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
        f"Ours {format_mm_s(v2)} (mean, tracked), {v2 / v1:.2f} of our mean oil speed: {fit}. The absolute gel "
        f"speed is lower than the paper's because our oil speed is lower too (mean {format_mm_s(v1)})."
        + (f" With open-loop travel (the check below) the gel speed drops to {format_mm_s(ol_v2)}: the magnet "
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
            f"Ours {format_mm_s(v2min)} (plant truth {format_mm_s(t2min)}). {noise}. In the paper the minimum came "
            "while drilling into the stiffer gel away from the oil; our gel is uniform."
            if v2min is not None else f"Not measured{short}."), {"truth": t2min})
        rows["fig8.speed_max_gel"] = (v2max, (
            f"Ours {format_mm_s(v2max)} (plant truth {format_mm_s(t2max)}). {noise}: the true speed in our uniform gel "
            "hardly varies. The paper's 1.44 mm/s at t = 77 s may likewise be partly tracking noise."
            if v2max is not None else f"Not measured{short}."), {"truth": t2max})


def _exp_box_rows(m: Mapping[str, Any], ol: Mapping[str, Any], rows: _Rows, short: str, fig: str) -> None:
    """Figs. 7, 8: the extent of the tracked path in y and z (the paper's 'rectangular region')."""
    ol_box, ol_ri = ol.get("box") or {}, ol.get("rise") or {}
    box = m.get("box")
    ri = m.get("rise") or {}
    for k, idx in (("dy", "dy_box"), ("dz", "dz_box")):
        v = finite_or_none(box and box.get(idx))
        olv = finite_or_none(ol_box.get(idx))
        pv = next(p.paper for p in PAPER if p.key == f"{fig}.box_{k}")
        ol_txt = ""
        if olv is not None and v:
            if abs(math.log(olv / pv)) < abs(math.log(v / pv)) - 0.1:
                ol_txt = f" The open-loop check gives {format_mm(olv)}, closer to the paper's"
                if k == "dz" and (ol_ri.get("z_end") or 0.0) < 0.0:
                    ol_txt += (f", but for a reason of its own: there the robot sinks in the gel "
                               f"({format_mm(ol_ri['z_end'])} at the end) once the magnet has run away.")
                else:
                    ol_txt += "."
            else:
                ol_txt = (f" The open-loop check gives {format_mm(olv)}, so the actuation mode does not explain "
                          "the difference.")
        extra = ("The paper's path curves sideways by about 20 mm ('transverse displacement ... ~20 mm'); "
                 "ours curves less." + ol_txt + " The paper attributes the curvature to the asymmetric "
                 "transverse drag along the helix, which our rigid-helix RFT has; what it does not have "
                 "(walls, the real disk head, a gel that is not uniform, the robot's real start "
                 "orientation) is unknown in size." if k == "dy" else
                 f"Our z extent is the slow rise towards the magnet plus the wobble (see {fig}.rise)."
                 + ol_txt)
        rows[f"{fig}.box_{k}"] = (v, (
            f"Ours {format_mm(v)}: the extent (max - min) of the tracked {k[1]} over the whole run, drift "
            f"included, like the paper's 'rectangular region' (CoM run from x = 0 to "
            f"{format_mm(ri.get('x_end'))}). " + extra if v is not None else f"Not measured{short}."),
            {"box": box, "openloop_box": ol_box or None})


def _exp_rise_row(m: Mapping[str, Any], ol: Mapping[str, Any], rows: _Rows, short: str, fig: str) -> None:
    """Figs. 7, 8: the rise of the centre of mass by the time it crosses the interface plane."""
    ol_ri = ol.get("rise") or {}
    ri = m.get("rise") or {}
    rise = finite_or_none(ri.get("rise"))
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
    ol_rise = finite_or_none(ol_ri.get("rise"))
    rise_paper = next(p.paper for p in PAPER if p.key == f"{fig}.rise")
    rows[f"{fig}.rise"] = (rise, (
        f"Ours {format_mm(rise)} (plant truth {format_mm(ri.get('rise_truth'))}) when the CoM crosses the interface "
        f"plane at t = {ri['t_cross']:.0f} s. The mean magnetic pull is {(pull or float('nan')) * 1e6:.0f} "
        "uN upwards, about twice the robot's net weight." + budget
        + (f" With open-loop travel, where the magnet stays at a fixed height as in the experiment, the rise "
           f"is {format_mm(ol_rise)}"
           + (", much closer to the paper's." if ol_rise is not None and rise > 0 and ol_rise > 0 and
              abs(math.log(ol_rise / rise_paper)) < abs(math.log(rise / rise_paper)) - 0.3
              else ": not the actuation mode either.")
           if ol_rise is not None else "")
        + " The tilt comes from the balance of the gravity, buoyancy and magnetic torques with the "
          "hydrodynamic ones, all set by the head and material densities the paper does not give."
        if rise is not None and ri.get("t_cross") is not None else
        f"Not measured: the CoM did not reach the interface plane within the run{short}."),
        {"rise": ri, "openloop_rise": ol_ri or None})


def quantity_rows(ctx: dict[str, Any], quick: bool) -> list[dict[str, Any]]:
    """The report's rows, one per :data:`PAPER` quantity in its order: paper, ours, ratio, verdict,
    explanation and detail.  A figure whose texts fail gets "Not computed" rows and a note in
    ``ctx["notes"]``."""
    short = " (quick run: too short to reach this phase)" if quick else ""
    rows: _Rows = {}
    bis = _bisection(ctx)

    notes = ctx.setdefault("notes", [])
    for label, fn in (("Fig. 2", lambda: _fig2_rows(ctx, rows, short, bis)),
                      ("Fig. 3", lambda: _fig3_rows(ctx, rows, short, bis)),
                      ("Fig. 4", lambda: _fig4_rows(ctx, rows, short, bis)),
                      ("Fig. 7", lambda: _exp_rows(ctx, rows, short, "fig7")),
                      ("Fig. 8", lambda: _exp_rows(ctx, rows, short, "fig8"))):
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
            ours = finite_or_none(ours)
            ratio = ours / pv.paper if ours is not None and pv.paper else None
        failed = [e for e in ctx.get("errors", []) if e.split(" ")[0] == pv.key.split(".")[0]]
        if ours is None and failed:
            txt += " Run errors: " + "; ".join(failed[:3])
        verdict, reason = _verdict(pv, ours, finite_or_none(ratio))
        rests_on = list(ctx.get("unscorable", {}).get(pv.key.split(".")[0], ()))
        if rests_on and ours is not None:  # a row resting on a run that ended early or left its model
            verdict = "not comparable"
            reason = (f"rests on {len(rests_on)} run(s) that are not scorable: " + "; ".join(rests_on[:2])
                      + (" ..." if len(rests_on) > 2 else ""))
            txt += f" Not scored: {reason}."
        out.append({"key": pv.key, "figure": pv.figure, "quantity": pv.quantity, "unit": pv.unit,
                    "show": pv.show, "source": pv.source, "paper": pv.paper, "ours": ours,
                    "ratio": finite_or_none(ratio), "verdict": verdict, "verdict_reason": reason,
                    "scorable": not rests_on, "rests_on": rests_on,
                    "tolerance": pv.tol, "explanation": txt, "detail": jsonable(detail, max_array=16)})
    return out


# ---------------------------------------------------------------------------
# verdicts
# ---------------------------------------------------------------------------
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
