"""Run analysis, spectra: power spectra of the robot's and the field's rotation rate, their peaks.

:func:`spectral_peaks` compares the two spectra as Venezian & Khalil's Fig. 3 does ("S_r is less
than S_h by x %", quantified two ways) and finds their peaks (e.g. the 2.7 Hz slip peak) with
:func:`find_spectral_peaks`.  Import it through :mod:`helixcosim.analysis`, which re-exports its
public names.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from helixcosim.analysis.columns import T_SKIP, Cols, column, time_column, window_mask

__all__ = ["find_spectral_peaks", "spectral_peaks"]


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


def _two_spectra(xr: np.ndarray, xh: np.ndarray, fs: float, method: str, nperseg: int | None,
                 detrend: str | bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The robot's and the field's power spectral densities on one frequency grid: (freqs [Hz],
    psd_robot, psd_field), by a Hann-windowed periodogram or Welch's method (``nperseg``
    default: a quarter of the samples, at least 16)."""
    from scipy import signal as sps

    if method == "periodogram":
        fr, pr = sps.periodogram(xr, fs=fs, window="hann", detrend=detrend, scaling="density")
        _, ph = sps.periodogram(xh, fs=fs, window="hann", detrend=detrend, scaling="density")
        return fr, pr, ph
    seg = nperseg if nperseg is not None else max(16, xr.size // 4)
    seg = min(int(seg), xr.size)
    fr, pr = sps.welch(xr, fs=fs, window="hann", nperseg=seg, detrend=detrend, scaling="density")
    _, ph = sps.welch(xh, fs=fs, window="hann", nperseg=seg, detrend=detrend, scaling="density")
    return fr, pr, ph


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
    if method not in ("periodogram", "welch"):
        raise ValueError(f"method = {method!r} must be 'periodogram' or 'welch'")
    if len(signal) != 2:
        raise ValueError(f"signal = {signal!r} must be (robot variable, field variable)")
    t = time_column(cols, min_samples=4)
    wr = column(cols, f"{prefix}.{signal[0]}")
    wh = column(cols, f"{prefix}.{signal[1]}")
    m = window_mask(t, window, t_skip)
    tt, xr, xh = t[m], wr[m], wh[m]
    if tt.size < 4:
        raise ValueError(f"at least 4 samples are needed in the spectral window, got {tt.size}")
    fs = _uniform_fs(tt)
    fr, pr, ph = _two_spectra(xr, xh, fs, method, nperseg, detrend)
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
