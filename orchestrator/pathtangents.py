"""The path metrics' derivatives along tangent directions (issue 17).

The cross-track distance of :func:`helixcosim.pathmetrics.path_metrics`, d = |((y − y_ref(x))
cos h(x), z − z_ref)|, is differentiated along the tangents of the plant's x, y, z (with the
reference's slope and the heading's curvature), and RMS = sqrt(mean d²) gives
d(RMS)/dλ = mean(d ḋ) / RMS; the maximum's derivative is ḋ where d is largest.  Used by the
robustness table (:mod:`helixcosim.robustness`) and the sensitivity study's path metrics
(:mod:`helixcosim.sensitivity`).
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .controltangents import reference_slopes
from .refpath import reference

__all__ = ["rms_error_tangent", "max_error_tangent"]


def rms_error_tangent(columns: Mapping[str, np.ndarray], ref: Mapping[str, Any], k: int,
                      seed: str = "") -> tuple[float, float]:
    """(RMS cross-track error [m], its derivative along direction ``k`` [m per unit of λ_k]) of a
    run that recorded ``plant.tan<k>_x/y/z``; ``seed`` is the direction's parameter when it
    moves the reference itself (``controller.y_ref``, ``controller.z_ref``)."""
    ref = dict(ref)
    x, y, z = (np.asarray(columns[f"plant.{c}"], float) for c in "xyz")
    tx, ty, tz = (np.asarray(columns[f"plant.tan{k}_{c}"], float) for c in "xyz")
    yr, zr, head = reference(x, **ref)
    kind = int(ref.get("kind", 0))
    amp, wl, x0 = (float(ref.get(n, d)) for n, d in (("amplitude", 0.0), ("wavelength", 0.05),
                                                     ("x_start", 0.0)))
    slope, dhead = reference_slopes(x, kind, amp, wl, x0)
    c = np.cos(head)
    ey, ez = y - yr, z - zr
    t_ey = ty - slope * tx - (1.0 if seed == "controller.y_ref" else 0.0)
    t_ez = tz - (1.0 if seed == "controller.z_ref" else 0.0)
    t_c = -np.sin(head) * dhead * tx
    d2 = (ey * c) ** 2 + ez ** 2
    t_d2 = 2 * (ey * c) * (t_ey * c + ey * t_c) + 2 * ez * t_ez
    rms = float(np.sqrt(np.mean(d2)))
    return rms, float(np.mean(t_d2) / (2 * rms)) if rms > 0 else 0.0


def max_error_tangent(columns: Mapping[str, np.ndarray], ref: Mapping[str, Any], k: int,
                      seed: str = "") -> tuple[float, float]:
    """(maximum cross-track error [m], its derivative along direction ``k``): the distance's
    derivative at the sample where it is largest (the derivative of the branch taken; where two
    samples tie it is one-sided)."""
    ref = dict(ref)
    x, y, z = (np.asarray(columns[f"plant.{c}"], float) for c in "xyz")
    tx, ty, tz = (np.asarray(columns[f"plant.tan{k}_{c}"], float) for c in "xyz")
    yr, zr, head = reference(x, **ref)
    i = int(np.argmax(np.hypot((y - yr) * np.cos(head), z - zr)))
    one = {n: np.asarray(columns[n], float)[i:i + 1] for n in
           [f"plant.{c}" for c in "xyz"] + [f"plant.tan{k}_{c}" for c in "xyz"]}
    d, dd = rms_error_tangent(one, ref, k, seed)  # the RMS of one sample is its distance
    return d, dd
