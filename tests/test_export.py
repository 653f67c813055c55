"""The whole system in standard forms: one FMU (fmpy's container) and an SSP package.

* ``export_fmu``: valid by ``fmpy validate`` with the container's three traps repaired, and its
  results in fmpy and in libcosim equal the orchestrator's Jacobi run of the same scenario (the
  container passes its parts' outputs in initialisation mode, which the glue computes then).
* ``export_ssp``: SystemStructure.ssd valid against the SSP schema fmpy ships, the FMUs under
  resources/, the parameter values; fmpy's SSP simulator and ``helixcosim run X.ssp`` give the
  same results, and ``run X.ssp`` equals the run of the scenario it came from.
* what cannot be exported is refused with the key named.
"""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from helixcosim.cosim.export import export_fmu, export_ssp, fmpy_parameter_set, load_ssp
from helixcosim.cosim.master import run_scenario
from helixcosim.cosim.scenario import Event, ScenarioError, load_scenario

STOP = 0.6      # simulated time of the comparisons [s]
H = 0.01
STATES = ["x", "y", "z", "alpha", "beta", "gamma"]


def _short(name: str = "fig2", **experiment):
    sc = load_scenario(name)
    ex = dataclasses.replace(sc.experiment, stop=STOP, **experiment)
    return dataclasses.replace(sc, experiment=ex, outputs=dataclasses.replace(sc.outputs, decimate=1))


def _with_plant(sc, **params):
    p = sc.components["plant"]
    return dataclasses.replace(sc, components={**sc.components, "plant": dataclasses.replace(
        p, parameters={**p.parameters, **params})})


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    scale = np.maximum(np.max(np.abs(b), axis=0, keepdims=True), 1e-300)
    return float(np.max(np.abs(a - b) / scale))


@pytest.fixture(scope="module")
def reference(fmu_path, fmu_dir):
    """The orchestrator's Jacobi run of the scenario (the container's scheme)."""
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    res = run_scenario(_short(algorithm="jacobi"), fmu_dir=fmu_dir)
    assert res.complete, res.error
    return res


@pytest.fixture(scope="module")
def reference_zero(fmu_path, fmu_dir):
    """The orchestrator's Jacobi run with zero inputs at the first step (the container's and
    fmpy's SSP simulator's first step); the plant takes the zero moment as no magnet."""
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    sc = _with_plant(_short(algorithm="jacobi", initial_inputs="zero"), zero_moment_no_magnet=True)
    res = run_scenario(sc, fmu_dir=fmu_dir)
    assert res.complete, res.error
    return res


# ------------------------------------------------------------------------- container FMU
@pytest.fixture(scope="module")
def system_fmu(tmp_path_factory, fmu_path, fmu_dir):
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    out = tmp_path_factory.mktemp("export") / "HelixSystem.fmu"
    export_fmu(_short(algorithm="jacobi"), out, fmu_dir=fmu_dir)
    return out


def test_container_fmu_is_valid_with_the_traps_repaired(system_fmu):
    assert validate_fmu(str(system_fmu)) == []
    md = read_model_description(str(system_fmu))
    first = md.modelVariables[0]
    assert (first.name, first.causality, first.valueReference) == ("time", "independent", 0)
    assert md.coSimulation.modelIdentifier == "container_fmu"
    assert float(md.defaultExperiment.stepSize) == H
    names = {v.name: v for v in md.modelVariables}
    # the scenario's parameters are the start values, named <unit>.<parameter>
    assert float(names["plant.eta2"].start) == 10.0 and float(names["actuator.f"].start) == 5.0
    assert names["plant.x"].causality == "output" and names["plant.x"].unit == "m"
    assert names["plant.zero_moment_no_magnet"].start in (None, "false", False)  # strict: not needed
    # a complete ModelStructure: every output listed, and the initial unknowns
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert {u.variable.name for u in md.outputs} == {v.name for v in outputs}
    assert len(md.initialUnknowns) == len(outputs)
    with zipfile.ZipFile(system_fmu) as z:
        cfg = json.loads(z.read("resources/container.json"))
        assert {"resources/HelixPlant/modelDescription.xml", "resources/Tracker/modelDescription.xml",
                "binaries/linux64/container_fmu.so"} <= set(z.namelist())
    assert cfg["fixedStepSize"] == H
    types = {c["variableType"] for c in cfg["connections"]}
    assert types == {"Float64"}, types                    # not "Real"
    # the connections are the master's: 12 magnet + 3 robot position + 6 tracker (no sensitivities)
    assert len(cfg["connections"]) == 21


def test_container_fmu_in_fmpy_equals_the_orchestrator(system_fmu, reference):
    names = [f"plant.{s}" for s in STATES] + ["actuator.magnet_x", "actuator.magnet_mz", "tracker.est_x",
                                             "tracker.est_z"]
    r = simulate_fmu(str(system_fmu), stop_time=STOP, step_size=H, output=names)
    assert len(r) == round(STOP / H) + 1
    ours = np.column_stack([reference.columns[n] for n in names])
    theirs = np.column_stack([r[n] for n in names])
    assert np.all(np.isfinite(theirs))
    assert _relative(theirs, ours) < 1e-12
    assert abs(r["plant.x"][-1]) > 1e-4  # the robot did swim


def test_container_fmu_in_libcosim_equals_the_orchestrator(system_fmu, reference):
    import libcosimpy  # noqa: F401 - a declared test dependency
    from test_libcosim import H_NS, LibcosimRun
    run = LibcosimRun(H_NS)
    run.add("system", system_fmu, {})
    names = [f"plant.{s}" for s in STATES] + ["actuator.magnet_x", "tracker.est_x"]
    run.observe("system", names)
    run.step(round(STOP / H))
    theirs = run.series("system", names)
    ours = np.column_stack([reference.columns[n] for n in names])
    assert _relative(theirs, ours) < 1e-12


def test_container_parameters_can_be_changed_by_the_importer(system_fmu, fmu_dir):
    """A start value set by the importer reaches the part: eta1 = 10 Pa s in the container is
    the orchestrator's run with eta1 = 10 Pa s (and the robot is slower than at 5 Pa s)."""
    r = simulate_fmu(str(system_fmu), stop_time=0.3, step_size=H, output=["plant.x"],
                     start_values={"plant.eta1": 10.0})
    sc = _with_plant(_short(algorithm="jacobi"), eta1=10.0)
    sc = dataclasses.replace(sc, experiment=dataclasses.replace(sc.experiment, stop=0.3))
    ref = run_scenario(sc, fmu_dir=fmu_dir)
    assert _relative(r["plant.x"][:, None], ref.columns["plant.x"][:, None]) < 1e-12
    base = simulate_fmu(str(system_fmu), stop_time=0.3, step_size=H, output=["plant.x"])
    assert r["plant.x"][-1] < 0.5 * base["plant.x"][-1]


# ------------------------------------------------------------------------------- SSP
@pytest.fixture(scope="module")
def system_ssp(tmp_path_factory, fmu_path, fmu_dir):
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    out = tmp_path_factory.mktemp("export") / "fig2.ssp"
    export_ssp(_short(), out, fmu_dir=fmu_dir)
    return out


def test_ssp_is_schema_valid_and_complete(system_ssp):
    from fmpy.ssp.ssd import read_ssd
    ssd = read_ssd(str(system_ssp), validate=True)  # raises on a schema violation
    comps = {c.name: c for c in ssd.system.elements}
    assert {n: c.source for n, c in comps.items()} == {
        "plant": "resources/HelixPlant.fmu", "actuator": "resources/RpmActuator.fmu",
        "tracker": "resources/Tracker.fmu"}
    with zipfile.ZipFile(system_ssp) as z:
        assert {"SystemStructure.ssd", "resources/HelixPlant.fmu", "resources/Tracker.fmu"} <= set(z.namelist())
    params = {p.name: p.value for p in fmpy_parameter_set(system_ssp).parameters}
    assert float(params["plant.eta2"]) == 10.0 and float(params["actuator.p"]) == 0.075
    assert params["plant.zero_moment_no_magnet"] == "true"
    assert len(ssd.system.connections) == 21


def test_fmpy_ssp_simulator_equals_helixcosim_run_of_the_package(system_ssp, tmp_path, reference_zero):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd
    ssd = read_ssd(str(system_ssp))
    r = simulate_ssp(str(system_ssp), stop_time=STOP, step_size=H,
                     parameter_set=fmpy_parameter_set(system_ssp))
    n = round(STOP / H)
    assert len(r) == n
    sc = load_ssp(system_ssp, tmp_path / "fmus")
    # fmpy's simulator: Jacobi, every connector 0.0 at the first step, row k = values after step k+1
    sc = dataclasses.replace(sc, experiment=dataclasses.replace(sc.experiment, algorithm="jacobi",
                                                                initial_inputs="zero"))
    res = run_scenario(sc)
    assert res.complete, res.error
    cols = [c for c in r.dtype.names if c != "time" and c in res.columns]
    assert len(cols) == 6 + 12  # the connected outputs: plant states, actuator magnet
    theirs = np.column_stack([r[c] for c in cols])
    ours = np.column_stack([res.columns[c][1:n + 1] for c in cols])
    assert np.all(np.isfinite(theirs))
    assert _relative(theirs, ours) < 1e-12
    # and the same as the scenario run in the orchestrator with those semantics
    assert _relative(theirs[:, [cols.index("plant.x")]],
                     reference_zero.columns["plant.x"][1:n + 1, None]) < 1e-12


def test_run_ssp_equals_the_scenario_it_came_from(system_ssp, tmp_path, fmu_dir):
    """``helixcosim run X.ssp`` (a fresh process) gives the same numbers as running the
    scenario: the package holds the same FMUs, parameters, wiring, step and algorithm."""
    out = tmp_path / "res"
    proc = subprocess.run([sys.executable, "-m", "helixcosim.cli", "run", str(system_ssp), "--out", str(out),
                           "--quiet"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    got = np.load(out / "results.npz")
    ref = run_scenario(_short(), fmu_dir=fmu_dir)
    for s in STATES:
        np.testing.assert_array_equal(got[f"plant.{s}"], ref.columns[f"plant.{s}"])
    np.testing.assert_array_equal(got["tracker.est_x"], ref.columns["tracker.est_x"])
    assert json.loads((out / "summary.json").read_text())["complete"] is True


def test_fmpy_ssp_simulator_fails_cleanly_with_the_strict_magnet(tmp_path, fmu_path, fmu_dir):
    """Without zero_moment_no_magnet the plant refuses fmpy's zero first-step inputs, naming them."""
    from fmpy.fmi1 import FMICallException
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    out = export_ssp(_short(), tmp_path / "strict.ssp", fmu_dir=fmu_dir, for_fmpy=False)
    ssd = read_ssd(str(out))
    params = fmpy_parameter_set(out)
    assert "plant.zero_moment_no_magnet" not in {p.name for p in params.parameters}
    with pytest.raises(FMICallException, match="fmi2DoStep"):
        simulate_ssp(str(out), stop_time=0.05, step_size=H, parameter_set=params)


# ------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("change, key", [
    (lambda sc: dataclasses.replace(sc, sweep={"actuator.f": (1.0, 2.0)}), "sweep"),
    (lambda sc: dataclasses.replace(sc, components={**sc.components, "tracker": dataclasses.replace(
        sc.components["tracker"], every=2)}), "components.tracker.every"),
    (lambda sc: _with_plant(sc, no_such_parameter=1.0), "components.plant.parameters.no_such_parameter"),
])
@pytest.mark.parametrize("export", [export_fmu, export_ssp])
def test_what_cannot_be_exported_is_refused(export, change, key, tmp_path, fmu_path, fmu_dir):
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    out = tmp_path / "x.out"
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        export(change(_short()), out, fmu_dir=fmu_dir)
    assert not out.exists() and list(tmp_path.iterdir()) == []  # nothing half-written


def test_events_and_python_units_are_refused(tmp_path, fmu_dir):
    sc = dataclasses.replace(_short(), events=(Event(0.2, "actuator.f", 3.0),))
    with pytest.raises(ScenarioError, match="events"):
        export_fmu(sc, tmp_path / "a.fmu", fmu_dir=fmu_dir)
    line = load_scenario("line")
    with pytest.raises(ScenarioError, match=r"components\.controller\.(fmu|every)"):
        export_ssp(line, tmp_path / "b.ssp", fmu_dir=fmu_dir)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("content, msg", [
    (None, "no such SSP file"),
    (b"not a zip", "is not an SSP package"),
    ("zip-without-ssd", "has no SystemStructure.ssd"),
    ("bad-schema", "SystemStructure.ssd"),
])
def test_bad_ssp_files_are_refused(content, msg, tmp_path):
    path = tmp_path / "x.ssp"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content == "zip-without-ssd":
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("readme.txt", "hello")
    elif content == "bad-schema":
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("SystemStructure.ssd", '<?xml version="1.0"?><ssd:SystemStructureDescription '
                       'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0" '
                       'name="x"><ssd:Nonsense/></ssd:SystemStructureDescription>')
    with pytest.raises(ScenarioError, match=msg):
        load_ssp(path, tmp_path / "work")
    proc = subprocess.run([sys.executable, "-m", "helixcosim.cli", "run", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and msg in proc.stderr and "Traceback" not in proc.stderr


def test_cli_exports(tmp_path, fmu_path, fmu_dir):
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    for kind, name in (("fmu", "S.fmu"), ("ssp", "S.ssp")):
        proc = subprocess.run([sys.executable, "-m", "helixcosim.cli", f"export-{kind}", "fig2", "--out",
                               str(tmp_path / name), "--fmu-dir", str(fmu_dir)],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert (tmp_path / name).is_file()
    assert validate_fmu(str(tmp_path / "S.fmu")) == []
    proc = subprocess.run([sys.executable, "-m", "helixcosim.cli", "export-fmu", "fig3", "--out",
                           str(tmp_path / "T.fmu"), "--fmu-dir", str(fmu_dir)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "sweep" in proc.stderr and not (tmp_path / "T.fmu").exists()


def test_parse_round_trip_keeps_parameters(system_ssp, tmp_path):
    sc = load_ssp(system_ssp, tmp_path)
    src = _short()
    for unit in ("plant", "actuator", "tracker"):
        for k, v in src.components[unit].parameters.items():
            assert sc.components[unit].parameters[k] == v, (unit, k)
    assert sc.experiment.step == src.experiment.step and sc.experiment.stop == STOP
    assert sc.experiment.order == src.experiment.order


def test_outputs_are_computed_in_initialisation_mode(fmu_path, tmp_path):
    """The outputs are initial unknowns: a host reading them in initialisation mode (the
    container, libcosim) gets them computed from the values set so far, not zeros; a bad
    parameter is still refused when initialisation ends."""
    from fmpy import extract
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave
    path = fmu_path("RpmActuator")
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path), str(tmp_path / "u")),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="a")
    fmu.instantiate()
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setInteger([vr["mode"]], [2])
        fmu.setReal([vr["p"]], [0.06])
        assert fmu.getReal([vr["magnet_z"]]) == [0.06]   # p above the robot, not 0
        fmu.setReal([vr["p"]], [0.08])          # a later set is seen by the next read
        assert fmu.getReal([vr["magnet_z"]]) == [0.08]
        fmu.setReal([vr["p"]], [-1.0])           # invalid: outputs keep their last values ...
        assert fmu.getReal([vr["magnet_z"]]) == [0.08]
        fmu.exitInitializationMode()             # ... and the refusal comes here (logged) ...
        with pytest.raises(FMICallException):    # ... after which every step is discarded
            fmu.doStep(0.0, 0.01)
    finally:
        fmu.freeInstance()


def _rewrite_ssd(src, dst, edit) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                data = edit(data.decode()).encode()
            zout.writestr(item, data)


@pytest.mark.parametrize("case", ["dotdot", "absolute", "truncated"])
def test_ssp_sources_stay_inside_the_package(case, system_ssp, tmp_path, fmu_dir):
    """issue 16, cases 4 and 16: an SSD whose source leaves the package (.. or an absolute
    path) loads no FMU from outside; a truncated SSD is a clear scenario error (exit 2)."""
    import re
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "Tracker.fmu").write_bytes(b"not really")
    if case == "truncated":
        edit = lambda t: t[: len(t) // 2]  # noqa: E731
        msg = "SystemStructure.ssd is not well-formed XML"
    else:
        target = "../../../../../elsewhere/Tracker.fmu" if case == "dotdot" else str(elsewhere / "Tracker.fmu")
        edit = lambda t: re.sub(r'source="[^"]*Tracker[^"]*"', f'source="{target}"', t, count=1)  # noqa: E731
        msg = "points outside the package"
    bad = tmp_path / "bad.ssp"
    _rewrite_ssd(system_ssp, bad, edit)
    with pytest.raises(ScenarioError, match=msg):
        load_ssp(bad, tmp_path / "work")
    proc = subprocess.run([sys.executable, "-m", "helixcosim.cli", "run", str(bad), "--out",
                           str(tmp_path / "res"), "--fmu-dir", str(fmu_dir)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and msg in proc.stderr and "Traceback" not in proc.stderr


def test_ssp_round_trip_keeps_what_is_recorded(tmp_path, fmu_path, fmu_dir):
    """issue 16, case 17: ``outputs`` (variables, decimate) survive export-ssp and run X.ssp."""
    from helixcosim.cosim.scenario import Outputs
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    sc = dataclasses.replace(_short(), outputs=Outputs(("plant.x", "plant.y"), 2))
    out = tmp_path / "dec.ssp"
    export_ssp(sc, out, fmu_dir=fmu_dir)
    back = load_ssp(out, tmp_path / "work")
    assert back.outputs == sc.outputs


def test_an_ssp_that_would_extract_too_much_is_refused(system_ssp, tmp_path, monkeypatch):
    """Bounded work: a package whose entries add up to more than the allowed bytes is
    refused with the number and the variable that raises it, before anything is extracted."""
    with zipfile.ZipFile(system_ssp) as z:
        size = sum(i.file_size for i in z.infolist())
    monkeypatch.setenv("HELIXCOSIM_MAX_EXTRACT", str(size - 1))
    with pytest.raises(ScenarioError, match=f"would extract {size} bytes, more than the {size - 1} "
                                            "allowed \\(set HELIXCOSIM_MAX_EXTRACT"):
        load_ssp(system_ssp, tmp_path / "work")
    assert not (tmp_path / "work").exists() or not any((tmp_path / "work").iterdir())
    monkeypatch.setenv("HELIXCOSIM_MAX_EXTRACT", str(size))
    assert load_ssp(system_ssp, tmp_path / "work").components
    monkeypatch.setenv("HELIXCOSIM_MAX_EXTRACT", "lots")
    with pytest.raises(ScenarioError, match="HELIXCOSIM_MAX_EXTRACT: 'lots' must be a positive"):
        load_ssp(system_ssp, tmp_path / "work2")


def test_tangents_are_plain_variables_another_master_carries(tmp_path, fmu_path, fmu_dir):
    """Issue 17: a scenario's tangent direction exported as a container FMU: fmpy, which knows
    nothing of tangents, carries tan0_* along the container's connections, and the plant's state
    tangents equal central differences of the container's own runs with the moment perturbed."""
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    sc = dataclasses.replace(_short(algorithm="jacobi"), tangents=("actuator.moment",))
    path = export_fmu(sc, tmp_path / "T.fmu", fmu_dir=fmu_dir)
    assert validate_fmu(str(path)) == []
    names = [f"plant.{s}" for s in STATES]
    r = simulate_fmu(str(path), stop_time=STOP, step_size=H, output=names + [f"plant.tan0_{s}" for s in STATES])
    moment, d = 18.89, 18.89e-5
    runs = [simulate_fmu(str(path), stop_time=STOP, step_size=H, output=names,
                         start_values={"actuator.moment": moment + sign * d}) for sign in (1, -1)]
    fd = np.column_stack([(runs[0][n] - runs[1][n]) / (2 * d) for n in names])
    tangent = np.column_stack([r[f"plant.tan0_{s}"] for s in STATES])
    assert np.abs(tangent).max() > 0
    assert _relative(tangent, fd) < 1e-6
    # and the orchestrator's Jacobi run of the same scenario gives the same tangents
    ours = run_scenario(sc, fmu_dir=fmu_dir)
    assert _relative(tangent, np.column_stack([ours.columns[f"plant.tan0_{s}"] for s in STATES])) < 1e-12
