"""Tests of orchestrator.control / orchestrator.closedloop (issue 6)."""
import json

import control as ct
import numpy as np
import pytest

from orchestrator.control import (ControllerError, ControllerUnit, PidUnit, linearise, pid_controller,
                                  _spin_axis, steady_state)
from orchestrator.scenario import _raw_builtin, parse_scenario
from orchestrator.master import run_scenario


PID_INPUTS = ("e_y", "e_z", "beta", "gamma_err")  # the cascaded PID also reads the heading


def _unit(sys, inputs=("e_y", "e_z"), outputs=("yaw", "pitch"), **start):
    u = ControllerUnit("controller", sys, inputs, outputs)
    u.initialize(start, 0.0, 1.0)
    return u


def test_wrong_number_of_inputs_is_refused():
    sys = ct.ss(-1.0, [[1.0, 1.0, 1.0]], [[1.0], [1.0]], np.zeros((2, 3)), name="three_in")
    with pytest.raises(ControllerError, match=r"'three_in' has 3 inputs, expected 2 \(e_y, e_z\)"):
        _unit(sys)


def test_wrong_number_of_outputs_is_refused():
    sys = ct.ss(-1.0, [[1.0, 1.0]], [[1.0]], np.zeros((1, 2)), name="one_out")
    with pytest.raises(ControllerError, match=r"'one_out' has 1 outputs, expected 2 \(yaw, pitch\)"):
        _unit(sys)


def test_discrete_dt_mismatch_is_refused():
    sys = ct.ss(0.5 * np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2)), dt=0.1, name="slow")
    with pytest.raises(ControllerError, match="dt = 0.1 s"):
        _unit(sys)


def test_nonlinear_discrete_system_steps():
    sys = ct.NonlinearIOSystem(lambda t, x, u, p: x + u[:1], lambda t, x, u, p: np.array([-x[0], u[1]]),
                               inputs=2, outputs=2, states=1, dt=1 / 60, name="nl")
    u = _unit(sys)
    u.set(["est_valid", "est_y", "est_z"], [True, 0.001, 0.002])
    u.do_step(0.0, 1 / 60)
    u.do_step(1 / 60, 1 / 60)
    assert u.get(["u_yaw"])[0] == pytest.approx(-0.001)
    assert u.get(["u_pitch"])[0] == pytest.approx(0.002)


def test_saturation_clips_and_counts():
    u = _unit(pid_controller(), inputs=PID_INPUTS, max_angle=0.3, arm_v_max=0.01)
    u.set(["est_valid", "est_y", "est_z", "est_x", "magnet_x"], [True, 0.05, -0.05, 1.0, 0.0])
    for k in range(30):
        u.do_step(k / 60, 1 / 60)
        yaw, pitch, vx, vy, vz = u.get(["u_yaw", "u_pitch", "vel_cmd_x", "vel_cmd_y", "vel_cmd_z"])
        assert abs(yaw) <= 0.3 + 1e-15 and abs(pitch) <= 0.3 + 1e-15
        assert max(abs(vx), abs(vy), abs(vz)) <= 0.01 + 1e-15
    sat_a, sat_v = u.get(["sat_angle", "sat_vel"])
    assert sat_a == 60 and sat_v >= 30


def test_step_must_match_dt():
    u = _unit(pid_controller(), inputs=PID_INPUTS)
    with pytest.raises(ControllerError, match="every"):
        u.do_step(0.0, 0.01)


def _short(name, stop, **ctrl):
    d = _raw_builtin(name)
    d["experiment"]["stop"] = stop
    d["components"]["controller"]["parameters"].update(ctrl)
    return d


def test_latency_is_honoured():
    d = _short("line", 0.5)
    d["components"]["tracker"]["parameters"].update(cam1_latency=0.1, cam2_latency=0.1)
    d["outputs"] = {"variables": ["controller.active", "controller.u_yaw"]}
    r = run_scenario(parse_scenario(d), inprocess=True)
    assert r.complete, r.error
    t, act, yaw = r.columns["time"], r.columns["controller.active"], r.columns["controller.u_yaw"]
    first = t[np.argmax(act > 0)]
    assert first >= 0.1 - 1e-9
    assert np.all(yaw[t < 0.1 - 1e-9] == 0.0)


def test_linearisation_matches_finite_differences():
    """Plant-level: rotate the magnet's spin axis (Eq. 3 for a field-axis yaw/pitch of 0.02 rad)
    and compare the period-averaged change after 1 s with the linear model's prediction."""
    from helixplant import PlantIntegrator, radial_magnet
    from helixplant.simulate import rotation_matrix_axis_angle
    from orchestrator.control import _plant_model
    G = linearise(include_actuator=False)
    x0, t0 = steady_state()
    model = _plant_model(5.0)
    mag0 = radial_magnet(2.0, 0.082, 18.89, sense=-1.0, offset_mode=True)
    h, n, navg = 0.005, 200, 100  # 1 s, averaged over the last period (0.5 s)
    a0 = _spin_axis(0, 0, 0.082)
    for j, (yaw, pitch) in enumerate(((0.02, 0.0), (0.0, 0.02))):
        e = np.cross(a0, _spin_axis(yaw, pitch, 0.082))
        e = e / np.linalg.norm(e) * np.arcsin(np.linalg.norm(e))
        Rot = rotation_matrix_axis_angle(e)
        runs = []
        for rot in (np.eye(3), Rot):
            integ = PlantIntegrator(model, x0)
            acc = np.zeros(6)
            for k in range(n):
                m = mag0.advanced(t0 + k * h, derivatives=False)
                m.moment, m.spin = rot @ m.moment, rot @ m.spin
                integ.advance(h, m)
                if k >= n - navg:
                    acc += integ.x / navg
            runs.append(acc)
        dx = (runs[1] - runs[0])[[1, 2, 4, 5]]
        u = np.zeros((2, 1)); u[j] = 0.02  # noqa: E702
        # linear prediction: average of the step response over the same window
        Ad = np.asarray(G.A)
        pred = np.zeros(4)
        from scipy.linalg import expm
        for k in range(n - navg, n):
            t = (k + 1) * h
            M = expm(np.block([[Ad, np.asarray(G.B) @ u], [np.zeros((1, 5))]]) * t)
            pred += M[:4, 4] / navg
        big = [2, 3]  # the heading angles respond most within 1 s
        assert np.allclose(dx[big], pred[big], rtol=0.35, atol=0.15 * np.abs(pred[big]).max()), (dx, pred)


@pytest.mark.parametrize("controller", ["pid", "lqr"])
def test_closed_loop_cuts_rms_fivefold(controller):
    """Issue 6: each built-in controller in the loop (tracker noise and latency, actuator limits)
    cuts the RMS cross-track error of the open-loop run at least fivefold on the built-in line:
    released 5 deg off the line, with the actuation plan's field axis 3 deg / 2 deg off (measured
    over 60 s: cascaded PID 6.4x, LQR 5.4x, the same for tracker seeds 1, 2 and 7)."""
    from orchestrator.closedloop import closed_and_open
    _, _, m = closed_and_open("line", controller, stop=60.0)
    assert m["closed"]["complete"] and m["open"]["complete"]
    assert m["rms_ratio"] >= 5.0, json.dumps(m, default=float)
    assert m["closed"]["rms_error"] < 1e-3  # below a millimetre, noise and wobble included
