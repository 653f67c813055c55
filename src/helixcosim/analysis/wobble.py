"""Run analysis, wobble: the y-z box of the centre of mass and its oscillation about the drift.

:func:`wobble_amplitude` gives the box delta y x delta z (drift included, as the paper's
"rectangular region" of Figs. 7b, 8b) and the amplitude of the wobble about a fitted linear drift
(Fig. 2b), over a window and optionally per medium.  Import it through
:mod:`helixcosim.analysis`, which re-exports its public names.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from helixcosim.analysis.columns import (FRAC_TOL, T_SKIP, Cols, longest_phase, medium_masks,
                                         position_columns, time_column, window_mask)

__all__ = ["wobble_amplitude"]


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
    t = time_column(cols, min_samples=3)
    r = position_columns(cols, prefix, pos_names)
    m = window_mask(t, window, t_skip)
    out = _wobble_stats(t[m], r[m, 1], r[m, 2])
    if per_medium:
        masks = medium_masks(cols, prefix if medium_prefix is None else medium_prefix, frac_tol)
        for key in ("medium1", "medium2"):
            ph = longest_phase(t, masks[key] & m, t[0])
            out[key] = None
            if ph is not None and ph[1] - ph[0] >= 3:
                i, j = ph
                out[key] = _wobble_stats(t[i:j], r[i:j, 1], r[i:j, 2])
    return out
