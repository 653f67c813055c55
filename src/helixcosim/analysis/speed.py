"""Run analysis, swimming speeds: the smoothed velocity and the mean speed in each medium.

:func:`mean_speed_per_medium` gives the mean swimming speed in each medium (Venezian & Khalil,
Fig. 2: 5.02 -> 3.16 mm/s; Figs. 7, 8: oil -> gel) and when the robot meets and crosses the
interface; :func:`smoothed_velocity` is the tracking-style central difference its extreme speeds
use.  Import it through :mod:`helixcosim.analysis`, which re-exports its public names.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from helixcosim.analysis.columns import (FRAC_TOL, SMOOTH, T_SKIP, Cols, longest_phase, medium_masks,
                                         position_columns, time_column)

__all__ = ["smoothed_velocity", "mean_speed_per_medium"]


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
    t = time_column(cols)
    r = position_columns(cols, prefix, pos_names)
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

    s1 = stats(longest_phase(t, masks["medium1"], t[0] + t_skip))
    start2 = t[0] + t_skip if t_crossed is None else max(t[0] + t_skip, t_crossed + t_settle)
    s2 = stats(longest_phase(t, masks["medium2"], start2))
    ratio = None
    if s1 is not None and s2 is not None and s1["speed_x"] != 0.0:
        ratio = s2["speed_x"] / s1["speed_x"]
    return {"medium1": s1, "medium2": s2, "t_contact": t_contact, "t_crossed": t_crossed,
            "speed_ratio": ratio, "t_skip": float(t_skip), "t_settle": float(t_settle),
            "smooth": float(smooth)}
