"""Tangents through the controller unit (issue 17, units/TANGENTS.md): the unit's output tangents
against central differences of the same unit run with its inputs moved along their tangents or
its own parameter perturbed."""
from __future__ import annotations

import numpy as np
import pytest

from helixcosim.control.controllers import ControllerError, LqrUnit, PidUnit
from helixcosim.control.tangents import N_TAN, TAN_INPUTS, TAN_OUTPUTS

N, H = 60, 1 / 60


def inputs_at(i: int, sine: bool) -> dict[str, float]:
    """A smooth trajectory of the unit's inputs: a robot swimming along x, wandering in y and z,
    its axis turning a little, the magnet following above it."""
    t = i * H
    x = 1e-3 * t
    y = 4e-4 * np.sin(3.1 * t) + 1e-4
    z = -2e-4 * np.cos(2.3 * t)
    psi, th = 0.05 * np.sin(1.7 * t), -0.04 * np.cos(1.3 * t)
    a = np.array([np.cos(th) * np.cos(psi), np.cos(th) * np.sin(psi), np.sin(th)])
    return {"est_x": x, "est_y": y + (5e-4 * np.sin(2 * np.pi * x / 0.05) if sine else 0.0), "est_z": z,
            "axis_x": a[0], "axis_y": a[1], "axis_z": a[2],
            "magnet_x": x - 3e-4 * np.sin(t), "magnet_y": y + 2e-4 * np.cos(t), "magnet_z": 0.082 + 1e-4 * t}


def direction_at(i: int, rng_seed: int = 0) -> dict[str, float]:
    """Input tangents that vary smoothly with time (fixed by the seed)."""
    rng = np.random.default_rng(rng_seed)
    w = rng.normal(size=(len(TAN_INPUTS), 2))
    t = i * H
    return {n: float(w[j, 0] + w[j, 1] * np.sin(2.0 * t + j)) for j, n in enumerate(TAN_INPUTS)}


#: paths the trajectory of inputs_at crosses a piece boundary of: an arc entered from its
#: line, a left corner passed on its inside and a right corner passed round its outside (the
#: waypoint's zero-radius arc), and both with the gain schedule switching to the gel's design
PATHS = {
    "arc": {"ref_kind": 2, "x_start": 3.05e-4, "radius": 2e-3, "sweep": 1.2},
    "left_corner": {"ref_kind": 3, "waypoints": "-0.001 0, 0.000505 0, 0.000505 0.002"},
    "right_corner": {"ref_kind": 3, "waypoints": "-0.001 0, 0.000505 0, 0.000505 -0.002"},
    "scheduled_corner": {"ref_kind": 3, "waypoints": "-0.001 0, 0.000505 0, 0.000505 -0.002",
                         "schedule": True, "interface_x": 4.1e-4},
}


def run(cls, params, delta=0.0, seed_name="", with_tangents=True, sine=False, path=None):
    u = cls("controller")
    start = {"dt": H, **(PATHS[path] if path else {}), **params}
    if sine:
        start.update(ref_kind=1, amplitude=5e-4, wavelength=0.05)
    if with_tangents:
        start["tan0_param"] = seed_name
    u.initialize(start, 0.0)
    outs = []
    for i in range(N):
        vals = inputs_at(i, sine)
        d = direction_at(i)
        if delta:
            vals = {n: vals[n] + delta * d[n] for n in TAN_INPUTS}
        u.set(list(vals), list(vals.values()))
        u.set(["est_valid"], [True])
        if with_tangents and not seed_name:
            u.set([f"tan0_{n}" for n in TAN_INPUTS], [d[n] for n in TAN_INPUTS])
        u.do_step(i * H, H)
        outs.append(u.get(list(TAN_OUTPUTS) + [f"tan0_{n}" for n in TAN_OUTPUTS]))
        run.pieces.append(u.values["ref_piece"])
        run.gel.append(u.values["gel_design"])
    return np.array(outs)


run.pieces, run.gel = [], []


def check(tangent, fd, what, tol=1e-6):
    scale = np.abs(fd).max(axis=0)
    err = np.abs(tangent - fd)
    bad = err > tol * np.maximum(scale, 1e-30) + 1e-13
    assert not bad.any(), (what, (err / np.maximum(scale, 1e-30)).max(axis=0))
    return float((err.max(axis=0) / np.maximum(scale, 1e-30)).max())


@pytest.mark.parametrize("cls", [PidUnit, LqrUnit])
@pytest.mark.parametrize("sine", [False, True])
def test_input_tangents_match_differences(cls, sine):
    base = run(cls, {}, sine=sine)
    d = 1e-7
    plus = run(cls, {}, delta=d, with_tangents=False, sine=sine)
    minus = run(cls, {}, delta=-d, with_tangents=False, sine=sine)
    fd = (plus[:, :len(TAN_OUTPUTS)] - minus[:, :len(TAN_OUTPUTS)]) / (2 * d)
    tangent = base[:, len(TAN_OUTPUTS):]
    assert np.abs(tangent).max() > 0
    check(tangent, fd, f"{cls.__name__} inputs")
    # a tangent off by a factor would be caught
    with pytest.raises(AssertionError):
        check(tangent * (1 + 1e-4), fd, "scaled")


@pytest.mark.parametrize("cls,name", [(PidUnit, "kp"), (PidUnit, "ki"), (PidUnit, "kh"),
                                      (PidUnit, "k_follow"), (PidUnit, "v_ff"), (PidUnit, "p"),
                                      (PidUnit, "bias_yaw"), (PidUnit, "bias_pitch"), (PidUnit, "y_ref"),
                                      (PidUnit, "z_ref"), (LqrUnit, "design_eta1"), (LqrUnit, "p")])
def test_parameter_seeds_match_differences(cls, name):
    u0 = cls("c")
    lam = float(u0.values[name])
    d = 1e-6 * max(abs(lam), 1e-3)
    base = run(cls, {}, seed_name=name)
    plus = run(cls, {name: lam + d}, with_tangents=False)
    minus = run(cls, {name: lam - d}, with_tangents=False)
    fd = (plus[:, :len(TAN_OUTPUTS)] - minus[:, :len(TAN_OUTPUTS)]) / (2 * d)
    tangent = base[:, len(TAN_OUTPUTS):]
    assert np.abs(fd).max() > 0, "the parameter changes nothing in this run"
    check(tangent, fd, f"{cls.__name__} {name}", tol=1e-6 if name != "design_eta1" else 1e-5)


def test_clipped_commands_have_zero_tangent():
    """With a tiny max_angle every angle command is clipped: the angle tangents are then only
    the reference heading's (zero on a line), the derivative of the branch taken."""
    out = run(PidUnit, {"max_angle": 1e-9})
    t = dict(zip(TAN_OUTPUTS, out[:, len(TAN_OUTPUTS):].T))
    assert np.all(t["u_pitch"] == 0.0) and np.all(t["u_yaw"] == 0.0)


@pytest.mark.parametrize("name,msg", [("nosuch", "is not a Real parameter"),
                                      ("closed_loop", "is not a Real parameter"),
                                      ("max_angle", "cannot seed a tangent direction of the PidUnit: a clip"),
                                      ("ref_kind", "is not a Real parameter")])
def test_bad_seed_is_refused(name, msg):
    u = PidUnit("c")
    with pytest.raises(ControllerError, match=msg):
        u.initialize({"dt": H, "tan1_param": name}, 0.0)


def test_tangent_variables_declared_per_direction():
    u = PidUnit("c")
    for k in range(N_TAN):
        assert u.variables[f"tan{k}_param"].type == "String"
        for n in TAN_INPUTS:
            assert u.variables[f"tan{k}_{n}"].causality == "input"
        for n in TAN_OUTPUTS:
            assert f"tan{k}_{n}" in u.outputs()


def test_master_wires_tangents_and_names_what_breaks_them(fmu_dir):
    """A scenario's ``tangents`` set tan<k>_param on the owner, wire tan<k>_* beside every value
    connection whose two ends carry them, record them, and name the connections that do not."""
    import dataclasses

    from helixcosim.cosim.master import run_scenario
    from helixcosim.cosim.scenario import ScenarioError, load_scenario, parse_scenario

    sc = load_scenario("line")
    sc = dataclasses.replace(sc, experiment=dataclasses.replace(sc.experiment, stop=0.3),
                             tangents=("controller.design_eta1",))
    res = run_scenario(sc, fmu_dir=fmu_dir)
    assert res.complete, res.error
    assert np.abs(res.columns["controller.tan0_u_yaw"]).max() > 0   # the seed reaches the commands
    assert "tracker.tan0_est_y" in res.columns and "controller.tan1_u_yaw" not in res.columns
    # tracker -> controller carries tangents; a unit without directions is named, not ignored
    assert not any(b.startswith("tracker.") for b in res.tangent_breaks)
    carried = {"plant", "actuator"} - {b.split(".")[0] for b in res.tangent_breaks}
    for unit in carried:   # once a unit has directions, none of its connections may be listed
        assert not any(b.startswith(unit + ".") or ("-> " + unit + ".") in b for b in res.tangent_breaks)
    bad = dataclasses.replace(sc, tangents=("controller.closed_loop",))
    with pytest.raises(ScenarioError, match="no Real parameter 'closed_loop'"):
        run_scenario(bad, fmu_dir=fmu_dir)
    with pytest.raises(ScenarioError, match="tangents: .* at most 4"):
        parse_scenario({"name": "t", "components": {"plant": {"fmu": "HelixPlant"}},
                        "tangents": ["plant.eta1"] * 5})


@pytest.mark.parametrize("cls", [PidUnit, LqrUnit])
@pytest.mark.parametrize("path", sorted(PATHS))
def test_input_tangents_on_curved_paths_match_differences(cls, path):
    """Issue 18: the nearest-point projection's derivative (∂e_n/∂p = n, ∂h/∂p = κ t/(1 − κ e_n),
    the corner's 1/ρ outside it, 0 where the plan's heading is rate-limited) through the unit,
    on an arc and on waypoint corners, against central differences of the unit alone."""
    run.pieces.clear(), run.gel.clear()
    base = run(cls, {}, path=path)
    pieces, gel = list(run.pieces), list(run.gel)
    assert len(set(pieces)) >= 2, pieces          # the run crosses a piece boundary
    if "scheduled" in path:
        assert 0.0 in gel and 1.0 in gel          # and the schedule switches within it
    d = 1e-7
    plus = run(cls, {}, delta=d, with_tangents=False, path=path)
    minus = run(cls, {}, delta=-d, with_tangents=False, path=path)
    fd = (plus[:, :len(TAN_OUTPUTS)] - minus[:, :len(TAN_OUTPUTS)]) / (2 * d)
    tangent = base[:, len(TAN_OUTPUTS):]
    assert np.abs(tangent).max() > 0
    check(tangent, fd, f"{cls.__name__} {path}")


@pytest.mark.parametrize("cls,name,path", [(PidUnit, "y_ref", "arc"), (PidUnit, "y_ref", "right_corner"),
                                           (PidUnit, "v_ff", "left_corner"),
                                           (LqrUnit, "design_eta_gel", "scheduled_corner"),
                                           (PidUnit, "kp", "scheduled_corner")])
def test_parameter_seeds_on_curved_paths_match_differences(cls, name, path):
    u0 = cls("c")
    lam = float(u0.values[name])
    d = 1e-6 * max(abs(lam), 1e-3)
    base = run(cls, {}, seed_name=name, path=path)
    plus = run(cls, {name: lam + d}, with_tangents=False, path=path)
    minus = run(cls, {name: lam - d}, with_tangents=False, path=path)
    fd = (plus[:, :len(TAN_OUTPUTS)] - minus[:, :len(TAN_OUTPUTS)]) / (2 * d)
    tangent = base[:, len(TAN_OUTPUTS):]
    assert np.abs(fd).max() > 0, "the parameter changes nothing in this run"
    check(tangent, fd, f"{cls.__name__} {name} {path}", tol=1e-6 if not name.startswith("design") else 1e-5)


@pytest.mark.parametrize("cls", [PidUnit, LqrUnit])
def test_anti_windup_tangents_match_differences(cls):
    """anti_windup holds the core's state in a step whose angle command clips (conditional
    integration): its tangent is held too (the derivative of the branch taken).  A limit at 0.8 of
    the largest command clips part of the steps; the tangents then match central differences."""
    free = run(cls, {})
    yaw = np.abs(free[:, list(TAN_OUTPUTS).index("u_yaw")])
    pitch = np.abs(free[:, list(TAN_OUTPUTS).index("u_pitch")])
    lim = 0.8 * max(yaw.max(), pitch.max())
    params = {"anti_windup": True, "max_angle": lim, "max_pitch": lim}
    base = run(cls, params)
    u = cls("c")
    u.initialize({"dt": H, **params}, 0.0)
    clipped = []
    for i in range(N):
        vals = inputs_at(i, False)
        u.set(list(vals), list(vals.values()))
        u.set(["est_valid"], [True])
        u.do_step(i * H, H)
        clipped.append(u._held)
    assert 0 < sum(clipped) < N, sum(clipped)  # both branches are taken
    d = 1e-7
    plus = run(cls, params, delta=d, with_tangents=False)
    minus = run(cls, params, delta=-d, with_tangents=False)
    fd = (plus[:, :len(TAN_OUTPUTS)] - minus[:, :len(TAN_OUTPUTS)]) / (2 * d)
    check(base[:, len(TAN_OUTPUTS):], fd, f"{cls.__name__} anti-windup")
    # and the held state differs from the wound-up one: the option does something
    wound = run(cls, {"max_angle": lim, "max_pitch": lim})
    assert np.abs(wound[:, :len(TAN_OUTPUTS)] - base[:, :len(TAN_OUTPUTS)]).max() > 0


def test_input_tangents_set_through_a_setter_made_before_initialize_are_seen():
    """The master makes its setters once, before the run: a direction whose input tangents come
    through such a setter is computed (the unit notes every setter that names an input tangent),
    and a unit no setter gave input tangents publishes zero tangents."""
    names = [f"tan0_{n}" for n in TAN_INPUTS]
    outs = [f"tan0_{n}" for n in TAN_OUTPUTS]
    got = {}
    for wired in (True, False):
        u = PidUnit("controller")
        set_tangents = u.setter(names) if wired else None
        u.reset()
        u.initialize({"dt": H}, 0.0)
        set_inputs = u.setter(list(TAN_INPUTS) + ["est_valid"])
        for i in range(5):
            vals = inputs_at(i, False)
            set_inputs([vals[n] for n in TAN_INPUTS] + [True])
            if wired:
                d = direction_at(i)
                set_tangents([d[n] for n in TAN_INPUTS])
            u.do_step(i * H, H)
        got[wired] = np.array(u.get(outs))
    assert np.abs(got[True]).max() > 0
    assert not got[False].any()
