"""Headline figures of a co-simulation run, computed from its recorded columns.

Every function here is pure (numpy and scipy only) and reads a run's results as
a mapping ``cols: dict[str, ndarray]`` of equal-length 1-D arrays: ``"time"``
[s] plus ``"<component>.<variable>"`` for each recorded variable, e.g.
``"plant.x"`` [m], ``"plant.wx"`` [rad/s], ``"plant.tail_fraction"`` [1].  The
component name is the ``prefix`` argument (default ``"plant"``), so other
wirings work too.  A column that a function needs but that is absent raises a
:class:`ValueError` naming it.  Time steps are taken as uniform (decimated
recordings are fine); SI units throughout, in and out.

What is computed, and where it appears in Venezian & Khalil:

- :func:`mean_speed_per_medium` — the mean swimming speed in each medium
  (Fig. 2: 5.02 → 3.16 mm/s; Figs. 7, 8: oil → gel) and the interface times;
- :func:`rotation_rmse` / :func:`rotation_rmse_per_medium` — Eq. 12, the RMSE
  between the field's and the robot's angular velocity about the lab x axis (Fig. 4);
- :func:`spectral_peaks` — power spectra of the two angular velocities, their
  relative difference and their peaks (Fig. 3, e.g. the 2.7 Hz slip peak);
- :func:`wobble_amplitude` — the y–z wobble box Δy × Δz and the oscillation
  amplitude about the drift (Figs. 2b, 7b, 8b);
- :func:`step_out` — whether the robot keeps up with the field (Eq. 11);
- :func:`normalised_sensitivity` — Eq. 19 (Fig. 5);
- :func:`summary` — all of the above as a JSON-serialisable dict (``summary.json``).

The media are told apart by the plant's ``tail_fraction`` (fraction of the tail
in medium 2) and, when recorded, ``head_medium`` (1 or 2): a sample is in
medium 1 when ``tail_fraction <= frac_tol`` and the head is in medium 1, in
medium 2 when ``tail_fraction >= 1 - frac_tol`` and the head is in medium 2,
and in transition otherwise.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Callable

import numpy as np

__all__ = [
    "column",
    "medium_masks",
    "smoothed_velocity",
    "mean_speed_per_medium",
    "rotation_rmse",
    "rotation_rmse_per_medium",
    "find_spectral_peaks",
    "spectral_peaks",
    "wobble_amplitude",
    "step_out",
    "whole_slip_cycle_ratio",
    "step_out_frequency",
    "STEP_OUT_RATIO",
    "normalised_sensitivity",
    "jsonable",
    "summary",
]

Cols = Mapping[str, np.ndarray]

#: Default length of the initial transient left out of the averages [s].
T_SKIP = 0.5
#: Default tolerance on ``tail_fraction`` for "wholly in medium 1 / medium 2" [1].
FRAC_TOL = 1e-3
#: Default window of the moving central difference for instantaneous speeds [s].
SMOOTH = 1.0
_AXES = {"x": 0, "y": 1, "z": 2}


# ---------------------------------------------------------------------------
# column access
# ---------------------------------------------------------------------------
def column(cols: Cols, name: str) -> np.ndarray:
    """One recorded column as a float array, checked against ``cols["time"]``.

    Parameters
    ----------
    cols : mapping of str to array_like, each shape (n,)
        The run's results.
    name : str
        Full column name, e.g. ``"plant.x"`` or ``"time"``.

    Returns
    -------
    ndarray, shape (n,)

    Raises
    ------
    ValueError
        If the column is absent, not 1-D, or not as long as ``"time"``.
    """
    if name not in cols:
        known = ", ".join(sorted(cols)[:12]) + (", ..." if len(cols) > 12 else "")
        raise ValueError(f"column {name!r} is missing from the results (present: {known or 'none'})")
    a = np.asarray(cols[name], dtype=float)
    if a.ndim != 1:
        raise ValueError(f"column {name!r} must be 1-dimensional, got shape {a.shape}")
    if name != "time":
        n = column(cols, "time").shape[0]
        if a.shape[0] != n:
            raise ValueError(f"column {name!r} has {a.shape[0]} samples but 'time' has {n}")
    return a


def _time(cols: Cols, min_samples: int = 2) -> np.ndarray:
    t = column(cols, "time")
    if t.shape[0] < min_samples:
        raise ValueError(f"column 'time' has {t.shape[0]} samples; at least {min_samples} are needed")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("column 'time' must be finite and strictly increasing")
    return t


def _axis_index(axis: int | str) -> int:
    if isinstance(axis, str):
        if axis.lower() not in _AXES:
            raise ValueError(f"axis = {axis!r} must be 0, 1, 2 or 'x', 'y', 'z'")
        return _AXES[axis.lower()]
    if axis not in (0, 1, 2):
        raise ValueError(f"axis = {axis!r} must be 0, 1, 2 or 'x', 'y', 'z'")
    return int(axis)


def _window_mask(t: np.ndarray, window: tuple[float, float] | None, t_skip: float) -> np.ndarray:
    """Samples with t0 <= t <= t1 (``window``), or t >= t[0] + t_skip when no window is given."""
    if window is None:
        if not (t_skip >= 0.0 and math.isfinite(t_skip)):
            raise ValueError(f"t_skip = {t_skip!r} must be a finite number >= 0")
        mask = t >= t[0] + t_skip - 1e-12 * max(1.0, abs(t[0]))
        where = f"t >= {t[0] + t_skip:g} s (t_skip = {t_skip:g} s)"
    else:
        if len(window) != 2 or not window[0] < window[1]:
            raise ValueError(f"window = {window!r} must be (t0, t1) with t0 < t1 [s]")
        t0, t1 = float(window[0]), float(window[1])
        mask = (t >= t0) & (t <= t1)
        where = f"window = ({t0:g}, {t1:g}) s"
    if np.count_nonzero(mask) < 2:
        raise ValueError(f"fewer than 2 samples in {where}; the run spans "
                         f"{t[0]:g}..{t[-1]:g} s")
    return mask


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True in ``mask`` as half-open index ranges [i, j)."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _f(x: Any) -> float | None:
    """A finite float or None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# ---------------------------------------------------------------------------
# media
# ---------------------------------------------------------------------------
def medium_masks(cols: Cols, prefix: str = "plant", frac_tol: float = FRAC_TOL,
                 ) -> dict[str, np.ndarray]:
    """Which samples lie wholly in medium 1, wholly in medium 2, or in transition.

    Parameters
    ----------
    cols : mapping of str to ndarray, each shape (n,)
        The run's results; needs ``<prefix>.tail_fraction`` [1]; uses
        ``<prefix>.head_medium`` (1 or 2) when present.
    prefix : str
        Component name of the plant.
    frac_tol : float
        Tolerance on the tail fraction: medium 1 is ``tail_fraction <= frac_tol``,
        medium 2 is ``tail_fraction >= 1 - frac_tol`` (the plant's smooth medium
        indicator never reaches 0 or 1 exactly).

    Returns
    -------
    dict with boolean arrays of shape (n,): ``"medium1"``, ``"medium2"``, ``"transition"``
    (exactly one is True at each sample).
    """
    if not 0.0 <= frac_tol < 0.5:
        raise ValueError(f"frac_tol = {frac_tol!r} must lie in [0, 0.5)")
    tf = column(cols, f"{prefix}.tail_fraction")
    m1 = tf <= frac_tol
    m2 = tf >= 1.0 - frac_tol
    name = f"{prefix}.head_medium"
    if name in cols:
        head = np.rint(column(cols, name))
        m1 &= head == 1
        m2 &= head == 2
    return {"medium1": m1, "medium2": m2, "transition": ~(m1 | m2)}


def _phase(t: np.ndarray, mask: np.ndarray, start: float) -> tuple[int, int] | None:
    """The longest contiguous run of ``mask`` at t >= start (the first of equals), as [i, j),
    or None when it has fewer than 2 samples.

    The longest run, not the first: a head sitting on the interface flickers between the
    media for a few samples before it settles in medium 2.
    """
    eligible = mask & (t >= start - 1e-12 * max(1.0, abs(start)))
    best = None
    for i, j in _runs(eligible):
        if j - i >= 2 and (best is None or j - i > best[1] - best[0]):
            best = (i, j)
    return best


def smoothed_velocity(t: np.ndarray, pos: np.ndarray, window: float = SMOOTH) -> np.ndarray:
    """Velocity by a central difference over a moving window (tracking-style post-processing).

    ``v_i = (r[j1] - r[j0]) / (t[j1] - t[j0])`` with j0, j1 the samples about
    ``window / 2`` before and after sample i (one-sided at the ends of the record).
    With ``window`` a whole number of wobble periods this removes the wobble from
    the instantaneous speed, as the experiments' post-processing does.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Uniformly spaced times [s].
    pos : ndarray, shape (n,) or (n, d)
        Positions [m].
    window : float
        Width of the difference window [s]; at least one sample step either side is used.

    Returns
    -------
    ndarray, same shape as ``pos``
        Velocity [m/s].
    """
    t = np.asarray(t, float)
    pos = np.asarray(pos, float)
    n = t.shape[0]
    if n < 2 or pos.shape[0] != n:
        raise ValueError(f"t (shape {t.shape}) and pos (shape {pos.shape}) need the same n >= 2 samples")
    if not window > 0:
        raise ValueError(f"window = {window!r} must be > 0 [s]")
    dt = (t[-1] - t[0]) / (n - 1)
    half = max(1, int(round(0.5 * window / dt)))
    i = np.arange(n)
    j0 = np.clip(i - half, 0, n - 1)
    j1 = np.clip(i + half, 0, n - 1)
    dtt = t[j1] - t[j0]
    if pos.ndim == 1:
        return (pos[j1] - pos[j0]) / dtt
    return (pos[j1] - pos[j0]) / dtt[:, None]


def _positions(cols: Cols, prefix: str, pos_names: Sequence[str]) -> np.ndarray:
    if len(pos_names) != 3:
        raise ValueError(f"pos_names = {pos_names!r} must name 3 columns (x, y, z)")
    return np.column_stack([column(cols, f"{prefix}.{v}") for v in pos_names])


def mean_speed_per_medium(cols: Cols, prefix: str = "plant", t_skip: float = T_SKIP, *,
                          t_settle: float = 0.0, frac_tol: float = FRAC_TOL,
                          smooth: float = SMOOTH, pos_names: Sequence[str] = ("x", "y", "z"),
                          medium_prefix: str | None = None) -> dict[str, Any]:
    """Mean swimming speed in each medium, and when the robot meets and crosses the interface.

    Each medium's phase is the longest contiguous run of samples wholly in that
    medium (see :func:`medium_masks`) at t >= ``t[0] + t_skip`` (medium 2: also
    at t >= full crossing + ``t_settle``); the transition (0 < tail_fraction < 1)
    is left out.  The longest run, not the first: a head that sits on the
    interface can flicker between the media for a while before it settles.  Mean speeds are displacement over time
    between the phase's first and last samples, so the wobble (periodic) drops
    out of ``speed_x`` and ``speed_3d``.

    Parameters
    ----------
    cols : mapping of str to ndarray, each shape (n,)
        The run's results: ``time`` [s], ``<prefix>.x/.y/.z`` [m] (names from
        ``pos_names``), ``<medium_prefix>.tail_fraction`` [1] and, if recorded,
        ``<medium_prefix>.head_medium``.
    prefix : str
        Component whose position columns are read.
    t_skip : float
        Initial transient left out [s] (counted from ``t[0]``).
    t_settle : float
        Time after the full crossing left out of medium 2 [s].
    frac_tol : float
        Tolerance on the tail fraction (see :func:`medium_masks`).
    smooth : float
        Window of :func:`smoothed_velocity` for the extreme instantaneous speeds [s].
    pos_names : sequence of 3 str
        Position variable names, e.g. ``("est_x", "est_y", "est_z")`` with ``prefix="tracker"``.
    medium_prefix : str, optional
        Component holding ``tail_fraction`` / ``head_medium`` (default: ``prefix``).

    Returns
    -------
    dict
        ``"medium1"``, ``"medium2"``: None if the medium is never visited (fewer than
        2 samples), else a dict with
        ``t_start``, ``t_end``, ``duration`` [s], ``n`` (samples),
        ``speed_x`` (Δx/Δt) [m/s], ``speed_3d`` (‖Δr‖/Δt) [m/s],
        ``path_speed`` (sampled path length / Δt, includes the wobble) [m/s],
        ``speed_max``, ``speed_min`` (extremes of ‖v‖ smoothed over ``smooth``) [m/s];
        ``"t_contact"`` [s]: first sample not wholly in medium 1 (first contact with
        the interface), or None;
        ``"t_crossed"`` [s]: first sample wholly in medium 2 (full crossing), or None;
        ``"speed_ratio"``: medium2 ``speed_x`` / medium1 ``speed_x`` or None;
        ``"t_skip"``, ``"t_settle"``, ``"smooth"`` [s]: the settings used.
    """
    t = _time(cols)
    r = _positions(cols, prefix, pos_names)
    masks = medium_masks(cols, prefix if medium_prefix is None else medium_prefix, frac_tol)
    if not (t_skip >= 0 and t_settle >= 0):
        raise ValueError(f"t_skip = {t_skip!r} and t_settle = {t_settle!r} must be >= 0 [s]")
    not1 = np.flatnonzero(~masks["medium1"])
    in2 = np.flatnonzero(masks["medium2"])
    t_contact = float(t[not1[0]]) if not1.size else None
    t_crossed = float(t[in2[0]]) if in2.size else None
    vs = np.linalg.norm(smoothed_velocity(t, r, smooth), axis=1)

    def stats(ph: tuple[int, int] | None) -> dict[str, Any] | None:
        if ph is None:
            return None
        i, j = ph
        dt = float(t[j - 1] - t[i])
        dr = r[j - 1] - r[i]
        path = float(np.sum(np.linalg.norm(np.diff(r[i:j], axis=0), axis=1)))
        return {"t_start": float(t[i]), "t_end": float(t[j - 1]), "duration": dt, "n": int(j - i),
                "speed_x": float(dr[0] / dt), "speed_3d": float(np.linalg.norm(dr) / dt),
                "path_speed": path / dt, "speed_max": float(vs[i:j].max()),
                "speed_min": float(vs[i:j].min())}

    s1 = stats(_phase(t, masks["medium1"], t[0] + t_skip))
    start2 = t[0] + t_skip if t_crossed is None else max(t[0] + t_skip, t_crossed + t_settle)
    s2 = stats(_phase(t, masks["medium2"], start2))
    ratio = None
    if s1 is not None and s2 is not None and s1["speed_x"] != 0.0:
        ratio = s2["speed_x"] / s1["speed_x"]
    return {"medium1": s1, "medium2": s2, "t_contact": t_contact, "t_crossed": t_crossed,
            "speed_ratio": ratio, "t_skip": float(t_skip), "t_settle": float(t_settle),
            "smooth": float(smooth)}


# ---------------------------------------------------------------------------
# Eq. 12: RMSE between the field's and the robot's angular velocity
# ---------------------------------------------------------------------------
def _rates(cols: Cols, prefix: str, axis: int | str) -> tuple[np.ndarray, np.ndarray]:
    k = "xyz"[_axis_index(axis)]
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
    t = _time(cols)
    wr, wh = _rates(cols, prefix, axis)
    m = _window_mask(t, window, t_skip)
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
    t = _time(cols)
    wr, wh = _rates(cols, prefix, axis)
    after = _window_mask(t, None, t_skip)
    masks = medium_masks(cols, prefix, frac_tol)
    out: dict[str, float | None] = {}
    for key, m in (("all", np.ones_like(after)), *masks.items()):
        sel = after & m
        out[key] = float(np.sqrt(np.mean((wh[sel] - wr[sel]) ** 2))) if sel.any() else None
    return out


# ---------------------------------------------------------------------------
# spectra (Fig. 3)
# ---------------------------------------------------------------------------
def find_spectral_peaks(freqs: np.ndarray, psd: np.ndarray, n_peaks: int = 5,
                        min_rel_height: float = 0.01, fmin: float = 0.0) -> list[dict[str, float]]:
    """Local maxima of a power spectrum, strongest first.

    A peak is a local maximum (:func:`scipy.signal.find_peaks`) at f > ``fmin``
    whose power is at least ``min_rel_height`` times the largest one's (at
    f > fmin).  Its frequency is refined by fitting a parabola through the log
    power of the three bins about it (at most half a bin from the bin centre).

    Parameters
    ----------
    freqs : ndarray, shape (m,)
        Uniformly spaced frequencies [Hz].
    psd : ndarray, shape (m,)
        Power spectral density [signal unit² / Hz].
    n_peaks : int
        Largest number of peaks returned.
    min_rel_height : float
        Smallest peak power relative to the largest peak [1].
    fmin : float
        Frequencies at or below ``fmin`` are ignored [Hz] (0 leaves out the DC bin).

    Returns
    -------
    list of dict
        Each ``{"freq": [Hz], "psd": [unit²/Hz], "rel_height": [1]}``, by decreasing power.
    """
    from scipy.signal import find_peaks

    freqs = np.asarray(freqs, float)
    psd = np.asarray(psd, float)
    if freqs.shape != psd.shape or freqs.ndim != 1:
        raise ValueError(f"freqs (shape {freqs.shape}) and psd (shape {psd.shape}) must be equal 1-D")
    if freqs.size < 3:
        return []
    df = freqs[1] - freqs[0]
    # pad so that a maximum at the first or last bin counts as a peak
    idx, _ = find_peaks(np.concatenate([[-np.inf], psd, [-np.inf]]))
    idx = idx - 1
    idx = idx[freqs[idx] > fmin]
    if idx.size == 0:
        return []
    top = psd[idx].max()
    if not top > 0:
        return []
    idx = idx[psd[idx] >= min_rel_height * top]
    idx = idx[np.argsort(psd[idx])[::-1]][:max(0, int(n_peaks))]
    peaks = []
    tiny = top * 1e-300 + 1e-300
    for i in idx:
        f = freqs[i]
        if 0 < i < psd.size - 1:
            a, b, c = np.log(np.maximum(psd[i - 1:i + 2], tiny))
            den = a - 2 * b + c
            if den < 0:
                f = f + df * float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
        peaks.append({"freq": float(f), "psd": float(psd[i]), "rel_height": float(psd[i] / top)})
    return peaks


def _uniform_fs(t: np.ndarray) -> float:
    d = np.diff(t)
    dt = (t[-1] - t[0]) / (t.size - 1)
    if np.max(np.abs(d - dt)) > 1e-6 * dt:
        raise ValueError("column 'time' must be uniformly spaced for spectra "
                         f"(steps range {d.min():g}..{d.max():g} s)")
    return 1.0 / dt


def spectral_peaks(cols: Cols, prefix: str = "plant",
                   signal: tuple[str, str] = ("wx", "field_rate_x"),
                   window: tuple[float, float] | None = None, *, t_skip: float = T_SKIP,
                   method: str = "periodogram", nperseg: int | None = None,
                   detrend: str | bool = "constant", n_peaks: int = 5,
                   min_rel_height: float = 0.01, fmin: float | None = None) -> dict[str, Any]:
    """Power spectra of the robot's and the field's angular velocity, their peaks and difference.

    The spectra are one-sided power spectral densities with a Hann window,
    :func:`scipy.signal.periodogram` (one segment, resolution 1/T) or
    :func:`scipy.signal.welch` (segments of ``nperseg`` samples).  By default the
    mean is removed first (``detrend="constant"``), so the dominant peak is the
    dominant *oscillation* of the rate: in the radial position the field's rate
    swings at twice the rotation frequency, a wobbling robot adds the rotation
    frequency, and a robot past step-out adds its slip frequency (e.g. near 2.7 Hz
    at 10 Hz actuation).  The mean rates are returned separately.

    How the paper's "S_r is less than S_h by x %" is quantified (it does not say);
    both are returned:

    - ``rel_diff_l1 = ‖S_r − S_h‖₁ / ‖S_h‖₁`` (sums over all frequency bins);
    - ``peak_reduction = 1 − S_r(f_h) / S_h(f_h)`` at the field's dominant peak f_h.

    Parameters
    ----------
    cols : mapping of str to ndarray, each shape (n,)
        The run's results, uniformly sampled.
    prefix : str
        Component name of the plant.
    signal : (str, str)
        Variable names of the robot's and the field's rate, default ``("wx", "field_rate_x")``.
    window : (float, float), optional
        Time window (t0, t1) [s], both ends included; default: all samples after ``t_skip``.
    t_skip : float
        Initial transient left out when no ``window`` is given [s].
    method : {"periodogram", "welch"}
        Spectral estimator.
    nperseg : int, optional
        Welch segment length [samples] (default: a quarter of the window, at least 16).
    detrend : {"constant", "linear", False}
        Passed to scipy.
    n_peaks, min_rel_height
        Passed to :func:`find_spectral_peaks`.
    fmin : float, optional
        Peaks at or below ``fmin`` [Hz] are ignored; default two frequency bins
        (with the mean removed, the lowest bins only hold the Hann window's leakage
        of slow trends such as the slow-down at the interface), or none with
        ``detrend=False``.

    Returns
    -------
    dict
        ``freqs`` ndarray (m,) [Hz]; ``psd_robot``, ``psd_field`` ndarray (m,) [(rad/s)²/Hz];
        ``peak_robot``, ``peak_field``: dominant frequency [Hz] (None if flat);
        ``peaks_robot``, ``peaks_field``: lists from :func:`find_spectral_peaks`;
        ``rel_diff_l1``, ``peak_reduction`` [1] (None if the field spectrum is zero);
        ``mean_robot``, ``mean_field``: mean rates [rad/s];
        ``df`` frequency resolution [Hz]; ``fs`` sampling rate [Hz];
        ``t0``, ``t1`` [s] and ``n`` (samples) of the window; ``method``.
    """
    from scipy import signal as sps

    if method not in ("periodogram", "welch"):
        raise ValueError(f"method = {method!r} must be 'periodogram' or 'welch'")
    if len(signal) != 2:
        raise ValueError(f"signal = {signal!r} must be (robot variable, field variable)")
    t = _time(cols, min_samples=4)
    wr = column(cols, f"{prefix}.{signal[0]}")
    wh = column(cols, f"{prefix}.{signal[1]}")
    m = _window_mask(t, window, t_skip)
    tt, xr, xh = t[m], wr[m], wh[m]
    if tt.size < 4:
        raise ValueError(f"at least 4 samples are needed in the spectral window, got {tt.size}")
    fs = _uniform_fs(tt)
    if method == "periodogram":
        fr, pr = sps.periodogram(xr, fs=fs, window="hann", detrend=detrend, scaling="density")
        _, ph = sps.periodogram(xh, fs=fs, window="hann", detrend=detrend, scaling="density")
    else:
        seg = nperseg if nperseg is not None else max(16, tt.size // 4)
        seg = min(int(seg), tt.size)
        fr, pr = sps.welch(xr, fs=fs, window="hann", nperseg=seg, detrend=detrend, scaling="density")
        _, ph = sps.welch(xh, fs=fs, window="hann", nperseg=seg, detrend=detrend, scaling="density")
    df = float(fr[1] - fr[0])
    if fmin is None:
        fmin = 2.0 * df if detrend else -1.0
    pk_r = find_spectral_peaks(fr, pr, n_peaks, min_rel_height, fmin=fmin)
    pk_h = find_spectral_peaks(fr, ph, n_peaks, min_rel_height, fmin=fmin)
    norm_h = float(np.sum(np.abs(ph)))
    rel = float(np.sum(np.abs(pr - ph)) / norm_h) if norm_h > 0 else None
    red = None
    if pk_h:
        ih = int(np.argmin(np.abs(fr - pk_h[0]["freq"])))
        if ph[ih] > 0:
            red = float(1.0 - pr[ih] / ph[ih])
    return {"freqs": fr, "psd_robot": pr, "psd_field": ph,
            "peak_robot": pk_r[0]["freq"] if pk_r else None,
            "peak_field": pk_h[0]["freq"] if pk_h else None,
            "peaks_robot": pk_r, "peaks_field": pk_h,
            "rel_diff_l1": rel, "peak_reduction": red,
            "mean_robot": float(np.mean(xr)), "mean_field": float(np.mean(xh)),
            "df": df, "fs": float(fs),
            "t0": float(tt[0]), "t1": float(tt[-1]), "n": int(tt.size), "method": method}


# ---------------------------------------------------------------------------
# wobble (Figs. 2b, 7b, 8b)
# ---------------------------------------------------------------------------
def _wobble_stats(t: np.ndarray, y: np.ndarray, z: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {"t0": float(t[0]), "t1": float(t[-1]), "n": int(t.size)}
    tc = t - t.mean()
    for key, s in (("y", y), ("z", z)):
        slope, icpt = np.polyfit(tc, s, 1)
        res = s - (slope * tc + icpt)
        out[f"d{key}_box"] = float(s.max() - s.min())
        out[f"amp_{key}"] = float(0.5 * (res.max() - res.min()))
        out[f"rms_{key}"] = float(np.sqrt(np.mean(res ** 2)))
        out[f"drift_{key}"] = float(slope)
    out["box_area"] = out["dy_box"] * out["dz_box"]
    return out


def wobble_amplitude(cols: Cols, prefix: str = "plant", window: tuple[float, float] | None = None,
                     *, t_skip: float = T_SKIP, per_medium: bool = False,
                     frac_tol: float = FRAC_TOL, pos_names: Sequence[str] = ("x", "y", "z"),
                     medium_prefix: str | None = None) -> dict[str, Any]:
    """The y–z wobble of the centre of mass: its bounding box and its amplitude about the drift.

    The box Δy × Δz is max − min of y and z over the window, drift included (as the
    paper's "rectangular region" of Figs. 7b, 8b).  The oscillation amplitude is
    taken after removing the linear drift: y(t) and z(t) are each fitted with a
    least-squares line and the residual's half peak-to-peak (``amp_*``) and RMS
    (``rms_*``) are reported; for y = a sin(ωt) + c t over many periods,
    amp ≈ a and rms ≈ a/√2.

    Parameters
    ----------
    cols : mapping of str to ndarray, each shape (n,)
        The run's results: ``time`` and the position columns.
    prefix : str
        Component whose position columns are read.
    window : (float, float), optional
        Time window (t0, t1) [s], both ends included; default: after ``t_skip``.
    t_skip : float
        Initial transient left out when no ``window`` is given [s].
    per_medium : bool
        Also report each medium's phase (the longest contiguous run of samples of
        the window wholly in that medium; needs ``tail_fraction``).
    frac_tol : float
        Tolerance on the tail fraction (see :func:`medium_masks`).
    pos_names : sequence of 3 str
        Position variable names.
    medium_prefix : str, optional
        Component holding ``tail_fraction`` / ``head_medium`` (default: ``prefix``).

    Returns
    -------
    dict
        ``dy_box``, ``dz_box`` [m], ``box_area`` [m²], ``amp_y``, ``amp_z`` (half
        peak-to-peak of the detrended signal) [m], ``rms_y``, ``rms_z`` [m],
        ``drift_y``, ``drift_z`` (slopes of the fitted lines) [m/s], ``t0``, ``t1`` [s],
        ``n``; with ``per_medium`` also ``"medium1"``, ``"medium2"``: the same keys
        for that phase, or None when it has fewer than 3 samples.
    """
    t = _time(cols, min_samples=3)
    r = _positions(cols, prefix, pos_names)
    m = _window_mask(t, window, t_skip)
    out = _wobble_stats(t[m], r[m, 1], r[m, 2])
    if per_medium:
        masks = medium_masks(cols, prefix if medium_prefix is None else medium_prefix, frac_tol)
        for key in ("medium1", "medium2"):
            ph = _phase(t, masks[key] & m, t[0])
            out[key] = None
            if ph is not None and ph[1] - ph[0] >= 3:
                i, j = ph
                out[key] = _wobble_stats(t[i:j], r[i:j, 1], r[i:j, 2])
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
    t = _time(cols)
    wr = column(cols, f"{prefix}.{robot_rate}")
    wh = np.linalg.norm(np.column_stack([column(cols, f"{prefix}.{v}") for v in field_rate]), axis=1)
    after = _window_mask(t, None, t_skip)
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
    t = _time(cols)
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


# ---------------------------------------------------------------------------
# Eq. 19
# ---------------------------------------------------------------------------
def normalised_sensitivity(S: np.ndarray) -> np.ndarray:
    """Eq. 19: Ŝ(t) = S(t) / max_t |S(t)|, for each sensitivity function separately.

    The paper divides by max(S); dividing by the largest *magnitude* keeps the
    sign and puts Ŝ in [−1, 1] (the largest |Ŝ| of each column is exactly 1).
    A sensitivity function that is zero throughout stays zero (no NaN).

    Parameters
    ----------
    S : array_like, shape (n,) or (n, ...)
        Sensitivity functions over n time samples (axis 0 is time), e.g. shape
        (n, 6, k) for 6 states and k parameters [state unit / parameter unit].

    Returns
    -------
    ndarray, same shape as ``S``
        Normalised sensitivities [1].
    """
    S = np.asarray(S, dtype=float)
    if S.ndim == 0 or S.shape[0] == 0:
        raise ValueError(f"S must have a time axis (axis 0) with samples, got shape {S.shape}")
    if not np.all(np.isfinite(S)):
        raise ValueError("S contains non-finite values")
    peak = np.max(np.abs(S), axis=0)
    scale = np.where(peak > 0, peak, 1.0)
    return S / scale


# ---------------------------------------------------------------------------
# summary.json
# ---------------------------------------------------------------------------
def jsonable(obj: Any, default: Callable[[Any], Any] | None = None) -> Any:
    """``obj`` with numpy types turned into plain Python ones and non-finite floats into None.

    Mappings become dicts with str keys, sequences and arrays become lists,
    numpy scalars become int/float/bool; NaN and ±inf become None, so
    ``json.dumps(jsonable(obj), allow_nan=False)`` succeeds.  Any other object is passed to
    ``default`` (e.g. ``str``), or refused with a TypeError without one.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _f(obj)
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v, default) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return [jsonable(v, default) for v in obj.tolist()]
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, default) for v in obj]
    if default is not None:
        return default(obj)
    raise TypeError(f"cannot make {type(obj).__name__} JSON-serialisable")


def summary(cols: Cols, prefix: str = "plant", *, t_skip: float = T_SKIP,
            spectral_window: tuple[float, float] | None = None, threshold: float = 0.95,
            frac_tol: float = FRAC_TOL, smooth: float = SMOOTH, strict: bool = False,
            ) -> dict[str, Any]:
    """All the headline figures of a run as a JSON-serialisable dict (``summary.json``).

    Parameters
    ----------
    cols : mapping of str to ndarray, each shape (n,)
        The run's results.
    prefix : str
        Component name of the plant.
    t_skip : float
        Initial transient left out [s].
    spectral_window : (float, float), optional
        Window of :func:`spectral_peaks` [s] (default: after ``t_skip``).
    threshold : float
        Step-out threshold of :func:`step_out`.
    frac_tol, smooth
        See :func:`mean_speed_per_medium`.
    strict : bool
        If True a section that cannot be computed raises; otherwise it is None and
        the reason is listed under ``"unavailable"``.

    Returns
    -------
    dict
        Plain floats/ints/bools/None/lists only (no NaN):
        ``"t_start"``, ``"t_end"`` [s], ``"n_samples"``, ``"prefix"``, ``"t_skip"`` [s];
        ``"speed"``: :func:`mean_speed_per_medium`;
        ``"rmse"``: :func:`rotation_rmse_per_medium` (``all``, ``medium1``,
        ``medium2``, ``transition``) [rad/s];
        ``"spectrum"``: :func:`spectral_peaks` without the arrays (``peak_robot``,
        ``peak_field``, ``peaks_robot``, ``peaks_field``, ``rel_diff_l1``,
        ``peak_reduction``, ``mean_robot``, ``mean_field``, ``df``, ``fs``, ``t0``,
        ``t1``, ``n``, ``method``);
        ``"wobble"``: :func:`wobble_amplitude` with ``per_medium=True``;
        ``"step_out"``: :func:`step_out`;
        ``"unavailable"``: {section: reason} for the sections that are None.
    """
    t = _time(cols)
    out: dict[str, Any] = {"prefix": prefix, "t_start": float(t[0]), "t_end": float(t[-1]),
                           "n_samples": int(t.size), "t_skip": float(t_skip)}
    sections = {
        "speed": lambda: mean_speed_per_medium(cols, prefix, t_skip, frac_tol=frac_tol, smooth=smooth),
        "rmse": lambda: rotation_rmse_per_medium(cols, prefix, 0, t_skip, frac_tol),
        "spectrum": lambda: {k: v for k, v in spectral_peaks(
            cols, prefix, window=spectral_window, t_skip=t_skip).items()
            if k not in ("freqs", "psd_robot", "psd_field")},
        "wobble": lambda: wobble_amplitude(cols, prefix, t_skip=t_skip, per_medium=True,
                                           frac_tol=frac_tol),
        "step_out": lambda: step_out(cols, prefix, threshold, t_skip=t_skip, frac_tol=frac_tol),
    }
    unavailable: dict[str, str] = {}
    for key, fn in sections.items():
        try:
            out[key] = fn()
        except ValueError as exc:
            if strict:
                raise
            out[key] = None
            unavailable[key] = str(exc)
    out["unavailable"] = unavailable
    return jsonable(out)
