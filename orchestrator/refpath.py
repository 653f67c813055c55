"""The reference path a controller follows (a line or a sine), and ControllerError.

:func:`reference` gives y_ref(x), z_ref and the path's heading; the controller unit measures its
errors against it and :mod:`helixcosim.pathmetrics` scores runs against it.
:class:`ControllerError` is the error of every closed-loop control module (here: an unknown path
kind), defined here because this module is the one all the others import.  Both are re-exported
by :mod:`helixcosim.control`.
"""
from __future__ import annotations

import numpy as np

__all__ = ["ControllerError", "reference"]


class ControllerError(ValueError):
    """A controller that cannot be used; the message names the controller and the value."""


def reference(x: np.ndarray | float, kind: int = 0, y0: float = 0.0, z_ref: float = 0.0,
              amplitude: float = 0.0, wavelength: float = 0.05, x_start: float = 0.0):
    """The reference path y_ref(x), z_ref and its heading.

    Parameters
    ----------
    x : float or ndarray, shape (n,)
        Position along the path [m].
    kind : int
        0 straight line y = y0; 1 sine y = y0 + A sin(2π (x - x_start) / Λ).
    y0, z_ref, amplitude, wavelength, x_start : float
        [m].

    Returns
    -------
    y_ref, z_ref, heading : float or ndarray, shape (n,)
        [m], [m], yaw of the path atan(dy_ref/dx) [rad].
    """
    x = np.asarray(x, float)
    if kind == 0:
        y = np.full_like(x, y0)
        slope = np.zeros_like(x)
    elif kind == 1:
        k = 2 * np.pi / wavelength
        y = y0 + amplitude * np.sin(k * (x - x_start))
        slope = amplitude * k * np.cos(k * (x - x_start))
    else:
        raise ControllerError(f"ref_kind = {kind!r} must be 0 (line) or 1 (sine)")
    out = (y, np.full_like(x, z_ref), np.arctan(slope))
    return tuple(float(v) for v in out) if out[0].ndim == 0 else out
