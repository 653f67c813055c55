"""Path-following metrics of a run: errors to the reference path, settling, effort, saturation.

:func:`path_metrics` scores a closed- or open-loop run's columns against the reference path
(:mod:`helixcosim.control.refpath`) with the same nearest-point projection as the controller unit
(:func:`helixcosim.control.refpath.project`, searched near the previous sample's piece), on the plant's
true positions; :func:`path_errors` gives the errors sample by sample.  Re-exported by
:mod:`helixcosim.control.controllers`.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from helixcosim.control.refpath import RefPath, path_from_ref, project_many, wrap_angle

__all__ = ["path_metrics", "path_errors"]


def path_errors(x, y, z, ref: Mapping[str, Any] | RefPath | None = None) -> dict[str, np.ndarray]:
    """The errors to the path along a run, sample by sample.

    Parameters
    ----------
    x, y, z : array_like, shape (n,)
        Positions [m].
    ref : mapping or RefPath
        The path (keywords of :func:`helixcosim.control.refpath.path_from_ref`).

    Returns
    -------
    dict of ndarray
        ``e_n`` cross-track error along the horizontal normal [m], ``e_z`` depth error [m],
        ``distance`` hypot(e_n, e_z) [m], ``heading`` the tangent's yaw [rad], ``s`` progress
        [m], ``piece``, ``normal`` (n, 2) = ∂e_n/∂(x, y) [1], ``dheading`` (n, 2) = ∂h/∂(x, y)
        [rad/m].
    """
    path = path_from_ref(ref)
    pr = project_many(path, x, y)
    e_n = np.array([p.e_n for p in pr])
    e_z = np.asarray(z, float) - path.z_ref
    return {"e_n": e_n, "e_z": e_z, "distance": np.hypot(e_n, e_z),
            "heading": np.array([p.heading for p in pr]), "s": np.array([p.s for p in pr]),
            "piece": np.array([p.piece for p in pr]), "normal": np.array([p.normal for p in pr]).reshape(-1, 2),
            "dheading": np.array([p.dheading for p in pr]).reshape(-1, 2)}


def _rms(v: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(v ** 2))) if v.size else None


def path_metrics(columns: Mapping[str, np.ndarray], ref: Mapping[str, Any] | RefPath | None = None,
                 band: float = 1e-3, t_from: float = 0.0, unit: str = "controller",
                 arm_v_max: float = 0.25, max_angle: float = 0.5,
                 interface_x: float | None = None) -> dict[str, Any]:
    """Path-following metrics of a run.

    Parameters
    ----------
    columns : mapping
        Run columns with ``time``, ``plant.x/y/z`` and ``<unit>.u_yaw/u_pitch/vel_cmd_*``,
        ``<unit>.sat_angle``, ``<unit>.sat_vel``, ``<unit>.n_steps``.
    ref : mapping or RefPath
        The reference path (keywords of :func:`helixcosim.control.refpath.path_from_ref`: kind, y0,
        z_ref, amplitude, wavelength, x_start, radius, sweep, waypoints).
    band : float
        Settling band on the cross-track distance [m].
    t_from : float
        Errors before this time [s] are left out of the RMS/max.
    interface_x : float, optional
        x of the oil/gel interface [m]: the errors are also scored per medium (the plant's CoM
        before / after it).

    Returns
    -------
    dict
        ``rms_error``, ``max_error`` [m] (distance to the nearest point of the path, in the
        plane normal to it, true positions), ``rms_error_y`` (cross-track, along the horizontal
        normal), ``rms_error_z`` (depth) [m], ``settling_time`` [s] (after which the error stays
        within ``band``; None if never), ``wobble_box`` [m] (y, z extent), ``progress`` [m]
        (along the path), effort (``rms_yaw``, ``max_yaw``, ``rms_pitch``, ``max_pitch`` [rad]
        about the path's tangent; ``rms_vel``, ``max_vel`` [m/s]), ``saturation_fraction``
        (clipped commands / steps); with ``interface_x``: ``rms_error_oil``, ``rms_error_gel``,
        ``rms_error_y_gel``, ``max_error_gel`` [m] and ``time_in_gel`` [s] (None where the run
        has no sample in that medium).
    """
    t = np.asarray(columns["time"], float)
    x, y, z = (np.asarray(columns[f"plant.{c}"], float) for c in "xyz")
    err = path_errors(x, y, z, ref)
    d, e_n, e_z, head = err["distance"], err["e_n"], err["e_z"], err["heading"]
    sel = t >= t_from
    out: dict[str, Any] = {
        "rms_error": float(np.sqrt(np.mean(d[sel] ** 2))), "max_error": float(np.max(d[sel])),
        "rms_error_y": float(np.sqrt(np.mean(e_n[sel] ** 2))),
        "rms_error_z": float(np.sqrt(np.mean(e_z[sel] ** 2))),
        "final_error": float(d[-1]), "band": band,
        "wobble_box": [float(np.ptp(y)), float(np.ptp(z))],
        "distance_x": float(x[-1] - x[0]),
        "progress": float(err["s"][-1] - err["s"][0]),
    }
    if interface_x is not None:
        gel = sel & (x >= float(interface_x))
        oil = sel & (x < float(interface_x))
        out.update(interface_x=float(interface_x), rms_error_oil=_rms(d[oil]), rms_error_gel=_rms(d[gel]),
                   rms_error_y_gel=_rms(e_n[gel]),
                   max_error_gel=float(np.max(d[gel])) if gel.any() else None,
                   time_in_gel=float(np.count_nonzero(gel) * np.median(np.diff(t))) if len(t) > 1 else 0.0)
    outside = np.nonzero(d > band)[0]
    out["settling_time"] = (float(t[0]) if outside.size == 0 else
                            None if outside[-1] == len(t) - 1 else float(t[outside[-1] + 1]))
    u = f"{unit}."
    if f"{u}u_yaw" in columns:
        dyaw = wrap_angle(np.asarray(columns[f"{u}u_yaw"], float) - head)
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
