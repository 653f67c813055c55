"""Tests of helixcosim.control.controllers / helixcosim.control.closedloop."""
import json

import control as ct
import numpy as np
import pytest

from helixcosim.control.controllers import (ControllerError, ControllerUnit, linearise, pid_controller,
                                             steady_state)
from helixcosim.control.linearise import plant_model, spin_axis
from helixcosim.cosim.scenario import parse_scenario, raw_scenario
from helixcosim.cosim.master import run_scenario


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
    d = raw_scenario(name)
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
    from helixcosim.units.plant.helixplant import PlantIntegrator, radial_magnet
    from helixcosim.units.plant.helixplant.simulate import rotation_matrix_axis_angle
    G = linearise(include_actuator=False)
    x0, t0 = steady_state()
    model = plant_model(5.0)
    mag0 = radial_magnet(2.0, 0.082, 18.89, sense=-1.0, offset_mode=True)
    h, n, navg = 0.005, 200, 100  # 1 s, averaged over the last period (0.5 s)
    a0 = spin_axis(0, 0, 0.082)
    for j, (yaw, pitch) in enumerate(((0.02, 0.0), (0.0, 0.02))):
        e = np.cross(a0, spin_axis(yaw, pitch, 0.082))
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
    over 60 s with the head-first robot, the nearest-point errors and the gel schedule of issue 18:
    cascaded PID 24x, LQR 26x, the same for tracker seeds 1, 2 and 7)."""
    from helixcosim.control.closedloop import closed_and_open
    _, _, m = closed_and_open("line", controller, stop=60.0)
    assert m["closed"]["complete"] and m["open"]["complete"]
    assert m["rms_ratio"] >= 5.0, json.dumps(m, default=float)
    assert m["closed"]["rms_error"] < 1e-3  # below a millimetre, noise and wobble included


def test_linearisation_matches_cosimulation_differences(fmu_path):
    """The period-averaged linear model against forward differences of whole
    co-simulations through the FMUs: the open-loop twin with the field axis turned by a small
    yaw or pitch (bias_yaw / bias_pitch = 0.02 rad) minus the unperturbed run, averaged over the
    field period ending at t, against the linear model's step response averaged the same way."""
    from scipy.linalg import expm

    from helixcosim.cosim.scenario import raw_scenario
    from helixcosim.cosim.master import run_scenario
    from helixcosim.cosim.scenario import parse_scenario
    fmu_dir = fmu_path("HelixPlant").parent
    fmu_path("RpmActuator")
    fmu_path("Tracker")
    G = linearise()
    A, B = np.asarray(G.A), np.asarray(G.B)
    d = raw_scenario("curve")  # in oil only
    d["experiment"]["stop"] = 2.0
    d["components"]["controller"]["parameters"].update(closed_loop=False, amplitude=0.0)
    d["outputs"] = {"variables": ["plant.y", "plant.z", "plant.beta", "plant.gamma"], "decimate": 1}
    delta = 0.02
    runs = {}
    for name, by, bp in (("base", 0.0, 0.0), ("yaw", delta, 0.0), ("pitch", 0.0, delta)):
        dd = json.loads(json.dumps(d))
        dd["components"]["controller"]["parameters"].update(bias_yaw=by, bias_pitch=bp)
        runs[name] = run_scenario(parse_scenario(dd), fmu_dir=fmu_dir)
        assert runs[name].complete, runs[name].error
    t = runs["base"].columns["time"]
    window = (t >= 1.5) & (t < 2.0)  # one period of the 2 Hz field
    for j, name in enumerate(("yaw", "pitch")):
        diff = np.column_stack([runs[name].columns[f"plant.{s}"] - runs["base"].columns[f"plant.{s}"]
                                for s in ("y", "z", "beta", "gamma")])
        measured = diff[window].mean(axis=0)
        u = np.zeros(2)
        u[j] = delta
        aug = np.block([[A, (B @ u)[:, None]], [np.zeros((1, A.shape[0] + 1))]])
        predicted = np.mean([expm(aug * tt)[:4, -1] for tt in t[window]], axis=0)
        # headings: the yaw input within 5 %, the pitch input within 12 % (beta) and 35 % (gamma,
        # the coupling term the period average captures least well)
        tol = (0.05, 0.05) if name == "yaw" else (0.12, 0.35)
        for k, rtol in zip((2, 3), tol):
            assert measured[k] == pytest.approx(predicted[k], rel=rtol), (name, k, measured, predicted)


def test_cosimulation_path_equals_inprocess(fmu_path, monkeypatch):
    """`closed-loop --cosim` runs plant, actuator and tracker as FMUs: the same numbers."""
    from helixcosim.control.closedloop import closed_and_open
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    monkeypatch.setenv("HELIXCOSIM_FMU_DIR", str(fmu_path("Tracker").parent))
    _, _, cos = closed_and_open("line", "pid", stop=2.0, inprocess=False)
    _, _, inp = closed_and_open("line", "pid", stop=2.0, inprocess=True)
    assert cos["closed"]["complete"] and cos["open"]["complete"]
    assert cos["closed"]["rms_error"] == inp["closed"]["rms_error"]
    assert cos["open"]["rms_error"] == inp["open"]["rms_error"]


def user_pid(dt):
    """A user's controller factory (what `--controller module:attr` names)."""
    return pid_controller(kp=150.0, ki=5.0, kh=2.0)


def test_user_controller_by_import_path():
    """--controller module:attr reaches the UserUnit through the scenario (its parameter
    controller), not through the environment: os.environ is the same before and after."""
    import os

    from helixcosim.control.closedloop import closed_and_open
    env = dict(os.environ)
    assert "HELIXCOSIM_CONTROLLER" not in env
    _, _, m = closed_and_open("line", "test_control:user_pid", stop=20.0)
    assert dict(os.environ) == env
    assert m["closed"]["complete"], m["closed"]["error"]
    assert m["controller"] == "test_control:user_pid"
    assert m["controller_name"] == "user_pid"
    assert m["rms_ratio"] > 2.0  # the (undecoupled) user PID steers the robot back over 20 s


def _run_in_fresh_process(scenario):
    """run_scenario in another process (what a Dask worker is): the scenario is all it gets."""
    import os

    from helixcosim.cosim.master import run_scenario
    assert "HELIXCOSIM_CONTROLLER" not in os.environ
    r = run_scenario(scenario, inprocess=True)
    return r.complete, r.error, r.columns["controller.u_yaw"]


def test_user_controller_reaches_a_worker_through_the_scenario(monkeypatch):
    """A fresh process (spawned, as a worker is: no state of this one) runs the closed loop of a
    user's controller from the pickled scenario alone, with the same commands as here."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor
    from pathlib import Path

    from helixcosim.control.closedloop import closed_and_open_scenarios
    scenarios, _ = closed_and_open_scenarios("line", "test_control:user_pid", stop=1.0)
    sc = scenarios["closed"]
    assert sc.components["controller"].parameters["controller"] == "test_control:user_pid"
    assert sc.components["controller"].fmu.endswith(":UserUnit")
    here = run_scenario(sc, inprocess=True)
    # the child's import path (this test module holds user_pid); nothing else is passed on
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        complete, error, yaw = pool.submit(_run_in_fresh_process, sc).result(timeout=300)
    assert complete, error
    np.testing.assert_array_equal(yaw, here.columns["controller.u_yaw"])


def test_a_user_controller_that_cannot_be_imported_is_a_scenario_error():
    """--controller module:attr is imported before any run (a usage error, exit 2), as when the
    unit imported it at load."""
    from helixcosim.control.closedloop import closed_and_open_scenarios
    from helixcosim.cosim.scenario import ScenarioError
    with pytest.raises(ScenarioError, match="--controller: controller 'no_such_module_hx:f' cannot be imported"):
        closed_and_open_scenarios("line", "no_such_module_hx:f", stop=1.0)


def test_user_unit_needs_its_controller_parameter():
    """A UserUnit without its parameter controller refuses to start, naming the parameter; with
    it, it runs the named system (no environment variable involved)."""
    from helixcosim.control.controllers import UserUnit
    u = UserUnit("c")
    assert u.variables["controller"].type == "String" and u.variables["controller"].start == ""
    with pytest.raises(ControllerError, match="parameter controller"):
        u.initialize({}, 0.0, 1.0)
    u.initialize({"controller": "test_control:user_pid"}, 0.0, 1.0)
    assert list(u.core.input_labels) == list(PID_INPUTS)  # pid_controller's, as user_pid returns it
    assert list(u.core.output_labels) == ["yaw", "pitch"]

    class Mine(UserUnit):
        spec = "test_control:user_pid"  # a subclass names its controller as the parameter's default
    m = Mine("c")
    assert m.variables["controller"].start == "test_control:user_pid"
    m.initialize({}, 0.0, 1.0)
    assert list(m.core.input_labels) == list(PID_INPUTS)


def test_closed_loop_help_names_the_controller_each_scenario_runs():
    """Issue 18: --help named PidUnit as line's default while line ran the LqrUnit."""
    import subprocess
    import sys

    from helixcosim.cosim.scenario import load_scenario
    text = " ".join(subprocess.run([sys.executable, "-m", "helixcosim", "closed-loop", "--help"],
                                   capture_output=True, text=True, timeout=60).stdout.split())
    for name in ("line", "curve"):
        unit = load_scenario(name).components["controller"].fmu.rsplit(":", 1)[-1]
        assert f"{unit} in {name}" in text, text


def test_systems_without_a_timebase_are_accepted():
    """python-control leaves a static gain's timebase unspecified (dt None): the unit used to
    crash on float(None).  A static gain is used as it is; an LTI system with states and dt None
    is taken as continuous (sampled with ZOH), a nonlinear one is integrated like a continuous one."""
    import control as ct

    from helixcosim.control.coresystem import wrap_system
    dt = 1 / 60
    gain = ct.ss([], [], [], [[2.0, 0.0], [0.0, -3.0]])
    assert gain.dt is None
    step, _, n = wrap_system(gain, dt, "c")
    assert n == 0 and np.allclose(step(np.array([1.0, 1.0])), [2.0, -3.0])
    lag = ct.ss([[-1.0]], [[1.0, 0.0]], [[1.0], [0.0]], np.zeros((2, 2)), None)
    step, _, n = wrap_system(lag, dt, "c")
    step(np.array([1.0, 0.0]))
    y = step(np.array([1.0, 0.0]))  # x after one ZOH step of the continuous lag
    assert n == 1 and y[0] == pytest.approx(1.0 - np.exp(-dt), rel=1e-12)
    stat = ct.nlsys(None, lambda t, x, u, params=None: 2.0 * u, inputs=2, outputs=2, dt=None)
    step, _, n = wrap_system(stat, dt, "c")
    assert n == 0 and np.allclose(step(np.array([0.5, -1.0])), [1.0, -2.0])


def test_step_settings_are_the_parameters_taken_at_initialize():
    """StepSettings: the numbers a step reads, taken once; max_pitch = 0 means max_angle."""
    from helixcosim.control.controllers import PidUnit, StepSettings
    u = PidUnit("controller")
    u.initialize({"max_angle": 0.4, "max_pitch": 0.0, "bias_yaw": 0.01, "closed_loop": False}, 0.0)
    st = u.settings
    assert (st.max_angle, st.max_pitch, st.bias_yaw, st.closed_loop) == (0.4, 0.4, 0.01, False)
    assert StepSettings.of({**u.values, "max_pitch": 0.3}).max_pitch == 0.3
    assert all(isinstance(getattr(st, f), float) for f in ("dt", "p", "k_follow", "v_ff", "arm_v_max"))
