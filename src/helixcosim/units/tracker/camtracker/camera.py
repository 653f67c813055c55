"""One camera: configuration, frame scheduling, noise, quantisation, drop-outs.

Frame ``k`` is taken at ``t_k = k / fps`` (an integer frame counter, never an
accumulated time, so there is no drift).  It is captured during the
communication step ``[t, t + h)`` that contains ``t_k`` and shows the input
held over that step, i.e. the value at the latest communication point
``<= t_k``.  It becomes visible at ``t_k + latency``; the camera's outputs
show the latest visible frame and hold it until the next one becomes visible.
Because the outputs are computed in ``do_step`` only (no direct feedthrough), a
frame taken exactly at a communication point ``T`` is shown at ``T`` only if
``latency > 0``: with zero latency it appears at the next communication point.
Times are compared with a tolerance of ``TIME_TOLERANCE`` frame periods, so
that communication points computed by the master (``n * h``) that agree with
``t_k`` or ``t_k + latency`` up to rounding count as equal.

Each frame consumes a fixed block of random numbers (2 uniforms, then 6
standard normals) whatever happens to it, so the noise of frame ``k`` depends
only on the seed and ``k``: not on the communication step, nor on the drop or
outlier probabilities.

Tangents (``units/TANGENTS.md``): a frame captures, beside the pose, the pose's
tangents held over the same step (one row per direction), carries them through
the pending queue and shows them when its value is shown; a dropped frame keeps
the previous one's.  The measurement's tangent is the exact derivative of the
branch taken: the projection is linear; the noise ``sigma n`` has derivative
``n`` along a direction seeded by this camera's ``sigma`` (``n`` is fixed by
the seed and ``k``), likewise ``outlier_sigma`` and ``axis_sigma``; rounding to
pixels has derivative 0 with respect to the value (so with quantisation on the
position tangents are 0 except along ``fov``/``resolution``, where the pixel
centre ``pixel * i`` of the fixed pixel index ``i`` moves by ``i d(pixel)``);
which frame is taken, dropped, an outlier or shown (``fps``, ``latency``,
``p_drop``, ``p_outlier``) is a discrete choice: derivative 0.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .geometry import project, projected_axis, quantise

__all__ = ["TIME_TOLERANCE", "MAX_FRAMES_PER_STEP", "MAX_FRAMES_IN_FLIGHT", "CameraConfig", "Frame",
           "Camera", "REAL_FIELDS"]

#: Time comparisons are made with this tolerance, as a fraction of the frame period.
TIME_TOLERANCE = 1e-6
#: Most frames one camera may take in one communication step, and hold taken but not yet visible
#: (each is a Python object: a frame rate of 1e12 Hz would otherwise fill the memory inside one
#: fmi2DoStep, which no host can interrupt).
MAX_FRAMES_PER_STEP = 1e5
MAX_FRAMES_IN_FLIGHT = 1e6
#: The Real parameters of a camera (the fields a tangent direction may name).
REAL_FIELDS = ("fps", "latency", "sigma", "fov", "resolution", "p_drop", "p_outlier",
               "outlier_sigma", "axis_sigma")


def _finite_at_least(name: str, value: float, low: float, strict: bool, unit: str) -> list[str]:
    ok = math.isfinite(value) and (value > low if strict else value >= low)
    if ok:
        return []
    op = ">" if strict else ">="
    return [f"{name} = {value!r} must be a finite number {op} {low:g} [{unit}]"]


def _resolution(name: str, value: float) -> list[str]:
    if value == math.inf or (math.isfinite(value) and value >= 1.0):
        return []
    return [f"{name} = {value!r} must be a finite number >= 1 [px], or inf (no quantisation)"]


def _probability(name: str, value: float) -> list[str]:
    if 0.0 <= value <= 1.0:  # False for NaN
        return []
    return [f"{name} = {value!r} must be a probability in [0, 1]"]


@dataclass(frozen=True)
class CameraConfig:
    """Parameters of one camera (all SI).

    Parameters
    ----------
    axes : tuple of 2 int
        Lab coordinates the camera sees: ``(0, 1)`` for the x–y view, ``(1, 2)``
        for the y–z view.
    fps : float
        Frame rate [Hz], > 0.
    latency : float
        Delay from taking a frame to its measurement being available [s], >= 0.
    sigma : float
        Standard deviation of the Gaussian position noise, per image coordinate
        [m], >= 0.
    fov : float
        Field of view across the image's long side, on the object plane [m], > 0.
    resolution : float
        Pixels across ``fov`` [px], >= 1, or ``inf``: no quantisation (pixel pitch 0, the
        measurement is not rounded).  Pixel pitch is ``fov / resolution``.
    p_drop : float
        Probability that a frame is dropped (no measurement) [1], in [0, 1].
    p_outlier : float
        Probability that a delivered frame is an outlier [1], in [0, 1].
    outlier_sigma : float
        Standard deviation of the extra Gaussian error of an outlier, per image
        coordinate [m], >= 0.
    axis_sigma : float
        Standard deviation of the error of each component of the projected helix
        axis; for an axis in the image plane, the standard deviation of its
        image angle [rad], >= 0.
    name : str
        Prefix used in messages and variable names (``"cam1"``).
    """

    axes: tuple[int, int]
    fps: float = 60.0
    latency: float = 1.0 / 60.0
    sigma: float = 2.0e-4
    fov: float = 0.1
    resolution: float = 1920.0
    p_drop: float = 0.0
    p_outlier: float = 0.0
    outlier_sigma: float = 5.0e-3
    axis_sigma: float = 0.025
    name: str = "cam"

    def problems(self) -> list[str]:
        """Return the problems with these parameters (empty when all are valid).

        Each problem names the variable (``<name>_<field>``), its value and the
        allowed range.
        """
        n = self.name
        out: list[str] = []
        out += _finite_at_least(f"{n}_fps", self.fps, 0.0, True, "Hz")
        out += _finite_at_least(f"{n}_latency", self.latency, 0.0, False, "s")
        out += _finite_at_least(f"{n}_sigma", self.sigma, 0.0, False, "m")
        out += _finite_at_least(f"{n}_fov", self.fov, 0.0, True, "m")
        out += _resolution(f"{n}_resolution", self.resolution)
        out += _probability(f"{n}_p_drop", self.p_drop)
        out += _probability(f"{n}_p_outlier", self.p_outlier)
        out += _finite_at_least(f"{n}_outlier_sigma", self.outlier_sigma, 0.0, False, "m")
        out += _finite_at_least(f"{n}_axis_sigma", self.axis_sigma, 0.0, False, "rad")
        if not out and math.isfinite(self.resolution) and not (self.fov / self.resolution > 0.0):
            out.append(f"{n}_fov / {n}_resolution = {self.fov!r} / {self.resolution!r} "
                       "underflows to a zero pixel pitch")
        if not out and self.fps * self.latency > MAX_FRAMES_IN_FLIGHT:
            out.append(f"{n}_fps * {n}_latency = {self.fps!r} Hz * {self.latency!r} s = "
                       f"{self.fps * self.latency:.6g} frames taken and not yet visible at any time "
                       f"(at most {MAX_FRAMES_IN_FLIGHT:g}: each one is held in memory)")
        return out

    @property
    def pixel(self) -> float:
        """Pixel pitch on the object plane, ``fov / resolution`` [m] (0 when resolution is inf)."""
        return self.fov / self.resolution

    def dpixel(self, field: str | None) -> float:
        """d(pixel)/d(field) for one of this camera's Real parameters (``None``: 0) [m per unit
        of the field]."""
        if self.pixel == 0.0:
            return 0.0
        if field == "fov":
            return 1.0 / self.resolution
        if field == "resolution":
            return -self.fov / self.resolution ** 2
        return 0.0

    def dvariance(self, field: str | None) -> float:
        """d(variance)/d(field) [m**2 per unit of the field] (see :attr:`variance`)."""
        dvar = self.pixel * self.dpixel(field) / 6.0
        if field == "sigma":
            dvar += 2.0 * self.sigma
        return dvar

    def daxis_variance(self, field: str | None) -> float:
        """d(axis_sigma**2)/d(field) [1 per unit of the field]."""
        return 2.0 * self.axis_sigma if field == "axis_sigma" else 0.0

    @property
    def period(self) -> float:
        """Frame period ``1 / fps`` [s]."""
        return 1.0 / self.fps

    @property
    def variance(self) -> float:
        """Variance of a delivered, non-outlier coordinate, ``sigma**2 + pixel**2 / 12`` [m**2].

        Gaussian noise plus the uniform quantisation error (Sheppard's correction;
        accurate when ``sigma`` is at least about half a pixel).
        """
        return self.sigma ** 2 + self.pixel ** 2 / 12.0


@dataclass(frozen=True)
class Frame:
    """One frame of one camera.

    Attributes
    ----------
    index : int
        Frame number ``k``; taken at ``k / fps``.
    t_capture : float
        Time the frame was taken [s].
    t_visible : float
        Time its measurement becomes available, ``t_capture + latency`` [s].
    dropped : bool
        True when the frame carries no measurement.
    outlier : bool
        True when an outlier error was added (``False`` for dropped frames).
    position : ndarray, shape (2,)
        Measured image-plane position (noisy, quantised) [m].
    axis : ndarray, shape (2,)
        Measured projected helix axis (with noise) [1].
    dposition : ndarray, shape (K, 2)
        Tangent of ``position`` along each of the camera's K directions [m per unit of λ_k].
    daxis : ndarray, shape (K, 2)
        Tangent of ``axis`` along each direction [1 per unit of λ_k].
    """

    index: int
    t_capture: float
    t_visible: float
    dropped: bool
    outlier: bool
    position: np.ndarray
    axis: np.ndarray
    dposition: np.ndarray
    daxis: np.ndarray


class Camera:
    """A camera that takes frames at ``k / fps`` and delivers them after a latency.

    Parameters
    ----------
    config : CameraConfig
        Validated parameters (see :meth:`CameraConfig.problems`).
    rng : numpy.random.Generator
        The camera's own random stream; part of its state.
    seeds : sequence of (str or None)
        Tangent directions: for each, the field of ``config`` (one of :data:`REAL_FIELDS`) that
        the direction's parameter is, or None when it belongs to someone else (then it reaches
        the camera only through the pose tangents).  Default: no directions.

    Attributes
    ----------
    next_index : int or None
        Next frame to take; None until :meth:`start`.
    pending : collections.deque of Frame
        Frames taken but not yet visible, oldest first.
    shown : Frame or None
        Latest visible frame that carried a measurement (what the outputs show).
    valid : bool
        Whether the latest visible frame carried a measurement (False after a
        dropped frame, and before the first frame).
    """

    def __init__(self, config: CameraConfig, rng: np.random.Generator,
                 seeds: tuple[str | None, ...] = ()) -> None:
        problems = config.problems()
        if problems:
            raise ValueError("; ".join(problems))
        bad = [f for f in seeds if f is not None and f not in REAL_FIELDS]
        if bad:
            raise ValueError(f"tangent seeds {bad!r} are not Real fields of a camera {REAL_FIELDS}")
        self.config = config
        self.seeds = tuple(seeds)
        self.rng = rng
        self.next_index: int | None = None
        self.pending: deque[Frame] = deque()
        self.shown: Frame | None = None
        self.valid = False
        self._tol = TIME_TOLERANCE * config.period
        #: made once for :meth:`capture`: the lab coordinates seen, d(pixel)/d(seed) per
        #: direction, and the directions whose seed is a noise amplitude (direction, field)
        self._axes = list(config.axes)
        self._dpixel = np.array([config.dpixel(f) for f in self.seeds], dtype=float)
        self._noise_seeds = tuple((j, f) for j, f in enumerate(self.seeds)
                                  if f in ("sigma", "outlier_sigma", "axis_sigma"))

    # ------------------------------------------------------------ scheduling
    def frame_time(self, k: int) -> float:
        """Time frame ``k`` is taken, ``k / fps`` [s]."""
        return k / self.config.fps

    def start(self, t0: float) -> None:
        """Start taking frames at the first frame time ``>= t0`` (within tolerance).

        Parameters
        ----------
        t0 : float
            Start time of the simulation [s].
        """
        k = math.ceil(t0 * self.config.fps - TIME_TOLERANCE)
        # guard the float product against rounding either way
        while self.frame_time(k - 1) >= t0 - self._tol:
            k -= 1
        while self.frame_time(k) < t0 - self._tol:
            k += 1
        self.next_index = k

    # -------------------------------------------------------------- capture
    def capture(self, k: int, position: np.ndarray, axis: np.ndarray,
                dposition: np.ndarray | None = None, daxis: np.ndarray | None = None) -> Frame:
        """Take frame ``k`` of the given true pose.

        Draws, in this order: ``u = rng.random(2)`` (drop if ``u[0] < p_drop``,
        outlier if ``u[1] < p_outlier``) and ``n = rng.standard_normal(6)``
        (``n[0:2]`` position noise, ``n[2:4]`` outlier error, ``n[4:6]`` axis
        noise).  The measurement is ``quantise(P position + sigma n[0:2]
        [+ outlier_sigma n[2:4]])`` with ``P`` the camera's projection.

        Parameters
        ----------
        k : int
            Frame number.
        position : ndarray, shape (3,)
            True centre of mass in the lab frame [m].
        axis : ndarray, shape (3,)
            True unit helix axis in the lab frame [1].
        dposition, daxis : ndarray, shape (K, 3), optional
            Their tangents along the camera's K directions (default 0).

        Returns
        -------
        Frame
        """
        c = self.config
        u = self.rng.random(2)
        n = self.rng.standard_normal(6)
        dropped = bool(u[0] < c.p_drop)
        outlier = bool(u[1] < c.p_outlier) and not dropped
        meas = project(position, c.axes) + c.sigma * n[0:2]
        if outlier:
            meas = meas + c.outlier_sigma * n[2:4]
        ax = projected_axis(axis, c.axes, c.axis_sigma * n[4:6])
        n_dir = len(self.seeds)
        axes = self._axes
        dax = (np.zeros((n_dir, 2)) if daxis is None
               else np.array(daxis, dtype=float).reshape(n_dir, 3)[:, axes])
        if dposition is not None:  # (its shape checked even when the rounding replaces it)
            dmeas = np.array(dposition, dtype=float).reshape(n_dir, 3)[:, axes]
        if c.pixel > 0.0:  # rounding: derivative 0 w.r.t. the value; the pixel centre moves
            index = np.rint(meas / c.pixel)
            dmeas = np.multiply.outer(self._dpixel, index)  # row j: index * d(pixel)/d(seed j)
            meas = quantise(meas, c.pixel)
        elif dposition is None:
            dmeas = np.zeros((n_dir, 2))
        # the noise amplitudes' tangents: the position's replaced by the rounding's above
        for j, field in self._noise_seeds:
            if field == "sigma" and c.pixel == 0.0:
                dmeas[j] += n[0:2]
            elif field == "outlier_sigma" and outlier and c.pixel == 0.0:
                dmeas[j] += n[2:4]
            elif field == "axis_sigma":
                dax[j] += n[4:6]
        t_k = self.frame_time(k)
        return Frame(index=k, t_capture=t_k, t_visible=t_k + c.latency, dropped=dropped,
                     outlier=outlier, position=meas, axis=ax, dposition=dmeas, daxis=dax)

    def advance(self, t: float, t_end: float, position: np.ndarray, axis: np.ndarray,
                dposition: np.ndarray | None = None, daxis: np.ndarray | None = None) -> int:
        """Run the camera over the communication step ``[t, t_end)``.

        Takes every frame with ``t_k < t_end`` (not yet taken) using the pose held
        over the step, then makes visible, in order, every pending frame with
        ``t_k + latency <= t_end``.

        Parameters
        ----------
        t : float
            Start of the step [s] (starts the camera on the first call).
        t_end : float
            End of the step [s], > ``t``.
        position : ndarray, shape (3,)
            True position held over the step [m].
        axis : ndarray, shape (3,)
            True unit helix axis held over the step [1].
        dposition, daxis : ndarray, shape (K, 3), optional
            Their tangents held over the step (default 0), captured with them.

        Returns
        -------
        int
            Number of frames that became visible in this step.
        """
        if self.next_index is None:
            self.start(t)
        k = self.next_index
        n_new = (t_end - self.frame_time(k)) * self.config.fps
        if n_new > MAX_FRAMES_PER_STEP:
            raise ValueError(f"{self.config.name}_fps = {self.config.fps!r} Hz would take "
                             f"{n_new:.6g} frames in the step [{t!r}, {t_end!r}) s (at most "
                             f"{MAX_FRAMES_PER_STEP:g} per communication step)")
        while self.frame_time(k) < t_end - self._tol:
            self.pending.append(self.capture(k, position, axis, dposition, daxis))
            k += 1
        self.next_index = k
        released = 0
        while self.pending and self.pending[0].t_visible <= t_end + self._tol:
            frame = self.pending.popleft()
            released += 1
            if frame.dropped:
                self.valid = False
            else:
                self.shown = frame
                self.valid = True
        return released
