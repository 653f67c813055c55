"""Tangent directions of the RpmActuator (issue 17, units/TANGENTS.md) against central differences.

Each case runs the pure model ~50 steps with time-varying inputs, once with tangents (a seed
parameter and/or random input tangents) and twice with the seed parameter, or the inputs along
the tangent direction (``u + δ u_λ``), perturbed by ±δ; the tangent outputs must equal the
central differences to 1e-6 relative (scale: max |FD| over the run).
"""
from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from helixcosim.units.actuator.rpmactuator.interface import INPUTS, STATE_OUTPUTS
from helixcosim.units.actuator.rpmactuator.model import OUTPUT_NAMES, RpmActuatorModel
from helixcosim.units.actuator.rpmactuator.params import ActuatorInputs, ActuatorParameterError, ActuatorParams

H = 0.01
N_STEPS = 50
NAMES = [name for name, *_ in STATE_OUTPUTS]
INPUT_NAMES = [name for name, *_ in INPUTS]
RTOL = 1e-6


#: amplitude of vel_cmd_y: not 0.01, with which the first step's ramp from rest (arm_a_max = 1,
#: h = 0.01) would last exactly one step, a branch boundary (test_ramp_of_exactly_one_step)
VEL_Y = 0.0097


def actuator_inputs(t: float, mode_case: str) -> dict[str, float]:
    """Time-varying inputs (smooth, away from every clip and branch switch)."""
    u = {"f_cmd": 2.0 + 0.5 * math.sin(3.0 * t),
         "vel_cmd_x": 0.02 * math.sin(4.0 * t), "vel_cmd_y": VEL_Y * math.cos(5.0 * t),
         "vel_cmd_z": -0.015 * math.sin(2.0 * t),
         "pos_cmd_x": 0.01 + 0.004 * math.sin(2.0 * t), "pos_cmd_y": -0.006,
         "pos_cmd_z": 0.075 + 0.003 * math.cos(3.0 * t),
         "axis_cmd_x": 1.0, "axis_cmd_y": 0.3 * math.sin(2.0 * t), "axis_cmd_z": 0.2 + 0.1 * t,
         "field_axis_x": 1.0, "field_axis_y": 0.2 * math.cos(t), "field_axis_z": 0.1,
         "robot_x": 0.002 * t, "robot_y": 0.001 * math.sin(t), "robot_z": 0.0}
    return u


def run(params: dict, tangent_params=(), tangents=None, du=None, delta=0.0, case=""):
    """Outputs over the run: (magnet outputs (n+1, 12), tangent outputs (n+1, 4*12)).

    ``du(t)`` -> {input: tangent of direction 0}; ``delta`` perturbs the inputs along it."""
    model = RpmActuatorModel(ActuatorParams.from_mapping(params), tangent_params)
    state = model.initial_state()
    idx = [OUTPUT_NAMES.index(n) for n in NAMES]
    rows, trows = [], []

    def record(st):
        out, tan = model.all_output_values(st)
        rows.append([out[i] for i in idx])
        trows.append(tan)

    record(state)
    for k in range(N_STEPS):
        t = k * H
        u = actuator_inputs(t, case)
        tan = None
        if du is not None:
            d = du(t)
            u = {n: x + delta * d.get(n, 0.0) for n, x in u.items()}
            if tangents:
                tan = {n: [d.get(n, 0.0), 0.0, 0.0, 0.0] for n in INPUT_NAMES}
        state, _ = model.step(state, ActuatorInputs.from_mapping(u), H, tan)
        record(state)
    return np.array(rows), np.array(trows)


def _random_du(names, seed):
    rng = np.random.default_rng(seed)
    amp = {n: rng.normal(size=3) for n in names}

    def du(t):
        return {n: float(a[0] + a[1] * math.sin(7.0 * t + a[2])) * _SCALE[n[:5]]
                for n, a in amp.items()}
    return du


_SCALE = {"f_cmd": 0.3, "pos_c": 0.002, "vel_c": 0.005, "axis_": 0.2, "field": 0.2, "robot": 0.003}

MODES = {
    "m0_vel_axiscmd": dict(mode=0, cmd_kind=0, use_f_cmd=True),
    # magnet0_x off pos_cmd_x(0) = 0.01: a start at rest on the target is a boundary
    # (test_start_at_rest_on_the_target)
    "m0_pos_field": dict(mode=0, cmd_kind=1, axis_from_field=True, magnet0_x=0.012,
                         magnet0_y=-0.006, magnet0_z=0.075),
    "m0_vel_field_rest": dict(mode=0, cmd_kind=0, axis_from_field=True, start_at_rest=True),
    "m1": dict(mode=1, f=2.0),
    "m1_rest": dict(mode=1, f=2.0, start_at_rest=True),
    "m2": dict(mode=2),
    "m3": dict(mode=3, spin_sign=-1, use_f_cmd=True),
}


RESULTS: dict[str, float] = {}


def compare(tangent, fd, what, values, dx):
    """``|tangent − FD| ≤ RTOL · max|FD| + noise``, noise = the differences' rounding floor
    (1e4 ε max|y| / δ per output, ~1e-12 relative of the values); records the agreement."""
    scale = float(np.max(np.abs(fd)))
    noise = 1e4 * np.finfo(float).eps * np.max(np.abs(values), axis=0) / dx
    err = np.abs(tangent - fd)
    ok = err <= RTOL * scale + noise
    rel = float(np.max(err)) / scale if scale > 0 else float(np.max(err))
    RESULTS[what] = rel
    assert ok.all(), (f"{what}: max |tangent − FD| / max |FD| = {rel:.3g} (scale {scale:.3g}, "
                      f"noise floor {float(np.max(noise)):.3g})")
    return rel


PARAM_SEEDS = ["f", "p", "moment", "phase0", "motor_wn", "motor_acc_max", "gear_ratio",
               "arm_wn", "arm_a_max", "travel_speed", "axis_tau", "magnet0_x", "robot0_z", "axis0_x",
               "axis0_y", "axis0_z", "offset_x", "offset_y", "offset_z"]


#: cases that do not agree yet (measured max |tangent − FD| / max |FD|); left for the next slice
#: (the former arm_a_max and magnet0_x ones were boundaries hit by the test's inputs: see
#: test_ramp_of_exactly_one_step and test_start_at_rest_on_the_target)
#: (the former ("m0_pos_field", "all") one is a boundary too: a position target whose tangent
#: changes in time; see test_moving_position_target)
KNOWN_OPEN: dict[tuple[str, str], str] = {}
#: inputs left out of test_input_tangents' random directions, per mode, with the test that
#: covers them instead
BOUNDARY_INPUTS = {"m0_pos_field": ("pos_cmd_y",)}  # test_moving_position_target


def _open(mode, what):
    why = KNOWN_OPEN.get((mode, what))
    return [pytest.mark.xfail(strict=True, reason=f"known disagreement {why}")] if why else []


@pytest.mark.parametrize("mode,seed", [pytest.param(m, q, marks=_open(m, q))
                                       for q in PARAM_SEEDS for m in MODES])
def test_parameter_seed(mode, seed):
    params = MODES[mode]
    base = ActuatorParams.from_mapping(params).effective()
    if seed == "offset_x" and base["mode"] in (1, 2):  # the radial modes refuse any offset_x
        with pytest.raises(ActuatorParameterError, match="tan1_param = 'offset_x' cannot seed"):
            run(params, ("", seed))
        return
    x0 = float(base[seed])
    dx = 1e-6 * max(abs(x0), 1e-2)
    _, tan = run(params, ("", seed))  # direction 1: also checks the column offset
    up, _ = run({**params, seed: x0 + dx})
    dn, _ = run({**params, seed: x0 - dx})
    fd = (up - dn) / (2 * dx)
    compare(tan[:, 12:24], fd, f"{mode}, seed {seed}", up, dx)
    assert not np.any(tan[:, :12]) and not np.any(tan[:, 24:])  # inactive directions: exactly 0


@pytest.mark.parametrize("mode,which", [pytest.param(m, w, marks=_open(m, w))
                                        for w in ("robot", "commands", "all") for m in MODES])
def test_input_tangents(mode, which):
    params = MODES[mode]
    names = {"robot": [n for n in INPUT_NAMES if n.startswith("robot_")],
             "commands": [n for n in INPUT_NAMES if not n.startswith("robot_")],
             "all": INPUT_NAMES}[which]
    names = [n for n in names if n not in BOUNDARY_INPUTS.get(mode, ())]
    du = _random_du(names, seed=zlib.crc32(f"{mode}/{which}".encode()))
    _, tan = run(params, ("",), tangents=True, du=du)
    delta = 1e-6
    up, _ = run(params, du=du, delta=delta)
    dn, _ = run(params, du=du, delta=-delta)
    fd = (up - dn) / (2 * delta)
    compare(tan[:, :12], fd, f"{mode}, input tangents on {which}", up, delta)


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("q", ["f", "p", "moment"])
def test_open_loop_outputs_are_the_seeded_case(mode, q):
    """The open-loop derivatives (issue 17: no second mechanism): a direction seeded by q with
    zero input tangents; carrying it changes no value, and the same seed in another direction
    gives the same numbers bit for bit."""
    params = MODES[mode]
    model = RpmActuatorModel(ActuatorParams.from_mapping(params), ("", q, "", ""))
    other = RpmActuatorModel(ActuatorParams.from_mapping(params), (q, "", "moment", ""))
    plain = RpmActuatorModel(ActuatorParams.from_mapping(params))
    st, st1, st0 = model.initial_state(), other.initial_state(), plain.initial_state()
    for k in range(N_STEPS):
        u = ActuatorInputs.from_mapping(actuator_inputs(k * H, ""))
        st, _ = model.step(st, u, H)
        st1, _ = other.step(st1, u, H)
        st0, _ = plain.step(st0, u, H)
        out, tan = model.all_output_values(st)
        out1, tan1 = other.all_output_values(st1)
        assert out == plain.output_values(st0) == out1  # bit for bit
        assert tan[12:24] == tan1[:12] and tan[:12] == [0.0] * 12
    # the seeded direction moves, except p in mode 0 (the magnet is commanded: no p in the map)
    assert any(tan[12:24]) == (not (params.get("mode", 2) == 0 and q == "p"))


def test_a_wrong_sign_is_caught():
    """The comparison's tolerance rejects a tangent of the wrong sign (and one off by 1e-5)."""
    params = MODES["m1_rest"]
    _, tan = run(params, ("travel_speed",))
    x0 = ActuatorParams.from_mapping(params).effective()["travel_speed"]
    dx = 1e-6 * x0
    up, _ = run({**params, "travel_speed": x0 + dx})
    dn, _ = run({**params, "travel_speed": x0 - dx})
    fd = (up - dn) / (2 * dx)
    compare(tan[:, :12], fd, "sign check", up, dx)
    for wrong in (-tan[:, :12], tan[:, :12] * (1 + 1e-5)):
        with pytest.raises(AssertionError):
            compare(wrong, fd, "wrong", up, dx)


def test_bad_tangent_param_is_refused():
    for name, word in (("spin_sign", "tangent direction 1: 'spin_sign' is not one of the actuator's seeds"),
                       ("nope", "tangent direction 1: 'nope' is not one of the actuator's seeds"),
                       ("offset_x", "tan1_param = 'offset_x' cannot seed a direction in the radial mode 2")):
        with pytest.raises(ActuatorParameterError, match=word):
            RpmActuatorModel(ActuatorParams.from_mapping({}), ("", name))


def _seed_run(params, seed, x):
    return run({**params, seed: x})[0]


def test_ramp_of_exactly_one_step():
    """vel_cmd_y(0) = 0.01 from rest with arm_a_max = 1 and h = 0.01: the first ramp lasts exactly
    one step, a kink in arm_a_max (central differences average its two sides, 1e-3 off).  The
    tangent is the derivative of the branch taken, the ramp ending within the step, i.e. of a
    larger arm_a_max: it equals the one-sided second-order difference from above."""
    global VEL_Y
    saved, VEL_Y = VEL_Y, 0.01
    try:
        params = MODES["m0_vel_axiscmd"]
        _, tan = run(params, ("", "arm_a_max"))
        x0, dx = 1.0, 1e-6
        y0, y1, y2 = (_seed_run(params, "arm_a_max", x0 + i * dx) for i in range(3))
        above = (-3.0 * y0 + 4.0 * y1 - y2) / (2.0 * dx)
        compare(tan[:, 12:24], above, "ramp of one step, from above", y1, dx)
        below = (3.0 * y0 - 4.0 * _seed_run(params, "arm_a_max", x0 - dx)
                 + _seed_run(params, "arm_a_max", x0 - 2 * dx)) / (2.0 * dx)
        with pytest.raises(AssertionError):  # the other side is another derivative
            compare(tan[:, 12:24], below, "ramp of one step, from below", y1, dx)
    finally:
        VEL_Y = saved


@pytest.mark.parametrize("y0,du", [
    (-0.005, lambda t: {"pos_cmd_y": 1.0 if t < 0.1 else 2.0}),      # a 1 mm profile in motion
    (-0.006, lambda t: {"pos_cmd_y": 1.0 + 0.5 * math.sin(7.0 * t)}),  # at rest on the target
], ids=["in_motion_step", "at_rest"])
def test_moving_position_target(y0, du):
    """A position target (pos_cmd_y, cmd_kind 1) whose tangent changes in time: the re-planned
    time-optimal profile ends at rest on the target, and each later move of the target by δ
    starts a rest-to-rest bang-bang of length 2 sqrt(δ/a_max), an effect O(δ^1.5).  The map is
    differentiable with the tangent of the reference's jump (the limit), and central
    differences converge to it like sqrt(δ) (measured 2e-3 at δ = 1e-6, 2e-5 at 1e-10 for the
    step)."""
    params = {**MODES["m0_pos_field"], "magnet0_y": y0}
    _, tan = run(params, ("",), tangents=True, du=du)
    errs = []
    for delta in (1e-6, 1e-8, 1e-10):
        up, _ = run(params, du=du, delta=delta)
        dn, _ = run(params, du=du, delta=-delta)
        fd = (up - dn) / (2 * delta)
        errs.append(float(np.max(np.abs(tan[:, :12] - fd)) / np.max(np.abs(fd))))
    RESULTS[f"moving position target, y0 = {y0}"] = errs[-1]
    # sqrt(δ): 10x per two decades; asserted 4x (the rounding noise grows at the smallest δ)
    assert errs[1] < errs[0] / 4 and errs[2] < errs[1] / 4 and errs[2] < 1e-4, errs


def test_braking_curve_is_a_kink():
    """On the braking curve the time-optimal profile has a kink in the target: a target moved
    beyond the stopping point by g > 0 is reached by accelerating for g/(2|v|) more, one moved
    short of it (g < 0) by braking as before and coming back (the velocity over the step does
    not change).  A target whose tangent keeps changing (a ramp) crosses the curve each step,
    so the map of the whole run has two one-sided derivatives.  The tangent is the derivative
    of the branch taken (units/TANGENTS.md): here, the forward one (measured: forward
    differences 8e-6 from it at δ = 1e-10, converging like sqrt(δ); backward ones 2.4e-3 away;
    central ones, their mean, 1.2e-3)."""
    params = {**MODES["m0_pos_field"], "magnet0_y": -0.005}
    du = lambda t: {"pos_cmd_y": 1.0 + 10.0 * t}  # noqa: E731
    _, tan = run(params, ("",), tangents=True, du=du)
    base, _ = run(params, du=du)
    fw, bw = [], []
    for delta in (1e-6, 1e-8, 1e-10):
        up, _ = run(params, du=du, delta=delta)
        dn, _ = run(params, du=du, delta=-delta)
        scale = np.max(np.abs(up - base)) / delta
        fw.append(float(np.max(np.abs(tan[:, :12] - (up - base) / delta)) / scale))
        bw.append(float(np.max(np.abs(tan[:, :12] - (base - dn) / delta)) / scale))
    RESULTS["braking-curve kink, forward"], RESULTS["braking-curve kink, backward"] = fw[-1], bw[-1]
    assert fw[1] < fw[0] / 4 and fw[2] < fw[1] / 4 and fw[2] < 1e-4, fw
    assert min(bw) > 1e-3, bw  # the other side: a kink, not a wrong tangent


def test_start_at_rest_on_the_target():
    """magnet0_x = pos_cmd_x(0): the arm starts at rest on its target.  Moving magnet0_x by δ
    starts a bang-bang profile of length 2 sqrt(δ/a_max), whose effect is O(δ^1.5): the map is
    differentiable with the tangent of the reference's jump to the target (the limit), and
    central differences converge to it only like sqrt(δ) (2.8e-4 relative at δ = 1e-8 m)."""
    params = {**MODES["m0_pos_field"], "magnet0_x": 0.01}
    _, tan = run(params, ("", "magnet0_x"))
    errs = []
    for dx in (1e-6, 1e-8, 1e-10):
        fd = (_seed_run(params, "magnet0_x", 0.01 + dx)
              - _seed_run(params, "magnet0_x", 0.01 - dx)) / (2 * dx)
        errs.append(float(np.max(np.abs(tan[:, 12:24] - fd)) / np.max(np.abs(fd))))
    RESULTS["start on the target"] = errs[-1]
    assert errs[0] < 5e-2 and errs[1] < errs[0] / 5 and errs[2] < errs[1] / 5, errs


@pytest.mark.parametrize("params, seeds", [
    (dict(mode=0, cmd_kind=0, axis_from_field=True, magnet0_x=0.01), ("", "arm_wn", "", "")),
    (dict(mode=0, cmd_kind=0, axis_from_field=True, magnet0_x=0.01), ("", "", "", "")),
    (dict(mode=0, cmd_kind=0), ("", "axis_tau", "", "")),
])
def test_no_input_tangents_is_the_same_as_zero_input_tangents(params, seeds):
    """Without input tangents the spin-axis target's tangents are skipped (None) unless the arm
    carries non-zero ones: every output and tangent must have the bits of the run given zero
    input tangents, which computes them all."""
    runs = []
    for zero_tangents in (None, {n: [0.0] * 4 for n in INPUT_NAMES}):
        model = RpmActuatorModel(ActuatorParams.from_mapping(params), seeds)
        state, values = model.initial_state(), []
        for k in range(N_STEPS):
            u = ActuatorInputs.from_mapping(actuator_inputs(k * H, ""))
            state, _ = model.step(state, u, H, zero_tangents)
            out, tan = model.all_output_values(state)
            values.append(np.array(out + tan).tobytes())
        runs.append(values)
    assert runs[0] == runs[1]
