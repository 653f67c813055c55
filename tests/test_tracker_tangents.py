"""The Tracker's tangents (units/TANGENTS.md, issue 17) against central differences of whole runs.

The pure tracker is driven over ~100 communication steps of mixed sizes (shorter and longer than
both cameras' frame periods, cameras with different rates and latencies, dropped frames and
outliers) on a smooth pose trajectory ``q(t; λ)`` whose derivative in λ is known in closed form.
The tangents it outputs are compared, at every communication point, with central differences
of the outputs of runs at λ ± δ with the same seed (so the same noise, drops and outliers).
Quantisation is off (``resolution = inf``) except where the test is about it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from helixcosim.units.tracker import camtracker
from helixcosim.units.glue.tangents import N_TAN, SEED_NAMES
from helixcosim.units.tracker.camtracker import StereoTracker, default_parameters
from fmuinstance import FmuInstance, unzip_fixture


def tracker(params: dict) -> StereoTracker:
    """The pure model with the parameters and the seeds ``tan{k}_param`` of ``params``."""
    return StereoTracker.from_parameters(params, tuple(params.get(n, "") for n in SEED_NAMES))


def named_tangents(m: StereoTracker) -> dict[str, float]:
    d = m.output_tangents()
    return {f"tan{k}_{y}": float(d[y][k]) for k in range(N_TAN) for y in d}

OUT = ("cam1_x", "cam1_y", "cam2_y", "cam2_z", "est_x", "est_y", "est_z",
       "axis_x", "axis_y", "axis_z")
POSITIONS = OUT[:7]
RTOL = 1e-8  # the brief asks 1e-6; measured 1e-10 (inputs) to 1.4e-9 (cam1_sigma)

#: different rates and latencies; drops and outliers exercise the hold and the outlier branch
BASE = {**default_parameters(), "cam1_resolution": math.inf, "cam2_resolution": math.inf,
        "cam2_fps": 50.0, "cam2_latency": 0.031, "cam1_latency": 1.0 / 60.0,
        "cam1_p_drop": 0.15, "cam2_p_drop": 0.1, "cam1_p_outlier": 0.1, "cam2_p_outlier": 0.1,
        "cam1_sigma": 2e-4, "cam2_sigma": 3e-4, "cam1_axis_sigma": 0.02,
        "cam2_axis_sigma": 0.03, "seed": 7}

#: ~100 steps: 1/240 s (shorter than both frame periods) up to 0.07 s (several frames per step)
STEPS = tuple(np.tile([1 / 240, 1 / 60, 0.07, 1 / 150, 0.025, 0.011, 1 / 60, 0.004, 0.043,
                       0.02], 10))


def pose(t: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, y, z) [m] and (alpha, beta, gamma) [rad] at t, smooth and non-linear in λ."""
    pos = np.array([0.01 + 0.004 * lam * math.sin(3.0 * t) + 0.001 * lam ** 2 * t,
                    -0.02 + 0.003 * math.cos(2.0 * t + lam),
                    0.005 + 0.002 * lam * t])
    ang = np.array([0.3 * t, 0.4 + 0.3 * math.sin(lam + t), 0.2 + lam * t - 0.1 * lam ** 2])
    return pos, ang


def dpose(t: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """d pose / dλ, by hand."""
    dpos = np.array([0.004 * math.sin(3.0 * t) + 0.002 * lam * t,
                     -0.003 * math.sin(2.0 * t + lam),
                     0.002 * t])
    dang = np.array([0.0, 0.3 * math.cos(lam + t), t - 0.2 * lam])
    return dpos, dang


def run(params: dict, lam: float, input_dirs: tuple[int, ...] = (0,), steps=STEPS):
    """Outputs (n_points, len(OUT)) and tangents (n_points, N_TAN, len(OUT)) after each step;
    the input tangents dpose/dλ are fed into the directions ``input_dirs``."""
    tr = tracker(params)
    t = 0.0
    vals, tans = [], []
    for h in steps:
        pos, ang = pose(t, lam)
        dpos, dang = dpose(t, lam)
        tp, ta = np.zeros((N_TAN, 3)), np.zeros((N_TAN, 3))
        for k in input_dirs:
            tp[k], ta[k] = dpos, dang
        tr.advance(t, h, pos, ang, tp, ta)
        t += h
        o, d = tr.outputs(), tr.output_tangents()
        vals.append([o[y] for y in OUT])
        tans.append([[d[y][k] for y in OUT] for k in range(N_TAN)])
    return np.array(vals), np.array(tans)


def compare(tangent: np.ndarray, fd: np.ndarray) -> float:
    """Largest |tangent - fd| relative to the output's largest |fd| over the run (per column);
    a column whose differences are all 0 must have all-zero tangents."""
    worst = 0.0
    for j in range(fd.shape[1]):
        scale = np.max(np.abs(fd[:, j]))
        err = np.max(np.abs(tangent[:, j] - fd[:, j]))
        if scale == 0.0:
            assert err == 0.0, (OUT[j], err)
            continue
        worst = max(worst, err / scale)
    return worst


def test_input_tangents_match_central_differences():
    lam, d = 0.7, 1e-5
    vals, tans = run(BASE, lam)
    plus, _ = run(BASE, lam + d)
    minus, _ = run(BASE, lam - d)
    fd = (plus - minus) / (2 * d)
    # the run really exercises the outputs: every position and axis output moves with λ
    assert all(np.max(np.abs(fd[:, j])) > 1e-4 for j in range(len(OUT))), np.abs(fd).max(axis=0)
    rel = compare(tans[:, 0], fd)
    print(f"input direction: max relative deviation {rel:.2e}")
    assert rel < RTOL
    # the other directions carry nothing and stay exactly 0
    assert np.all(tans[:, 1:] == 0.0)


def test_tangents_lag_like_values():
    """A frame's tangent is the input tangent held when it was captured, not the current one:
    with noise off, cam1_x is exactly x(t_capture) and its tangent exactly dx/dλ(t_capture)."""
    p = {**BASE, "cam1_sigma": 0.0, "cam1_p_drop": 0.0, "cam1_p_outlier": 0.0,
         "cam1_latency": 0.05}
    steps = (0.01,) * 60
    tr = tracker(p)
    t, lam, checked, fed = 0.0, 0.3, 0, []
    for h in steps:
        pos, ang = pose(t, lam)
        dpos, dang = dpose(t, lam)
        fed.append((t, pos[0], dpos[0]))
        tr.advance(t, h, pos, ang, np.tile(dpos, (N_TAN, 1)), np.tile(dang, (N_TAN, 1)))
        t += h
        f = tr.cams[0].shown
        if f is None:
            continue
        # the input held at the latest communication point <= the capture time
        t_hold, x_hold, dx_hold = [e for e in fed if e[0] <= f.t_capture + 1e-9][-1]
        assert tr.outputs()["cam1_x"] == x_hold
        assert tr.output_tangents()["cam1_x"][2] == dx_hold
        assert f.t_capture <= t - 0.05 + 1e-9  # shown a latency after its capture
        # and the input tangent has changed since: holding the current one would fail
        assert fed[-1][2] != dx_hold
        checked += 1
    assert checked > 40


@pytest.mark.parametrize("param,value,delta", [
    ("cam1_sigma", 2e-4, 1e-9),
    ("cam2_sigma", 3e-4, 1e-9),
    ("cam1_axis_sigma", 0.02, 1e-7),
    ("cam2_axis_sigma", 0.03, 1e-7),
    ("cam2_outlier_sigma", 5e-3, 1e-8),
])
def test_own_parameter_tangents_match_central_differences(param, value, delta):
    k = 2  # the study parameter sits in direction 2; the input trajectory's λ in direction 0
    p = {**BASE, param: value, f"tan{k}_param": param}
    vals, tans = run(p, 0.5)
    plus, _ = run({**p, param: value + delta}, 0.5)
    minus, _ = run({**p, param: value - delta}, 0.5)
    fd = (plus - minus) / (2 * delta)
    assert np.max(np.abs(fd)) > 0.1  # the parameter does move the outputs
    rel = compare(tans[:, k], fd)
    print(f"{param}: max relative deviation {rel:.2e}")
    assert rel < RTOL
    # direction 0 (the input trajectory) is unaffected by seeding direction 2
    ref = run(BASE, 0.5)[1]
    np.testing.assert_allclose(tans[:, 0], ref[:, 0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("param", ["cam1_latency", "cam2_fps", "cam1_p_drop"])
def test_discrete_parameters_have_zero_tangent(param):
    """Latency, frame rate and drop probability only choose which frame is shown: the tangent
    is the derivative of the branch taken, 0; differences small enough to keep the branch
    agree (they are exactly 0 too)."""
    p = {**BASE, "tan1_param": param}
    _, tans = run(p, 0.5)
    assert np.all(tans[:, 1] == 0.0)
    d = 1e-9 * max(1.0, abs(p[param]))
    plus, _ = run({**p, param: p[param] + d}, 0.5)
    minus, _ = run({**p, param: p[param] - d}, 0.5)
    assert np.array_equal(plus, minus)


def test_quantisation_makes_position_tangents_zero():
    """Rounding to pixels is piecewise constant: its derivative on the branch taken is 0, so
    with quantisation on (finite resolution) every position tangent along the input direction
    is exactly 0, although the positions move with λ (differences of ±1e-3 change whole pixels).
    The axis is not quantised and keeps its tangent."""
    p = {**BASE, "cam1_resolution": 1920.0, "cam2_resolution": 1920.0}
    vals, tans = run(p, 0.7)
    plus, _ = run(p, 0.7 + 1e-3)
    minus, _ = run(p, 0.7 - 1e-3)
    assert np.max(np.abs(plus[:, :7] - minus[:, :7])) > 0  # the values do move
    assert np.all(tans[:, :, :7] == 0.0)
    assert np.max(np.abs(tans[:, 0, 7:])) > 1e-3


def test_quantised_fov_tangent_is_the_moving_pixel_centre():
    """Along a camera's fov with quantisation on, the branch taken keeps the pixel index i and
    the pixel centre i * fov / resolution moves: tangent i / resolution, which central
    differences small enough to keep every index reproduce; est_y also gets the weights'."""
    p = {**BASE, "cam1_resolution": 1920.0, "cam2_resolution": 1920.0, "tan3_param": "cam1_fov"}
    vals, tans = run(p, 0.7)
    d = 1e-12
    plus, _ = run({**p, "cam1_fov": 0.1 + d}, 0.7)
    minus, _ = run({**p, "cam1_fov": 0.1 - d}, 0.7)
    fd = (plus - minus) / (2 * d)
    assert np.max(np.abs(fd[:, :2])) > 0.01
    rel = compare(tans[:, 3], fd)
    print(f"cam1_fov (quantised): max relative deviation {rel:.2e}")
    assert rel < 1e-4  # differences of values ~1e-2 m over 2e-12: rounding ~1e-18/1e-12


@pytest.mark.parametrize("name", ["seed", "cam3_sigma", "sigma"])
def test_bad_tangent_parameter_is_refused(name):
    with pytest.raises(ValueError, match=f"tangent direction 1: '{name}' is not one of the Tracker's seeds"):
        tracker({**BASE, "tan1_param": name})


# ----------------------------------------------------------------------------- through the FMU
def _Run(unzip, params):
    """One Tracker instance, initialised with ``params``."""
    return FmuInstance(unzip, params, "trk")


unzip = unzip_fixture("Tracker")


def test_fmu_tangents_equal_the_pure_model(unzip):
    p = {**BASE, "tan2_param": "cam1_sigma", "tan3_param": "cam2_axis_sigma"}
    vals, tans = run(p, 0.7, input_dirs=(0, 1))
    fmu_p = {n: p[n] for n in p if n in {name for name, *_ in camtracker.PARAMETERS}
             or n.startswith("tan")}
    r = _Run(unzip, fmu_p)
    md_string = r.vr["tan2_param"]
    assert md_string.type == "String" and r.fmu.getString([md_string.valueReference]) == [
        b"cam1_sigma"] or r.fmu.getString([md_string.valueReference]) == ["cam1_sigma"]
    names = [f"tan{k}_{y}" for k in range(N_TAN) for y in OUT]
    t, state = 0.0, None
    for i, h in enumerate(STEPS):
        pos, ang = pose(t, 0.7)
        dpos, dang = dpose(t, 0.7)
        ins = dict(zip(("x", "y", "z", "alpha", "beta", "gamma"), (*pos, *ang)))
        for k in (0, 1):
            ins.update(zip((f"tan{k}_{u}" for u in ("x", "y", "z", "alpha", "beta", "gamma")),
                           (*dpos, *dang)))
        r.set(ins)
        if i == 50:  # the pending frames' tangents are part of the FMU state
            state = r.fmu.getFMUstate()
            r.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            r.set({n: 123.0 for n in ins if n.startswith("tan")})
            r.fmu.doStep(currentCommunicationPoint=t + h, communicationStepSize=0.2)
            r.fmu.setFMUstate(state)
            r.set(ins)
        r.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        t += h
        got = np.array(r.get(names)).reshape(N_TAN, len(OUT))
        np.testing.assert_array_equal(got, tans[i], err_msg=f"step {i}")
        np.testing.assert_array_equal(r.get(OUT), vals[i])
    assert np.max(np.abs(tans[:, 2])) > 0.1 and np.max(np.abs(tans[:, 3, 7:])) > 0.1
    r.fmu.freeFMUstate(state)
    r.fmu.terminate()
    r.fmu.freeInstance()


@pytest.mark.parametrize("name,must", [
    ("cam1_colour", "tan3_param = 'cam1_colour' is not a Real parameter of the Tracker: expected"),
    ("seed", "tan3_param = 'seed' is not a Real parameter of the Tracker (it is an Integer parameter)"),
    ("sigma", "tan3_param = 'sigma' is not a Real parameter of the Tracker: expected empty or one of "
              "cam1_fps, cam1_latency, cam1_sigma"),
])
def test_fmu_refuses_a_bad_tangent_parameter(unzip, name, must):
    r = _Run(unzip, {"tan3_param": name})
    assert any(must in m for m in r.texts), r.texts
    r.fmu.freeInstance()


def test_inactive_tangents_are_skipped_exactly():
    """Without a seed, the tracker skips the tangents' work until an input tangent is non-zero
    (then latched): values and tangents equal, bit for bit, those of a tracker that carried
    them from the start, and before the first non-zero input every tangent output is 0."""
    vals = {**default_parameters(), "cam1_p_drop": 0.1, "cam2_latency": 0.03}
    lazy, eager = tracker(vals), tracker(vals)
    eager.tangents_active = True
    assert not lazy.tangents_active
    h = 1 / 120
    for k in range(120):
        t = k * h
        pos, ang = (1e-3 * t, 2e-4 * math.sin(5 * t), 0.0), (2 * math.pi * 2 * t, 0.05 * t, 0.02)
        dpos, dang = np.zeros((N_TAN, 3)), np.zeros((N_TAN, 3))
        if k >= 50:  # direction 2 starts at step 50
            dpos[2] = (1.0, math.cos(t), 0.1)
            dang[2, 1] = 0.3
        for m in (lazy, eager):
            m.advance(t, h, pos, ang, dpos, dang)
        assert lazy.tangents_active == (k >= 50)
        assert lazy.outputs() == eager.outputs()
        te = named_tangents(eager)
        if k < 50:
            assert not any(te.values())
        else:
            assert named_tangents(lazy) == te
    assert any(te.values())


def test_slave_with_zero_input_tangents_is_the_model_given_zeros():
    """The Tracker slave hands the model no tangents while they are inactive and its input
    tangents are all zero; its outputs must have the bits of the model given the zeros, before
    and after a non-zero input tangent turns the tangents on."""
    from helixcosim.units.tracker.Tracker import Tracker
    slave = Tracker(instance_name="t", resources=None)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    assert slave.exit_initialization_mode()
    model = StereoTracker.from_parameters(default_parameters(), ("",) * N_TAN)
    h = 0.01
    for k in range(120):
        pose = (1e-3 * k, 2e-4 * k, -1e-4 * k, 0.0, 0.01 * k, -0.02 * k)
        tan = np.zeros((N_TAN, 6))
        if k >= 80:
            tan[1, 0] = 0.5  # d x / d λ_1 from step 80 on
        slave.v.update(zip(("x", "y", "z", "alpha", "beta", "gamma"), pose))
        slave.v.update((f"tan{j}_{n}", tan[j, i]) for j in range(N_TAN)
                       for i, n in enumerate(("x", "y", "z", "alpha", "beta", "gamma")))
        assert slave.do_step(k * h, h), slave.failed
        model.advance(k * h, h, pose[:3], pose[3:], tan[:, :3], tan[:, 3:])
        want = model.outputs()
        assert all(np.array(slave.v[n]).tobytes() == np.array(v).tobytes() for n, v in want.items()
                   if n in slave.v), k
        if k >= 80:
            d = model.output_tangents()
            assert slave.v["tan1_cam1_x"] == float(d["cam1_x"][1])
    assert model.tangents_active and slave.model.tangents_active
