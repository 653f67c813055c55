"""The native plant FMU (HelixPlantNative, issue 25) in hosts other than fmpy's Python API and on
other platforms: the C hosts of tests/chost under an empty environment (env -i: no Python, no
LD_PRELOAD, no PATH), libcosim, the FMI 3.0 variant, and the cross-compiled binaries' exports.
(The equality with the pythonfmu plant: tests/test_native_plant.py.)"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException

from fmuinstance import FmuInstance

STATES = ("x", "y", "z", "alpha", "beta", "gamma")


def test_c_host_runs_the_native_plant_with_an_empty_environment(fmu_path, tmp_path):
    """tests/chost/fmi2host.c with ``env -i``: no LD_PRELOAD, no PATH, no Python; it exits 0 and
    its outputs equal fmpy's for the same steps."""
    import shutil
    import subprocess
    import test_chost as ch
    if ch.CC is None:
        pytest.skip("no C compiler (cc or gcc) on PATH")
    host = ch.compile_host("fmi2host", tmp_path)
    fmu = fmu_path("HelixPlantNative")
    md = read_model_description(str(fmu))
    vrs = ch.real_outputs(md)
    folder = ch.extract(fmu, tmp_path / "x")
    env_i = shutil.which("env")
    proc = subprocess.run([env_i, "-i", str(host), str(folder), md.coSimulation.modelIdentifier, md.guid,
                           str(ch.STEPS), repr(ch.H), ",".join(map(str, vrs))], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    assert "status " not in proc.stdout
    got = np.array([[float(v) for v in line.split()] for line in proc.stdout.splitlines()])
    ref = ch.fmpy_reference(fmu, tmp_path / "ref", md, vrs)
    assert got.shape == ref.shape == (ch.STEPS, 1 + len(vrs))
    np.testing.assert_array_equal(got, ref)


def test_libcosim_runs_the_native_plant_like_fmpy(fmu_path):
    import test_libcosim as lc
    path = fmu_path("HelixPlantNative")
    inputs, params = lc.SINGLE["HelixPlant"]
    names = lc._real_outputs(path)
    n = 40
    run = lc.LibcosimRun()
    run.add("u", path, {**params, **inputs})
    run.observe("u", names)
    run.step(n)
    got = run.series("u", names)
    ref = lc._fmpy_single(path, {**params, **inputs}, names, n)
    assert got.shape == ref.shape == (n + 1, len(names))
    assert np.isfinite(ref).all() and np.abs(ref).max() > 0
    np.testing.assert_array_equal(got, ref)
    # and the pythonfmu plant under libcosim gives the same to 1e-12
    py = lc._fmpy_single(fmu_path("HelixPlant"), {**params, **inputs}, names, n)
    assert lc._worst_relative(got, py) <= 1e-12


def test_fmi3_variant_is_valid_and_refuses_a_bad_parameter_with_fmi3error(tmp_path):
    """HelixPlantNative3 (FMI 3.0, binaries/x86_64-linux, from the same sources): fmpy validate
    is clean; a bad parameter is fmi3Error from fmi3ExitInitializationMode with the reason logged.
    (Its results are bit-identical to the FMI 2 build: tests/test_fmi3.py.)"""
    from fmpy.fmi3 import FMU3Slave
    from fmpy.validation import validate_fmu
    from helixcosim.cosim.build import FMUS, build_fmu
    path = build_fmu(FMUS["HelixPlantNative"], tmp_path, fmi=3)
    assert path.name == "HelixPlantNative3.fmu"
    assert validate_fmu(str(path)) == []
    with zipfile.ZipFile(path) as z:
        assert "binaries/x86_64-linux/HelixPlantNative3.so" in z.namelist()
    md = read_model_description(str(path))
    assert md.fmiVersion == "3.0" and not md.coSimulation.needsExecutionTool
    unzip = extract(str(path), str(tmp_path / "x"))
    messages = []
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="HelixPlantNative3", instanceName="n3")
    fmu.instantiate(loggingOn=True, logMessage=lambda env, status, cat, msg: messages.append((status, msg.decode())))
    try:
        fmu.enterInitializationMode(startTime=0.0)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        fmu.setFloat64([vr["eta2"]], [float("inf")])
        with pytest.raises(FMICallException) as exc:
            fmu.exitInitializationMode()
        assert exc.value.status == 3
        assert any(s == 3 and "eta2 = inf must be a positive finite number" in m for s, m in messages), messages
    finally:
        fmu.freeInstance()


def test_c_fmi3_host_runs_the_native_fmi3_plant_with_an_empty_environment(fmu_path, tmp_path):
    """tests/chost/fmi3host.c under ``env -i`` runs HelixPlantNative3 (exit 0); its outputs equal
    the FMI 2 native plant's under fmpy for the same steps, bit for bit."""
    import shutil
    import subprocess
    import test_chost as ch
    from helixcosim.cosim.build import FMUS, build_fmu
    if ch.CC is None:
        pytest.skip("no C compiler (cc or gcc) on PATH")
    host3 = ch.compile_host("fmi3host", tmp_path)
    fmu3 = build_fmu(FMUS["HelixPlantNative"], tmp_path / "fmus3", fmi=3)
    md3 = read_model_description(str(fmu3))
    vrs = [v.valueReference for v in md3.modelVariables if v.causality == "output" and v.type == "Float64"]
    folder = ch.extract(fmu3, tmp_path / "x")
    proc = subprocess.run([shutil.which("env"), "-i", str(host3), str(folder), md3.coSimulation.modelIdentifier,
                           md3.guid, str(ch.STEPS), repr(ch.H), ",".join(map(str, vrs))], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    got = np.array([[float(v) for v in line.split()] for line in proc.stdout.splitlines()])
    fmu2 = fmu_path("HelixPlantNative")
    ref = ch.fmpy_reference(fmu2, tmp_path / "ref", read_model_description(str(fmu2)), vrs)
    np.testing.assert_array_equal(got, ref)


#: the FMI 2 model-exchange functions (a co-simulation FMU need not export them)
_FMI2_ME_ONLY = {"fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode",
                 "fmi2CompletedIntegratorStep", "fmi2SetTime", "fmi2SetContinuousStates",
                 "fmi2GetDerivatives", "fmi2GetEventIndicators", "fmi2GetContinuousStates",
                 "fmi2GetNominalsOfContinuousStates"}


def test_cross_built_binaries_export_every_fmi2_cosimulation_function(tmp_path, monkeypatch):
    """Cross-built (zig cc, helixcosim.cosim.crossbuild: what helixcosim build does with ziglang) the FMU carries linux64,
    win64 and darwin64 (universal) binaries; each exports every FMI 2 co-simulation function of
    fmi2Functions.h and nothing else, and the Linux one runs like the host build."""
    import re
    from helixcosim.cosim import crossbuild
    from helixcosim.cosim.build import FMUS, build_fmu
    from helixcosim.cosim.native_build import fmi_headers
    if not crossbuild.zig_available():
        pytest.skip("ziglang is not installed (pip install helixcosim[cross])")
    pytest.importorskip("lief")
    from helixcosim.cosim.build import fmu_record, up_to_date
    host = build_fmu(FMUS["HelixPlantNative"], tmp_path / "host")
    assert fmu_record(host)["platforms"] == ["linux64"]
    assert not up_to_date(FMUS["HelixPlantNative"], host, cross=True)  # helixcosim build redoes it
    path = build_fmu(FMUS["HelixPlantNative"], tmp_path, cross=True)
    assert fmu_record(path)["platforms"] == ["darwin64", "linux64", "win64"]
    assert up_to_date(FMUS["HelixPlantNative"], path, cross=True) and up_to_date(FMUS["HelixPlantNative"], path)
    header = (fmi_headers() / "fmi2Functions.h").read_text()
    expected = set(re.findall(r"FMI2_Export\s+fmi2\w+TYPE\s+(fmi2\w+);", header)) - _FMI2_ME_ONLY
    assert len(expected) == 34
    unzip = Path(extract(str(path), str(tmp_path / "x")))
    libs = {p.parent.name: p for p in (unzip / "binaries").rglob("HelixPlantNative.*")}
    assert set(libs) == {"linux64", "win64", "darwin64"}
    assert crossbuild.binary_format(libs["win64"]) == "PE"
    assert crossbuild.binary_format(libs["darwin64"]) == "MachO-fat"
    for folder, lib in libs.items():
        assert crossbuild.exported_symbols(lib) == expected, folder
    inst = FmuInstance(unzip, {"eta1": 5.0}, name="cross")
    try:
        inst.fmu.doStep(0.0, 0.01)
        assert np.isfinite(inst.get(STATES)).all()
    finally:
        inst.close()
