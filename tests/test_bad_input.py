"""Long file: the four doors' refusal tables (FMU parameters, FMU inputs, scenario files, command line) in one sweep.

Bad input at the four doors (issue 8, hardening): FMU parameters, FMU inputs during a run,
scenario files and the command line.

Every case checks that the error names the thing and its value, that the host lives on (the
FMU cases run through fmpy in this process and come back as an incomplete result, never as a
crash; the command-line cases exit non-zero with one line on stderr and no traceback), and that
no half-written result file is left behind (results are written as a set through temporary
names, renamed only when all are written).  The bad inputs of ``tests/test_master.py`` (unknown
top-level key, wrong type of ``experiment.stop``, a step that does not divide the experiment,
unknown algorithm, a connection to an unknown unit, an event after the stop, ``decimate = 0``,
an empty sweep, ``paramters``, ``etaa``, a position-mode mismatch, ``plant.xx`` in a
connection, an unclosed TOML table, a missing Python unit, a NaN magnet input, ``eta1 = -2``)
are not repeated here.
"""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from helixcosim.cosim.master import INCOMPLETE_MARKER, run_scenario
from helixcosim.cosim.scenario import Event, ScenarioError, load_scenario, parse_scenario

NAN, INF = math.nan, math.inf


@pytest.fixture(scope="module")
def fmus(fmu_path):
    """The folder holding the three built FMUs."""
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        path = fmu_path(m)
    return path.parent


def partial_files(folder) -> list:
    """Temporary or half-written files anywhere under ``folder``."""
    return [p for p in folder.rglob("*") if ".partial" in p.name or p.name.endswith(".tmp")]


def one_unit(unit: str, model: str, params: dict, stop: float = 0.05, events=()):
    """A scenario of one FMU alone; parameters and events set after parsing, so that values the
    scenario parser refuses (NaN, inf) reach the FMU itself."""
    sc = parse_scenario({"name": f"bad-{unit}", "experiment": {"stop": stop, "step": 0.01},
                         "components": {unit: {"fmu": model}}})
    c = sc.components[unit]
    return replace(sc, components={unit: replace(c, parameters=dict(params))}, events=tuple(events))


def check_incomplete(res, out, must: list[str], t_last: float | None) -> None:
    """The run failed with every substring of ``must`` in its error, kept its rows up to
    ``t_last`` and writes complete files that say incomplete."""
    assert not res.complete
    for m in must:
        assert m in res.error, (m, res.error)
    if t_last is None:
        assert len(res.columns.get("time", [])) <= 1
    else:
        assert res.columns["time"][-1] == pytest.approx(t_last)
    paths = res.write(out)
    doc = json.loads(paths["summary"].read_text())
    assert doc["complete"] is False and doc["error"] == res.error
    assert (out / INCOMPLETE_MARKER).read_text().startswith("incomplete run: ")
    assert sorted(p.name for p in out.iterdir()) == sorted([INCOMPLETE_MARKER, "results.csv", "results.npz",
                                                            "summary.json"])
    assert partial_files(out) == []


# ------------------------------------------------------------------ (a) FMU parameters
PLANT, ACT, TRACK = ("plant", "HelixPlant"), ("actuator", "RpmActuator"), ("tracker", "Tracker")
INIT = "fmi2ExitInitializationMode failed at t = 0 s"
STEP0 = "fmi2DoStep failed at t = 0 s"
#: the plant's magnet as a point (no body, so no contact ends the run: today's refusals)
POINT = {"magnet_radius": 0.0, "magnet_height": 0.0}

PARAMETER_CASES = [
    # (unit, parameters, call, substrings naming the thing and the value)
    (PLANT, {"eta1": 0.0}, INIT, ["eta1 = 0.0 must be a positive finite number"]),
    (PLANT, {"m_head": -6.23e-4}, INIT, ["m_head = -0.000623 must be a positive"]),
    (PLANT, {"rho2": NAN}, INIT, ["rho2 = nan must be a positive finite number"]),
    (PLANT, {"length": INF}, INIT, ["length = inf must be a positive finite number"]),
    (PLANT, {"n_segments": 2}, INIT, ["n_segments = 2 must be an integer in [4, 100000]"]),
    (PLANT, {"drag_model": 2}, INIT, ["drag_model = 2 must be 0 or 1"]),
    (PLANT, {"beta0": math.pi / 2}, INIT, [f"beta0 = {math.pi / 2!r} is at the Euler-angle singularity"]),
    # inconsistent: turns closer than the filament's thickness (new refusal)
    (PLANT, {"pitch": 1e-4}, INIT, ["pitch = 0.0001 must be at least 2 filament_radius = 0.00012"]),
    # out of range: a step needing 1e10 RK4 substeps would stall in one fmi2DoStep (new refusal)
    (PLANT, {"max_step": 1e-12}, STEP0, ["max_step = 1e-12 s needs 10000000000 RK4 substeps"]),
    # out of range: a viscosity a million times below any liquid's makes the dynamics far faster
    # than the RK4 substep (new refusal; before, the robot was thrown metres away)
    (PLANT, {"eta1": 1e-6, "eta2": 1e-6}, STEP0, ["the RK4 substeps cannot meet the tolerance",
                                                  "within max_substeps = 20000", "error estimate",
                                                  "from the magnet's centre"]),
    (ACT, {"moment": 0.0}, INIT, ["moment = 0.0 must be > 0"]),
    (ACT, {"p": -0.075}, INIT, ["p = -0.075 must be > 0"]),
    (ACT, {"f": NAN}, INIT, ["f = nan is not finite"]),
    (ACT, {"gear_ratio": INF}, INIT, ["gear_ratio = inf is not finite"]),
    (ACT, {"f": 30.0}, INIT, ["f = 30.0 Hz needs a motor speed of 697.434 rad/s", "motor_speed_max"]),
    (ACT, {"mode": 7}, INIT, ["mode = 7 is not one of (0, 1, 2, 3)"]),
    (ACT, {"ws_xmin": 0.5}, INIT, ["ws_xmin = 0.5 must be < ws_xmax = 0.5"]),
    (ACT, {"mode": 2, "offset_x": 1.0}, INIT, ["offset_x/y/z = [1.0, 0.0, 1.0] is not perpendicular to x"]),
    (ACT, {"mode": 1, "robot0_x": 2.0}, INIT, ["start x = 2.0 m is outside the workspace"]),
    (TRACK, {"cam1_latency": NAN}, INIT, ["cam1_latency = nan must be a finite number >= 0"]),
    (TRACK, {"cam2_fov": INF}, INIT, ["cam2_fov = inf must be a finite number > 0"]),
    (TRACK, {"cam1_p_outlier": 1.5}, INIT, ["cam1_p_outlier = 1.5 must be a probability in [0, 1]"]),
    (TRACK, {"seed": -3}, INIT, ["seed = -3 must be an integer >= 0"]),
    # less than one pixel (new refusal)
    (TRACK, {"cam1_resolution": 0.5}, INIT, ["cam1_resolution = 0.5 must be a finite number >= 1 [px]"]),
    # 1.7e7 frames held in memory (new refusal; before, the process ran out of memory)
    (TRACK, {"cam1_fps": 1e9}, INIT, ["cam1_fps * cam1_latency = 1000000000.0 Hz * 0.016666666666666666 s"]),
    # 1e6 frames in one step (new refusal; before, a stall in one fmi2DoStep)
    (TRACK, {"cam2_fps": 1e8, "cam2_latency": 0.0}, STEP0,
     ["cam2_fps = 100000000.0 Hz would take 1e+06 frames in the step"]),
]


@pytest.mark.parametrize("unit,params,call,must", PARAMETER_CASES,
                         ids=[f"{u[1]}-{'-'.join(f'{k}={v}' for k, v in p.items())}"
                              for u, p, _, _ in PARAMETER_CASES])
def test_fmu_parameter_refused(fmus, tmp_path, private_tmp, unit, params, call, must):
    name, model = unit
    res = run_scenario(one_unit(name, model, params), fmu_dir=fmus)
    check_incomplete(res, tmp_path / "out", [f"{name}: {call}", *must], t_last=None if call == INIT else 0.0)
    assert list(private_tmp.iterdir()) == []  # the instance was freed, its files removed


# ------------------------------------------------------------- (b) FMU inputs during a run
def ev(target, value, t=0.02):
    return Event(t, target, value)


INPUT_CASES = [
    # (unit, parameters, events, substrings); the refusal is at the event's step, t = 0.02 s
    (PLANT, {}, [ev("plant.magnet_vy", NAN)], ["magnet_vy = nan is not finite"]),
    (PLANT, {}, [ev("plant.magnet_z", INF)], ["magnet_z = inf is not finite"]),
    (PLANT, {"position_mode": 0}, [ev("plant.magnet_z", 0.0)],
     ["actuator magnet at [0.0, 0.0, 0.0] m is at the robot's head"]),
    (PLANT, {}, [ev("plant.magnet_my", 0.0)],
     ["actuator dipole moment (magnet_mx, magnet_my, magnet_mz) = [0.0, 0.0, 0.0] is zero"]),
    # a point magnet (no body) teleported from 75 mm to 3 mm above the robot: a field above
    # 0.1 T pulls the robot onto it; the error control (step doubling) refines to max_substeps and
    # refuses the step naming the distance (the fixed policy's next state had the robot 0.8 m away,
    # a jump its own FSAL estimate alone did not see)
    (PLANT, {"position_mode": 0, **POINT}, [ev("plant.magnet_z", 0.003)],
     ["the RK4 substeps cannot meet the tolerance", "within max_substeps = 20000",
      "from the magnet's centre"]),
    # ... and to 2 cm with the substeps capped at two: the error estimate cannot be met
    (PLANT, {"position_mode": 0, "max_substeps": 2, **POINT}, [ev("plant.magnet_z", 0.02)],
     ["the RK4 substeps cannot meet the tolerance", "within max_substeps = 2",
      "from the magnet's centre"]),
    (ACT, {"use_f_cmd": True}, [ev("actuator.f_cmd", INF)], ["f_cmd = inf is not finite"]),
    (ACT, {}, [ev("actuator.robot_x", NAN)], ["robot_x = nan is not finite"]),
    (ACT, {}, [ev("actuator.robot_x", 1.0)], ["x = 1.0 m is outside the workspace [ws_xmin, ws_xmax]"]),
    (ACT, {"mode": 0, "cmd_kind": 1}, [ev("actuator.pos_cmd_x", 2.0)],
     ["pos_cmd_x = 2.0 m is outside the workspace"]),
    (TRACK, {}, [ev("tracker.x", NAN)], ["x = nan is not finite"]),
    (TRACK, {}, [ev("tracker.alpha", -INF)], ["alpha = -inf is not finite"]),
]


@pytest.mark.parametrize("unit,params,events,must", INPUT_CASES,
                         ids=[f"{u[1]}-{e[0].target.split('.')[1]}={e[0].value}" for u, _, e, _ in INPUT_CASES])
def test_fmu_input_refused_mid_run(fmus, tmp_path, private_tmp, unit, params, events, must):
    name, model = unit
    res = run_scenario(one_unit(name, model, params, events=events), fmu_dir=fmus)
    check_incomplete(res, tmp_path / "out", [f"{name}: fmi2DoStep failed at t = 0.02 s", *must],
                     t_last=0.02)  # the rows up to the refused step
    assert list(private_tmp.iterdir()) == []


def test_refused_step_leaves_the_state_and_the_host_usable(fmus):
    """After a refused teleport the recorded state is the last good one (no jump), and the
    process runs the same FMU again normally."""
    sc = one_unit("plant", "HelixPlant", {"position_mode": 0, "max_substeps": 2, **POINT}, stop=0.05,
                  events=[ev("plant.magnet_z", 0.02)])
    sc = replace(sc, outputs=replace(sc.outputs, variables=("plant.x", "plant.z", "plant.alpha")))
    res = run_scenario(sc, fmu_dir=fmus)
    assert not res.complete
    assert "cannot meet the tolerance" in res.error, res.error
    assert max(abs(res.columns["plant.z"]).max(), abs(res.columns["plant.x"]).max()) < 1e-4
    again = run_scenario(replace(sc, events=()), fmu_dir=fmus)
    assert again.complete, again.error


def test_a_magnet_teleported_onto_the_robot_ends_the_run_at_its_body(fmus):
    """With the magnet's body (the default 35 mm x 20 mm disk), the same teleport puts the robot
    inside the disk: the plant ends its run (terminated, outcome 1 reached_magnet) at the step
    of the event and holds its state; no field inside the body is evaluated."""
    sc = one_unit("plant", "HelixPlant", {"position_mode": 0}, stop=0.05,
                  events=[ev("plant.magnet_z", 0.003)])
    res = run_scenario(sc, fmu_dir=fmus)
    assert res.error is None, res.error
    term, outcome = res.columns["plant.terminated"], res.columns["plant.outcome"]
    assert term[0] == 0 and term[-1] == 1 and outcome[-1] == 1
    assert res.columns["plant.valid"][-1] == 1
    assert res.columns["plant.outcome_time"][-1] == pytest.approx(0.02)
    z = res.columns["plant.z"]
    assert z[-1] == z[-2]  # held


def test_a_jump_within_max_substeps_is_followed(fmus):
    """A point magnet teleported from 75 mm to 2 cm: the error control refines the RK4 substeps
    instead of the step being refused, and the state stays finite and near the magnet."""
    sc = one_unit("plant", "HelixPlant", {"position_mode": 0, **POINT}, stop=0.05,
                  events=[ev("plant.magnet_z", 0.02)])
    sc = replace(sc, outputs=replace(sc.outputs, variables=("plant.x", "plant.z", "plant.n_rhs")))
    res = run_scenario(sc, fmu_dir=fmus)
    assert res.complete, res.error
    assert res.columns["plant.n_rhs"][-1] > 4 * 2 * 5  # more than ceil(h / max_step) = 2 per step
    assert abs(res.columns["plant.z"]).max() < 0.02 and abs(res.columns["plant.x"]).max() < 0.02


def test_low_viscosity_is_refined_by_the_error_control_and_converges(fmus):
    """At 0.1 Pa s the default max_step (5 ms) is beyond RK4's stability: the error estimate
    rejects the first attempts and the plant refines the substeps (no refinement warning: it is
    the tolerance that decides), and the run agrees with one at a tenth of max_step.  The robot
    then swims at centimetres per second, a Reynolds number above 0.1: the one warning is the
    plant saying its results leave the Stokes regime (valid false, outcome 2)."""
    from helixcosim.cosim.units import FmuUnit

    def run(max_step):
        unit = FmuUnit(fmus / "HelixPlant.fmu", "plant")
        try:
            unit.initialize({"eta1": 0.1, "eta2": 0.1, "max_step": max_step}, 0.0, 0.3)
            rows = []
            for k in range(30):
                unit.do_step(k * 0.01, 0.01)
                rows.append(unit.get(["x", "z", "beta", "n_rhs", "substeps", "error_estimate", "valid",
                                      "outcome"]))
            return np.array(rows), [m for s_, m in unit.messages if s_ == 1]
        finally:
            unit.free()

    coarse, warnings = run(5e-3)
    assert coarse[-1, 3] > 5 * 2 * 30 and np.all(np.isfinite(coarse))
    assert coarse[:, 4].max() > 2 and coarse[:, 5].max() <= 1.0
    assert len(warnings) == 1 and "Reynolds number" in warnings[0], warnings
    assert coarse[-1, 6] == 0 and coarse[-1, 7] == 2  # invalid, outcome 2 (reynolds)
    more, _ = run(5e-4)
    scale = np.abs(more[:, :3]).max(axis=0)
    assert np.all(np.abs(coarse[:, :3] - more[:, :3]).max(axis=0) < 1e-3 * scale)


# ------------------------------------------------------------------- (c) scenario files
COMPONENTS = """
[components.plant]
fmu = "HelixPlant"
[components.actuator]
fmu = "RpmActuator"
"""
HEAD = '[experiment]\nstop = 0.05\nstep = 0.01\n'

FILE_CASES = [
    # (text of the TOML file, substrings) -- refused when the file is loaded
    (HEAD + COMPONENTS + "[outputs]\ndecimat = 2\n", ["outputs.decimat: unknown key"]),
    (HEAD + COMPONENTS + "[[events]]\ntime = 0.01\ntarget = \"actuator.f_cmd\"\nvalue = 1.0\nrmp = 0.1\n",
     ["events[0].rmp: unknown key"]),
    (HEAD + COMPONENTS.replace('fmu = "RpmActuator"', 'fmu = "RpmActuator"\nevery = "2"'),
     ["components.actuator.every: '2' must be a number"]),
    (HEAD + COMPONENTS.replace('fmu = "RpmActuator"', 'fmu = "RpmActuator"\nevery = 1.5'),
     ["components.actuator.every: 1.5 must be an integer"]),
    (HEAD + COMPONENTS + "[components.plant.parameters]\neta1 = \"five\"\n",
     ["components.plant.parameters.eta1: 'five' must be a number or a boolean"]),
    (HEAD + COMPONENTS + "[components.plant.parameters]\neta1 = nan\n",
     ["components.plant.parameters.eta1: nan must be finite"]),
    (HEAD + COMPONENTS + "[components.tracker]\nevery = 2\n", ["components.tracker.fmu: None must be a built-in"]),
    ("[experiment]\nstop = 0.05\nstep = inf\n" + COMPONENTS, ["experiment.step: inf must be finite"]),
    ("[experiment]\nstart = 1.0\nstop = 0.5\n" + COMPONENTS,
     ["experiment.stop: 0.5 must be greater than experiment.start = 1.0"]),
    ("[experiment]\nstop = 0.05\nstep = 0.01\ntimeout = 0\n" + COMPONENTS, ["experiment.timeout: 0 must be > 0"]),
    ("[experiment]\nstop = 0.05\nstep = 0.01\norder = [\"plant\", \"tracker\"]\n" + COMPONENTS,
     ["experiment.order: ['plant', 'tracker'] must list every component once"]),
    (HEAD + COMPONENTS + "[[events]]\ntime = -0.5\ntarget = \"actuator.f_cmd\"\nvalue = 1.0\n",
     ["events[0].time: -0.5 is outside the experiment [0.0, 0.05] s"]),
    (HEAD + COMPONENTS + "[[events]]\ntime = 0.01\ntarget = \"actuator.f_cmd\"\nvalue = 1.0\nramp = -0.5\n",
     ["events[0].ramp: -0.5 must be >= 0"]),
    (HEAD + COMPONENTS + "[sweep]\n\"camera.f\" = [1.0, 2.0]\n", ["sweep.camera.f: 'camera.f' names unit 'camera'"]),
    ('extends = "fig99"\n', ["extends: 'fig99' is not a built-in scenario"]),
    (HEAD + COMPONENTS + "[components.plant.parameters]\neta1 = 1.0\neta1 = 2.0\n",
     ["bad.toml: malformed TOML: Cannot overwrite a value (at line 11, column 11)"]),
    ("components = 3\n" + HEAD, ["components: 3 must be a table with at least one component"]),
]

RUN_CASES = [
    # (text, substrings) -- loaded fine, refused when the run starts (names checked against the FMUs)
    (HEAD + COMPONENTS.replace('"RpmActuator"', '"RpmActuatr"'),
     ["components.actuator.fmu: 'RpmActuatr' is neither a built-in model (HelixPlant, RpmActuator, Tracker, HelixPlantNative) "
      "nor an existing .fmu file"]),
    (HEAD + COMPONENTS.replace('"RpmActuator"', '"no/such/file.fmu"'),
     ["components.actuator.fmu: 'no/such/file.fmu' is neither a built-in model"]),
    (HEAD + COMPONENTS + '[[connections]]\nfrom = "plant.x"\nto = "actuator.robot_w"\n',
     ["connections: 'actuator.robot_w': RpmActuator has no variable 'robot_w'"]),
    (HEAD + COMPONENTS + '[[connections]]\nfrom = "actuator.robot_x"\nto = "plant.magnet_x"\n',
     ["connections: 'actuator.robot_x' is an input, expected an output"]),
    (HEAD + COMPONENTS + '[[events]]\ntime = 0.01\ntarget = "plant.x"\nvalue = 1.0\n',
     ["events[0].target: 'plant.x' is not an input or tunable parameter of HelixPlant"]),
    (HEAD + COMPONENTS + '[outputs]\nvariables = ["plant.speed"]\n',
     ["outputs.variables[0]: 'plant.speed': HelixPlant has no such variable"]),
    (HEAD + COMPONENTS + "[components.actuator.parameters]\nmagnet_x = 1.0\n",
     ["components.actuator.parameters.magnet_x: 1.0 cannot be set: magnet_x is an output"]),
]


@pytest.mark.parametrize("text,must", FILE_CASES, ids=[m[0].split(":")[0] for _, m in FILE_CASES])
def test_scenario_file_refused(tmp_path, text, must):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    for m in must:
        assert m in str(exc.value), (m, str(exc.value))


@pytest.mark.parametrize("text,must", RUN_CASES, ids=[m[0].split(":")[0][:40] for _, m in RUN_CASES])
def test_scenario_refused_when_run(fmus, tmp_path, private_tmp, text, must):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    sc = load_scenario(p)
    with pytest.raises(ScenarioError) as exc:
        run_scenario(sc, fmu_dir=fmus)
    for m in must:
        assert m in str(exc.value), (m, str(exc.value))
    assert list(private_tmp.iterdir()) == []  # the units loaded before the refusal were freed


@pytest.mark.parametrize("content,must", [
    (b"\xff\xfe[experiment]\n", "is not UTF-8 text"),
    (None, "is a directory, not a file"),
])
def test_unreadable_scenario_file(tmp_path, content, must):
    p = tmp_path / "odd.toml"
    if content is None:
        p.mkdir()
    else:
        p.write_bytes(content)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    assert f"scenario: {str(p)!r} {must}" in str(exc.value)


def test_not_an_fmu_file(tmp_path):
    fake = tmp_path / "fake.fmu"
    fake.write_text("not a zip")
    sc = parse_scenario({"experiment": {"stop": 0.05, "order": ["x"]}, "components": {"x": {"fmu": str(fake)}}})
    with pytest.raises(ScenarioError) as exc:
        run_scenario(sc)
    assert f"components.x.fmu: {str(fake)!r} cannot be loaded as an FMU: BadZipFile" in str(exc.value)


@pytest.mark.parametrize("step,must", [(0.0, "step: 0.0 must be a positive finite number"),
                                       (NAN, "step: nan must be a positive finite number"),
                                       (-0.01, "step: -0.01 must be a positive finite number"),
                                       (0.03, "step: 0.03 must divide the experiment")])
def test_step_override_refused(step, must):
    sc = one_unit("plant", "HelixPlant", {})
    with pytest.raises(ScenarioError) as exc:
        run_scenario(sc, step=step)
    assert must in str(exc.value)


# -------------------------------------------------------------------- (d) command line
def cli(args, cwd, timeout=300):
    proc = subprocess.run([sys.executable, "-m", "helixcosim.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)
    return proc.returncode, proc.stdout, proc.stderr


def one_line_error(rc, stderr, must: list[str], code: int | None = None) -> None:
    assert rc != 0 and (code is None or rc == code), (rc, stderr)
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    for m in must:
        assert m in lines[0], (m, lines[0])


SWEEP = HEAD + '[components.actuator]\nfmu = "RpmActuator"\n[sweep]\n"actuator.f" = [2.0, 3.0]\n'
CLI_CASES = [
    # (arguments, files to create {name: text}, exit status, substrings)
    (["run", "nosuch"], {}, 2, ["scenario: 'nosuch' is not a built-in scenario"]),
    (["run", "missing.toml"], {}, 2, ["scenario: 'missing.toml' does not exist"]),
    (["run", "bad.toml"], {"bad.toml": "[experiment\n"}, 2, ["scenario error: bad.toml: malformed TOML"]),
    (["run", "fig2", "--step", "abc"], {}, 2, ["argument --step: invalid float value: 'abc'"]),
    (["run", "fig2", "--step", "0"], {}, 2, ["step: 0.0 must be a positive finite number"]),
    (["run", "fig2", "--step", "-0.01"], {}, 2, ["step: -0.01 must be a positive finite number"]),
    (["run", "fig2", "--step", "nan"], {}, 2, ["step: nan must be a positive finite number"]),
    (["run", "fig2", "--step", "0.007"], {}, 2, ["step: 0.007 must divide the experiment"]),
    (["run", "fig2", "--jobs", "two"], {}, 2, ["argument --workers/--jobs: invalid int value: 'two'"]),
    (["run", "fig2", "--out", "afile"], {"afile": "x"}, 2, ["--out: 'afile' exists and is not a folder"]),
    (["run", "fig2", "--out", "afile/sub"], {"afile": "x"}, 2,
     ["--out: 'afile/sub' cannot be created: Not a directory"]),
    (["run", "sweep.toml", "--jobs", "0", "--out", "res"], {"sweep.toml": SWEEP}, 2,
     ["--workers 0 must be an integer >= 1"]),
    (["run", "--bogus"], {}, 2, ["unrecognized arguments: --bogus"]),
    # issue 16: usage and scenario errors of every subcommand are exit 2, nothing written
    (["closed-loop", "nosuch"], {}, 2, ["scenario error: scenario: 'nosuch' is not a built-in scenario"]),
    (["closed-loop", "--controller", "xyz"], {}, 2, ["--controller: 'xyz' must be pid, lqr, mpc or module:attr"]),
    (["closed-loop", "plain.toml"], {"plain.toml": 'extends = "fig2"\n'}, 2,
     ["scenario 'plain.toml' has no component 'controller'"]),
    (["export-fmu", "fig2", "--step", "-1", "--out", "s.fmu"], {}, 2,
     ["--step: -1.0 must be a positive finite number"]),
    (["export-fmu", "fig2", "--step", "0.003", "--out", "s.fmu"], {}, 2,
     ["--step: 0.003 s must divide the scenario's step experiment.step = 0.01 s"]),
    (["run", "fig2", "--fmu-dir", "afile", "--out", "res"], {"afile": "x"}, 2,
     ["--fmu-dir 'afile' exists and is not a folder"]),
    (["run", "tiny.toml", "--out", "res"], {"tiny.toml": 'name = "t"\n[experiment]\nstep = 1e-320\n'}, 2,
     ["experiment.step: 1e-320 gives inf steps"]),
    (["run", "big.toml", "--out", "res"], {"big.toml": 'name = "t"\n[experiment]\nstop = 1e9\n'}, 2,
     ["experiment.step: 0.01 gives 1e+11 steps"]),
    (["run", "ext.toml", "--out", "res"], {"ext.toml": 'extends = "sub/nosuch.toml"\n'}, 2,
     ["extends: 'sub/nosuch.toml' is not a built-in scenario nor an existing .toml file"]),
    (["gsa", "fig2", "--params", "plant.eta1=3:8", "--scheduler", "not a url", "--out", "g"], {}, 2,
     ["--scheduler 'not a url' is not a scheduler address"]),
    (["gsa", "fig2", "--params", "plant.eta1=3:8", "--workers", "0", "--out", "g"], {}, 2,
     ["--workers 0 must be an integer >= 1"]),
    (["sensitivity", "fig5", "--jobs", "0", "--out", "s"], {}, 2, ["--workers 0 must be an integer >= 1"]),
    (["run", "c.toml", "--out", "res"], {"c.toml": 'extends = "fig2"\nconnections = 5\n'}, 2,
     ["connections: 5 must be an array of tables ([[connections]] entries)"]),
    (["run", "e.toml", "--out", "res"], {"e.toml": 'extends = "fig2"\nevents = 5\n'}, 2,
     ["events: 5 must be an array of tables ([[events]] entries)"]),
    (["run", "o.toml", "--out", "res"], {"o.toml": 'extends = "fig2"\n[experiment]\norder = ["plant", ["actuator"]]\n'},
     2, ["experiment.order: ['plant', ['actuator']] must list every component once"]),
    (["frobnicate"], {}, 2, ["invalid choice: 'frobnicate'"]),
    ([], {}, 2, ["the following arguments are required: COMMAND"]),
    (["build", "--only", "Nope"], {}, 2, ["unknown FMU 'Nope'"]),
    (["build", "--out", "afile"], {"afile": "x"}, 2, ["--out: 'afile' exists and is not a folder"]),
    # the step is checked before the results folder is made (it used to be left empty)
    (["run", "fig2", "--step", "1e-320"], {}, 2, ["step: 1e-320 gives inf steps, more than experiment.max_steps"]),
    (["run", "fig2", "--timeout", "-1"], {}, 2, ["--timeout -1.0 must be a positive number of seconds"]),
    (["run", "wide.toml", "--out", "res"],
     {"wide.toml": 'extends = "fig2"\n[sweep]\n"plant.eta1" = ' + str([1.0 + i for i in range(400)])
      + '\n"actuator.f" = ' + str([1.0 + i / 100 for i in range(300)]) + "\n"}, 2,
     ["sweep: '400 x 300 values' gives 120000 runs, more than experiment.max_runs = 1e+05"]),
    (["reproduce", "--out", "afile"], {"afile": "x"}, 2, ["--out: 'afile' exists and is not a folder"]),
    (["reproduce", "--workers", "0"], {}, 2, ["--workers 0 must be an integer >= 1"]),
    (["reproduce", "--fmu-dir", "afile"], {"afile": "x"}, 2, ["--fmu-dir 'afile' exists and is not a folder"]),
    (["sensitivity", "nosuch"], {}, 2, ["scenario: 'nosuch' is not a built-in scenario"]),
    (["sensitivity", "--params", "viscosity"], {}, 2, ["params: 'viscosity' is not one of"]),
    (["sensitivity", "--out", "afile"], {"afile": "x"}, 2, ["--out: 'afile' exists and is not a folder"]),
    (["sensitivity", "--tol", "-1"], {}, 2, ["tol: -1.0 must be a relative tolerance in (0, 1)"]),
    (["sensitivity", "--tol", "nan"], {}, 2, ["tol: nan must be a relative tolerance in (0, 1)"]),
    (["sensitivity", "--eps", "0.5"], {}, 2, ["eps: 0.5 must be in (0, 0.1)"]),
    (["export-fmu", "nosuch"], {}, 2, ["scenario: 'nosuch' is not a built-in scenario"]),
    (["export-fmu", "--out", "adir"], {"adir/keep": "x"}, 2, ["--out: 'adir' is a folder"]),
    (["export-ssp", "nosuch"], {}, 2, ["scenario: 'nosuch' is not a built-in scenario"]),
    (["export-ssp", "--out", "nodir/x.ssp"], {}, 2, ["--out: 'nodir/x.ssp': its folder", "does not exist"]),
    (["gsa", "nosuch", "--params", "actuator.f=3:7"], {}, 2, ["scenario: 'nosuch' is not a built-in scenario"]),
    (["gsa", "fig2", "--params", "bad"], {}, 2, ["--params entry 'bad': expected NAME=LOW:HIGH"]),
    (["gsa", "fig2", "--params", "actuator.f=3:7", "--out", "afile"], {"afile": "x"}, 2,
     ["--out: 'afile' exists and is not a folder"]),
    (["gsa", "fig2", "--params", "actuator.f=3:7", "--n", str(2**30)], {}, 2,
     ["the design has 3221225472 runs, more than --max-runs 100000"]),
    (["closed-loop", "--out", "afile"], {"afile": "x"}, 2, ["--out: 'afile' exists and is not a folder"]),
    (["closed-loop", "--robustness", "eta2"], {}, 2, ["--robustness 'eta2': give 1 to 4 'unit.parameter' names"]),
    (["closed-loop", "--robustness", "plant.nosuch", "--stop", "0.1"], {}, 2,
     ["tangents[0]: 'plant.nosuch': HelixPlant has no Real parameter 'nosuch'"]),
    (["closed-loop", "--stop", "-1"], {}, 2, ["experiment.stop: -1.0 must be greater than experiment.start"]),
]


@pytest.mark.parametrize("args,files,code,must", CLI_CASES, ids=[" ".join(a) for a, _, _, _ in CLI_CASES])
def test_cli_refuses_in_one_line(tmp_path, args, files, code, must):
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    before = set(tmp_path.rglob("*"))
    rc, out, err = cli(args, tmp_path)
    one_line_error(rc, err, must, code)
    made = sorted(set(tmp_path.rglob("*")) - before)
    assert made == []  # nothing written, not even an empty results folder


def test_every_subcommand_has_its_refusals_swept():
    """A new subcommand must come with its usage and scenario errors in CLI_CASES (exit 2)."""
    from helixcosim.cli import make_parser
    sub = next(a for a in make_parser()._actions if a.dest == "command")
    swept = {a[0] for a, _, code, _ in CLI_CASES if a and code == 2}
    assert set(sub.choices) <= swept, set(sub.choices) - swept


def test_the_step_bound_is_raised_in_the_scenario():
    """experiment.max_steps raises the 1e8 bound (the refusal names it): the check passes and the
    run would take 1e11 steps; nothing is run here."""
    from helixcosim.cosim.master import check_step
    base = {"name": "t", "components": {"plant": {"fmu": "HelixPlant"}}}
    with pytest.raises(ScenarioError, match=r"gives 1e\+11 steps over stop - start = 1000000000.0 s, more than "
                                            r"experiment.max_steps = 1e\+08 \(set experiment.max_steps"):
        parse_scenario({**base, "experiment": {"stop": 1e9}})
    sc = parse_scenario({**base, "experiment": {"stop": 1e9, "max_steps": 1e12}})
    assert check_step(sc) == 100_000_000_000
    with pytest.raises(ScenarioError, match=r"step: 1e-05 gives 1e\+14 steps"):
        check_step(sc, 1e-5)
    with pytest.raises(ScenarioError, match="experiment.max_steps: -1"):
        parse_scenario({**base, "experiment": {"max_steps": -1}})


def test_cli_refused_parameter_writes_complete_files_marked_incomplete(fmus, tmp_path):
    (tmp_path / "bad.toml").write_text(HEAD + COMPONENTS + "[components.plant.parameters]\neta1 = -2.0\n")
    rc, out, err = cli(["run", "bad.toml", "--out", "res", "--quiet", "--fmu-dir", str(fmus)], tmp_path)
    one_line_error(rc, err, ["run incomplete: plant: fmi2ExitInitializationMode failed at t = 0 s",
                             "eta1 = -2.0 must be a positive finite number"], code=1)
    res = tmp_path / "res"
    assert json.loads((res / "summary.json").read_text())["complete"] is False
    assert "eta1 = -2.0" in (res / INCOMPLETE_MARKER).read_text()
    assert partial_files(res) == []


def test_extends_names_a_toml_file_relative_to_the_extending_file(tmp_path, fmus):
    """issue 16, case 13: ``extends`` takes a .toml path (absolute, or relative to the file that
    names it), not only a built-in name."""
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "short.toml").write_text('extends = "fig2"\nname = "short"\n[experiment]\nstop = 0.2\n')
    (tmp_path / "rel.toml").write_text('extends = "sub/short.toml"\nname = "rel"\n')
    (tmp_path / "abs.toml").write_text(f'extends = "{tmp_path / "rel.toml"}"\nname = "abs"\n')
    from helixcosim.cosim.scenario import load_scenario
    sc = load_scenario(tmp_path / "abs.toml")
    assert sc.name == "abs" and sc.experiment.stop == 0.2 and "plant" in sc.components


def test_closed_loop_file_extends_line_and_a_failing_controller_says_why(tmp_path, fmus):
    """issue 16, cases 3 and 9: a closed-loop file that ``extends = "line"`` runs; a user
    controller that raises gives exit 1 and its error on stderr, not a silent RMS of 0."""
    (tmp_path / "mine.toml").write_text('extends = "line"\nname = "mine"\n[experiment]\nstop = 0.5\n')
    rc, out, err = cli(["closed-loop", "mine.toml", "--out", "ok", "--quiet"], tmp_path)
    assert rc == 0, err
    assert json.loads((tmp_path / "ok" / "metrics.json").read_text())["closed"]["complete"] is True
    (tmp_path / "bad.py").write_text("def make(*a, **k):\n    raise RuntimeError('controller exploded')\n")
    env_cli = subprocess.run([sys.executable, "-m", "helixcosim.cli", "closed-loop", "mine.toml",
                              "--controller", "bad:make", "--out", "bad"], cwd=tmp_path,
                             capture_output=True, text=True, timeout=300,
                             env={**__import__("os").environ, "PYTHONPATH": str(tmp_path)})
    assert env_cli.returncode == 1
    assert "the closed-loop run failed: controller: initialize failed at t = 0 s: RuntimeError: controller " \
           "exploded" in env_cli.stderr
    assert "RMS 0.00" not in env_cli.stdout and "failed, no metrics" in env_cli.stdout


def test_a_result_set_is_replaced_whole_or_not_at_all(tmp_path):
    """issue 16, cases 5 and 6: a folder named summary.json in --out refuses the new set before
    any file is replaced; a complete run whose write fails keeps the INCOMPLETE marker that
    agrees with the old summary."""
    from helixcosim.cosim.master import INCOMPLETE_MARKER, RunResult
    from helixcosim.cosim.scenario import load_scenario
    sc = load_scenario("fig2")
    cols = {"time": np.arange(3) * 0.01, "plant.x": np.ones(3)}
    out = tmp_path / "out"
    RunResult(sc, cols, False, "old failure").write(out)
    old = {p.name: p.read_bytes() for p in out.iterdir()}
    (out / "summary.json").unlink()
    (out / "summary.json").mkdir()
    with pytest.raises(IsADirectoryError, match="summary.json is a folder"):
        RunResult(sc, {**cols, "plant.x": np.zeros(3)}, True).write(out)
    assert (out / "results.csv").read_bytes() == old["results.csv"]  # nothing replaced
    assert (out / INCOMPLETE_MARKER).is_file()
    (out / "summary.json").rmdir()
    RunResult(sc, cols, False, "old failure").write(out)
    import helixcosim.cosim.master as master

    def failing(files):
        raise OSError("file size limit exceeded")
    real = master.write_atomic_set
    master.write_atomic_set = failing
    try:
        with pytest.raises(OSError):
            RunResult(sc, cols, True).write(out)
    finally:
        master.write_atomic_set = real
    assert json.loads((out / "summary.json").read_text())["complete"] is False
    assert (out / INCOMPLETE_MARKER).is_file()  # still agrees with the summary


def test_a_refused_fmu_leaves_no_extraction_folder(tmp_path, fmus, monkeypatch):
    """issue 16, case 7: an FMU without a binary for this platform is refused, and the folder it
    was extracted into is removed."""
    import tempfile
    import zipfile
    from helixcosim.cosim.units import FmuUnit
    from pathlib import Path as _P
    src = _P(fmus) / "Tracker.fmu"
    bad = tmp_path / "NoLinux.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/linux64"):
                zout.writestr(item, zin.read(item.filename))
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    with pytest.raises(Exception) as info:
        FmuUnit(bad, "tracker")
    assert "binaries/linux64" in str(info.value)  # fmpy names the missing library
    assert list(tmp.iterdir()) == []


@pytest.mark.parametrize("args", [
    ["sensitivity", "bad.toml", "--out", "s", "--quiet"],
    ["gsa", "bad.toml", "--params", "actuator.f=3:4", "--n", "2", "--out", "g", "--quiet", "--workers", "1"],
], ids=["sensitivity", "gsa"])
def test_a_failed_run_is_exit_1_with_its_error(fmus, tmp_path, args):
    """Exit 1 (not 2: the arguments were fine) when the runs fail, with the run's error on stderr."""
    (tmp_path / "bad.toml").write_text('extends = "fig2"\n[experiment]\nstop = 0.1\n'
                                       '[components.plant.parameters]\neta1 = -2.0\n')
    rc, out, err = cli([*args, "--fmu-dir", str(fmus)], tmp_path)
    assert rc == 1, (rc, err)
    assert "eta1 = -2.0 must be a positive finite number" in err and "Traceback" not in err
