"""The FMUs in a C host, the way a non-Python FMI tool loads them (issue 13).

``tests/chost/fmi2host.c`` is compiled with the system C compiler against the FMI 2 headers fmpy
ships (``fmpy/c-code``).  For each FMI 2 FMU: a fresh extraction, instantiate, initialise,
50 steps, terminate, free, ``dlclose``, return: the process must exit with status 0 (pythonfmu's
wrapper used to corrupt the heap at exit, see :func:`helixcosim.fmuglue.guard_library_exit`),
and every Real output must equal fmpy's for the same steps to 1e-12.  The host preloads the
Python library and finds the FMUs' packages as the README's recipe says
(``python -m helixcosim.hostcheck``).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from helixcosim.hostcheck import find_libpython, probe

HERE = Path(__file__).resolve().parent
CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler (cc or gcc) on PATH")
MODELS = ("HelixPlant", "RpmActuator", "Tracker")
STEPS, H = 50, 0.01


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    import fmpy
    out = tmp_path_factory.mktemp("chost") / "fmi2host"
    include = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([CC, "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-O1", "-Wall", "-Werror",
                    f"-I{include}", "-o", str(out), str(HERE / "chost" / "fmi2host.c"), "-ldl"],
                   check=True, capture_output=True, text=True)
    return out


@pytest.fixture(scope="module")
def host_env() -> dict:
    """The README's recipe: the Python library preloaded, this interpreter's venv first on PATH."""
    info = probe(sys.executable)
    lib, _ = find_libpython(info)
    if lib is None:
        pytest.skip(f"{sys.executable} has no shared libpython (built without --enable-shared)")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["LD_PRELOAD"] = str(lib)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def extract(fmu: Path, folder: Path) -> Path:
    folder.mkdir(parents=True)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(folder)
    return folder


def real_outputs(md) -> list[int]:
    return [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]


def run_host(host: Path, env: dict, folder: Path, md, vrs: list[int]) -> subprocess.CompletedProcess:
    return subprocess.run([str(host), str(folder), md.coSimulation.modelIdentifier, md.guid, str(STEPS),
                           repr(H), ",".join(map(str, vrs))], env=env, capture_output=True, text=True,
                          timeout=300)


def fmpy_reference(fmu: Path, folder: Path, md, vrs: list[int]) -> np.ndarray:
    from fmpy.fmi2 import FMU2Slave
    from helixcosim.units import _forget_path
    slave = FMU2Slave(guid=md.guid, unzipDirectory=str(extract(fmu, folder)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="host")
    slave.instantiate()
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        rows = []
        for k in range(STEPS):
            slave.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
            rows.append([(k + 1) * H] + list(slave.getReal(vrs)))
        slave.terminate()
    finally:
        slave.freeInstance()
        _forget_path(str(folder / "resources"))
    return np.array(rows)


@pytest.mark.parametrize("model", MODELS)
def test_c_host_runs_each_fmu_and_exits_cleanly(model, fmu_path, host, host_env, tmp_path):
    fmu = fmu_path(model)
    md = read_model_description(str(fmu))
    vrs = real_outputs(md)
    proc = run_host(host, host_env, extract(fmu, tmp_path / "x"), md, vrs)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    assert "status " not in proc.stdout
    got = np.array([[float(v) for v in line.split()] for line in proc.stdout.splitlines()])
    ref = fmpy_reference(fmu, tmp_path / "ref", md, vrs)
    assert got.shape == ref.shape == (STEPS, 1 + len(vrs))
    scale = np.maximum(np.abs(ref).max(axis=0), 1e-300)
    assert float((np.abs(got - ref) / scale).max()) <= 1e-12


def test_c_host_exits_cleanly_with_all_three_and_without_dlclose(fmu_path, host, host_env, tmp_path):
    """The same in the worst order for the old crash: no dlclose (the library stays until the
    process exits), and three runs in a row of different FMUs each in a fresh process."""
    env = dict(host_env, FMI2HOST_NO_DLCLOSE="1")
    for model in MODELS:
        fmu = fmu_path(model)
        md = read_model_description(str(fmu))
        proc = run_host(host, env, extract(fmu, tmp_path / model), md, real_outputs(md)[:3])
        assert proc.returncode == 0, f"{model}: exit {proc.returncode}\n{proc.stderr[-2000:]}"
