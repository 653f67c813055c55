"""Path-following metrics of a run: errors to the reference path, settling, effort, saturation.

:func:`path_metrics` scores a closed- or open-loop run's columns against the reference path
(:mod:`helixcosim.refpath`).  Re-exported by :mod:`helixcosim.control`.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .refpath import reference

__all__ = ["path_metrics"]


def path_metrics(columns: Mapping[str, np.ndarray], ref: Mapping[str, float] | None = None,
                 band: float = 1e-3, t_from: float = 0.0, unit: str = "controller",
                 arm_v_max: float = 0.25, max_angle: float = 0.5) -> dict[str, Any]:
    """Path-following metrics of a run.

    Parameters
    ----------
    columns : mapping
        Run columns with ``time``, ``plant.x/y/z`` and ``<unit>.u_yaw/u_pitch/vel_cmd_*``,
        ``<unit>.sat_angle``, ``<unit>.sat_vel``, ``<unit>.n_steps``.
    ref : mapping
        Reference path keywords of :func:`reference` (kind, y0, z_ref, amplitude, wavelength,
        x_start).
    band : float
        Settling band on the cross-track distance [m].
    t_from : float
        Errors before this time [s] are left out of the RMS/max.

    Returns
    -------
    dict
        ``rms_error``, ``max_error`` [m] (distance to the path in y-z, true positions),
        ``rms_error_y``, ``rms_error_z`` [m], ``settling_time`` [s] (after which the error
        stays within ``band``; None if never), ``wobble_box`` [m] (y, z extent), effort
        (``rms_yaw``, ``max_yaw``, ``rms_pitch``, ``max_pitch`` [rad] about the path heading;
        ``rms_vel``, ``max_vel`` [m/s]), ``saturation_fraction`` (clipped commands / steps).
    """
    ref = dict(ref or {})
    t = np.asarray(columns["time"], float)
    x, y, z = (np.asarray(columns[f"plant.{c}"], float) for c in "xyz")
    yr, zr, head = reference(x, **ref)
    ey, ez = y - yr, z - zr
    d = np.hypot(ey * np.cos(head), ez)
    sel = t >= t_from
    out: dict[str, Any] = {
        "rms_error": float(np.sqrt(np.mean(d[sel] ** 2))), "max_error": float(np.max(d[sel])),
        "rms_error_y": float(np.sqrt(np.mean((ey * np.cos(head))[sel] ** 2))),
        "rms_error_z": float(np.sqrt(np.mean(ez[sel] ** 2))),
        "final_error": float(d[-1]), "band": band,
        "wobble_box": [float(np.ptp(y)), float(np.ptp(z))],
        "distance_x": float(x[-1] - x[0]),
    }
    outside = np.nonzero(d > band)[0]
    out["settling_time"] = (float(t[0]) if outside.size == 0 else
                            None if outside[-1] == len(t) - 1 else float(t[outside[-1] + 1]))
    u = f"{unit}."
    if f"{u}u_yaw" in columns:
        dyaw = np.asarray(columns[f"{u}u_yaw"], float) - head
        pitch = np.asarray(columns[f"{u}u_pitch"], float)
        vel = np.column_stack([np.asarray(columns[f"{u}vel_cmd_{c}"], float) for c in "xyz"])
        out.update(rms_yaw=float(np.sqrt(np.mean(dyaw ** 2))), max_yaw=float(np.max(np.abs(dyaw))),
                   rms_pitch=float(np.sqrt(np.mean(pitch ** 2))), max_pitch=float(np.max(np.abs(pitch))),
                   rms_vel=float(np.sqrt(np.mean(vel ** 2))), max_vel=float(np.max(np.abs(vel))))
        n = float(np.asarray(columns[f"{u}n_steps"])[-1])
        sat = float(np.asarray(columns[f"{u}sat_angle"])[-1] + np.asarray(columns[f"{u}sat_vel"])[-1])
        out["saturations"] = int(sat)
        out["saturation_fraction"] = sat / max(1.0, 5.0 * n)  # of the 5 clipped command channels
    return out
