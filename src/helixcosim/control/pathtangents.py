"""The path metrics' derivatives along tangent directions.

The distance of :func:`helixcosim.control.pathmetrics.path_metrics` to the path's nearest point, d =
|(e_n, z − z_ref)|, is differentiated along the tangents of the plant's x, y, z (∂e_n/∂(x, y) =
n, the horizontal normal there: the projection's derivative), and RMS = sqrt(mean d²) gives
d(RMS)/dλ = mean(d ḋ) / RMS; the maximum's derivative is ḋ where d is largest.  Used by the
robustness table (:mod:`helixcosim.studies.robustness`) and the sensitivity study's path metrics
(:mod:`helixcosim.studies.sensitivity`).
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from helixcosim.control.pathmetrics import path_errors

__all__ = ["rms_error_tangent", "max_error_tangent"]


def _distance_tangent(columns: Mapping[str, np.ndarray], ref: Mapping[str, Any], k: int,
                      seed: str = "") -> tuple[np.ndarray, np.ndarray]:
    """The distance d to the path's nearest point per sample [m] and its derivative along
    direction ``k`` (∂e_n/∂(x, y) = n, the projection's derivative; y_ref shifts the path)."""
    x, y, z = (np.asarray(columns[f"plant.{c}"], float) for c in "xyz")
    tx, ty, tz = (np.asarray(columns[f"plant.tan{k}_{c}"], float) for c in "xyz")
    err = path_errors(x, y, z, ref)
    n = err["normal"]
    e_n, e_z = err["e_n"], err["e_z"]
    t_en = n[:, 0] * tx + n[:, 1] * (ty - (1.0 if seed == "controller.y_ref" else 0.0))
    t_ez = tz - (1.0 if seed == "controller.z_ref" else 0.0)
    d = np.hypot(e_n, e_z)
    with np.errstate(invalid="ignore", divide="ignore"):
        t_d = np.where(d > 0, (e_n * t_en + e_z * t_ez) / d, 0.0)
    return d, t_d


def rms_error_tangent(columns: Mapping[str, np.ndarray], ref: Mapping[str, Any], k: int,
                      seed: str = "") -> tuple[float, float]:
    """(RMS cross-track error [m], its derivative along direction ``k`` [m per unit of λ_k]) of a
    run that recorded ``plant.tan<k>_x/y/z``; ``seed`` is the direction's parameter when it
    moves the reference itself (``controller.y_ref``, ``controller.z_ref``)."""
    d, t_d = _distance_tangent(columns, ref, k, seed)
    rms = float(np.sqrt(np.mean(d * d)))
    return rms, float(np.mean(d * t_d) / rms) if rms > 0 else 0.0


def max_error_tangent(columns: Mapping[str, np.ndarray], ref: Mapping[str, Any], k: int,
                      seed: str = "") -> tuple[float, float]:
    """(maximum cross-track error [m], its derivative along direction ``k``): the distance's
    derivative at the sample where it is largest (the derivative of the branch taken; where two
    samples tie it is one-sided)."""
    d, t_d = _distance_tangent(columns, ref, k, seed)
    i = int(np.argmax(d))
    return float(d[i]), float(t_d[i])
