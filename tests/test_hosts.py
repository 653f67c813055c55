"""What an FMI-tool user meets beyond the C host (issue 13, items 3, 5, 6, 7).

- item 3: a failed initialisation.  pythonfmu 0.7's wrapper returns fmi2OK from
  fmi2ExitInitializationMode whenever the Python call returns, and fmi2Fatal (after which the
  instance cannot even be freed safely) when it raises; it cannot return fmi2Error from Python
  (``handle_py_exception`` always throws its ``fatal_error``).  Pinned here: the call logs the
  refusal with status fmi2Error and the reason, the first fmi2DoStep returns fmi2Discard, and
  ``fmi2GetBooleanStatus(fmi2Terminated)`` then says the FMU wants to stop: not a step to retry.
- item 5: the container FMU ships only the platforms its parts have, and says it needs a tool.
- item 6: the SSP package runs in fmpy's ``simulate_ssp`` as exported (no ``parameter_set=``).
- item 7: non-ASCII instance names and extraction folders are refused before any FMU loads.
"""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from helixcosim.cosim.export import export_fmu, export_ssp, fmpy_parameter_set
from helixcosim.cosim.scenario import ScenarioError, load_scenario, parse_scenario

MODELS = ("HelixPlant", "RpmActuator", "Tracker")
H = 0.01


@pytest.fixture(scope="module")
def fmus(fmu_path) -> Path:
    for m in MODELS:
        fmu_path(m)
    return fmu_path("HelixPlant").parent


def _short(stop: float = 0.3):
    sc = load_scenario("fig2")
    return dataclasses.replace(sc, experiment=dataclasses.replace(sc.experiment, stop=stop))


def _platforms(fmu: Path) -> set[str]:
    with zipfile.ZipFile(fmu) as z:
        return {n.split("/")[1] for n in z.namelist() if n.startswith("binaries/") and n.count("/") >= 2}


def _md(fmu: Path) -> str:
    with zipfile.ZipFile(fmu) as z:
        return z.read("modelDescription.xml").decode()


# ------------------------------------------------------------------------------ item 3
def test_failed_initialisation_is_logged_as_error_and_the_step_says_terminate(fmus, tmp_path):
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Terminated)
    from fmpy import calloc, free
    from helixcosim.cosim.units import forget_path

    path = fmus / "HelixPlant.fmu"
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    log: list[tuple[int, str]] = []
    cb = fmi2CallbackFunctions()
    keep = (fmi2CallbackLoggerTYPE(lambda e, i, s, c, m: log.append((int(s), m.decode()))),
            fmi2CallbackAllocateMemoryTYPE(calloc), fmi2CallbackFreeMemoryTYPE(free))
    cb.logger, cb.allocateMemory, cb.freeMemory = keep
    folder = extract(str(path), str(tmp_path / "x"))
    s = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier="HelixPlant", instanceName="plant")
    s.instantiate(callbacks=cb, loggingOn=True)
    try:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.setReal([vr["eta1"]], [-1.0])
        s.exitInitializationMode()  # fmi2OK: all pythonfmu can return without fmi2Fatal
        errors = [m for st, m in log if st == 3]
        assert any("eta1 = -1.0 must be a positive finite number" in m for m in errors), log
        with pytest.raises(FMICallException) as exc:
            s.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
        assert exc.value.status == 2  # fmi2Discard ...
        assert s.getBooleanStatus(fmi2Terminated) is True or s.getBooleanStatus(fmi2Terminated) == 1
        assert any("eta1 = -1.0" in m for st, m in log[len(errors):] if st >= 2)
    finally:
        s.freeInstance()
        forget_path(os.path.join(folder, "resources"))


# ------------------------------------------------------------------------------ item 5
def test_plant_and_container_ship_only_platforms_they_can_run_on(fmus, tmp_path):
    assert _platforms(fmus / "HelixPlant.fmu") == {"linux64"}  # its compiled kernels are Linux ELF
    out = export_fmu(_short(), tmp_path / "HelixSystem.fmu", fmu_dir=fmus)
    assert _platforms(out) == {"linux64"}
    assert 'needsExecutionTool="true"' in _md(out)


# ------------------------------------------------------------------------------ item 6
def test_ssp_package_runs_in_fmpy_as_exported(fmus, tmp_path):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd
    out = export_ssp(_short(), tmp_path / "fig2.ssp", fmu_dir=fmus)
    ssd = read_ssd(str(out))
    plain = simulate_ssp(str(out), stop_time=0.3, step_size=H)
    bound = simulate_ssp(str(out), stop_time=0.3, step_size=H,
                         parameter_set=fmpy_parameter_set(out))
    cols = [c for c in plain.dtype.names if c != "time"]
    assert len(plain) == round(0.3 / H) and "plant.x" in cols
    for c in cols:
        np.testing.assert_array_equal(plain[c], bound[c])
    assert np.abs(plain["plant.x"]).max() > 0  # the robot moves: the magnet was there
    # the packaged plant carries the scenario's values (eta2 = 10 Pa s in fig2)
    with zipfile.ZipFile(out) as z:
        inner = tmp_path / "plant.fmu"
        inner.write_bytes(z.read("resources/HelixPlant.fmu"))
    assert 'name="eta2"' in _md(inner)
    from fmpy import read_model_description
    starts = {v.name: v.start for v in read_model_description(str(inner)).modelVariables}
    assert float(starts["eta2"]) == 10.0 and starts["zero_moment_no_magnet"] in ("true", True)


# ------------------------------------------------------------------------------ item 7
def test_non_ascii_component_name_is_refused_before_any_fmu_loads():
    data = {"name": "x", "experiment": {"stop": 0.1, "step": 0.01},
            "components": {"трекер": {"fmu": "Tracker"}}}
    with pytest.raises(ScenarioError, match="components.трекер.*ASCII"):
        parse_scenario(data)


def test_non_ascii_temporary_folder_is_refused_not_a_crash(fmus, tmp_path):
    tmp = tmp_path / "tmpü"
    tmp.mkdir()
    (tmp_path / "t.toml").write_text('name = "t"\n[experiment]\nstop = 0.05\nstep = 0.01\n'
                                     '[components.tracker]\nfmu = "Tracker"\n')
    env = dict(os.environ, TMPDIR=str(tmp))
    proc = subprocess.run([sys.executable, "-m", "helixcosim", "run", "t.toml", "--fmu-dir", str(fmus),
                           "--quiet", "--out", "res"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 1, (proc.returncode, proc.stderr)  # an error, not a signal
    assert "is not an ASCII path" in proc.stderr and "TMPDIR" in proc.stderr
    assert list(tmp.iterdir()) == []
