"""Run analysis, the robot's rotation against the field's: Eq. 12 RMSE, step-out and its frequency.

- :func:`rotation_rmse` / :func:`rotation_rmse_per_medium`: Eq. 12 of Venezian & Khalil, the RMSE
  between the field's and the robot's angular velocity about the lab x axis (Fig. 4);
- :func:`step_out`: whether the robot keeps up with the field (Eq. 11), overall and per medium;
- :func:`whole_slip_cycle_ratio` and :func:`step_out_frequency`: the step-out frequency measured by
  bisection on the field frequency, each trial a whole run (criterion :data:`STEP_OUT_RATIO`).

Import it through :mod:`helixcosim.analysis`, which re-exports its public names.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from helixcosim.analysis.columns import (FRAC_TOL, T_SKIP, Cols, axis_index, column, medium_masks,
                                         time_column, window_mask)

__all__ = ["rotation_rmse", "rotation_rmse_per_medium", "step_out", "whole_slip_cycle_ratio",
           "step_out_frequency", "STEP_OUT_RATIO"]


# ---------------------------------------------------------------------------
# Eq. 12: RMSE between the field's and the robot's angular velocity
# ---------------------------------------------------------------------------
def _rates(cols: Cols, prefix: str, axis: int | str) -> tuple[np.ndarray, np.ndarray]:
    k = "xyz"[axis_index(axis)]
    return column(cols, f"{prefix}.w{k}"), column(cols, f"{prefix}.field_rate_{k}")


def rotation_rmse(cols: Cols, prefix: str = "plant", axis: int | str = 0,
                  t_skip: float = T_SKIP, window: tuple[float, float] | None = None) -> float:
    """Eq. 12: RMSE = sqrt(mean((ω_h − ω_r)²)) about one lab axis.

    ω_h is the angular velocity of the field vector at the robot
    (``<prefix>.field_rate_<axis>``), ω_r the robot's lab-frame angular velocity
    (``<prefix>.w<axis>``), both [rad/s]; N is the number of samples after
    ``t_skip`` (or inside ``window``).

    In the radial position the field's own rate oscillates between 0.5× and 2×
    its mean, so even a robot in perfect sync shows a sizeable RMSE:
    use :func:`step_out` to decide synchrony.

    Parameters
    ----------
    cols : mapping of str to ndarray, each shape (n,)
        The run's results.
    prefix : str
        Component name of the plant.
    axis : {0, 1, 2, "x", "y", "z"}
        Lab axis (the paper's: x).
    t_skip : float
        Initial transient left out [s]; ignored when ``window`` is given.
    window : (float, float), optional
        Time window (t0, t1) [s], both ends included.

    Returns
    -------
    float
        RMSE [rad/s].
    """
    t = time_column(cols)
    wr, wh = _rates(cols, prefix, axis)
    m = window_mask(t, window, t_skip)
    return float(np.sqrt(np.mean((wh[m] - wr[m]) ** 2)))


def rotation_rmse_per_medium(cols: Cols, prefix: str = "plant", axis: int | str = 0,
                             t_skip: float = T_SKIP, frac_tol: float = FRAC_TOL,
                             ) -> dict[str, float | None]:
    """Eq. 12 over all samples after ``t_skip`` and over each medium separately.

    Parameters
    ----------
    cols, prefix, axis, t_skip
        As in :func:`rotation_rmse`.
    frac_tol : float
        Tolerance on the tail fraction (see :func:`medium_masks`).

    Returns
    -------
    dict
        ``"all"``, ``"medium1"``, ``"medium2"``, ``"transition"``: RMSE [rad/s]
        over the samples after ``t_skip`` in that set, or None when it has none.
    """
    t = time_column(cols)
    wr, wh = _rates(cols, prefix, axis)
    after = window_mask(t, None, t_skip)
    masks = medium_masks(cols, prefix, frac_tol)
    out: dict[str, float | None] = {}
    for key, m in (("all", np.ones_like(after)), *masks.items()):
        sel = after & m
        out[key] = float(np.sqrt(np.mean((wh[sel] - wr[sel]) ** 2))) if sel.any() else None
    return out


# ---------------------------------------------------------------------------
# step-out (Eq. 11)
# ---------------------------------------------------------------------------
def step_out(cols: Cols, prefix: str = "plant", threshold: float = 0.95, *,
             t_skip: float = T_SKIP, frac_tol: float = FRAC_TOL,
             robot_rate: str = "spin_rate",
             field_rate: Sequence[str] = ("field_rate_x", "field_rate_y", "field_rate_z"),
             ) -> dict[str, Any]:
    """Whether the robot keeps up with the rotating field, overall and per medium.

    ratio = |mean(ω_spin)| / mean(‖ω_field‖): the robot's mean rotation rate
    about its own axis (``spin_rate``) over the field's mean rotation rate (the
    norm of the field vector's angular velocity).  In sync the robot turns once
    per field turn, ratio ≈ 1; past step-out it slips (Adler:
    ratio = 1 − sqrt(1 − (ω_so/ω)²)), and ratio < ``threshold`` is reported as
    step-out.  The slip frequency (mean field rate − mean robot rate) / 2π is the
    beat that shows up in the robot's rate spectrum (:func:`spectral_peaks`).

    Note: a large Eq. 12 RMSE alone is *not* step-out in the radial position,
    where the field's own rate oscillates between 0.5× and 2× its mean (the field of a magnet spinning above the robot);
    only the mean rates decide.

    Parameters
    ----------
    cols : mapping of str to ndarray, each shape (n,)
        The run's results: ``<prefix>.<robot_rate>`` and ``<prefix>.<field_rate[i]>``
        [rad/s]; ``tail_fraction`` for the per-medium ratios (skipped if absent).
    prefix : str
        Component name of the plant.
    threshold : float
        Ratio below which the robot is out of sync [1].
    t_skip : float
        Initial transient left out [s].
    frac_tol : float
        Tolerance on the tail fraction (see :func:`medium_masks`).
    robot_rate : str
        Variable of the robot's rotation rate about its axis.
    field_rate : sequence of str
        Components of the field's angular velocity (their norm is used).

    Returns
    -------
    dict
        ``"all"``, ``"medium1"``, ``"medium2"``: None when there are no samples
        (or ``tail_fraction`` was not recorded), else a dict with ``ratio`` [1]
        (None if the field does not turn), ``robot_rate``, ``field_rate`` (means)
        [rad/s], ``slip_frequency`` [Hz], ``step_out`` (bool), ``n``;
        ``"step_out"``: True if any of them is out of sync;
        ``"threshold"``.
    """
    if not 0 < threshold <= 1:
        raise ValueError(f"threshold = {threshold!r} must lie in (0, 1]")
    t = time_column(cols)
    wr = column(cols, f"{prefix}.{robot_rate}")
    wh = np.linalg.norm(np.column_stack([column(cols, f"{prefix}.{v}") for v in field_rate]), axis=1)
    after = window_mask(t, None, t_skip)
    sets: dict[str, np.ndarray | None] = {"all": after}
    if f"{prefix}.tail_fraction" in cols:
        masks = medium_masks(cols, prefix, frac_tol)
        sets["medium1"] = after & masks["medium1"]
        sets["medium2"] = after & masks["medium2"]
    else:
        sets["medium1"] = sets["medium2"] = None
    out: dict[str, Any] = {}
    for key, sel in sets.items():
        if sel is None or not sel.any():
            out[key] = None
            continue
        r_mean = abs(float(np.mean(wr[sel])))
        h_mean = float(np.mean(wh[sel]))
        ratio = r_mean / h_mean if h_mean > 0 else None
        out[key] = {"ratio": ratio, "robot_rate": r_mean, "field_rate": h_mean,
                    "slip_frequency": (h_mean - r_mean) / (2 * np.pi),
                    "step_out": bool(ratio is not None and ratio < threshold),
                    "n": int(np.count_nonzero(sel))}
    out["step_out"] = any(v is not None and v["step_out"] for v in list(out.values()))
    out["threshold"] = float(threshold)
    return out


# ---------------------------------------------------------------------------
# step-out frequency, measured by bisection
# ---------------------------------------------------------------------------
#: The step-out criterion: the robot is out of sync when its mean rotation rate about its axis is
#: below this fraction of the field's mean rotation rate, over whole slip cycles [1].
STEP_OUT_RATIO = 0.98


def whole_slip_cycle_ratio(cols: Cols, prefix: str = "plant", *, t_skip: float = T_SKIP,
                           robot_rate: str = "spin_rate",
                           field_rate: Sequence[str] = ("field_rate_x", "field_rate_y", "field_rate_z"),
                           ) -> dict[str, Any]:
    """The robot's mean rotation rate over the field's, averaged over whole slip cycles.

    The slip angle φ(t) = ∫ (‖ω_field‖ − |ω_spin|) dt (after ``t_skip``) grows by 2π per slip
    cycle.  With at least one whole cycle the means are taken between the first and the last
    time φ first reaches a multiple of 2π (its running maximum: an in-sync robot's lag only
    oscillates), so a partial cycle (the robot catching up or falling
    behind) does not bias the ratio; with none the whole window is used (in sync, or slipping
    so slowly that the run is too short to tell: then the ratio is close to 1).

    Returns
    -------
    dict
        ``ratio`` [1] (None if the field does not turn), ``slip_cycles`` (whole cycles
        used), ``window`` [s], ``robot_rate``, ``field_rate`` [rad/s].
    """
    t = time_column(cols)
    wr = np.abs(column(cols, f"{prefix}.{robot_rate}"))
    wh = np.linalg.norm(np.column_stack([column(cols, f"{prefix}.{v}") for v in field_rate]), axis=1)
    sel = t >= t[0] + t_skip - 1e-12
    t, wr, wh = t[sel], wr[sel], wh[sel]
    if len(t) < 2:
        raise ValueError(f"fewer than 2 samples after t_skip = {t_skip!r} s")
    dt = np.diff(t)
    phi = np.concatenate([[0.0], np.cumsum(0.5 * (wh[1:] - wr[1:] + wh[:-1] - wr[:-1]) * dt)])
    # whole cycles of the running maximum: an in-sync robot's lag oscillates, and without the
    # maximum every oscillation across a multiple of 2 pi would count as a cycle
    cycles = np.floor(np.maximum.accumulate(phi) / (2 * np.pi))
    crossings = np.nonzero(np.diff(cycles) > 0)[0] + 1
    if len(crossings) >= 2:
        a, b = crossings[0], crossings[-1]
        n = len(crossings) - 1
    else:
        a, b, n = 0, len(t) - 1, 0

    def mean(w):
        return float(np.sum(0.5 * (w[a + 1:b + 1] + w[a:b]) * dt[a:b]) / (t[b] - t[a]))
    r_mean, h_mean = mean(wr), mean(wh)
    return {"ratio": (r_mean / h_mean) if h_mean > 0 else None, "slip_cycles": int(n),
            "window": [float(t[a]), float(t[b])], "robot_rate": r_mean, "field_rate": h_mean}


def step_out_frequency(run: Callable[[float], Cols], f_sync: float, f_slip: float, *,
                       threshold: float = STEP_OUT_RATIO, rel_tol: float = 2e-3, max_runs: int = 40,
                       ratio: Callable[[Cols], dict[str, Any]] | None = None) -> dict[str, Any]:
    """The step-out frequency, measured: bisection on the field frequency between ``f_sync``
    (in sync) and ``f_slip`` (out of sync), each trial a whole run ``run(f)`` judged by
    :func:`whole_slip_cycle_ratio` (out of sync when the ratio is below ``threshold``).

    Parameters
    ----------
    run : callable
        ``run(f)`` [Hz] -> the run's columns (the robot's ``spin_rate`` and the field's
        ``field_rate_*``).
    f_sync, f_slip : float
        The bracket [Hz]; both ends are checked (a ValueError names the one that is not what
        it should be).
    threshold, rel_tol, max_runs : float, float, int
        The criterion [1]; the bracket's relative width at which to stop [1]; the most runs.
    ratio : callable, optional
        ``ratio(cols)`` -> a dict with ``ratio`` (default :func:`whole_slip_cycle_ratio`).

    Returns
    -------
    dict
        ``f_step_out`` [Hz] (the bracket's midpoint), ``bracket`` [Hz], ``rel_width``,
        ``threshold``, ``criterion`` (text), ``trials`` (f, ratio, in sync) and ``runs``.
    """
    if not 0 < threshold <= 1:
        raise ValueError(f"threshold = {threshold!r} must lie in (0, 1]")
    if not (math.isfinite(f_sync) and math.isfinite(f_slip) and 0 < f_sync < f_slip):
        raise ValueError(f"the bracket f_sync = {f_sync!r} Hz, f_slip = {f_slip!r} Hz must satisfy "
                         "0 < f_sync < f_slip")
    judge = ratio or whole_slip_cycle_ratio
    trials: list[dict[str, Any]] = []

    def in_sync(f: float) -> bool:
        res = judge(run(f))
        r = res["ratio"]
        ok = r is not None and r >= threshold
        trials.append({"f": float(f), "ratio": r, "in_sync": bool(ok),
                       "slip_cycles": res.get("slip_cycles")})
        return ok

    if not in_sync(f_sync):
        raise ValueError(f"f_sync = {f_sync!r} Hz is not in sync (ratio {trials[-1]['ratio']!r} < {threshold})")
    if in_sync(f_slip):
        raise ValueError(f"f_slip = {f_slip!r} Hz is in sync (ratio {trials[-1]['ratio']!r} >= {threshold})")
    lo, hi = float(f_sync), float(f_slip)
    while (hi - lo) / hi > rel_tol and len(trials) < max_runs:
        mid = 0.5 * (lo + hi)
        if in_sync(mid):
            lo = mid
        else:
            hi = mid
    return {"f_step_out": 0.5 * (lo + hi), "bracket": [lo, hi], "rel_width": (hi - lo) / hi,
            "threshold": float(threshold), "runs": len(trials), "trials": trials,
            "criterion": f"mean spin rate / mean field rate < {threshold:g} over whole slip cycles"}
