"""Long file: the actuator's known answers and its FMU tests share one FMU harness.

Tests of the RpmActuator FMU and its physics package ``rpmactuator``.

Known answers: the rotation-axis map of Eq. 3 (field perpendicular to the wanted
axis, documented sense), closed-form step responses of the critically damped
follower with its trapezoidal profile, and central differences of whole FMU
runs for the published derivatives.
"""
from __future__ import annotations

import math
import re
from ctypes import byref
from pathlib import Path
from typing import Callable, Mapping

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)
from fmpy.logging import addLoggerProxy
from fmpy.validation import validate_fmu

from helixcosim.units.actuator.rpmactuator import (MU0, ActuatorInputs, ActuatorParameterError, ActuatorParams,
                         FollowerLimits, FollowerState, RpmActuatorModel, dipole_field,
                         field_axis_for_spin_axis, h_matrix, parabola_response, ramp_response,
                         spin_axis_for_field_axis)
from helixcosim.units.actuator.rpmactuator.follower import advance
from helixcosim.units.actuator.rpmactuator.profiles import position_profile
from helixcosim.units.actuator.rpmactuator.interface import INPUTS, OUTPUTS, PARAMETERS, STATE_OUTPUTS
from helixcosim.units.glue.tangents import SEED_NAMES, tangent_names

DEFAULTS = {name: start for name, _, _, start, _ in PARAMETERS}
GEAR = DEFAULTS["gear_ratio"]
MOTOR_WN = DEFAULTS["motor_wn"]
MAG_ACC = DEFAULTS["motor_acc_max"] / GEAR   # magnet-side acceleration limit [rad/s2]
MAG_SPEED = DEFAULTS["motor_speed_max"] / GEAR
ARM_WN, ARM_V, ARM_A = DEFAULTS["arm_wn"], DEFAULTS["arm_v_max"], DEFAULTS["arm_a_max"]
CONTRACT = [name for name, *_ in STATE_OUTPUTS]
#: the actuation parameters, each seeding the tangent direction of its index (units/TANGENTS.md):
#: the derivatives of the magnet outputs are tan{k}_magnet_*
ACTUATION = ("f", "p", "moment")
SEEDS = {f"tan{k}_param": q for k, q in enumerate(ACTUATION)}


def dname(output: str, q: str) -> str:
    """The output's derivative with respect to the actuation parameter q (its direction)."""
    return f"tan{ACTUATION.index(q)}_{output}"


# --------------------------------------------------------------------------- FMU harness
class Slave:
    """One FMU instance driven step by step through fmpy's low-level API."""

    def __init__(self, unzipdir: str, md, name: str = "act") -> None:
        self.md = md
        self.vars = {v.name: v for v in md.modelVariables}
        self.messages: list[tuple[int, str]] = []

        def logger(env, instance, status, category, message):
            self.messages.append((status, message.decode("utf-8", "replace")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        self._cb = cb  # keep the callbacks alive
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.time = 0.0
        self.k = 0

    def set(self, values: Mapping[str, float | int | bool]) -> None:
        for name, x in values.items():
            var = self.vars[name]
            if var.type == "Real":
                self.fmu.setReal([var.valueReference], [float(x)])
            elif var.type == "Integer":
                self.fmu.setInteger([var.valueReference], [int(x)])
            elif var.type == "String":
                self.fmu.setString([var.valueReference], [str(x)])
            else:
                self.fmu.setBoolean([var.valueReference], [bool(x)])

    def get(self, names: list[str]) -> np.ndarray:
        return np.array(self.fmu.getReal([self.vars[n].valueReference for n in names]))

    def init(self, params: Mapping[str, float | int | bool] | None = None,
             inputs: Mapping[str, float] | None = None) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        self.set(params or {})
        self.fmu.enterInitializationMode()
        self.set(inputs or {})
        self.fmu.exitInitializationMode()

    def run(self, n: int, h: float, names: list[str],
            inputs: Callable[[float], Mapping[str, float]] | None = None) -> np.ndarray:
        """``n`` steps of ``h``; returns outputs at the n+1 communication points, (n+1, len(names))."""
        rows = [self.get(names)]
        for _ in range(n):
            t = self.k * h
            if inputs is not None:
                self.set(inputs(t))
            self.fmu.doStep(t, h)
            self.k += 1
            rows.append(self.get(names))
        return np.array(rows)

    def close(self) -> None:
        try:
            self.fmu.terminate()
        except FMICallException:
            pass
        self.fmu.freeInstance()


@pytest.fixture(scope="module")
def fmu_file(fmu_path) -> Path:
    return fmu_path("RpmActuator")


@pytest.fixture(scope="module")
def unzipped(fmu_file):
    return extract(str(fmu_file)), read_model_description(str(fmu_file))


@pytest.fixture
def slave(unzipped):
    made: list[Slave] = []

    def make(name: str = "act") -> Slave:
        s = Slave(*unzipped, name=name)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def run_fmu(make, params, n, h, names, inputs=None, init_inputs=None) -> np.ndarray:
    s = make()
    s.init(params, init_inputs)
    return s.run(n, h, names, inputs)


# =========================================================================== 1. Eq. 3
def _revolution(spin_axis: np.ndarray, r: np.ndarray, n: int = 721):
    """Field at r over one turn of a dipole spinning about spin_axis (and dB/dphi)."""
    a = spin_axis / np.linalg.norm(spin_axis)
    u = np.cross(a, [0.3, -0.7, 0.2])
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    phi = np.linspace(0.0, 2.0 * np.pi, n)
    moment = 18.89 * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
    dmoment = 18.89 * (-np.sin(phi)[:, None] * u + np.cos(phi)[:, None] * v)  # = a x M
    rr = np.broadcast_to(r, moment.shape)
    return dipole_field(moment, rr), dipole_field(dmoment, rr)


FIELD_CASES = {
    # name: (vector magnet -> target [m], wanted field axis)
    "radial_x_below": (np.array([0.0, 0.0, -0.075]), np.array([1.0, 0.0, 0.0])),
    "radial_y_side": (np.array([0.08, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])),
    "axial": (np.array([0.0, 0.06, 0.0]), np.array([0.0, 1.0, 0.0])),
    "oblique": (np.array([0.03, -0.05, -0.06]), np.array([1.0, 0.4, -0.2])),
    "oblique_2": (np.array([-0.07, 0.02, 0.04]), np.array([0.1, -1.0, 0.5])),
    "steep": (np.array([0.01, 0.0, -0.085]), np.array([0.2, 0.1, 1.0])),
}


@pytest.mark.parametrize("case", FIELD_CASES, ids=list(FIELD_CASES))
def test_field_rotates_about_wanted_axis(case):
    r, w = FIELD_CASES[case]
    w_hat = w / np.linalg.norm(w)
    spin = spin_axis_for_field_axis(r, w)
    np.testing.assert_allclose(spin, h_matrix(r) @ w_hat / np.linalg.norm(h_matrix(r) @ w_hat))
    np.testing.assert_allclose(field_axis_for_spin_axis(r, spin), w_hat, atol=1e-14)
    B, dB = _revolution(spin, r)
    Bn = np.linalg.norm(B, axis=1)
    assert np.max(np.abs(B @ w_hat) / Bn) < 1e-9
    # documented sense: the field turns positively (right hand) about +w_hat ...
    assert np.all(np.cross(B, dB) @ w_hat > 0.0)
    # ... by exactly one turn per magnet turn
    e1 = B[0] / Bn[0]
    e2 = np.cross(w_hat, e1)
    angle = np.unwrap(np.arctan2(B @ e2, B @ e1))
    assert angle[-1] - angle[0] == pytest.approx(2.0 * np.pi, rel=1e-9)


def test_radial_field_turns_opposite_to_magnet():
    r = np.array([0.0, 0.0, -0.075])          # robot below the magnet
    w = np.array([1.0, 0.0, 0.0])             # wanted field axis along the swim direction
    spin = spin_axis_for_field_axis(r, w)
    np.testing.assert_allclose(spin, -w, atol=1e-15)  # magnet spins about -x
    B, dB = _revolution(spin, r)
    assert np.all(np.cross(B, dB) @ spin < 0.0)       # field turns the other way
    b1 = MU0 * 18.89 / (4 * np.pi * 0.075**3)
    Bn = np.linalg.norm(B, axis=1)
    # extremes over the 0.5-degree grid (the grid need not hit them exactly)
    assert Bn.min() >= b1 * (1 - 1e-12) and Bn.max() <= 2 * b1 * (1 + 1e-12)
    assert Bn.min() == pytest.approx(b1, rel=1e-4) and Bn.max() == pytest.approx(2 * b1, rel=1e-4)
    assert b1 == pytest.approx(4.48e-3, rel=1e-3)
    # non-uniform rate between 0.5x and 2x the magnet's
    rate = np.linalg.norm(np.cross(B, dB), axis=1) / Bn**2
    assert rate.min() == pytest.approx(0.5, rel=1e-4) and rate.max() == pytest.approx(2.0, rel=1e-4)


def test_axial_field_uniform_and_corotating():
    r = np.array([0.0, 0.0, -0.07])
    w = np.array([0.0, 0.0, -1.0])
    spin = spin_axis_for_field_axis(r, w)
    np.testing.assert_allclose(spin, w, atol=1e-15)
    B, dB = _revolution(spin, r)
    np.testing.assert_allclose(np.linalg.norm(B, axis=1), MU0 * 18.89 / (4 * np.pi * 0.07**3),
                               rtol=1e-12)


@pytest.mark.parametrize("spin_sign", [1, -1])
def test_fmu_mode2_field_sense_at_robot(slave, spin_sign):
    """Ideal radial control: the magnet spins about -spin_sign*x, the field at the robot turns
    about +spin_sign*x (README)."""
    names = ["magnet_x", "magnet_y", "magnet_z", "magnet_mx", "magnet_my", "magnet_mz",
             "magnet_wx", "magnet_wy", "magnet_wz"]
    out = run_fmu(slave, {"mode": 2, "spin_sign": spin_sign}, 34, 0.01, names)
    offset, moment, w = out[:, 0:3], out[:, 3:6], out[:, 6:9]
    np.testing.assert_allclose(offset, np.tile([0, 0, 0.075], (35, 1)), atol=0)
    np.testing.assert_allclose(w, np.tile([-spin_sign * 6 * np.pi, 0, 0], (35, 1)), rtol=1e-12)
    B = dipole_field(moment, -offset)          # robot = magnet - offset
    dB = dipole_field(np.cross(w, moment), -offset)
    field_axis = np.array([spin_sign, 0.0, 0.0])
    assert np.max(np.abs(B @ field_axis) / np.linalg.norm(B, axis=1)) < 1e-9
    assert np.all(np.cross(B, dB) @ field_axis > 0.0)


def test_model_axis_from_field_follows_eq3():
    """Mode 0 with axis_from_field: the spin axis converges to H w_h / |H w_h| with the lag."""
    params = ActuatorParams.from_mapping(mode=0, axis_from_field=True, axis_tau=0.05)
    model = RpmActuatorModel(params)
    robot, w_h = np.array([0.02, -0.01, 0.0]), np.array([1.0, 1.0, 0.0])
    inputs = ActuatorInputs.from_mapping(robot_x=robot[0], robot_y=robot[1], robot_z=robot[2],
                                         field_axis_x=w_h[0], field_axis_y=w_h[1], field_axis_z=0.0)
    state = model.initial_state()
    target = spin_axis_for_field_axis(robot - np.array([0.0, 0.0, 0.075]), w_h)
    theta0 = math.acos(float(state.axis @ target))
    state, _ = model.step(state, inputs, 0.05)
    assert math.acos(min(1.0, float(state.axis @ target))) == pytest.approx(theta0 * math.exp(-1.0),
                                                                            rel=1e-9)
    for _ in range(40):
        state, _ = model.step(state, inputs, 0.05)
    np.testing.assert_allclose(state.axis, target, atol=1e-9)
    assert abs(float(state.ref @ state.axis)) < 1e-14


# =========================================================================== 2. dynamics
def _rate_step_response(t, t0, w0, w1, acc, wn):
    """Documented response: reference ramps at acc from w0 to w1 from t0, follower wn^2/(s+wn)^2."""
    ts = abs(w1 - w0) / acc
    sgn = math.copysign(1.0, w1 - w0)
    return w0 + sgn * acc * (ramp_response(t - t0, wn) - ramp_response(t - t0 - ts, wn))


@pytest.mark.parametrize("f0,f1", [(3.0, 5.0), (3.0, 0.5), (2.0, -2.0)])
def test_motor_frequency_step_matches_closed_form(slave, f0, f1):
    h, n, k0 = 0.002, 250, 50
    names = ["motor_rate", "magnet_rate", "motor_acc", "magnet_phase"]
    out = run_fmu(slave, {"f": f0, "use_f_cmd": True}, n, h, names,
                  inputs=lambda t: {"f_cmd": f0 if t < k0 * h - 1e-12 else f1})
    t = np.arange(n + 1) * h
    expected = _rate_step_response(t, k0 * h, 2 * np.pi * f0, 2 * np.pi * f1, MAG_ACC, MOTOR_WN)
    np.testing.assert_allclose(out[:, 1], expected, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(out[:, 0], GEAR * out[:, 1], rtol=1e-14)
    assert np.max(np.abs(out[:, 2])) <= DEFAULTS["motor_acc_max"] * (1 + 1e-12)
    assert np.max(np.abs(out[:, 2])) > 0.9 * DEFAULTS["motor_acc_max"]  # the limit was active
    # steady state: the phase lags the reference by 2 w / wn, the rate is exact
    assert out[-1, 1] == pytest.approx(2 * np.pi * f1, rel=1e-12)


def test_motor_speed_limit_and_spin_up(slave):
    """Spin-up from rest to a command above the limit: clipped, warned, never exceeded."""
    h, n = 0.005, 200
    s = slave()
    s.init({"start_at_rest": True, "use_f_cmd": True, "f": 0.0}, {"f_cmd": 40.0})
    out = s.run(n, h, ["motor_rate", "motor_acc"], inputs=lambda t: {"f_cmd": 40.0})
    limit = DEFAULTS["motor_speed_max"]
    assert np.max(out[:, 0]) <= limit * (1 + 1e-12)
    assert out[-1, 0] == pytest.approx(limit, rel=1e-9)
    assert np.max(np.abs(out[:, 1])) <= DEFAULTS["motor_acc_max"] * (1 + 1e-12)
    t = np.arange(n + 1) * h
    expected = GEAR * _rate_step_response(t, 0.0, 0.0, MAG_SPEED, MAG_ACC, MOTOR_WN)
    np.testing.assert_allclose(out[:, 0], expected, rtol=1e-10, atol=1e-9)
    warnings = [m for st, m in s.messages if st == 1 and "f_cmd" in m]
    assert len(warnings) == 1 and "40.0" in warnings[0]


def _trapezoid_position(t, x0, dist, v_max, a_max, wn):
    """Documented response to a position step: time-optimal trapezoid, then wn^2/(s+wn)^2."""
    sgn, d = math.copysign(1.0, dist), abs(dist)
    if d >= v_max**2 / a_max:
        t1, tc = v_max / a_max, (d - v_max**2 / a_max) / v_max
    else:
        t1, tc = math.sqrt(d / a_max), 0.0
    q = lambda s: parabola_response(s, wn)  # noqa: E731
    return x0 + sgn * a_max * (q(t) - q(t - t1) - q(t - t1 - tc) + q(t - 2 * t1 - tc))


@pytest.mark.parametrize("target", [0.09, 0.075 - 0.2, 0.45])  # short, medium, long (coasts)
def test_manipulator_position_step_matches_closed_form(slave, target):
    h, n = 0.01, 300
    names = ["magnet_z", "magnet_vz", "magnet_az", "magnet_x", "magnet_y"]
    cmd = {"pos_cmd_x": 0.0, "pos_cmd_y": 0.0, "pos_cmd_z": target}
    out = run_fmu(slave, {"mode": 0, "cmd_kind": 1}, n, h, names, inputs=lambda t: cmd,
                  init_inputs=cmd)
    t = np.arange(n + 1) * h
    expected = _trapezoid_position(t, 0.075, target - 0.075, ARM_V, ARM_A, ARM_WN)
    np.testing.assert_allclose(out[:, 0], expected, rtol=0, atol=1e-12)
    assert np.max(np.abs(out[:, 1])) <= ARM_V * (1 + 1e-12)
    assert np.max(np.abs(out[:, 2])) <= ARM_A * (1 + 1e-12)
    assert out[-1, 0] == pytest.approx(target, abs=1e-6)
    np.testing.assert_array_equal(out[:, 3:5], 0.0)


def test_manipulator_velocity_step_and_travel_lag(slave):
    """Mode 1 from rest: velocity ramps at a_max then wn^2/(s+wn)^2; steady lag 2 v / wn."""
    h, n, v = 0.01, 300, 2.71e-3
    out = run_fmu(slave, {"mode": 1, "start_at_rest": True, "travel_speed": v}, n, h,
                  ["magnet_x", "magnet_vx", "magnet_ax", "magnet_z"])
    t = np.arange(n + 1) * h
    np.testing.assert_allclose(out[:, 1], _rate_step_response(t, 0.0, 0.0, v, ARM_A, ARM_WN),
                               rtol=0, atol=1e-15)
    assert np.max(out[:, 1]) <= v * (1 + 1e-12) and np.max(np.abs(out[:, 2])) <= ARM_A
    ramp_time = v / ARM_A
    ref_end = v * (t[-1] - ramp_time / 2)          # reference position at the end
    assert ref_end - out[-1, 0] == pytest.approx(2 * v / ARM_WN, rel=1e-9)
    np.testing.assert_allclose(out[:, 3], 0.075, rtol=1e-15)


@pytest.mark.parametrize("params,inputs,needle", [
    ({"mode": 0, "cmd_kind": 1}, {"pos_cmd_x": 0.7}, "pos_cmd_x = 0.7"),
    ({"mode": 0, "cmd_kind": 1, "ws_zmax": 0.1}, {"pos_cmd_z": 0.1000001}, "pos_cmd_z = 0.1000001"),
    ({"mode": 0, "cmd_kind": 0, "ws_ymax": 0.02}, {"vel_cmd_y": 0.05}, "ws_ymax"),
    ({"mode": 1, "ws_xmax": 0.004}, {}, "ws_xmax"),
    ({"mode": 2}, {"robot_z": 0.45}, "ws_zmax"),
])
def test_workspace_bounds_refused(slave, params, inputs, needle):
    s = slave()
    s.init(params)
    with pytest.raises(FMICallException) as exc:
        s.run(300, 0.01, ["magnet_x"], inputs=lambda t: inputs)
    assert exc.value.status == 2  # fmi2Discard
    errors = [m for st, m in s.messages if st == 3]
    assert any(needle in m and "workspace" in m for m in errors), errors


def test_workspace_inside_travel_stays_inside(slave):
    """A velocity command that stops in time keeps the magnet inside (reference and follower)."""
    s = slave()
    s.init({"mode": 0, "ws_xmax": 0.03})
    out = s.run(150, 0.01, ["magnet_x", "magnet_vx"],
                inputs=lambda t: {"vel_cmd_x": 0.1 if t < 0.2 else 0.0})
    assert np.max(out[:, 0]) <= 0.03 and out[-1, 1] == pytest.approx(0.0, abs=1e-6)


def test_position_profile_reversal_is_time_optimal():
    """Moving away from the target: brake, reverse, coast at -v_max, brake onto the target."""
    lim = FollowerLimits(ARM_WN, 0.25, 1.0)
    segs = position_profile(0.0, 0.2, -0.1, lim)
    np.testing.assert_allclose([sg.duration for sg in segs[:-1]], [0.45, 0.23, 0.25], rtol=1e-12)
    np.testing.assert_allclose([sg.accel for sg in segs[:-1]], [-1.0, 0.0, 1.0])
    state = FollowerState(0.0, 0.2, 0.0, 0.0, *(np.zeros(3) for _ in range(4)))
    lo = hi = 0.0
    for k in range(93):  # re-planned every 10 ms: the same trajectory (Bellman)
        state, rmin, rmax = advance(state, position_profile(state.r, state.v, -0.1, lim), 0.01,
                                    lim.wn)
        lo, hi = min(lo, rmin), max(hi, rmax)
        assert abs(state.v) <= 0.25 * (1 + 1e-12)
    assert state.r == pytest.approx(-0.1, abs=1e-12) and state.v == pytest.approx(0.0, abs=1e-12)
    assert hi == pytest.approx(0.02, rel=1e-9) and lo == pytest.approx(-0.1, abs=1e-12)


def test_spin_vector_consistent_with_moment_during_reorientation():
    """dM/dt = w x M while the spin axis turns (mode 0): w includes the reorientation."""
    params = ActuatorParams.from_mapping(mode=0, axis_tau=0.05, f=2.0)
    model = RpmActuatorModel(params)
    cmd = {"axis_cmd_x": 0.0, "axis_cmd_y": 1.0, "axis_cmd_z": 1.0}
    res = model.simulate(0.2, 1e-4, lambda t: cmd)
    m, w, axis = (np.stack([res[f"{tag}{c}"] for c in "xyz"], axis=1)
                  for tag in ("magnet_m", "magnet_w", "spin_axis_"))
    dm = (m[2:] - m[:-2]) / 2e-4
    expected = np.cross(w[1:-1], m[1:-1])
    size = np.max(np.linalg.norm(expected, axis=1))
    assert np.max(np.linalg.norm(dm - expected, axis=1)) < 1e-5 * size
    # w is not the spin alone while the axis turns (theta/tau = (pi/2)/0.05 rad/s at first)
    assert np.linalg.norm(w[1] - 4 * np.pi * axis[1]) > 1.0


# =========================================================================== 3. derivatives
FD_FLOORS = {"f": 1.0, "p": 0.01, "moment": 1.0}
FD_CASES = {
    "mode2_steady": ({"mode": 2, "f": 3.0}, None, 150, 0.01),
    "mode1_from_rest": ({"mode": 1, "start_at_rest": True, "f": 2.0, "p": 0.082,
                         "offset_y": 0.6, "offset_z": 0.8}, None, 100, 0.01),
    "mode0_fcmd_axis": ({"mode": 0, "use_f_cmd": True, "f": 3.0, "axis_tau": 0.05},
                        lambda t: {"f_cmd": 2.5 if t < 0.3 else 5.5, "vel_cmd_x": 0.02,
                                   "axis_cmd_y": 0.0 if t < 0.2 else 0.7}, 100, 0.01),
    "mode3_axial_rest": ({"mode": 3, "offset_x": -1.0, "offset_z": 0.0, "start_at_rest": True,
                          "spin_sign": -1, "f": 4.0}, None, 100, 0.01),
}


def _delta(q0: float, floor: float) -> float:
    d = (q0 + 1e-6 * max(abs(q0), floor)) - q0   # exactly representable, never zero
    assert d > 0.0
    return d


@pytest.mark.parametrize("case", FD_CASES, ids=list(FD_CASES))
def test_derivatives_match_central_differences(slave, case):
    params, inputs, n, h = FD_CASES[case]
    deriv_names = [dname(o, q) for q in ACTUATION for o in CONTRACT]
    base = run_fmu(slave, {**params, **SEEDS}, n, h, deriv_names, inputs)
    for iq, q in enumerate(ACTUATION):
        q0 = float(params.get(q, DEFAULTS[q]))
        d = _delta(q0, FD_FLOORS[q])
        plus = run_fmu(slave, {**params, q: q0 + d}, n, h, CONTRACT, inputs)
        minus = run_fmu(slave, {**params, q: q0 - d}, n, h, CONTRACT, inputs)
        numeric = (plus - minus) / (2 * d)
        analytic = base[:, iq * 12:(iq + 1) * 12]
        for j in range(0, 12, 3):  # per vector output (position, velocity, moment, spin)
            ana, num = analytic[:, j:j + 3], numeric[:, j:j + 3]
            size = np.linalg.norm(ana, axis=1)     # |d vector / dq| at each time
            err = np.linalg.norm(num - ana, axis=1)
            scale = np.max(size)
            # "tiny": below 0.1 % of the run's peak, where the difference quotient's rounding
            # noise (~1e-10 here) dominates; there the absolute error is bounded instead
            big = size > 1e-3 * scale
            assert np.all(err[big] <= 1e-6 * size[big]), (q, CONTRACT[j], np.max(err[big] / size[big]))
            assert np.all(err[~big] <= 1e-9 * max(scale, 1e-3)), (q, CONTRACT[j], err[~big].max())
    # the derivatives are not trivially zero where physics says they are not
    assert np.max(np.abs(base[:, deriv_names.index(dname("magnet_mx", "f")):][:, :3])) > 1.0


def test_derivative_values_known(slave):
    """Mode 2 steady: phase = 2 pi f t, dphase/df = 2 pi t, M = |M| (cos phase z + sin phase y)
    (phase 0 along the offset z, spin axis -x)."""
    n, h = 50, 0.01
    names = ["magnet_my", "magnet_mz", dname("magnet_my", "f"), dname("magnet_mz", "f"),
             dname("magnet_z", "p"), dname("magnet_mz", "moment"), dname("magnet_wx", "f")]
    out = run_fmu(slave, {"mode": 2, **SEEDS}, n, h, names)
    t = np.arange(n + 1) * h
    phase = 6 * np.pi * t
    dphase = 2 * np.pi * t
    np.testing.assert_allclose(out[:, 0], 18.89 * np.sin(phase), atol=1e-9)
    np.testing.assert_allclose(out[:, 1], 18.89 * np.cos(phase), atol=1e-9)
    np.testing.assert_allclose(out[:, 2], 18.89 * np.cos(phase) * dphase, atol=1e-9)
    np.testing.assert_allclose(out[:, 3], -18.89 * np.sin(phase) * dphase, atol=1e-9)
    np.testing.assert_allclose(out[:, 4], 1.0, rtol=0)
    np.testing.assert_allclose(out[:, 5], np.cos(phase), atol=1e-12)
    np.testing.assert_allclose(out[:, 6], -2 * np.pi, rtol=1e-12)  # w = -2 pi f x


@pytest.mark.parametrize("params", [
    {"mode": 2},
    {"mode": 1, "start_at_rest": True},
    {"mode": 0, "cmd_kind": 1, "use_f_cmd": True},
], ids=["mode2", "mode1_rest", "mode0_position"])
def test_results_do_not_depend_on_step(slave, params):
    names = CONTRACT + [dname("magnet_my", "f"), dname("magnet_wx", "f")]
    params = {**params, **SEEDS}
    cmd = lambda t: {"pos_cmd_x": 0.05, "pos_cmd_z": 0.1, "f_cmd": 4.0}  # noqa: E731
    coarse = run_fmu(slave, params, 20, 0.05, names, cmd)
    fine = run_fmu(slave, params, 200, 0.005, names, cmd)[::10]
    scale = np.maximum(np.max(np.abs(fine), axis=0), 1e-9)
    assert np.max(np.abs(coarse - fine) / scale) < 1e-10


# =========================================================================== 4. FMI
def test_validate_clean(fmu_file):
    assert validate_fmu(str(fmu_file)) == []


def test_interface_contract(unzipped):
    _, md = unzipped
    vars_ = {v.name: v for v in md.modelVariables}
    units = {"": "m", "v": "m/s", "m": "A.m2", "w": "rad/s"}
    for tag, unit in units.items():
        for c in "xyz":
            v = vars_[f"magnet_{tag}{c}"]
            assert (v.causality, v.unit) == ("output", unit)
    # issue 17: the tangents are the only derivative outputs (no dmagnet_*_d<q>)
    assert not [n for n in vars_ if n.startswith("dmagnet_")]
    tangent_outputs = tangent_names(name for name, *_ in STATE_OUTPUTS)
    tangent_inputs = tangent_names(name for name, *_ in INPUTS)
    assert [v.name for v in md.modelVariables if v.causality == "output"] == [
        name for name, *_ in OUTPUTS] + list(tangent_outputs)
    assert all(not u.dependencies for u in md.outputs)  # no direct feedthrough
    assert [v.name for v in md.modelVariables if v.causality == "input"] == [
        name for name, *_ in INPUTS] + list(tangent_inputs)
    # the tangent variables (units/TANGENTS.md): a String seed per direction, no unit on the rest
    assert [n for n in vars_ if n.endswith("_param")] == ["tan0_param", "tan1_param", "tan2_param",
                                                           "tan3_param"] == list(SEED_NAMES)
    for name in SEED_NAMES:
        v = vars_[name]
        assert (v.causality, v.variability, v.type, v.start) == ("parameter", "fixed", "String", "")
    for name in tangent_inputs + tangent_outputs:
        v = vars_[name]
        assert (v.type, v.unit) == ("Real", None) and "per unit of the parameter named by" in (
            v.description)
    assert [v.name for v in md.modelVariables][:len(PARAMETERS) + len(INPUTS) + len(OUTPUTS)] == [
        name for name, *_ in PARAMETERS + INPUTS + OUTPUTS]  # value references kept: tangents last
    assert md.coSimulation.canGetAndSetFMUstate


def test_state_save_restore_bit_identical(slave):
    names = [name for name, *_ in OUTPUTS]
    s = slave()
    s.init({"mode": 0, "use_f_cmd": True, "start_at_rest": True})
    cmd = lambda t: {"f_cmd": 2.0 + t, "vel_cmd_y": 0.01 * math.sin(t), "axis_cmd_z": t}  # noqa
    s.run(37, 0.01, names, cmd)
    k = s.k
    state = s.fmu.getFMUstate()
    blob = s.fmu.serializeFMUstate(state)
    first = s.run(40, 0.01, names, cmd)
    s.fmu.setFMUstate(state)
    s.k = k
    second = s.run(40, 0.01, names, cmd)
    np.testing.assert_array_equal(first, second)
    state2 = s.fmu.deSerializeFMUstate(blob)
    s.fmu.setFMUstate(state2)
    s.k = k
    third = s.run(40, 0.01, names, cmd)
    np.testing.assert_array_equal(first, third)
    s.fmu.freeFMUstate(state)
    s.fmu.freeFMUstate(state2)


BAD_PARAMETERS = [
    ({"moment": 0.0}, "moment = 0.0"),
    ({"moment": -18.89}, "moment = -18.89"),
    ({"moment": math.nan}, "moment = nan"),
    ({"p": 0.0}, "p = 0.0"),
    ({"p": -0.075}, "p = -0.075"),
    ({"motor_wn": -10.0}, "motor_wn = -10.0"),
    ({"arm_wn": 0.0}, "arm_wn = 0.0"),
    ({"gear_ratio": 0.0}, "gear_ratio = 0.0"),
    ({"f": 25.0}, "f = 25.0"),
    ({"f": -30.0}, "f = -30.0"),
    ({"mode": 1, "travel_speed": 0.5}, "travel_speed = 0.5"),
    ({"mode": 7}, "mode = 7"),
    ({"preset": 3}, "preset = 3"),
    ({"spin_sign": 0}, "spin_sign = 0"),
    ({"cmd_kind": 2}, "cmd_kind = 2"),
    ({"offset_z": 0.0}, "offset_x/y/z = [0.0, 0.0, 0.0]"),
    ({"mode": 2, "offset_x": 1.0}, "offset_x/y/z = [1.0, 0.0, 1.0]"),
    ({"ws_xmin": 0.5}, "ws_xmin = 0.5"),
    ({"mode": 0, "magnet0_z": 0.8}, "z = 0.8"),
    ({"axis_tau": math.inf}, "axis_tau = inf"),
]


@pytest.mark.parametrize("params,needle", BAD_PARAMETERS,
                         ids=[next(iter(p)) + str(i) for i, (p, _) in enumerate(BAD_PARAMETERS)])
def test_bad_parameters_refused(slave, params, needle):
    s = slave()
    s.init(params)  # the glue refuses by a logged fmi2Error (pythonfmu's fmi2Fatal kills hosts)
    refusal = [m for st, m in s.messages if st == 3]
    assert any(needle in m for m in refusal), s.messages
    with pytest.raises(FMICallException) as exc:  # and every step is refused
        s.fmu.doStep(0.0, 0.01)
    assert exc.value.status == 2  # fmi2Discard
    assert any(needle in m for _, m in s.messages[len(refusal):])
    # the physics package refuses the same with a ValueError subclass
    with pytest.raises(ActuatorParameterError, match=re.escape(needle)):
        RpmActuatorModel(ActuatorParams.from_mapping(**params))


@pytest.mark.parametrize("name,value", [("f_cmd", math.nan), ("pos_cmd_y", math.inf),
                                        ("axis_cmd_z", -math.inf), ("robot_x", math.nan)])
def test_non_finite_input_refused(slave, name, value):
    s = slave()
    s.init({"use_f_cmd": True, "mode": 0})
    s.run(3, 0.01, ["magnet_x"])
    s.set({name: value})
    with pytest.raises(FMICallException) as exc:
        s.fmu.doStep(0.03, 0.01)
    assert exc.value.status == 2
    assert any(f"{name} = {value!r}" in m for st, m in s.messages if st == 3)


def test_zero_axis_command_refused(slave):
    s = slave()
    s.init({"mode": 0})
    s.set({"axis_cmd_x": 0.0})
    with pytest.raises(FMICallException):
        s.fmu.doStep(0.0, 0.01)
    assert any("axis_cmd_x/y/z" in m for st, m in s.messages if st == 3)


def test_preset_overrides_and_is_logged(slave):
    s = slave()
    s.init({"preset": 2, "mode": 1})
    out = s.run(100, 0.01, ["magnet_z", "magnet_wx", "b_ref", "magnet_vx"])
    assert out[0, 0] == pytest.approx(0.082) and out[-1, 1] == pytest.approx(-4 * np.pi)
    assert out[-1, 3] == pytest.approx(2.5e-3, rel=1e-12)
    assert out[0, 2] == pytest.approx(MU0 * 18.89 / (4 * np.pi * 0.082**3))
    assert any("preset 2" in m for _, m in s.messages)


# =========================================================================== 5. instances
def test_two_instances_independent(slave):
    names = CONTRACT + [dname("magnet_mz", "f")]
    pa = {"mode": 2, "f": 2.0, "p": 0.08, **SEEDS}
    pb = {"mode": 1, "f": 5.0, "start_at_rest": True, "moment": 10.0, **SEEDS}
    solo_a = run_fmu(slave, pa, 60, 0.01, names)
    solo_b = run_fmu(slave, pb, 60, 0.01, names)
    a, b = slave("a"), slave("b")
    a.init(pa)
    b.init(pb)
    rows_a, rows_b = [a.get(names)], [b.get(names)]
    for _ in range(60):
        rows_a.append(a.run(1, 0.01, names)[-1])
        rows_b.append(b.run(1, 0.01, names)[-1])
    np.testing.assert_array_equal(np.array(rows_a), solo_a)
    np.testing.assert_array_equal(np.array(rows_b), solo_b)
