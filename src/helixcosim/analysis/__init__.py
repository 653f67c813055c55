"""Headline figures of a co-simulation run, computed from its recorded columns: the one import point.

Every function is pure (numpy and scipy only) and reads a run's results as
a mapping ``cols: dict[str, ndarray]`` of equal-length 1-D arrays: ``"time"``
[s] plus ``"<component>.<variable>"`` for each recorded variable, e.g.
``"plant.x"`` [m], ``"plant.wx"`` [rad/s], ``"plant.tail_fraction"`` [1].  The
component name is the ``prefix`` argument (default ``"plant"``), so other
wirings work too.  A column that a function needs but that is absent raises a
:class:`ValueError` naming it.  Time steps are taken as uniform (decimated
recordings are fine); SI units throughout, in and out.

What is computed, and where it appears in Venezian & Khalil (use these names from here,
``from helixcosim import analysis as an``; each lives in the module named after it, and a new
figure goes beside its kind):

- :func:`mean_speed_per_medium` — the mean swimming speed in each medium
  (Fig. 2: 5.02 → 3.16 mm/s; Figs. 7, 8: oil → gel) and the interface times
  (:mod:`helixcosim.analysis.speed`, with :func:`smoothed_velocity`);
- :func:`rotation_rmse` / :func:`rotation_rmse_per_medium` — Eq. 12, the RMSE
  between the field's and the robot's angular velocity about the lab x axis (Fig. 4)
  (:mod:`helixcosim.analysis.rotation`);
- :func:`spectral_peaks` — power spectra of the two angular velocities, their
  relative difference and their peaks (Fig. 3, e.g. the 2.7 Hz slip peak)
  (:mod:`helixcosim.analysis.spectra`, with :func:`find_spectral_peaks`);
- :func:`wobble_amplitude` — the y–z wobble box Δy × Δz and the oscillation
  amplitude about the drift (Figs. 2b, 7b, 8b) (:mod:`helixcosim.analysis.wobble`);
- :func:`step_out` — whether the robot keeps up with the field (Eq. 11), and
  :func:`step_out_frequency` — the step-out frequency measured by bisection
  (:mod:`helixcosim.analysis.rotation`);
- :func:`normalised_sensitivity` — Eq. 19 (Fig. 5) (here);
- :func:`summary` — all of the above as a JSON-serialisable dict (``summary.json``, made plain by
  :func:`helixcosim.cosim.fileio.jsonable`) (here).

The column access (:func:`column`, :func:`time_column`, :func:`window_mask`, :func:`position_columns`,
:func:`axis_index`), the defaults (:data:`T_SKIP`, :data:`FRAC_TOL`, :data:`SMOOTH`) and the media
(:func:`medium_masks`, :func:`longest_phase`) are in :mod:`helixcosim.analysis.columns`.  The media are told apart by the plant's
``tail_fraction`` (fraction of the tail in medium 2) and, when recorded, ``head_medium`` (1 or 2):
a sample is in medium 1 when ``tail_fraction <= frac_tol`` and the head is in medium 1, in
medium 2 when ``tail_fraction >= 1 - frac_tol`` and the head is in medium 2, and in transition
otherwise.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from helixcosim.cosim.fileio import jsonable

# the topic modules' public names, all reachable as helixcosim.analysis.<name>
from helixcosim.analysis.columns import (FRAC_TOL, SMOOTH, T_SKIP, Cols, axis_index, column,  # noqa: F401
                                         longest_phase, medium_masks, position_columns, time_column,
                                         window_mask)
from helixcosim.analysis.rotation import (STEP_OUT_RATIO, rotation_rmse, rotation_rmse_per_medium,  # noqa: F401
                                          step_out, step_out_frequency, whole_slip_cycle_ratio)
from helixcosim.analysis.spectra import find_spectral_peaks, spectral_peaks  # noqa: F401
from helixcosim.analysis.speed import mean_speed_per_medium, smoothed_velocity  # noqa: F401
from helixcosim.analysis.wobble import wobble_amplitude  # noqa: F401

__all__ = [
    "column",
    "time_column",
    "window_mask",
    "position_columns",
    "axis_index",
    "medium_masks",
    "longest_phase",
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
    "summary",
]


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
    t = time_column(cols)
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
