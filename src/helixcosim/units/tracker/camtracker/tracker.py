"""Two orthogonal cameras and the fusion of their measurements.

:class:`StereoTracker` owns camera 1 (x–y view) and camera 2 (y–z view), each
with its own random stream spawned from one seed, and turns their held
measurements into the tracker's outputs (named as the FMU's variables).

The parameter, input, output and local rows below (plain ``(name, unit, description, start,
type)``) are the single source of truth for the FMU's interface (the slave script makes them its
variable table, with the value references).

Tangents (``units/TANGENTS.md``): as many directions as :class:`StereoTracker` is given seeds
(:data:`TANGENT_SEEDS`); :data:`TANGENT_INPUT_NAMES` and :data:`TANGENT_OUTPUT_NAMES` are the
values that carry them (the slave names the variables by the glue's protocol).  Fusion and the
helix-axis reconstruction are differentiated exactly (the inverse-variance weights too, where
a camera's ``sigma``, ``fov``, ``resolution`` or ``axis_sigma`` is the direction).
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from .camera import REAL_FIELDS, Camera, CameraConfig
from .geometry import (CAM1_AXES, CAM2_AXES, axis_from_views, daxis_from_views, dhelix_axis,
                       helix_axis)

__all__ = [
    "CAMERA_FIELDS",
    "PARAMETERS",
    "INPUTS",
    "OUTPUTS",
    "LOCALS",
    "default_parameters",
    "check_parameters",
    "StereoTracker",
    "fuse",
    "dfuse",
    "TANGENT_SEEDS",
    "TANGENT_INPUT_NAMES",
    "TANGENT_OUTPUT_NAMES",
]


def _row(name: str, unit: str, description: str, start: float | int | bool,
         type: str = "Real") -> tuple:
    """One named quantity of the tracker's interface as a plain row ``(name, unit, description,
    start, type)``: ``unit`` SI ("1" for dimensionless), ``start`` the default (parameters,
    inputs) or initial value (outputs), ``type`` one of "Real", "Integer", "Boolean", "String".
    The slave script makes the rows the glue's ``Var`` (``from_rows``); this package imports
    nothing of the glue (see ARCHITECTURE.md)."""
    return (name, unit, description, start, type)


#: Per-camera parameter fields: (CameraConfig field, unit, description).
CAMERA_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("fps", "Hz", "frame rate; frame k is taken at k/fps"),
    ("latency", "s", "delay from taking a frame to its measurement being output"),
    ("sigma", "m", "standard deviation of the Gaussian position noise per image coordinate"),
    ("fov", "m", "field of view on the object plane (sets the pixel pitch fov/resolution)"),
    ("resolution", "px", "pixels across the field of view (>= 1, or inf: no quantisation)"),
    ("p_drop", "1", "probability that a frame is dropped"),
    ("p_outlier", "1", "probability that a delivered frame is an outlier"),
    ("outlier_sigma", "m", "standard deviation of the extra error of an outlier per coordinate"),
    ("axis_sigma", "rad", "standard deviation of the projected helix-axis angle (error of each "
     "component of the projected unit axis)"),
)

_CAM_VIEW = {"cam1": "camera 1 (x-y view)", "cam2": "camera 2 (y-z view)"}
_CAM_AXES = {"cam1": CAM1_AXES, "cam2": CAM2_AXES}


def _camera_parameters(cam: str) -> tuple[tuple, ...]:
    base = CameraConfig(axes=_CAM_AXES[cam])
    return tuple(_row(f"{cam}_{f}", unit, f"{_CAM_VIEW[cam]}: {desc}", float(getattr(base, f)))
                 for f, unit, desc in CAMERA_FIELDS)


PARAMETERS: tuple[tuple, ...] = (
    _camera_parameters("cam1") + _camera_parameters("cam2")
    + (_row("seed", "1", "seed of the PCG64 noise generator (>= 0; 0 is a valid seed)", 0, "Integer"),)
)

INPUTS: tuple[tuple, ...] = (
    _row("x", "m", "true robot centre of mass, lab x", 0.0),
    _row("y", "m", "true robot centre of mass, lab y", 0.0),
    _row("z", "m", "true robot centre of mass, lab z", 0.0),
    _row("alpha", "rad", "true orientation, roll about x (R = Rz(gamma) Ry(beta) Rx(alpha))", 0.0),
    _row("beta", "rad", "true orientation, pitch about y", 0.0),
    _row("gamma", "rad", "true orientation, yaw about z", 0.0),
)

OUTPUTS: tuple[tuple, ...] = (
    _row("cam1_x", "m", "camera 1 measured x (held; 0 before the first frame)", 0.0),
    _row("cam1_y", "m", "camera 1 measured y (held; 0 before the first frame)", 0.0),
    _row("cam2_y", "m", "camera 2 measured y (held; 0 before the first frame)", 0.0),
    _row("cam2_z", "m", "camera 2 measured z (held; 0 before the first frame)", 0.0),
    _row("cam1_valid", "1", "camera 1 latest visible frame carried a measurement", False, "Boolean"),
    _row("cam2_valid", "1", "camera 2 latest visible frame carried a measurement", False, "Boolean"),
    _row("cam1_frame", "1", "camera 1 number k of the frame shown (taken at k/cam1_fps); "
         "-1 before the first", -1, "Integer"),
    _row("cam2_frame", "1", "camera 2 number k of the frame shown (taken at k/cam2_fps); "
         "-1 before the first", -1, "Integer"),
    _row("est_x", "m", "fused estimate x (from camera 1)", 0.0),
    _row("est_y", "m", "fused estimate y (inverse-variance weighted from both cameras)", 0.0),
    _row("est_z", "m", "fused estimate z (from camera 2)", 0.0),
    _row("est_valid", "1", "both cameras' latest visible frames carried a measurement", False, "Boolean"),
    _row("axis_x", "1", "measured helix axis unit vector, lab x", 1.0),
    _row("axis_y", "1", "measured helix axis unit vector, lab y", 0.0),
    _row("axis_z", "1", "measured helix axis unit vector, lab z", 0.0),
)

#: Ground truth about the shown frames, for evaluating estimators (not observable in a lab).
LOCALS: tuple[tuple, ...] = (
    _row("cam1_outlier", "1", "camera 1 shown frame is an outlier (ground truth)", False, "Boolean"),
    _row("cam2_outlier", "1", "camera 2 shown frame is an outlier (ground truth)", False, "Boolean"),
)


#: The Real outputs that have tangents, and the inputs that carry them (``units/TANGENTS.md``).
TANGENT_OUTPUT_NAMES = ("cam1_x", "cam1_y", "cam2_y", "cam2_z", "est_x", "est_y", "est_z",
                        "axis_x", "axis_y", "axis_z")
TANGENT_INPUT_NAMES = tuple(name for name, *_ in INPUTS)
#: The parameters that may seed a tangent direction: every Real camera field of either camera.
TANGENT_SEEDS = tuple(f"{cam}_{field}" for cam in ("cam1", "cam2") for field in REAL_FIELDS)


def _seed_of(name: str) -> tuple[int, str] | None:
    """(camera index, field) of a Tracker Real parameter name, or None if it is not one."""
    cam, _, field = name.partition("_")
    if cam in ("cam1", "cam2") and field in REAL_FIELDS:
        return (0 if cam == "cam1" else 1), field
    return None


def default_parameters() -> dict[str, Any]:
    """Default parameter values, name -> value."""
    return {name: start for name, _, _, start, _ in PARAMETERS}


def _configs(values: Mapping[str, Any]) -> tuple[CameraConfig, CameraConfig]:
    cams = []
    for cam in ("cam1", "cam2"):
        kw = {f: float(values[f"{cam}_{f}"]) for f, _, _ in CAMERA_FIELDS}
        cams.append(CameraConfig(axes=_CAM_AXES[cam], name=cam, **kw))
    return cams[0], cams[1]


def check_parameters(values: Mapping[str, Any]) -> list[str]:
    """Problems with a full set of tracker parameters (empty when all are valid).

    Parameters
    ----------
    values : mapping
        Parameter name -> value, with every name of :data:`PARAMETERS`.

    Returns
    -------
    list of str
        One message per problem, naming the variable and its value.
    """
    missing = [name for name, *_ in PARAMETERS if name not in values]
    if missing:
        return [f"missing parameter {m}" for m in missing]
    c1, c2 = _configs(values)
    problems = c1.problems() + c2.problems()
    seed = values["seed"]
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        problems.append(f"seed = {seed!r} must be an integer >= 0")
    return problems


def fuse(m1: float | None, var1: float, m2: float | None, var2: float) -> float | None:
    """Inverse-variance weighted mean of two measurements of one coordinate.

    Parameters
    ----------
    m1, m2 : float or None
        The measurements [m]; None for a missing one.
    var1, var2 : float
        Their variances [m**2], > 0.

    Returns
    -------
    float or None
        ``(m1/var1 + m2/var2) / (1/var1 + 1/var2)``, the one measurement given,
        or None when both are missing.
    """
    if m1 is None:
        return m2
    if m2 is None:
        return m1
    if var1 + var2 == 0.0:  # both exact (no noise, no quantisation): the plain mean
        return 0.5 * (m1 + m2)
    return (m1 * var2 + m2 * var1) / (var1 + var2)


def dfuse(m1: float | None, dm1: np.ndarray, var1: float, dvar1: np.ndarray | float,
          m2: float | None, dm2: np.ndarray, var2: float, dvar2: np.ndarray | float) -> np.ndarray:
    """Tangent of :func:`fuse` (the branch it takes), the weights differentiated too.

    Parameters
    ----------
    m1, m2, var1, var2
        As for :func:`fuse`.
    dm1, dm2 : ndarray, shape (K,)
        Tangents of the measurements [m per unit of λ_k] (ignored for a missing one).
    dvar1, dvar2 : float or ndarray, shape (K,)
        Tangents of the variances [m**2 per unit of λ_k].

    Returns
    -------
    ndarray, shape (K,)
        ``(dm1 var2 + m1 dvar2 + dm2 var1 + m2 dvar1 - fuse (dvar1 + dvar2)) / (var1 + var2)``;
        0 when both measurements are missing.
    """
    if m1 is None and m2 is None:
        return np.zeros_like(np.asarray(dm1, dtype=float))
    if m1 is None:
        return np.array(dm2, dtype=float)
    if m2 is None:
        return np.array(dm1, dtype=float)
    s = var1 + var2
    if s == 0.0:
        return 0.5 * (np.asarray(dm1) + np.asarray(dm2))
    f = (m1 * var2 + m2 * var1) / s
    return (dm1 * var2 + m1 * dvar2 + dm2 * var1 + m2 * dvar1 - f * (dvar1 + dvar2)) / s


class StereoTracker:
    """Camera 1 (x–y view) and camera 2 (y–z view) tracking one helical robot.

    Parameters
    ----------
    cam1, cam2 : CameraConfig
        Camera parameters (``axes`` must be :data:`CAM1_AXES` / :data:`CAM2_AXES`).
    seed : int
        Seed, >= 0.  ``numpy.random.SeedSequence(seed).spawn(2)`` gives each camera
        its own PCG64 stream, so one camera's settings never change the other's noise.
    tangent_params : sequence of str, optional
        One entry per tangent direction: the Tracker parameter it is (one of
        :data:`TANGENT_SEEDS`, ``"cam1_sigma"``, ...) or ``""``: the direction reaches the
        tracker only through the input tangents.  None by default.

    Notes
    -----
    Fusion of the held measurements (each camera: position ``m_i`` with variance
    ``var_i = sigma_i**2 + pixel_i**2/12``):

    * ``est_x = cam1_x``, ``est_z = cam2_z``;
    * ``est_y`` is the inverse-variance weighted mean of ``cam1_y`` and ``cam2_y``
      when both cameras are valid or both invalid (then both stale); otherwise the
      valid camera's ``y``; a camera that has never delivered a frame is left out
      (its coordinates are 0);
    * ``est_valid = cam1_valid and cam2_valid``;
    * the axis from :func:`~camtracker.geometry.axis_from_views`.
    """

    def __init__(self, cam1: CameraConfig, cam2: CameraConfig, seed: int,
                 tangent_params: Sequence[str] = ()) -> None:
        if cam1.axes != CAM1_AXES or cam2.axes != CAM2_AXES:
            raise ValueError(f"cam1.axes must be {CAM1_AXES} and cam2.axes {CAM2_AXES}, "
                             f"got {cam1.axes} and {cam2.axes}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed = {seed!r} must be an integer >= 0")
        tangent_params = tuple(tangent_params)
        for k, name in enumerate(tangent_params):
            if name != "" and name not in TANGENT_SEEDS:
                raise ValueError(f"tangent direction {k}: {name!r} is not one of the Tracker's "
                                 "seeds (TANGENT_SEEDS) nor empty")
        self.tangent_params = tangent_params
        self.n_tan = n_tan = len(tangent_params)
        seeds: list[list[str | None]] = [[None] * n_tan, [None] * n_tan]
        for k, name in enumerate(tangent_params):
            if name:
                i, field = _seed_of(name)
                seeds[i][k] = field
        s1, s2 = np.random.SeedSequence(int(seed)).spawn(2)
        self.cams = (Camera(cam1, np.random.Generator(np.random.PCG64(s1)), tuple(seeds[0])),
                     Camera(cam2, np.random.Generator(np.random.PCG64(s2)), tuple(seeds[1])))
        #: whether any tangent can be non-zero: a seeded direction, or an input tangent that
        #: was non-zero at some step (latched).  Until then every tangent is exactly 0 and
        #: :meth:`advance` skips their work (units/TANGENTS.md: inactive directions)
        self.tangents_active = any(tangent_params)

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any], tangent_params: Sequence[str] = ()
                        ) -> "StereoTracker":
        """Build from a mapping with every name of :data:`PARAMETERS` and the seeds of the
        tangent directions (see the class).

        Raises
        ------
        ValueError
            Listing every problem found by :func:`check_parameters`.
        """
        problems = check_parameters(values)
        if problems:
            raise ValueError("; ".join(problems))
        c1, c2 = _configs(values)
        return cls(c1, c2, int(values["seed"]), tangent_params)

    def advance(self, t: float, h: float, position: Sequence[float],
                angles: Sequence[float], dposition: np.ndarray | None = None,
                dangles: np.ndarray | None = None) -> bool:
        """Run both cameras over the communication step ``[t, t + h)``.

        Parameters
        ----------
        t : float
            Communication point [s].
        h : float
            Communication step [s], > 0.
        position : sequence of 3 float
            True ``(x, y, z)`` held over the step [m].
        angles : sequence of 3 float
            True ``(alpha, beta, gamma)`` held over the step [rad].
        dposition, dangles : array, shape (n_tan, 3), optional
            Their tangents held over the step (row k: direction k; default 0) [m, rad per unit
            of λ_k].  Frames taken in the step capture them with the pose.

        Returns
        -------
        bool
            Whether :meth:`outputs` or :meth:`output_tangents` may have changed: a camera made a
            frame visible, or the tangents became active (False: both are as before the step).

        Raises
        ------
        ValueError
            If ``h`` is not positive and finite or an input is not finite
            (the message names it).
        """
        if not (h > 0.0 and math.isfinite(h)) or not math.isfinite(t):
            raise ValueError(f"step from t = {t!r} with h = {h!r}: t must be finite and h a "
                             "positive finite number [s]")
        pos = np.asarray(position, dtype=float)
        ang = np.asarray(angles, dtype=float)
        if pos.shape != (3,) or ang.shape != (3,):
            raise ValueError(f"position and angles must have shape (3,), got {pos.shape} "
                             f"and {ang.shape}")
        for name, val in zip(("x", "y", "z", "alpha", "beta", "gamma"), (*pos, *ang)):
            if not math.isfinite(val):
                raise ValueError(f"{name} = {float(val)!r} is not finite")
        n = self.n_tan
        dpos = (np.zeros((n, 3)) if dposition is None
                else np.asarray(dposition, dtype=float).reshape(n, 3))
        dang = (np.zeros((n, 3)) if dangles is None
                else np.asarray(dangles, dtype=float).reshape(n, 3))
        if not (np.isfinite(dpos).all() and np.isfinite(dang).all()):
            bad = [f"the tangent of {u} along direction {k} = {val!r}" for k in range(n)
                   for u, val in zip(TANGENT_INPUT_NAMES, (*dpos[k], *dang[k]))
                   if not math.isfinite(val)]
            raise ValueError(f"{bad[0]} is not finite")
        axis = helix_axis(*ang)
        changed = False
        if not self.tangents_active and (dpos.any() or dang.any()):
            self.tangents_active = changed = True
        if self.tangents_active:
            daxis = dhelix_axis(*ang, dang)
        else:  # all zero: the frames get zero tangents without the work
            dpos = daxis = None
        t_end = t + h
        for cam in self.cams:
            if cam.advance(t, t_end, pos, axis, dpos, daxis):
                changed = True
        return changed

    def outputs(self) -> dict[str, float | int | bool]:
        """The tracker's outputs and locals, named as in :data:`OUTPUTS` and :data:`LOCALS`."""
        c1, c2 = self.cams
        f1, f2 = c1.shown, c2.shown
        h1, h2 = f1 is not None, f2 is not None
        out: dict[str, float | int | bool] = {
            "cam1_x": float(f1.position[0]) if h1 else 0.0,
            "cam1_y": float(f1.position[1]) if h1 else 0.0,
            "cam2_y": float(f2.position[0]) if h2 else 0.0,
            "cam2_z": float(f2.position[1]) if h2 else 0.0,
            "cam1_valid": c1.valid,
            "cam2_valid": c2.valid,
            "cam1_frame": f1.index if h1 else -1,
            "cam2_frame": f2.index if h2 else -1,
            "cam1_outlier": f1.outlier if h1 else False,
            "cam2_outlier": f2.outlier if h2 else False,
        }
        y1 = out["cam1_y"] if h1 else None
        y2 = out["cam2_y"] if h2 else None
        if h1 and h2 and c1.valid != c2.valid:  # prefer the fresh measurement
            y = y1 if c1.valid else y2
        else:
            y = fuse(y1, c1.config.variance, y2, c2.config.variance)
        out["est_x"] = out["cam1_x"]
        out["est_y"] = 0.0 if y is None else float(y)
        out["est_z"] = out["cam2_z"]
        out["est_valid"] = bool(c1.valid and c2.valid)
        axis = axis_from_views(f1.axis if h1 else None, f2.axis if h2 else None,
                               c1.config.axis_sigma ** 2, c2.config.axis_sigma ** 2)
        out["axis_x"], out["axis_y"], out["axis_z"] = (float(a) for a in axis)
        return out

    def output_tangents(self) -> dict[str, np.ndarray]:
        """The tangents of the Real outputs: value output name -> ndarray, shape (n_tan,)
        (entry k: d(output)/dλ_k), differentiating :meth:`outputs` branch by branch."""
        c1, c2 = self.cams
        f1, f2 = c1.shown, c2.shown
        h1, h2 = f1 is not None, f2 is not None
        zero = np.zeros(self.n_tan)
        d1 = f1.dposition if h1 else np.zeros((self.n_tan, 2))
        d2 = f2.dposition if h2 else np.zeros((self.n_tan, 2))
        out = {"cam1_x": d1[:, 0].copy(), "cam1_y": d1[:, 1].copy(),
               "cam2_y": d2[:, 0].copy(), "cam2_z": d2[:, 1].copy()}
        y1 = float(f1.position[1]) if h1 else None
        y2 = float(f2.position[0]) if h2 else None
        if h1 and h2 and c1.valid != c2.valid:  # the fresh measurement, as in outputs()
            dy = out["cam1_y"] if c1.valid else out["cam2_y"]
        else:
            dv1 = np.array([c1.config.dvariance(f) for f in c1.seeds])
            dv2 = np.array([c2.config.dvariance(f) for f in c2.seeds])
            dy = dfuse(y1, out["cam1_y"], c1.config.variance, dv1,
                       y2, out["cam2_y"], c2.config.variance, dv2)
        out["est_x"] = out["cam1_x"].copy()
        out["est_y"] = np.array(dy, dtype=float) if (h1 or h2) else zero.copy()
        out["est_z"] = out["cam2_z"].copy()
        da = daxis_from_views(
            f1.axis if h1 else None, f1.daxis if h1 else None,
            f2.axis if h2 else None, f2.daxis if h2 else None,
            c1.config.axis_sigma ** 2, np.array([c1.config.daxis_variance(f) for f in c1.seeds]),
            c2.config.axis_sigma ** 2, np.array([c2.config.daxis_variance(f) for f in c2.seeds]))
        if not (h1 or h2):
            da = np.zeros((self.n_tan, 3))
        out["axis_x"], out["axis_y"], out["axis_z"] = da[:, 0], da[:, 1], da[:, 2]
        return out
