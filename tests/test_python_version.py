"""The Python-version trap of the pythonfmu FMUs.

HelixPlant.fmu used to bundle its kernels as ``_libhelixplant.cpython-311-x86_64-linux-gnu.so``,
which only Python 3.11 looks for; under 3.12 a host failed with ``No module named 'helixcosim'``
(the slave script's fallback import hid the cause) while hostcheck said OK.  Now:

- the bundled library is ``libhelixplant.so`` (no interpreter tag) and loads whatever the running
  interpreter's extension suffixes are;
- a bundled module that fails to import reports its own error (the fallback to the installed
  package is taken only when the bundled module is not there at all);
- the FMU records the Python its scripts need, and hostcheck checks the host's Python against it
  (and no longer asks for pythonfmu, which every FMU bundles).

``HELIXCOSIM_OTHER_PYTHON`` (a Python of another minor version with numpy and scipy, built with a
shared libpython) runs the plant under it in the C host for real.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from helixcosim.cosim.build import STAMP_FILE, fmu_record
from helixcosim.units.plant.helixplant import kernels
from helixcosim.hostcheck import check, check_fmu_python, find_libpython, probe, version_allowed
from test_chost import CC, compile_host, extract, fmpy_reference, real_outputs, run_host

MINOR = f"{sys.version_info[0]}.{sys.version_info[1]}"
OTHER_MINOR = f"{sys.version_info[0]}.{sys.version_info[1] + 1}"
OTHER_SUFFIXES = [f".cpython-3{sys.version_info[1] + 1}-x86_64-linux-gnu.so", ".abi3.so", ".so"]


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    if CC is None:
        pytest.skip("no C compiler (cc or gcc) on PATH")
    return compile_host("fmi2host", tmp_path_factory.mktemp("chost"))


@pytest.fixture(scope="module")
def host_env() -> dict:
    """The README's recipe for this interpreter (test_chost's)."""
    from test_chost import readme_host_env
    return readme_host_env()


def _rewrite(src: Path, dst: Path, drop=(), add=None, record=None) -> Path:
    """A copy of the FMU ``src`` without the members ``drop``, with ``add`` {name: bytes}, and its
    build record updated with ``record``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if item.filename in drop:
                continue
            data = zin.read(item.filename)
            if record and item.filename == f"resources/{STAMP_FILE}":
                data = json.dumps({**json.loads(data), **record}).encode()
            zout.writestr(item, data)
        for name, data in (add or {}).items():
            zout.writestr(name, data)
    return dst


def test_the_plant_bundles_untagged_kernels_and_records_its_python(fmu_path):
    fmu = fmu_path("HelixPlant")
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
    libs = [n for n in names if "libhelixplant" in n]
    assert libs == [f"resources/helixplant/{kernels.BUNDLED_LIBRARY}"]
    assert not [n for n in names if ".cpython-" in n or ".abi3." in n]
    record = fmu_record(fmu)
    assert record["python"] == MINOR
    assert record["requires_python"] == metadata.metadata("helixcosim")["Requires-Python"]
    assert record["kernel_library"] == f"helixplant/{kernels.BUNDLED_LIBRARY}"
    # the bundled library is the installed one, byte for byte
    with zipfile.ZipFile(fmu) as z:
        assert z.read(libs[0]) == kernels.library_path().read_bytes()


_OTHER_PYTHON_PROBE = r"""
import importlib.machinery, json, sys
importlib.machinery.EXTENSION_SUFFIXES[:] = json.loads(sys.argv[2])
sys.path.insert(0, sys.argv[1])
import numpy as np
import helixplant
from helixplant import kernels
B, dB_dd, dB_dM = kernels.dipole_field(np.array([0.01, -0.02, 0.05]), np.array([0.0, 18.89, 0.0]), True)
print(json.dumps({"path": str(kernels.library_path()), "file": helixplant.__file__,
                  "B": B.tolist(), "dB_dd": dB_dd.ravel().tolist()}))
"""


def test_the_bundled_kernels_load_under_another_interpreters_suffixes(fmu_path, tmp_path):
    """The FMU's copy of the physics, imported with another minor version's extension suffixes
    (those 3.x+1 looks for), finds its library and computes what the installed package does."""
    folder = extract(fmu_path("HelixPlant"), tmp_path / "x")
    proc = subprocess.run([sys.executable, "-c", _OTHER_PYTHON_PROBE, str(folder / "resources"),
                           json.dumps(OTHER_SUFFIXES)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout)
    assert got["path"] == str(folder / "resources" / "helixplant" / kernels.BUNDLED_LIBRARY)
    assert got["file"].startswith(str(folder))
    d, M = np.array([0.01, -0.02, 0.05]), np.array([0.0, 18.89, 0.0])
    r = np.linalg.norm(d)  # the dipole field in closed form, B = mu0/4pi (3 d (d.M)/r^5 - M/r^3)
    B = kernels.K_MU * (3 * d * (d @ M) / r**5 - M / r**3)
    assert np.allclose(got["B"], B, rtol=1e-13, atol=0)
    _, dB_dd, _ = kernels.dipole_field(d, M, True)
    assert got["dB_dd"] == dB_dd.ravel().tolist()


def test_a_bundled_module_that_fails_reports_its_own_error(fmu_path, host, host_env, tmp_path):
    """Without its kernels' library the plant's instantiation fails naming the library; it does not
    fall back to the installed package (which this host's Python has) nor blame ``helixcosim``."""
    fmu = _rewrite(fmu_path("HelixPlant"), tmp_path / "HelixPlant.fmu",
                   drop={f"resources/helixplant/{kernels.BUNDLED_LIBRARY}"})
    md = read_model_description(str(fmu))
    env = dict(host_env, FMI2HOST_LOGGING="1")
    proc = run_host(host, env, extract(fmu, tmp_path / "x"), md, real_outputs(md)[:2])
    assert proc.returncode == 3, (proc.returncode, proc.stdout[-1000:], proc.stderr[-2000:])
    assert "status fmi2Instantiate null" in proc.stdout
    assert "compiled kernels are missing" in proc.stderr and kernels.BUNDLED_LIBRARY in proc.stderr
    assert "No module named 'helixcosim'" not in proc.stderr


def test_the_scripts_fall_back_only_when_the_bundled_module_is_absent(tmp_path):
    """In process (no bundled copy on sys.path) the scripts import the installed package; a bundled
    module that raises is reported as itself."""
    from helixcosim.units import source_folder
    script = source_folder("actuator") / "RpmActuator.py"
    code = ("import runpy, sys; sys.path.insert(0, sys.argv[1]); "
            "m = runpy.run_path(sys.argv[2]); print(m['physics'].__name__)")
    ok = subprocess.run([sys.executable, "-c", code, str(tmp_path), str(script)], capture_output=True,
                        text=True, timeout=120)
    assert ok.returncode == 0 and ok.stdout.split()[-1] == "helixcosim.units.actuator.rpmactuator", ok.stderr[-2000:]
    (tmp_path / "rpmactuator").mkdir()
    (tmp_path / "rpmactuator" / "__init__.py").write_text("import not_a_module_xyz\n")
    (tmp_path / "rpmactuator_fmuglue").mkdir()
    (tmp_path / "rpmactuator_fmuglue" / "__init__.py").write_text("")
    bad = subprocess.run([sys.executable, "-c", code, str(tmp_path), str(script)], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 1
    assert "No module named 'not_a_module_xyz'" in bad.stderr.strip().splitlines()[-1]


@pytest.mark.parametrize("minor, requires, ok", [
    ("3.11", ">=3.10", True), ("3.10", ">=3.10", True), ("3.9", ">=3.10", False),
    ("3.13", ">=3.10,<3.13", False), ("3.12", ">=3.10, <3.13", True), ("3.12", "", True),
    ("3.12", "==3.11", False), ("3.12", "!=3.11", True), ("3.10", ">3.10", False)])
def test_version_allowed(minor, requires, ok):
    assert version_allowed(minor, requires) is ok


def test_version_allowed_names_a_clause_it_cannot_read():
    with pytest.raises(ValueError, match="'>=three'"):
        version_allowed("3.11", ">=three")


def _info(minor: str, suffixes: list[str]) -> dict:
    return {"minor": minor, "EXT_SUFFIXES": suffixes}


def test_hostcheck_compares_the_recorded_python_with_the_hosts(fmu_path, tmp_path):
    fmu = fmu_path("HelixPlant")
    here = [f".cpython-3{sys.version_info[1]}-x86_64-linux-gnu.so", ".abi3.so", ".so"]
    lines, problems = check_fmu_python(fmu, _info(MINOR, here))
    assert problems == [] and "the same minor version" in lines[0]
    lines, problems = check_fmu_python(fmu, _info(OTHER_MINOR, OTHER_SUFFIXES))
    assert problems == [] and f"built with {MINOR}" in lines[0]
    # an FMU whose scripts need a newer Python than the host's
    newer = _rewrite(fmu, tmp_path / "newer.fmu", record={"requires_python": f">={OTHER_MINOR}"})
    lines, problems = check_fmu_python(newer, _info(MINOR, here))
    assert lines == [] and len(problems) == 1
    assert f"needs Python >={OTHER_MINOR}" in problems[0] and f"the host's Python is {MINOR}" in problems[0]
    # an FMU built by an older helixcosim: no record of its Python
    old = _rewrite(fmu, tmp_path / "old.fmu", record={"python": None})
    assert "records no Python version" in check_fmu_python(old, _info(MINOR, here))[1][0]
    # not an FMU of this project
    (tmp_path / "junk.fmu").write_bytes(b"not a zip")
    assert "helixcosim_build.json" in check_fmu_python(tmp_path / "junk.fmu", _info(MINOR, here))[1][0]


def test_hostcheck_refuses_a_library_tagged_for_another_interpreter(fmu_path, tmp_path):
    """The trap as it was: a kernel library carrying this interpreter's tag, checked for a host of
    the next minor version (and accepted for this one)."""
    tag = f"_libhelixplant.cpython-3{sys.version_info[1]}-x86_64-linux-gnu.so"
    lib = f"resources/helixplant/{kernels.BUNDLED_LIBRARY}"
    fmu = fmu_path("HelixPlant")
    with zipfile.ZipFile(fmu) as z:
        data = z.read(lib)
    tagged = _rewrite(fmu, tmp_path / "tagged.fmu", drop={lib}, add={f"resources/helixplant/{tag}": data})
    _, problems = check_fmu_python(tagged, _info(OTHER_MINOR, OTHER_SUFFIXES))
    assert len(problems) == 1 and tag in problems[0] and "rebuild" in problems[0]
    here = [f".cpython-3{sys.version_info[1]}-x86_64-linux-gnu.so", ".abi3.so", ".so"]
    assert check_fmu_python(tagged, _info(MINOR, here))[1] == []


def test_hostcheck_does_not_ask_for_pythonfmu(fmu_path, tmp_path):
    """A Python whose pythonfmu cannot be imported passes (every FMU bundles its own)."""
    shadow = tmp_path / "shadow" / "pythonfmu"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text('raise ImportError("no pythonfmu in this Python")\n')
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["PYTHONPATH"] = str(shadow.parent)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    proc = subprocess.run([sys.executable, "-m", "helixcosim.hostcheck", "--json", "--fmu",
                           str(fmu_path("HelixPlant"))], env=env, capture_output=True, text=True,
                          timeout=300)
    facts = json.loads(proc.stdout)
    assert not any("pythonfmu" in p for p in facts["problems"]), facts["problems"]
    assert facts["fmus"] == [str(fmu_path("HelixPlant"))]
    if find_libpython(probe(sys.executable))[0] is not None:
        assert proc.returncode == 0 and facts["ok"], facts["problems"]


def test_hostcheck_names_a_missing_fmu():
    proc = subprocess.run([sys.executable, "-m", "helixcosim.hostcheck", "--fmu", "/nonexistent/X.fmu"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--fmu /nonexistent/X.fmu: no such file" in proc.stderr


def test_check_reports_each_fmu(fmu_path):
    code, facts, lines, problems = check(sys.executable, [fmu_path("HelixPlant")])
    assert facts["fmus"] == [str(fmu_path("HelixPlant"))]
    assert any(line.startswith("HelixPlant.fmu: Python ") for line in lines)


OTHER = os.environ.get("HELIXCOSIM_OTHER_PYTHON")


@pytest.mark.skipif(not OTHER, reason="HELIXCOSIM_OTHER_PYTHON (another Python minor with numpy and scipy) "
                                      "not set")
def test_the_plant_runs_under_another_python_minor(fmu_path, host, tmp_path):
    """The issue's failure, for real: the plant built here, run by the C host in another minor
    version of Python (its libpython preloaded, its bin first on PATH), equals fmpy's run here."""
    info = probe(OTHER, modules=("numpy", "scipy"))
    assert info["minor"] != MINOR, f"{OTHER} is Python {info['minor']}, the same minor as this one"
    lib, tried = find_libpython(info)
    assert lib is not None, tried
    fmu = fmu_path("HelixPlant")
    md = read_model_description(str(fmu))
    vrs = real_outputs(md)
    env = {"HOME": os.environ.get("HOME", "/"), "LD_PRELOAD": str(lib),
           "PATH": f"{Path(OTHER).parent}{os.pathsep}/usr/bin{os.pathsep}/bin"}
    proc = run_host(host, env, extract(fmu, tmp_path / "x"), md, vrs)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stderr[-2000:]}"
    got = np.array([[float(v) for v in line.split()] for line in proc.stdout.splitlines()])
    ref = fmpy_reference(fmu, tmp_path / "ref", md, vrs)
    scale = np.maximum(np.abs(ref).max(axis=0), 1e-300)
    assert got.shape == ref.shape and float((np.abs(got - ref) / scale).max()) <= 1e-12
