"""Run analysis, the shared base: a run's recorded columns, checked, and the medium of each sample.

The functions of :mod:`helixcosim.analysis` read a run's results as a mapping ``cols: dict[str,
ndarray]`` of equal-length 1-D arrays: ``"time"`` [s] plus ``"<component>.<variable>"`` for each
recorded variable, e.g. ``"plant.x"`` [m], ``"plant.wx"`` [rad/s], ``"plant.tail_fraction"`` [1].
This module holds what they all share: :func:`column` (a column, checked; an absent one raises a
:class:`ValueError` naming it), the time axis and windows, the position columns, the defaults
(:data:`T_SKIP`, :data:`FRAC_TOL`, :data:`SMOOTH`) and the media (:func:`medium_masks`): a sample
is in medium 1 when ``tail_fraction <= frac_tol`` and the head (``head_medium``, when recorded) is
in medium 1, in medium 2 when ``tail_fraction >= 1 - frac_tol`` and the head is in medium 2, and in
transition otherwise.  Import it through :mod:`helixcosim.analysis`, which re-exports its public names.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
import numpy as np

__all__ = ["Cols", "T_SKIP", "FRAC_TOL", "SMOOTH", "column", "time_column", "axis_index", "window_mask",
           "medium_masks", "longest_phase", "position_columns"]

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


def time_column(cols: Cols, min_samples: int = 2) -> np.ndarray:
    """The time axis ``cols["time"]`` [s], checked: at least ``min_samples`` samples, finite and
    strictly increasing (a :class:`ValueError` says which it is not)."""
    t = column(cols, "time")
    if t.shape[0] < min_samples:
        raise ValueError(f"column 'time' has {t.shape[0]} samples; at least {min_samples} are needed")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("column 'time' must be finite and strictly increasing")
    return t


def axis_index(axis: int | str) -> int:
    """A lab axis given as 0, 1, 2 or ``"x"``, ``"y"``, ``"z"`` (any case) as its index 0, 1, 2."""
    if isinstance(axis, str):
        if axis.lower() not in _AXES:
            raise ValueError(f"axis = {axis!r} must be 0, 1, 2 or 'x', 'y', 'z'")
        return _AXES[axis.lower()]
    if axis not in (0, 1, 2):
        raise ValueError(f"axis = {axis!r} must be 0, 1, 2 or 'x', 'y', 'z'")
    return int(axis)


def window_mask(t: np.ndarray, window: tuple[float, float] | None, t_skip: float) -> np.ndarray:
    """The samples with t0 <= t <= t1 (``window`` [s]), or t >= t[0] + ``t_skip`` [s] when no
    window is given, as a boolean mask; fewer than 2 such samples raise a :class:`ValueError`."""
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


def longest_phase(t: np.ndarray, mask: np.ndarray, start: float) -> tuple[int, int] | None:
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


def position_columns(cols: Cols, prefix: str, pos_names: Sequence[str]) -> np.ndarray:
    """The three position columns ``<prefix>.<pos_names[i]>`` [m] side by side, shape (n, 3)."""
    if len(pos_names) != 3:
        raise ValueError(f"pos_names = {pos_names!r} must name 3 columns (x, y, z)")
    return np.column_stack([column(cols, f"{prefix}.{v}") for v in pos_names])
