"""The co-simulation master: wiring by name, multi-rate stepping, events,
convergence to the in-process run, failures mid-run, scenario validation."""
from __future__ import annotations

import json
import tempfile
from dataclasses import replace

import numpy as np
import pytest

from helixcosim.cosim.contract import PythonUnit, VarInfo
from helixcosim.cosim.master import run_scenario
from helixcosim.cosim.scenario import Event, ScenarioError, load_scenario, parse_scenario

BASE = {
    "name": "t",
    "experiment": {"start": 0.0, "stop": 0.3, "step": 0.01},
    "components": {
        "plant": {"fmu": "HelixPlant", "parameters": {"eta1": 5.0, "eta2": 10.0}},
        "actuator": {"fmu": "RpmActuator", "parameters": {"mode": 2, "f": 3.0}},
        "tracker": {"fmu": "Tracker", "parameters": {"seed": 2}},
    },
    "outputs": {"variables": ["plant.x", "plant.y", "plant.z", "plant.alpha", "actuator.magnet_mz",
                              "tracker.est_x", "tracker.cam1_frame"]},
}


def scenario(**over):
    data = json.loads(json.dumps(BASE))
    for k, v in over.items():
        data[k] = v
    return parse_scenario(data)


@pytest.fixture(scope="module")
def fmus(fmu_path):
    """The folder holding the three built FMUs."""
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        path = fmu_path(m)
    return path.parent


def test_cosim_equals_inprocess_at_same_step(fmus):
    sc = scenario()
    a = run_scenario(sc, fmu_dir=fmus)
    b = run_scenario(sc, inprocess=True)
    assert a.complete and b.complete
    for n in a.columns:
        assert np.array_equal(a.columns[n], b.columns[n]), n
    assert a.columns["plant.x"][-1] > 1e-4  # it swims


def test_explicit_wiring_by_name_equals_default(fmus):
    default = run_scenario(scenario(), fmu_dir=fmus)
    from helixcosim.cosim.scenario import default_connections
    comps = scenario().components
    conns = [{"from": c.src, "to": c.dst} for c in default_connections(comps)]
    explicit = run_scenario(scenario(default_wiring=False, connections=conns), fmu_dir=fmus)
    assert np.array_equal(default.columns["plant.x"], explicit.columns["plant.x"])
    # without the tracker's inputs the camera sees the robot standing at the origin
    unwired = run_scenario(scenario(default_wiring=False, connections=conns[:-6]), fmu_dir=fmus)
    assert np.all(unwired.columns["tracker.est_x"][5:] != explicit.columns["tracker.est_x"][5:])


def test_multirate_tracker_steps_every_third(fmus):
    data = json.loads(json.dumps(BASE))
    data["components"]["tracker"]["every"] = 3
    data["components"]["tracker"]["parameters"].update({"cam1_fps": 1000.0, "cam2_fps": 1000.0,
                                                        "cam1_latency": 0.0, "cam2_latency": 0.0})
    res = run_scenario(parse_scenario(data), fmu_dir=fmus)
    est = res.columns["tracker.est_x"]
    changes = np.nonzero(np.diff(est))[0] + 1  # sample indices where the estimate changed
    assert len(changes) > 3
    # the tracker only stepped in macro steps k = 0, 3, 6, ... (each over 3 h), whose results are
    # recorded after them, at samples 1, 4, 7, ...
    assert np.all(changes % 3 == 1)


def test_set_and_ramp_events(fmus):
    sc = scenario(events=[{"time": 0.1, "target": "actuator.f_cmd", "value": 4.0, "ramp": 0.1},
                          {"time": 0.25, "target": "actuator.f_cmd", "value": 2.0}],
                  outputs={"variables": ["actuator.f_cmd", "actuator.magnet_rate"]})
    res = run_scenario(sc, fmu_dir=fmus)
    t, f = res.columns["time"], res.columns["actuator.f_cmd"]
    # the recorded input after step k is the value set at step k (t_k = t - h)
    tk = t[1:] - 0.01
    expected = np.where(tk < 0.1 - 1e-9, 3.0, np.minimum(4.0, 3.0 + (tk - 0.1) / 0.1))
    expected = np.where(tk >= 0.25 - 1e-9, 2.0, expected)
    assert np.allclose(f[1:], expected, atol=1e-12)


def test_events_reach_the_physics(fmus):
    data = json.loads(json.dumps(BASE))
    data["components"]["actuator"]["parameters"]["use_f_cmd"] = True
    data["events"] = [{"time": 0.1, "target": "actuator.f_cmd", "value": 4.0}]
    data["outputs"] = {"variables": ["actuator.magnet_rate"]}
    res = run_scenario(parse_scenario(data), fmu_dir=fmus)
    rate = np.abs(res.columns["actuator.magnet_rate"])
    assert rate[5] == pytest.approx(2 * np.pi * 3.0, rel=1e-9)
    assert rate[-1] == pytest.approx(2 * np.pi * 4.0, rel=1e-3)


def test_cosim_converges_to_inprocess_as_step_shrinks():
    """A motor transient (f_cmd step) makes the magnet's motion non-uniform within a step: the
    co-simulation's extrapolation error must shrink with the communication step."""
    data = json.loads(json.dumps(BASE))
    data["experiment"]["stop"] = 0.4
    data["components"]["actuator"]["parameters"].update({"use_f_cmd": True, "motor_wn": 30.0})
    data["events"] = [{"time": 0.1, "target": "actuator.f_cmd", "value": 5.0}]
    data["outputs"] = {"variables": ["plant.x", "plant.alpha", "plant.z"]}
    sc = parse_scenario(data)
    ref = run_scenario(sc, inprocess=True, step=0.002)
    errs = []
    for h in (0.02, 0.01, 0.004):
        res = run_scenario(sc, inprocess=True, step=h)
        errs.append(abs(res.columns["plant.alpha"][-1] - ref.columns["plant.alpha"][-1]))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.25 * errs[0]


def test_failing_fmu_mid_run_keeps_results_and_names_the_call(fmus, tmp_path, monkeypatch):
    sc = scenario()
    sc = replace(sc, events=(Event(0.15, "plant.magnet_x", float("nan")),))
    private = tmp_path / "tmp"
    private.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(private))  # the units extract FMUs here
    res = run_scenario(sc, fmu_dir=fmus)
    assert not res.complete
    assert "plant: fmi2DoStep failed at t = 0.15 s" in res.error
    assert "magnet_x = nan" in res.error
    assert res.columns["time"][-1] == pytest.approx(0.15)  # everything up to the failure
    paths = res.write(tmp_path / "out")
    doc = json.loads(paths["summary"].read_text())
    assert doc["complete"] is False and "magnet_x" in doc["error"]
    assert not list((tmp_path / "out").glob(".*partial"))
    assert list(private.iterdir()) == []  # instances freed, extracted files removed


def test_refused_parameter_is_reported_by_the_master(fmus):
    data = json.loads(json.dumps(BASE))
    data["components"]["plant"]["parameters"]["eta1"] = -2.0
    res = run_scenario(parse_scenario(data), fmu_dir=fmus)
    assert not res.complete
    assert "plant: fmi2ExitInitializationMode failed" in res.error and "eta1 = -2.0" in res.error


@pytest.mark.parametrize("patch,message", [
    ({"experimen": {}}, "experimen: unknown key"),
    ({"experiment": {"stop": "long"}}, "experiment.stop: 'long' must be a number"),
    ({"experiment": {"stop": 0.3, "step": 0.07}}, "experiment.step: 0.07 must divide"),
    ({"experiment": {"algorithm": "newton"}}, "experiment.algorithm: 'newton'"),
    ({"connections": [{"from": "plant.x", "to": "camera.x"}]}, "connections[0].to: 'camera.x' names unit 'camera'"),
    ({"events": [{"time": 9.0, "target": "actuator.f_cmd", "value": 1.0}]}, "events[0].time: 9.0 is outside"),
    ({"outputs": {"decimate": 0}}, "outputs.decimate: 0 must be > 0"),
    ({"sweep": {"actuator.f": []}}, "sweep.actuator.f: [] must be a non-empty list"),
])
def test_scenario_errors_name_the_key(patch, message):
    data = json.loads(json.dumps(BASE))
    data.update(patch)
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(data)
    assert message in str(exc.value)


def test_component_keys_are_checked():
    data = json.loads(json.dumps(BASE))
    data["components"]["plant"]["paramters"] = {}
    with pytest.raises(ScenarioError, match=r"components\.plant\.paramters: unknown key"):
        parse_scenario(data)


@pytest.mark.parametrize("patch,message", [
    (("plant", "etaa", 1.0), "components.plant.parameters.etaa: HelixPlant has no such variable"),
    (("plant", "position_mode", 0), "position_mode: 0 does not match"),
])
def test_names_checked_against_the_fmus(fmus, patch, message):
    data = json.loads(json.dumps(BASE))
    unit, key, value = patch
    data["components"][unit]["parameters"][key] = value
    with pytest.raises(ScenarioError) as exc:
        run_scenario(parse_scenario(data), fmu_dir=fmus)
    assert message in str(exc.value)


def test_wrong_variable_in_connection(fmus):
    sc = scenario(connections=[{"from": "plant.xx", "to": "tracker.x"}])
    with pytest.raises(ScenarioError, match="'plant.xx': HelixPlant has no variable 'xx'"):
        run_scenario(sc, fmu_dir=fmus)


def test_malformed_toml_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[experiment\nstop = 1")
    with pytest.raises(ScenarioError, match="malformed TOML"):
        load_scenario(p)


def test_builtin_scenarios_load():
    from helixcosim.cosim.scenario import builtin_scenarios
    names = builtin_scenarios()
    assert "fig2" in names
    for n in names:
        assert load_scenario(n).components


def test_extends_overrides_key_by_key(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('extends = "fig2"\nname = "mine"\n[components.plant.parameters]\neta2 = 7.0\n')
    sc = load_scenario(p)
    assert sc.name == "mine"
    assert sc.components["plant"].parameters["eta2"] == 7.0
    assert sc.components["plant"].parameters["eta1"] == 5.0  # kept from fig2


def test_unit_pool_reuses_instances_and_reproduces_runs(fmus):
    from helixcosim.cosim.fmufiles import fmu_file
    from helixcosim.cosim.units import UnitPool
    pool = UnitPool(lambda m: fmu_file(m, fmus))
    try:
        sc = scenario()
        first = run_scenario(sc, pool=pool)
        units = dict(pool._units)
        second = run_scenario(sc, pool=pool)
        assert pool._units == units  # the same instances, reset between runs
        other = run_scenario(replace(sc, components={**sc.components, "actuator": replace(
            sc.components["actuator"], parameters={"mode": 2, "f": 4.0})}), pool=pool)
    finally:
        pool.close()
    fresh = run_scenario(sc, fmu_dir=fmus)
    for n in fresh.columns:
        assert np.array_equal(first.columns[n], fresh.columns[n]), n
        assert np.array_equal(second.columns[n], fresh.columns[n]), n
    assert not np.array_equal(other.columns["plant.x"], fresh.columns["plant.x"])


class ConstantSpin(PythonUnit):
    """A minimal Python unit (the interface controllers use): outputs f_cmd = its parameter."""

    model = "ConstantSpin"
    VARIABLES = (VarInfo("f", 0, "Real", "parameter", "fixed", "frequency [Hz]", 3.0),
                 VarInfo("f_cmd", 1, "Real", "output", "discrete", "command [Hz]", 0.0))

    def do_step(self, t, h):
        self.values["f_cmd"] = self.values["f"]


def test_python_unit_in_the_loop(fmus):
    data = json.loads(json.dumps(BASE))
    data["components"]["controller"] = {"fmu": "python:test_master:ConstantSpin",
                                        "parameters": {"f": 4.0}}
    data["components"]["actuator"]["parameters"]["use_f_cmd"] = True
    data["connections"] = [{"from": "controller.f_cmd", "to": "actuator.f_cmd"}]
    data["outputs"] = {"variables": ["actuator.magnet_rate", "controller.f_cmd"]}
    res = run_scenario(parse_scenario(data), fmu_dir=fmus)
    assert res.complete, res.error
    assert res.columns["controller.f_cmd"][-1] == 4.0
    assert abs(res.columns["actuator.magnet_rate"][-1]) == pytest.approx(2 * np.pi * 4.0, rel=1e-3)


def test_bad_python_unit_is_a_scenario_error(fmus):
    data = json.loads(json.dumps(BASE))
    data["components"]["controller"] = {"fmu": "python:no_such_module:X"}
    with pytest.raises(ScenarioError, match="components.controller.fmu: python unit"):
        run_scenario(parse_scenario(data), fmu_dir=fmus)  # the FMUs built before it (a run never builds)
