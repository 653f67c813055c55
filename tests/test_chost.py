"""The FMUs in a C host, the way a non-Python FMI tool loads them.

``tests/chost/fmi2host.c`` is compiled with the system C compiler against the FMI 2 headers fmpy
ships (``fmpy/c-code``).  For each FMI 2 FMU: a fresh extraction, instantiate, initialise,
50 steps, terminate, free, ``dlclose``, return: the process must exit with status 0 (pythonfmu's
wrapper used to corrupt the heap at exit, see :func:`helixcosim.units.glue.guard_library_exit`),
and every Real output must equal fmpy's for the same steps to 1e-12.  The FMI 3 plant runs the same
way through ``tests/chost/fmi3host.c``, and a package missing from the Python the FMUs run in is a
failed instantiation with the reason logged, in both FMI versions, not a crash.  The host preloads the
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


def compile_host(name: str, folder: Path) -> Path:
    """``tests/chost/<name>.c`` compiled with the system compiler against fmpy's FMI headers."""
    import fmpy
    out = folder / name
    include = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([CC, "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-O1", "-Wall", "-Werror",
                    f"-I{include}", "-o", str(out), str(HERE / "chost" / f"{name}.c"), "-ldl"],
                   check=True, capture_output=True, text=True)
    return out


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    return compile_host("fmi2host", tmp_path_factory.mktemp("chost"))


@pytest.fixture(scope="module")
def host_env() -> dict:
    return readme_host_env()


def readme_host_env() -> dict:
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
    from helixcosim.cosim.units import forget_path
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
        forget_path(str(folder / "resources"))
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


# ------------------------------------------------------------------------------ FMI 3
@pytest.fixture(scope="module")
def host3(tmp_path_factory) -> Path:
    return compile_host("fmi3host", tmp_path_factory.mktemp("chost3"))


@pytest.fixture(scope="module")
def plant3(tmp_path_factory) -> Path:
    from helixcosim.cosim.build import FMUS, build_fmu
    return build_fmu(FMUS["HelixPlant"], tmp_path_factory.mktemp("fmus3"), fmi=3)


def fmi3_env(host_env: dict) -> dict:
    """The README's recipe for both FMI versions: also PYTHONPATH = the venv's site-packages
    (pythonfmu3 ignores the venv on PATH)."""
    import sysconfig
    return dict(host_env, PYTHONPATH=sysconfig.get_paths()["purelib"])


def run_host3(host3: Path, env: dict, folder: Path, md, vrs: list[int], steps: int = STEPS):
    return subprocess.run([str(host3), str(folder), md.coSimulation.modelIdentifier, md.guid, str(steps),
                           repr(H), ",".join(map(str, vrs))], env=env, capture_output=True, text=True,
                          timeout=300)


def test_c_host_runs_the_fmi3_plant_and_exits_cleanly(plant3, fmu_path, host3, host_env, tmp_path):
    md3 = read_model_description(str(plant3))
    vrs = [v.valueReference for v in md3.modelVariables if v.causality == "output" and v.type == "Float64"]
    proc = run_host3(host3, fmi3_env(host_env), extract(plant3, tmp_path / "x"), md3, vrs)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    got = np.array([[float(v) for v in line.split()] for line in proc.stdout.splitlines()])
    # the FMI 3 variant has the FMI 2 plant's value references and physics (tests/test_fmi3.py)
    fmu2 = fmu_path("HelixPlant")
    ref = fmpy_reference(fmu2, tmp_path / "ref", read_model_description(str(fmu2)), vrs)
    scale = np.maximum(np.abs(ref).max(axis=0), 1e-300)
    assert got.shape == ref.shape and float((np.abs(got - ref) / scale).max()) <= 1e-12


@pytest.fixture
def broken_numpy(tmp_path) -> Path:
    """A folder whose ``numpy`` fails to import: a Python that lacks numpy, as the FMU sees it."""
    d = tmp_path / "broken"
    (d / "numpy").mkdir(parents=True)
    (d / "numpy" / "__init__.py").write_text('raise ImportError("numpy is missing from this Python")\n')
    return d


def test_missing_package_fails_fmi2_instantiation_with_the_reason(fmu_path, host, host_env, broken_numpy,
                                                                   tmp_path):
    fmu = fmu_path("HelixPlant")
    md = read_model_description(str(fmu))
    env = dict(host_env, PYTHONPATH=str(broken_numpy), FMI2HOST_LOGGING="1")
    proc = run_host(host, env, extract(fmu, tmp_path / "x"), md, real_outputs(md)[:2])
    assert proc.returncode == 3, (proc.returncode, proc.stderr[-2000:])  # not a signal
    assert "status fmi2Instantiate null" in proc.stdout
    assert "numpy is missing from this Python" in proc.stderr


def test_missing_package_fails_fmi3_instantiation_with_the_reason(plant3, host3, host_env, broken_numpy,
                                                                   tmp_path):
    """pythonfmu3 0.3.4 crashed here (SIGSEGV: an uninitialised class pointer when the script's
    import fails); the script now always imports and its instantiation fails, naming why."""
    md3 = read_model_description(str(plant3))
    env = dict(host_env, PYTHONPATH=str(broken_numpy))
    proc = run_host3(host3, env, extract(plant3, tmp_path / "x"), md3, [100], steps=2)
    assert proc.returncode == 3, (proc.returncode, proc.stderr[-2000:])  # not a signal
    assert "status fmi3InstantiateCoSimulation null" in proc.stdout
    assert "HelixPlant3 cannot start" in proc.stderr and "numpy is missing" in proc.stderr
    assert "PYTHONPATH" in proc.stderr


def test_hostcheck_checks_the_fmi3_recipe(broken_numpy):
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["PYTHONPATH"] = str(broken_numpy)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    proc = subprocess.run([sys.executable, "-m", "helixcosim.hostcheck"], env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 1
    assert "FMI 3 FMUs" in proc.stderr and "export PYTHONPATH=" in proc.stderr
