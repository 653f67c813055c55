"""Long file: the tracker's known answers and its FMU tests share one set of helpers and fixtures.

Tests of the Tracker FMU (two cameras, x–y and y–z views) and its physics package."""
from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.validation import validate_fmu

from helixcosim.units.tracker import camtracker
from helixcosim.units.glue.tangents import N_TAN, SEED_NAMES, tangent_names
from helixcosim.units.tracker.camtracker import (CAM1_AXES, CAM2_AXES, Camera, CameraConfig, StereoTracker,
                        axis_from_views, fuse, helix_axis, projected_axis, quantise)
from helixcosim.units.plant.helixplant.model import rotation_zyx


#: quantisation this fine is "off" (pixel pitch 1e-10 m)
NO_QUANT = {"cam1_resolution": 1e9, "cam2_resolution": 1e9}
NOISE_OFF = {"cam1_sigma": 0.0, "cam2_sigma": 0.0, "cam1_axis_sigma": 0.0,
             "cam2_axis_sigma": 0.0, **NO_QUANT}
POSITION_OUTPUTS = ("cam1_x", "cam1_y", "cam2_y", "cam2_z", "est_x", "est_y", "est_z",
                    "axis_x", "axis_y", "axis_z")
ALL_OUTPUTS = tuple(name for name, *_ in camtracker.OUTPUTS) + tuple(name for name, *_ in camtracker.LOCALS)


# --------------------------------------------------------------------------- helpers
class TrackerRun:
    """One Tracker instance driven through fmpy's low-level FMI 2 API.

    Log messages from the FMU are collected in :attr:`messages`.
    """

    def __init__(self, unzip_dir: Path, params: Mapping[str, Any] | None = None,
                 name: str = "tracker", start_time: float = 0.0,
                 initialize: bool = True) -> None:
        md = read_model_description(str(unzip_dir))
        self.vars = {v.name: v for v in md.modelVariables}
        self.messages: list[str] = []
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip_dir),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self._callbacks = fmi2CallbackFunctions()
        self._logger = fmi2CallbackLoggerTYPE(self._log)  # keep a reference alive
        self._callbacks.logger = self._logger
        from fmpy import calloc, free
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        self.set(**(params or {}))
        if initialize:
            self.fmu.exitInitializationMode()

    def _log(self, env, instance, status, category, message) -> None:
        self.messages.append(message.decode("utf-8", "replace"))

    def set(self, **values: Any) -> None:
        for name, value in values.items():
            var = self.vars[name]
            vr = [var.valueReference]
            if var.type == "Real":
                self.fmu.setReal(vr, [float(value)])
            elif var.type == "Integer":
                self.fmu.setInteger(vr, [int(value)])
            else:
                self.fmu.setBoolean(vr, [bool(value)])

    def get(self, names: Sequence[str] = ALL_OUTPUTS) -> dict[str, Any]:
        out = {}
        for name in names:
            var = self.vars[name]
            vr = [var.valueReference]
            getter = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
                      "Boolean": self.fmu.getBoolean}[var.type]
            out[name] = getter(vr)[0]
        return out

    def step(self, t: float, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def close(self) -> None:
        try:
            self.fmu.terminate()
        except FMICallException:
            pass
        self.fmu.freeInstance()


@pytest.fixture(scope="module")
def unzip_dir(fmu_path: Callable[[str], Path], tmp_path_factory: pytest.TempPathFactory):
    """The Tracker FMU, built once and extracted once for the module."""
    path = extract(str(fmu_path("Tracker")), str(tmp_path_factory.mktemp("tracker_unzip")))
    yield Path(path)
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def tracker(unzip_dir: Path) -> Iterator[Callable[..., TrackerRun]]:
    """Factory of initialised Tracker instances, freed at the end of the test."""
    runs: list[TrackerRun] = []

    def make(params: Mapping[str, Any] | None = None, **kw: Any) -> TrackerRun:
        run = TrackerRun(unzip_dir, params, name=f"tracker{len(runs)}", **kw)
        runs.append(run)
        return run

    try:
        yield make
    finally:
        for run in runs:
            run.close()


def record(run: TrackerRun, n: int, h: float, t0: float = 0.0,
           inputs: Callable[[float], Mapping[str, float]] | None = None,
           names: Sequence[str] = ALL_OUTPUTS) -> dict[str, np.ndarray]:
    """Step ``n`` times from ``t0`` (communication points ``t0 + i h``), recording after each step."""
    rows = []
    for i in range(n):
        t = t0 + i * h
        if inputs is not None:
            run.set(**inputs(t))
        run.step(t, h)
        rows.append(run.get(names))
    return {k: np.array([r[k] for r in rows]) for k in names}


def frames_shown(T: float, fps: float, latency: float, tol: float = 1e-9) -> int:
    """Index of the latest frame visible at communication point ``T`` (-1 if none).

    Frame ``k`` (taken at ``k/fps``) is visible at ``T`` when ``k/fps + latency <= T``
    and, outputs having no direct feedthrough, ``k/fps < T``.
    """
    k = math.floor((T - latency + tol) * fps)
    while k >= 0 and not (k / fps < T - tol):
        k -= 1
    return max(k, -1)


# ----------------------------------------------------------- physics: known answers
@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (0.3, -0.7, 2.1), (-1.2, 1.4, -0.4),
                                    (2.0, math.pi / 2, 0.5)])
def test_helix_axis_is_first_column_of_rotation(angles):
    """The tracker's axis is the first column of the plant's orientation matrix."""
    np.testing.assert_allclose(helix_axis(*angles), rotation_zyx(*angles, False)[0][:, 0], atol=1e-15)
    assert np.linalg.norm(helix_axis(*angles)) == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 0),
                                  (0, 1, -1), (-2, 0.3, 0.7), (0.1, -0.2, -3)])
def test_axis_reconstruction_exact_without_noise(axis):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    a1 = projected_axis(a, CAM1_AXES, np.zeros(2))
    a2 = projected_axis(a, CAM2_AXES, np.zeros(2))
    for v1, v2 in [(0.0, 0.0), (1e-3, 4e-3)]:
        np.testing.assert_allclose(axis_from_views(a1, a2, v1, v2), a, atol=1e-15)


def test_axis_reconstruction_missing_views():
    np.testing.assert_array_equal(axis_from_views(None, None), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(axis_from_views(np.array([0.6, 0.8]), None), [0.6, 0.8, 0.0])
    np.testing.assert_allclose(axis_from_views(None, np.array([0.0, -2.0])), [0.0, 0.0, -1.0])


def test_quantise_rounds_to_pixel_centres():
    pixel = 0.1 / 1920
    x = np.linspace(-0.05, 0.05, 10001)
    q = quantise(x, pixel)
    assert np.max(np.abs(q - x)) <= pixel / 2 * (1 + 1e-9)
    np.testing.assert_allclose(q / pixel, np.rint(q / pixel), atol=1e-9)


def test_fuse_inverse_variance():
    assert fuse(1.0, 1.0, 4.0, 2.0) == pytest.approx((1.0 / 1.0 + 4.0 / 2.0) / (1.0 + 0.5))
    assert fuse(None, 1.0, 3.0, 1.0) == 3.0
    assert fuse(2.0, 1.0, None, 1.0) == 2.0
    assert fuse(None, 1.0, None, 1.0) is None


@pytest.mark.parametrize("resolution", [1920.0, 480.0])
def test_quantised_noise_variance(resolution):
    """Gaussian noise plus pixel rounding: variance sigma**2 + pixel**2/12 (Sheppard)."""
    cfg = CameraConfig(axes=CAM1_AXES, sigma=2e-4, resolution=resolution, name="cam1")
    cam = Camera(cfg, np.random.Generator(np.random.PCG64(7)))
    n = 20000
    truth = np.random.default_rng(3).uniform(-0.01, 0.01, size=(n, 3))  # off the pixel grid
    err = np.array([cam.capture(k, truth[k], np.array([1.0, 0.0, 0.0])).position
                    - truth[k, :2] for k in range(n)])
    sd = math.sqrt(cfg.variance)
    assert np.abs(err.mean(axis=0)).max() < 4 * sd / math.sqrt(n)
    np.testing.assert_allclose(err.std(axis=0, ddof=1), sd, rtol=4 / math.sqrt(2 * (n - 1)))


def test_camera_start_time_and_schedule():
    cam = Camera(CameraConfig(axes=CAM1_AXES, sigma=0.0, latency=0.0), np.random.default_rng(0))
    cam.start(0.505)  # frames at k/60: first at or after 0.505 s is k = 31
    assert cam.next_index == 31
    cam2 = Camera(CameraConfig(axes=CAM1_AXES), np.random.default_rng(0))
    cam2.start(31 / 60)  # exactly on a frame time
    assert cam2.next_index == 31


@pytest.mark.parametrize("field,value", [("fps", 0.0), ("fps", -60.0), ("latency", -1e-3),
                                         ("sigma", -1.0), ("fov", 0.0), ("resolution", 0.0),
                                         ("p_drop", 1.5), ("p_outlier", -0.1),
                                         ("outlier_sigma", math.inf), ("axis_sigma", math.nan)])
def test_camera_config_problems_name_field(field, value):
    cfg = CameraConfig(axes=CAM2_AXES, name="cam2", **{field: value})
    problems = cfg.problems()
    assert len(problems) == 1
    assert problems[0].startswith(f"cam2_{field} = {value!r}")
    with pytest.raises(ValueError, match=f"cam2_{field}"):
        Camera(cfg, np.random.default_rng(0))


def test_physics_refuses_bad_seed_and_input():
    params = camtracker.default_parameters()
    assert camtracker.check_parameters(params) == []
    assert camtracker.check_parameters({**params, "seed": -3}) == ["seed = -3 must be an integer >= 0"]
    tr = StereoTracker.from_parameters(params)
    with pytest.raises(ValueError, match=r"gamma = inf is not finite"):
        tr.advance(0.0, 0.01, (0.0, 0.0, 0.0), (0.0, 0.0, math.inf))
    with pytest.raises(ValueError, match=r"h = 0.0"):
        tr.advance(0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


# --------------------------------------------------------------------- FMU interface
def test_validate_fmu_clean(fmu_path):
    assert validate_fmu(str(fmu_path("Tracker"))) == []


def test_model_description_matches_tables(unzip_dir):
    md = read_model_description(str(unzip_dir))
    by_name = {v.name: v for v in md.modelVariables}
    for (name, unit, _, start, typ), causality in (
            [(row, "parameter") for row in camtracker.PARAMETERS]
            + [(row, "input") for row in camtracker.INPUTS]
            + [(row, "output") for row in camtracker.OUTPUTS]
            + [(row, "local") for row in camtracker.LOCALS]):
        var = by_name[name]
        assert var.causality == causality
        assert var.type == typ
        if typ == "Real":  # a tangent has no unit (units/TANGENTS.md)
            assert var.unit == (unit or None)
        if causality in ("parameter", "input") and typ == "String":
            assert var.start == start
        elif causality in ("parameter", "input"):
            assert float(var.start) == pytest.approx(float(start), rel=1e-15)
    inputs = ["x", "y", "z", "alpha", "beta", "gamma"]
    assert [v.name for v in md.modelVariables if v.causality == "input"] == inputs + [
        f"tan{k}_{u}" for k in range(N_TAN) for u in inputs]
    # the tangent variables (units/TANGENTS.md): a String seed per direction, Real tangents
    # without a unit, of the outputs that have them
    assert [(by_name[n].type, by_name[n].start) for n in SEED_NAMES] == [("String", "")] * N_TAN
    assert [v.name for v in md.modelVariables if v.causality == "output"] == [
        name for name, *_ in camtracker.OUTPUTS] + list(tangent_names(camtracker.TANGENT_OUTPUT_NAMES))
    assert all(by_name[n].type == "Real" and by_name[n].unit is None
               for n in tangent_names(camtracker.TANGENT_OUTPUT_NAMES + tuple(inputs)))
    # no direct feedthrough: every output has an empty dependency list
    assert md.outputs and all(u.dependencies == [] for u in md.outputs)


# -------------------------------------------------------------- 1. noise statistics
N_FRAMES = 3000
SIG1, SIG2, ASIG1, ASIG2 = 2e-4, 3e-4, 0.02, 0.03
TRUE_POS = {"x": 0.012, "y": -0.021, "z": 0.0073}


@pytest.fixture(scope="module")
def noise_record(unzip_dir) -> dict[str, np.ndarray]:
    run = TrackerRun(unzip_dir, {**NO_QUANT, "cam1_sigma": SIG1, "cam2_sigma": SIG2,
                                 "cam1_axis_sigma": ASIG1, "cam2_axis_sigma": ASIG2, "seed": 11},
                     name="noise")
    try:
        run.set(**TRUE_POS)  # axis along lab x (all angles 0)
        return record(run, N_FRAMES, 1.0 / 60.0)
    finally:
        run.close()


_Y_FUSED = 1.0 / math.sqrt(1.0 / SIG1 ** 2 + 1.0 / SIG2 ** 2)
_AXIS_Y_FUSED = 1.0 / math.sqrt(1.0 / ASIG1 ** 2 + 1.0 / ASIG2 ** 2)


@pytest.mark.parametrize("name,mean,sd", [
    ("cam1_x", TRUE_POS["x"], SIG1), ("cam1_y", TRUE_POS["y"], SIG1),
    ("cam2_y", TRUE_POS["y"], SIG2), ("cam2_z", TRUE_POS["z"], SIG2),
    ("est_x", TRUE_POS["x"], SIG1), ("est_y", TRUE_POS["y"], _Y_FUSED),
    ("est_z", TRUE_POS["z"], SIG2),
    # axis (1, 0, 0): to first order axis_y is the fused y component, axis_z camera 2's
    ("axis_y", 0.0, _AXIS_Y_FUSED), ("axis_z", 0.0, ASIG2),
])
def test_noise_mean_and_spread(noise_record, name, mean, sd):
    values = noise_record[name]
    assert np.all(noise_record["cam1_valid"]) and np.all(noise_record["cam2_valid"])
    assert len(np.unique(noise_record["cam1_frame"])) == N_FRAMES  # one new frame per step
    n = len(values)
    assert abs(values.mean() - mean) < 4 * sd / math.sqrt(n)
    assert values.std(ddof=1) == pytest.approx(sd, rel=4 / math.sqrt(2 * (n - 1)))


def test_axis_is_unit_vector(noise_record):
    norm = np.sqrt(noise_record["axis_x"] ** 2 + noise_record["axis_y"] ** 2
                   + noise_record["axis_z"] ** 2)
    np.testing.assert_allclose(norm, 1.0, atol=1e-12)


# ------------------------------------------------ 2. sample-and-hold and latency
VX, VY, VZ = 1.0e-3, -2.0e-3, 0.5e-3  # ramp slopes [m/s]


@pytest.mark.parametrize("h", [1 / 240, 1 / 60, 0.007, 0.05, 0.1])
@pytest.mark.parametrize("latency1,fps2,latency2", [(1 / 60, 60.0, 1 / 60), (0.0, 25.0, 0.03),
                                                    (0.025, 60.0, 0.0)])
def test_sample_and_hold_latency(tracker, h, latency1, fps2, latency2):
    """Ramp input, noise off: output at T = true value at the comm point <= t_k of the latest
    frame k with t_k + latency <= T; frame counters as predicted, for steps below and above
    the frame period."""
    run = tracker({**NOISE_OFF, "cam1_latency": latency1, "cam2_fps": fps2,
                   "cam2_latency": latency2})
    n = int(round(1.0 / h))
    ramp = lambda t: {"x": 0.01 + VX * t, "y": 0.02 + VY * t, "z": VZ * t}  # noqa: E731
    out = record(run, n, h, inputs=ramp)
    comm = np.arange(n + 1) * h  # communication points as the master computes them

    def held_value(k: int, fps: float, key: str) -> float:
        t_k = k / fps
        t_in = comm[comm <= t_k + 1e-9].max()  # latest communication point <= t_k
        return ramp(t_in)[key]

    for i in range(n):
        T = (i + 1) * h
        for cam, fps, lat, keys in (("cam1", 60.0, latency1, ("x", "y")),
                                    ("cam2", fps2, latency2, ("y", "z"))):
            k = frames_shown(T, fps, lat)
            assert out[f"{cam}_frame"][i] == k, f"{cam} frame at T={T}"
            assert out[f"{cam}_valid"][i] == (k >= 0)
            for key in keys:
                expected = held_value(k, fps, key) if k >= 0 else 0.0
                assert out[f"{cam}_{key}"][i] == pytest.approx(expected, abs=1e-9), \
                    f"{cam}_{key} at T={T}"


def test_outputs_change_only_at_visibility_times(tracker):
    """Fine steps (1/600 s): cam1 output changes exactly at k/60 + latency, one frame at a time."""
    h, latency = 1 / 600, 0.025
    run = tracker({**NOISE_OFF, "cam1_latency": latency})
    n = 600
    out = record(run, n, h, inputs=lambda t: {"x": VX * t + 0.01})
    T = (np.arange(n) + 1) * h
    changed = np.flatnonzero(np.diff(out["cam1_x"], prepend=0.0) != 0.0)
    change_times = T[changed]
    k = np.arange(len(change_times))
    assert len(k) == frames_shown(T[-1], 60.0, latency) + 1
    np.testing.assert_allclose(change_times, k / 60 + latency, atol=h / 2 + 1e-12)
    assert np.all(np.diff(out["cam1_frame"]) >= 0)
    assert set(np.diff(out["cam1_frame"])) <= {0, 1}


def test_noise_independent_of_communication_step(tracker):
    """Constant pose: the noise of frame k depends on seed and k only, not on the step size."""
    params = {"cam1_p_drop": 0.2, "cam2_p_outlier": 0.2, "seed": 5}
    fine, coarse = tracker(params), tracker(params)
    for run in (fine, coarse):
        run.set(**TRUE_POS, beta=0.3, gamma=-0.8)
    a = record(fine, 120, 1 / 120)
    b = record(coarse, 10, 0.1)
    for name in ALL_OUTPUTS:
        np.testing.assert_array_equal(a[name][11::12], b[name], err_msg=name)


def test_nonzero_start_time(tracker):
    run = tracker(NOISE_OFF, start_time=0.505)
    run.set(x=0.01)
    out = record(run, 4, 1 / 60, t0=0.505)
    # first frame k = 31 (at 0.5167 s), visible at 0.5333 s, i.e. after the second step
    np.testing.assert_array_equal(out["cam1_frame"], [-1, 31, 32, 33])


# -------------------------------------------------------------- 3. reproducibility
def _noisy_params(seed: int) -> dict[str, Any]:
    return {"seed": seed, "cam1_p_drop": 0.05, "cam2_p_drop": 0.05, "cam1_p_outlier": 0.05,
            "cam2_p_outlier": 0.05}


@pytest.mark.parametrize("seed", [0, 12345])
def test_same_seed_same_sequence(tracker, seed):
    a = record(tracker(_noisy_params(seed)), 200, 1 / 60)
    b = record(tracker(_noisy_params(seed)), 200, 1 / 60)
    for name in ALL_OUTPUTS:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.parametrize("seed,other", [(0, 1), (1, 2), (0, 2 ** 31 - 1)])
def test_different_seed_different_sequence(tracker, seed, other):
    a = record(tracker(_noisy_params(seed)), 100, 1 / 60)
    b = record(tracker(_noisy_params(other)), 100, 1 / 60)
    for name in ("cam1_x", "cam2_z", "axis_y"):
        assert np.count_nonzero(a[name] != b[name]) > 50, name


def test_cameras_have_independent_streams(tracker):
    """Changing camera 2's frame rate leaves camera 1's noise untouched."""
    a = record(tracker({"seed": 3}), 60, 1 / 60)
    b = record(tracker({"seed": 3, "cam2_fps": 30.0}), 60, 1 / 60)
    np.testing.assert_array_equal(a["cam1_x"], b["cam1_x"])
    assert not np.array_equal(a["cam2_z"], b["cam2_z"])


# ------------------------------------------------------------ 4. state save/restore
def test_get_set_fmu_state_reproduces_sequence(tracker):
    h = 1 / 90  # frames and steps not aligned, so pending frames are part of the state
    run = tracker({**_noisy_params(9), "cam1_latency": 0.04})
    run.set(**TRUE_POS, gamma=0.4)
    record(run, 50, h)
    t_save = 50 * h
    state = run.fmu.getFMUstate()
    first = record(run, 100, h, t0=t_save)
    run.fmu.setFMUstate(state)
    second = record(run, 100, h, t0=t_save)
    run.fmu.freeFMUstate(state)
    for name in ALL_OUTPUTS:
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)


def test_serialized_state_restores_in_other_instance(tracker):
    h = 1 / 60
    params = _noisy_params(21)
    src = tracker(params)
    src.set(**TRUE_POS, beta=-0.2)
    record(src, 40, h)
    state = src.fmu.getFMUstate()
    blob = src.fmu.serializeFMUstate(state)
    src.fmu.freeFMUstate(state)
    expected = record(src, 80, h, t0=40 * h)

    dst = tracker(_noisy_params(99))  # different seed: the restored state must override it
    restored = dst.fmu.deSerializeFMUstate(blob)
    dst.fmu.setFMUstate(restored)
    dst.fmu.freeFMUstate(restored)
    dst.set(**TRUE_POS, beta=-0.2)
    got = record(dst, 80, h, t0=40 * h)
    for name in ALL_OUTPUTS:
        np.testing.assert_array_equal(expected[name], got[name], err_msg=name)


# ---------------------------------------------- 5. drop/outlier rates, bad settings
def _within_binomial(count: int, n: int, p: float) -> bool:
    return abs(count - n * p) <= 4 * math.sqrt(n * p * (1 - p))


@pytest.mark.parametrize("cam,keys", [("cam1", ("x", "y")), ("cam2", ("y", "z"))])
def test_drop_and_outlier_rates(tracker, cam, keys):
    p_drop, p_out = 0.1, 0.05
    run = tracker({**NO_QUANT, f"{cam}_sigma": 1e-6, f"{cam}_outlier_sigma": 1e-2,
                   f"{cam}_p_drop": p_drop, f"{cam}_p_outlier": p_out, "seed": 4})
    run.set(**TRUE_POS)
    out = record(run, N_FRAMES, 1 / 60)  # latency one frame: step i shows frame i
    valid = out[f"{cam}_valid"].astype(bool)
    dropped = ~valid
    assert _within_binomial(int(dropped.sum()), N_FRAMES, p_drop)
    # a dropped frame holds the previous measurement and frame number
    idx = np.flatnonzero(dropped[1:]) + 1
    for key in keys + ("frame",):
        np.testing.assert_array_equal(out[f"{cam}_{key}"][idx], out[f"{cam}_{key}"][idx - 1])
    np.testing.assert_array_equal(out[f"{cam}_frame"][valid], np.flatnonzero(valid))
    dev = np.max([np.abs(out[f"{cam}_{k}"] - TRUE_POS[k]) for k in keys], axis=0)
    outlier = valid & (dev > 1e-4)  # 100 sigma of the ordinary noise
    assert _within_binomial(int(outlier.sum()), int(valid.sum()), p_out)
    np.testing.assert_array_equal(outlier, valid & out[f"{cam}_outlier"].astype(bool))
    assert np.array_equal(out["est_valid"], valid)  # the other camera never drops
    other = "cam2" if cam == "cam1" else "cam1"
    stale = dropped & (out[f"{cam}_frame"] >= 0)
    assert stale.any()
    np.testing.assert_array_equal(out["est_y"][stale], out[f"{other}_y"][stale])  # fresh one


def test_all_frames_dropped(tracker):
    out = record(tracker({"cam2_p_drop": 1.0}), 10, 1 / 60)
    assert not out["cam2_valid"].any() and not out["est_valid"].any()
    assert (out["cam2_frame"] == -1).all() and out["cam1_valid"].all()
    np.testing.assert_array_equal(out["est_y"], out["cam1_y"])  # camera 2 is left out
    np.testing.assert_array_equal(out["est_z"], 0.0)


@pytest.mark.parametrize("name,value", [
    ("cam1_fps", 0.0), ("cam2_fps", -60.0), ("cam1_latency", -0.01), ("cam2_sigma", -1e-4),
    ("cam1_fov", 0.0), ("cam2_resolution", 0.0), ("cam1_p_drop", 1.5),
    ("cam2_p_outlier", -0.1), ("cam1_outlier_sigma", -1.0), ("cam2_axis_sigma", math.nan),
    ("cam1_sigma", math.inf), ("seed", -1),
])
def test_bad_parameters_refused(unzip_dir, name, value):
    run = TrackerRun(unzip_dir, {name: value}, name="bad", initialize=False)
    try:
        # pythonfmu 0.7 can refuse at initialisation only by logging an error (an exception
        # there would be fmi2Fatal, after which freeInstance crashes the host) ...
        run.fmu.exitInitializationMode()
        log = "\n".join(run.messages)
        assert f"{name} = {value!r}" in log, log
        # ... and every step is then refused with the same reason
        with pytest.raises(FMICallException, match="fmi2DoStep"):
            run.step(0.0, 1 / 60)
        assert f"{name} = {value!r}" in run.messages[-1]
    finally:
        run.close()  # the host stays alive and frees the instance normally


@pytest.mark.parametrize("name,value", [("x", math.nan), ("z", -math.inf), ("beta", math.nan)])
def test_nonfinite_input_refused(tracker, name, value):
    run = tracker()
    run.step(0.0, 1 / 60)
    run.set(**{name: value})
    with pytest.raises(FMICallException):
        run.step(1 / 60, 1 / 60)
    assert any(f"{name} = {value!r} is not finite" in m for m in run.messages), run.messages
    with pytest.raises(FMICallException):  # refused from then on
        run.step(2 / 60, 1 / 60)


# ------------------------------------------------------------ 6. two instances
def test_two_instances_independent(tracker):
    inputs_a = lambda t: {"x": 0.01 + 1e-3 * t, "gamma": 0.2}  # noqa: E731
    inputs_b = lambda t: {"y": -0.01 - 2e-3 * t, "beta": 0.5}  # noqa: E731
    solo_a = record(tracker(_noisy_params(1)), 60, 1 / 60, inputs=inputs_a)
    solo_b = record(tracker(_noisy_params(2)), 60, 1 / 60, inputs=inputs_b)
    a, b = tracker(_noisy_params(1)), tracker(_noisy_params(2))
    rows_a, rows_b = [], []
    for i in range(60):
        t = i / 60
        a.set(**inputs_a(t))
        b.set(**inputs_b(t))
        a.step(t, 1 / 60)
        b.step(t, 1 / 60)
        rows_a.append(a.get())
        rows_b.append(b.get())
    for name in ALL_OUTPUTS:
        np.testing.assert_array_equal([r[name] for r in rows_a], solo_a[name], err_msg=name)
        np.testing.assert_array_equal([r[name] for r in rows_b], solo_b[name], err_msg=name)


def test_advance_says_when_the_outputs_may_have_changed():
    """StereoTracker.advance returns False only when no frame became visible (and the tangents
    did not turn on): the slave then keeps its published outputs, so they must be unchanged."""
    values = dict(camtracker.default_parameters(), cam1_p_drop=0.3, cam2_latency=0.05)
    tr = camtracker.StereoTracker.from_parameters(values, ("", "cam1_sigma"))
    h, seen = 1.0 / 250.0, set()
    before = (tr.outputs(), {k: v.tolist() for k, v in tr.output_tangents().items()})
    for k in range(300):
        dpos = np.full((2, 3), 1e-3 * k) if k > 150 else None
        changed = tr.advance(k * h, h, (1e-3 * k, 0.0, 2e-4 * k), (0.0, 0.01 * k, 0.0), dpos)
        after = (tr.outputs(), {n: v.tolist() for n, v in tr.output_tangents().items()})
        seen.add(changed)
        if not changed:
            assert after == before, k
        before = after
    assert seen == {True, False}
