"""The steady-state Kalman filter between the tracker and the controllers (issue 18,
helixcosim.control.estimator): its gain against the discrete Riccati equation, its delay model, its
estimates against the plant's true states in a closed-loop run, its tangents against central
differences of the unit alone, and the refusal of bad parameters."""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from helixcosim.control.controllers import ControllerError, LqrUnit, PidUnit, UserUnit
from helixcosim.control.tangents import TAN_OUTPUTS
from helixcosim.control import estimator as est

sys.path.insert(0, str(Path(__file__).parent))
import test_controller_tangents as tct  # noqa: E402  (the tangent harness of issue 17)

H = 1 / 60
NOMINAL = {k: v for k, (v, _, _) in est.PARAMS.items()} | {"p": 0.082, "dt": H}


def test_gain_solves_the_discrete_riccati_equation():
    """dlqe's P is the a-priori covariance: P = A P A' - A P C' (C P C' + R)^-1 C P A' + G Q G',
    the predictor gain L = A M, and the filter is stable."""
    d = est.design_from_values(NOMINAL)
    A, C, G, Q, R, P, L, M = (d[k] for k in ("A", "C", "G", "QN", "RN", "P", "L", "M"))
    S = C @ P @ C.T + R
    rhs = A @ P @ A.T - A @ P @ C.T @ np.linalg.solve(S, C @ P @ A.T) + G @ Q @ G.T
    assert np.abs(P - rhs).max() <= 1e-9 * np.abs(P).max()
    assert np.allclose(P, P.T, atol=1e-12 * np.abs(P).max())
    assert np.all(np.linalg.eigvalsh((P + P.T) / 2) > -1e-12 * np.abs(P).max())
    np.testing.assert_allclose(L, A @ M, rtol=1e-9, atol=1e-12 * np.abs(L).max())
    np.testing.assert_allclose(M, P @ C.T @ np.linalg.inv(S), rtol=1e-9, atol=1e-15)
    assert np.abs(np.linalg.eigvals(A - L @ C)).max() < 1.0
    # the a-posteriori covariance is smaller than the prior one on the measured outputs
    Pf = (np.eye(len(P)) - M @ C) @ P
    assert np.all(np.diag(C @ Pf @ C.T) < np.diag(C @ P @ C.T))
    # the design depends on the noise: a noisier camera gives a smaller gain
    d2 = est.design_from_values({**NOMINAL, "kalman_sigma_pos": 4e-4})
    assert np.linalg.norm(d2["M"][:, 0]) < np.linalg.norm(M[:, 0])


@pytest.mark.parametrize("delay,harmonics", [(0, 0), (1, 2), (3, 1)])
def test_augmented_model_delays_the_measurement(delay, harmonics):
    """The augmented model's measurement at step n is the plant's outputs (and wobble) at
    step n - delay, and H x gives them at step n."""
    import control as ct
    from helixcosim.control.linearise import linearise
    sysd = ct.sample_system(linearise(), H)
    A, B, C, G, Hm = est.augmented_model(sysd, delay, True, harmonics, 2.0)
    rng = np.random.default_rng(3)
    x = np.zeros(A.shape[0])
    x[:6] = rng.normal(size=6) * 1e-3
    n0 = 6 + 2
    x[n0:n0 + 8 * harmonics] = rng.normal(size=8 * harmonics)
    present, measured = [], []
    for _ in range(12):
        present.append(Hm @ x)
        measured.append(C @ x)
        x = A @ x + B @ rng.normal(size=2) * 0.1
    present, measured = np.array(present), np.array(measured)
    np.testing.assert_allclose(measured[delay:], present[:len(present) - delay], rtol=1e-9, atol=1e-12)


def test_delay_frames_refuses_a_latency_between_frames():
    assert est.delay_frames(1 / 60, H) == 1 and est.delay_frames(0.0, H) == 0
    with pytest.raises(ControllerError, match=r"kalman_latency = 0\.01 s is 0\.6 camera periods"):
        est.delay_frames(0.01, H)
    with pytest.raises(ControllerError, match=r"kalman_latency = -1\.0 must be"):
        est.delay_frames(-1.0, H)


@pytest.mark.parametrize("name,value,msg", [
    ("kalman_q_pos", -1e-6, r"kalman_q_pos = -1e-06 must be a finite number > 0"),
    ("kalman_sigma_angle", float("nan"), r"kalman_sigma_angle = nan must be a finite number > 0"),
    ("kalman_q_bias", -0.1, r"kalman_q_bias = -0\.1 must be a finite number >= 0"),
    ("kalman_harmonics", 9, r"kalman_harmonics = 9 must be an integer from 0 to 8"),
    ("kalman_latency", 0.025, r"kalman_latency = 0\.025 s is 1\.5 camera periods"),
])
def test_bad_parameters_are_refused(name, value, msg):
    u = LqrUnit("c")
    with pytest.raises(ControllerError, match=msg):
        u.initialize({"dt": H, "kalman": True, name: value}, 0.0)
    # the same values are fine with the estimator off (they are not used)
    LqrUnit("c").initialize({"dt": H, name: value}, 0.0)


def test_estimator_parameters_on_every_unit():
    for cls in (PidUnit, LqrUnit):
        u = cls("c")
        assert u.variables["kalman"].type == "Boolean" and u.variables["kalman"].start is False
        assert u.variables["kalman_sigma_pos"].start == 2e-4
        assert "[m]" in u.variables["kalman_sigma_pos"].description
        assert "sig_e_y" in u.outputs()


def test_a_user_controller_sees_the_filtered_signals(monkeypatch):
    """The filter sits in front of ANY core system: a user's static gain sees the same filtered
    signals as a built-in one, and different ones from the raw camera."""
    import control as ct
    sys_ = ct.ss(np.zeros((0, 0)), np.zeros((0, 4)), np.zeros((2, 0)),
                 np.array([[-100.0, 0, 0, 0], [0, 100.0, 0, 0]]), dt=0,
                 inputs=["e_y", "e_z", "beta", "gamma_err"], outputs=["yaw", "pitch"], name="gain")
    mod = type(sys)("estim_user_mod")
    mod.gain = sys_
    monkeypatch.setitem(sys.modules, "estim_user_mod", mod)
    rows = {}
    for kf in (False, True):
        u = UserUnit("c")
        u.initialize({"controller": "estim_user_mod:gain", "dt": H, "kalman": kf}, 0.0)
        rng = np.random.default_rng(0)
        out = []
        for i in range(30):
            vals = tct.inputs_at(i, False)
            vals["est_y"] += 2e-4 * rng.normal()
            u.set(list(vals), list(vals.values()))
            u.set(["est_valid"], [True])
            u.do_step(i * H, H)
            out.append(u.get(["u_yaw", "sig_e_y", "err_y"]))
        rows[kf] = np.array(out)
    raw, filt = rows[False], rows[True]
    np.testing.assert_allclose(raw[:, 1], raw[:, 2])          # off: the core sees the raw signal
    assert np.abs(filt[:, 1] - filt[:, 2]).max() > 1e-5        # on: a different (filtered) one
    np.testing.assert_allclose(filt[:, 0], np.clip(-100.0 * filt[:, 1], -0.5, 0.5), atol=1e-12)


@pytest.mark.parametrize("cls", [PidUnit, LqrUnit])
@pytest.mark.parametrize("sine", [False, True])
def test_input_tangents_through_the_filter_match_differences(cls, sine):
    params = {"kalman": True}
    base = tct.run(cls, params, sine=sine)
    d = 1e-7
    plus = tct.run(cls, params, delta=d, with_tangents=False, sine=sine)
    minus = tct.run(cls, params, delta=-d, with_tangents=False, sine=sine)
    n = len(TAN_OUTPUTS)
    fd = (plus[:, :n] - minus[:, :n]) / (2 * d)
    tangent = base[:, n:]
    assert np.abs(tangent).max() > 0
    tct.check(tangent, fd, f"{cls.__name__} + kalman inputs")
    # the filter changes the commands (and so the tangents): the check is not vacuous
    off = tct.run(cls, {}, sine=sine)
    assert np.abs(off[:, n:] - tangent).max() > 1e-3 * np.abs(tangent).max()


@pytest.mark.parametrize("name", ["kalman_q_angle", "kalman_sigma_pos", "p", "y_ref", "kp"])
def test_parameter_seeds_through_the_filter_match_differences(name):
    """The unit's design derivatives of the filter are the Riccati equation's, in closed form;
    the differences here re-solve it (to about 1e-10 relative), so a design parameter is moved by a
    relative 3e-4 (truncation ~1e-7) and checked to 1e-5."""
    cls = PidUnit
    lam = float(cls("c").values[name])
    noise = name.startswith("kalman_") or name == "p"  # the filter's design moves with them
    d = 3e-4 * lam if noise else 1e-6 * max(abs(lam), 1e-3)
    params = {"kalman": True}
    base = tct.run(cls, params, seed_name=name)
    plus = tct.run(cls, {**params, name: lam + d}, with_tangents=False)
    minus = tct.run(cls, {**params, name: lam - d}, with_tangents=False)
    n = len(TAN_OUTPUTS)
    fd = (plus[:, :n] - minus[:, :n]) / (2 * d)
    assert np.abs(fd).max() > 0, "the parameter changes nothing in this run"
    tct.check(base[:, n:], fd, f"kalman {name}", tol=1e-5 if noise else 1e-6)


def test_latency_cannot_seed_a_direction():
    with pytest.raises(ControllerError, match="'kalman_latency' cannot seed a tangent direction of the "
                                             "state estimator"):
        PidUnit("c").initialize({"dt": H, "kalman": True, "tan0_param": "kalman_latency"}, 0.0)


def test_estimates_beat_the_raw_camera_in_a_closed_loop_run(fmu_dir):
    """On ``line`` (LQR, 0.2 mm tracker noise, one frame of latency, seed 7) the signals the
    filter feeds the controller are closer to the plant's true states (at the time of the
    controller's step) than the raw camera's, position and angles alike."""
    from helixcosim.control.closedloop import closed_and_open_scenarios, reference_of
    from helixcosim.cosim.master import run_scenario
    sc, data = closed_and_open_scenarios("line", "lqr", 14.0, {"controller.kalman": True})
    s = sc["closed"]
    cols = tuple(dict.fromkeys(list(s.outputs.variables) + list(est.COLUMNS)))
    s = dataclasses.replace(s, outputs=dataclasses.replace(s.outputs, decimate=2, variables=cols))
    r = run_scenario(s, fmu_dir=fmu_dir, inprocess=True)
    assert r.complete, r.error
    e = est.estimate_errors(r.columns, reference_of(data), H, t_from=5.0)
    assert e["n"] > 400
    # the raw error is the camera's: about sigma/sqrt(2) in y, sigma in z, plus a frame of motion
    assert 1.2e-4 < e["raw"]["e_y"] < 1.8e-4 and 1.7e-4 < e["raw"]["e_z"] < 2.3e-4
    for n in est.FILTERED:
        assert e["fed"][n] < e["raw"][n], (n, e)
    assert e["ratio"]["e_y"] > 2.5 and e["ratio"]["e_z"] > 2.5, e
    assert r.columns["controller.sat_angle"][-1] == 0


def test_closed_loop_tangents_with_the_filter_match_differences_of_whole_runs(fmu_dir):
    """Issue 17's closed-loop check with the filter on: the tangents carried around the loop
    (through the filter's update and prediction) against central differences of whole FMU
    co-simulations, for plant, actuator, controller-design and filter parameters."""
    from helixcosim.studies.sensitivity import local_sensitivity
    from test_closed_loop_tangents import short_line
    sc = short_line("LqrUnit")
    comps = dict(sc.components)
    ctrl = comps["controller"]
    comps["controller"] = dataclasses.replace(ctrl, parameters={**ctrl.parameters, "kalman": True})
    sc = dataclasses.replace(sc, components=comps)
    # the filter's noise level at 1e-5: a perturbed run re-solves the Riccati equation (to about
    # 1e-10 relative), so the differences resolve its S only to a few 1e-6 (measured 2.7e-6)
    for params, tol in ((["plant.eta_gel", "actuator.moment", "controller.design_eta1"], 1e-6),
                        (["controller.kalman_q_angle"], 1e-5)):
        st = local_sensitivity(sc, params, workers=2, fmu_dir=fmu_dir, tol=tol, eps=(1e-3, 1e-4))
        assert st.tangent_breaks == []
        bad = [(r["state"], r["param"], r["max_rel_diff"], r["verdict"]) for r in st.comparison
               if r["verdict"] != "pass"]
        assert not bad, bad
        for j, q in enumerate(params):
            assert abs(st.analytic[:, :, j]).max() > 0, q
