"""The native (C only) plant FMU, HelixPlantNative, against the pythonfmu HelixPlant.

Both FMUs run through fmpy with the same parameters and inputs; the native plant must equal the
pythonfmu plant to 1e-12 relative (each array against its largest entry) on the states and the
tangents, in the kernel's reference configurations (tests/data/record_kernel_reference.py: both
coefficient models, the interface crossing, left-handed, the moving magnet in absolute position,
torque only) plus the gel and the internal magnet, across a save/restore and a
serialise/deserialise of its state, and through fig2, fig8 and line as whole co-simulations.
Its model description is the pythonfmu plant's (variables and ModelStructure), and a bad
parameter is fmi2Error from the call that sees it, with the reason logged.  (Other hosts, FMI 3
and the cross-compiled binaries: tests/test_native_hosts.py.)
"""
from __future__ import annotations

import importlib.util
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException

from fmuinstance import FmuInstance
from helixcosim.units.plant.helixplant import PlantParams

DATA = Path(__file__).with_name("data")
_spec = importlib.util.spec_from_file_location("record_kernel_reference", DATA / "record_kernel_reference.py")
REC = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(REC)

STATES = ("x", "y", "z", "alpha", "beta", "gamma")
TANGENTS = tuple(f"tan{k}_{s}" for k in range(4) for s in STATES)
MAGNET = ("x", "y", "z", "vx", "vy", "vz", "mx", "my", "mz", "wx", "wy", "wz")
OTHER = ("vx", "vy", "vz", "wx", "wy", "wz", "spin_rate", "axis_x", "axis_y", "axis_z", "Bx", "By", "Bz",
         "field_rate_x", "field_rate_y", "field_rate_z", "Fm_x", "Fm_y", "Fm_z", "tail_fraction")
PAIR = ("HelixPlant", "HelixPlantNative")


@pytest.fixture(scope="module")
def unzipped(fmu_path, tmp_path_factory):
    root = tmp_path_factory.mktemp("native")
    return {m: Path(extract(str(fmu_path(m)), str(root / m))) for m in PAIR}


def plant_starts(p: PlantParams, x0) -> dict:
    """The FMU parameters of a PlantParams (and the initial state x0)."""
    g = p.geometry
    out = {n: getattr(g, n) for n in ("length", "pitch", "helix_radius", "filament_radius",
                                      "head_radius", "head_position", "rho_head", "rho_tail")}
    out.update(handedness=g.handedness, n_segments=p.n_segments,
               drag_model={"lighthill": 0, "gray_hancock": 1}[p.drag_model],
               medium2_model={"newtonian": 0, "gel": 1}[p.medium2_model],
               position_mode=p.position_mode, magnetic_force=p.magnetic_force, gravity=p.gravity,
               buoyancy_torque_printed=p.buoyancy_torque_printed)
    for n in ("eta1", "eta2", "rho1", "rho2", "eta_gel", "E_gel", "interface_width", "m_head", "g", "max_step"):
        out[n] = getattr(p, n)
    out.update(zip(("interface_x", "interface_y", "interface_z"), p.interface_point))
    out.update(zip(("interface_nx", "interface_ny", "interface_nz"), p.interface_normal))
    out.update(zip((f"{s}0" for s in STATES), x0))
    return out


def magnet_inputs(mag) -> dict:
    """The magnet inputs at one instant, and as input tangents of directions 2 (f) and 3 (p) the
    magnet's derivative columns (moved with it by MagnetState.advanced)."""
    vals = np.concatenate([mag.pos, mag.vel, mag.moment, mag.spin])
    out = {f"magnet_{n}": float(v) for n, v in zip(MAGNET, vals)}
    for k, q in ((2, 0), (3, 1)):
        d = np.concatenate([mag.d_pos[:, q], mag.d_vel[:, q], mag.d_moment[:, q], mag.d_spin[:, q]])
        out.update({f"tan{k}_magnet_{n}": float(v) for n, v in zip(MAGNET, d)})
    return out


def run(unzipped, model: str, starts: dict, mag, steps: int, h: float = 0.01, internal: bool = False):
    """Rows of states + tangents + other outputs after initialisation and after each step."""
    inst = FmuInstance(unzipped[model], {**starts, **magnet_inputs(mag)}, name=model)
    rows = []
    try:
        for k in range(steps + 1):
            rows.append(inst.get(STATES + TANGENTS + OTHER))
            if k == steps:
                break
            if not internal:
                inst.set(magnet_inputs(mag.advanced(k * h)))
            inst.fmu.doStep(k * h, h)
    finally:
        inst.close()
    return np.array(rows)


def assert_close(a: np.ndarray, b: np.ndarray, what: str, rtol: float = 1e-12) -> None:
    assert a.shape == b.shape
    for name, cols in (("states", slice(0, 6)), ("tangents", slice(6, 30)), ("outputs", slice(30, None))):
        scale = float(np.abs(a[:, cols]).max())
        assert scale > 0, (what, name)
        err = float(np.abs(a[:, cols] - b[:, cols]).max()) / scale
        assert err <= rtol, f"{what} {name}: relative difference {err:.3e}"


def _config(name: str):
    if name == "gel":  # the gel past an interface the robot straddles
        p = PlantParams(geometry=REC.OLD_GEOMETRY, medium2_model="gel", eta1=5.0,
                        interface_point=(0.002, 0.0, 0.0), interface_width=2e-4)
        return p, {"kind": "radial", "f": 2.0, "p": 0.075, "moment": 12.6, "offset_mode": True}
    return REC._params(name)


@pytest.mark.parametrize("name", REC.CONFIGS + ("gel",))
def test_native_equals_pythonfmu_in_the_reference_configurations(unzipped, name):
    params, mspec = _config(name)
    seeds = ("eta_gel", "E_gel") if params.medium2_model == "gel" else ("eta1", "m_head")
    starts = {**plant_starts(params, (0.0, 0.0, 0.0, 0.05, 0.02, -0.03)),
              "tan0_param": seeds[0], "tan1_param": seeds[1]}
    mag = REC.magnet(mspec)
    got = {m: run(unzipped, m, starts, mag, 60) for m in PAIR}
    assert np.abs(got["HelixPlant"][-1, 6:30]).min() > 0  # every direction really was integrated
    assert_close(got["HelixPlantNative"], got["HelixPlant"], name)


def test_native_equals_pythonfmu_with_the_internal_magnet(unzipped):
    params, mspec = REC._params("absolute_axial")  # a magnet moving along x and spinning
    starts = {**plant_starts(params, (0.0, 0.0, 0.0, 0.05, 0.02, -0.03)), "internal_magnet": True,
              "tan0_param": "eta2"}
    mag = REC.magnet(mspec)
    got = {m: run(unzipped, m, starts, mag, 60, internal=True) for m in PAIR}
    assert_close(got["HelixPlantNative"], got["HelixPlant"], "internal magnet")


def _fig2_start():
    params = PlantParams(eta1=5.0, eta2=10.0, interface_point=(0.034, 0.0, 0.0))
    starts = {**plant_starts(params, (0.0,) * 6), "tan0_param": "eta1"}
    return starts, REC.magnet({"kind": "radial", "f": 5.0, "p": 0.075, "moment": 18.89, "offset_mode": True})


def _steps(inst, mag, k0, k1, h=0.01):
    rows = []
    for k in range(k0, k1):
        inst.set(magnet_inputs(mag.advanced(k * h)))
        inst.fmu.doStep(k * h, h)
        rows.append(inst.get(STATES + TANGENTS + OTHER))
    return np.array(rows)


def test_save_restore_and_serialised_state_continue_identically(unzipped):
    starts, mag = _fig2_start()
    a = FmuInstance(unzipped["HelixPlantNative"], {**starts, **magnet_inputs(mag)}, name="a")
    b = FmuInstance(unzipped["HelixPlantNative"], {"eta1": 1.0, "n_segments": 8}, name="b")
    try:
        _steps(a, mag, 0, 20)
        state = a.fmu.getFMUstate()
        blob = a.fmu.serializeFMUstate(state)
        first = _steps(a, mag, 20, 40)
        a.fmu.setFMUstate(state)
        again = _steps(a, mag, 20, 40)
        np.testing.assert_array_equal(again, first)
        # into another instance, built with other parameters: rebuilt from the saved ones
        restored = b.fmu.deSerializeFMUstate(blob)
        b.fmu.setFMUstate(restored)
        other = _steps(b, mag, 20, 40)
        np.testing.assert_array_equal(other, first)
        a.fmu.freeFMUstate(state)
        b.fmu.freeFMUstate(restored)
        with pytest.raises(FMICallException):  # bytes that are no state: refused, reason logged
            b.fmu.deSerializeFMUstate(b"\0" * 64)
        assert any("not a serialised state" in t for t in b.texts), b.texts
    finally:
        a.close()
        b.close()
    # and it equals the pythonfmu plant over the whole run
    ref = FmuInstance(unzipped["HelixPlant"], {**starts, **magnet_inputs(mag)}, name="ref")
    try:
        pyrows = _steps(ref, mag, 0, 40)[20:]
    finally:
        ref.close()
    assert_close(first, pyrows, "save/restore")


@pytest.mark.parametrize("bad, reason", [
    ({"eta1": -1.0}, "eta1 = -1.0 must be a positive finite number"),
    ({"n_segments": 2}, "n_segments = 2 must be an integer in [4, 100000]"),
    ({"filament_radius": 0.7e-3}, "filament_radius = 0.0007 must be smaller than helix_radius = 0.0006"),
    ({"tan1_param": "length"}, "tan1_param = 'length' is a Real parameter of the HelixPlant that its "
                               "tangents do not differentiate with respect to"),
    ({"beta0": math.pi / 2}, "beta0 = 1.5707963267948966 is at the Euler-angle singularity"),
    ({"interface_nx": 0.0}, "interface_normal = (0.0, 0.0, 0.0) must be a non-zero 3-vector"),
])
def test_bad_parameter_is_fmi2error_with_the_pythonfmu_reason(unzipped, bad, reason):
    for model in PAIR:
        inst = FmuInstance(unzipped[model], bad, name=model, initialise=False)
        try:
            if model == "HelixPlantNative":
                with pytest.raises(FMICallException) as exc:  # fmi2Error from this call
                    inst.fmu.exitInitializationMode()
                assert exc.value.status == 3
            else:
                inst.fmu.exitInitializationMode()  # pythonfmu: fmi2OK, the error logged
            assert any(reason in t and s == 3 for s, t in inst.messages), (model, inst.messages)
        finally:
            inst.fmu.freeInstance()


def test_bad_input_fails_the_step_with_the_reason_and_no_crash(unzipped):
    starts, mag = _fig2_start()
    inst = FmuInstance(unzipped["HelixPlantNative"], {**starts, **magnet_inputs(mag)}, name="n")
    try:
        with pytest.raises(FMICallException):  # set a fixed parameter after initialisation
            inst.fmu.setReal([inst.vr["eta1"].valueReference], [3.0])
        assert any("eta1 is a fixed parameter" in t for t in inst.texts)
    finally:
        inst.fmu.freeInstance()
    inst = FmuInstance(unzipped["HelixPlantNative"], {**starts, **magnet_inputs(mag)}, name="n")
    try:
        inst.set({"magnet_y": float("nan")})
        with pytest.raises(FMICallException):
            inst.fmu.doStep(0.0, 0.01)
        assert any("magnet_y = nan is not finite" in t for t in inst.texts)
        with pytest.raises(FMICallException):  # and every later step, repeating the reason
            inst.fmu.doStep(0.0, 0.01)
        assert "magnet_y = nan is not finite" in inst.texts[-1]
    finally:
        inst.fmu.freeInstance()


def _md_variables(path: Path) -> list[tuple]:
    md = read_model_description(str(path))
    return [(v.name, v.valueReference, v.type, v.causality, v.variability, v.initial, v.unit,
             v.start, v.description) for v in md.modelVariables]


def _structure(path: Path) -> list:
    md = read_model_description(str(path))
    return [[(u.variable.name, [d.name for d in (u.dependencies or [])], u.dependenciesKind)
             for u in group] for group in (md.outputs, md.initialUnknowns)]


def test_model_description_is_the_pythonfmu_plants(fmu_path):
    native, py = fmu_path("HelixPlantNative"), fmu_path("HelixPlant")
    assert _md_variables(native) == _md_variables(py)
    assert _structure(native) == _structure(py)
    md = read_model_description(str(native))
    cs = md.coSimulation
    assert (md.modelName, cs.modelIdentifier) == ("HelixPlantNative", "HelixPlantNative")
    assert not cs.needsExecutionTool and cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    with zipfile.ZipFile(native) as z:
        names = z.namelist()
    assert "binaries/linux64/HelixPlantNative.so" in names
    assert not [n for n in names if n.endswith((".py", ".pyc")) or "python" in n.lower()]


def test_fmpy_validate_is_clean(fmu_path):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmu_path("HelixPlantNative"))) == []


def test_the_library_exports_only_the_fmi_functions(unzipped):
    import subprocess
    lib = unzipped["HelixPlantNative"] / "binaries" / "linux64" / "HelixPlantNative.so"
    out = subprocess.run(["nm", "-D", "--defined-only", str(lib)], capture_output=True, text=True,
                         check=True).stdout
    syms = sorted(line.split()[-1] for line in out.splitlines() if line.strip())
    assert syms and all(s.startswith("fmi2") for s in syms), syms
    assert {"fmi2Instantiate", "fmi2DoStep", "fmi2GetFMUstate", "fmi2DeSerializeFMUstate"} <= set(syms)


def _cosim(name: str, plant: str, fmu_dir: Path, stop: float, plant_params: dict, tangents=()):
    from helixcosim.cosim.master import run_scenario
    from helixcosim.cosim.scenario import parse_scenario, raw_scenario
    raw = raw_scenario(name)
    raw.pop("extends", None)
    raw["experiment"]["stop"] = stop
    raw["components"]["plant"]["fmu"] = plant
    raw["components"]["plant"].setdefault("parameters", {}).update(plant_params)
    raw.setdefault("outputs", {})["decimate"] = 1
    if tangents:
        raw["tangents"] = list(tangents)
    res = run_scenario(parse_scenario(raw), fmu_dir=fmu_dir)
    assert res.complete, res.error
    return res.columns


@pytest.mark.parametrize("name, stop, params, tangents", [
    # the tangents of a plant parameter and of an actuator one (through the input tangents)
    ("fig2", 3.0, {}, ("plant.eta1", "actuator.p")),
    ("fig8", 3.0, {"interface_x": 0.001}, ("plant.eta_gel",)),  # the oil -> gel crossing
    ("line", 2.0, {}, ()),
])
def test_whole_cosimulations_with_the_native_plant_equal_the_pythonfmu_plants(fmu_path, fmu_dir, name,
                                                                            stop, params, tangents):
    for m in PAIR + ("RpmActuator", "Tracker"):
        fmu_path(m)  # built into fmu_dir once
    runs = {m: _cosim(name, m, fmu_dir, stop, params, tangents) for m in PAIR}
    py, nat = runs["HelixPlant"], runs["HelixPlantNative"]
    assert sorted(py) == sorted(nat)
    cols = [c for c in py if c.startswith("plant.") and c.split(".", 1)[1] in STATES + TANGENTS]
    assert len(cols) >= 5
    if tangents:
        assert {f"plant.tan{k}_x" for k in range(len(tangents))} <= set(cols), cols
    for c in cols:
        a, b = np.asarray(nat[c], float), np.asarray(py[c], float)
        scale = float(np.abs(b).max()) or 1.0
        assert float(np.abs(a - b).max()) / scale <= 1e-12, c
    assert float(np.abs(py["plant.x"]).max()) > 1e-4  # it swam


def _messages_and_outcome(inst):
    out = {n: inst.fmu.getBoolean([inst.vr[n].valueReference])[0] for n in ("valid", "terminated")}
    out["outcome"] = inst.fmu.getInteger([inst.vr["outcome"].valueReference])[0]
    out["outcome_time"] = inst.get(["outcome_time"])[0]
    out["n_rhs"] = inst.fmu.getInteger([inst.vr["n_rhs"].valueReference])[0]
    return out


def _same_messages(a: list[str], b: list[str]) -> bool:
    return a == [m.replace("HelixPlant:", "HelixPlantNative:") for m in b]


def test_error_control_and_outcome_events_as_in_the_pythonfmu_plant(unzipped):
    """A low viscosity (0.05 Pa s): the error-controlled step refines its substeps (more than
    ceil(h / max_step) a step) and the Reynolds number leaves the Stokes regime (valid latched
    false, outcome 2, one warning); both plants agree on the states, tangents, outputs, the
    outcome and the warning's text.  With too small a max_substeps both refuse the step with
    the same reason."""
    params = PlantParams(eta1=0.05, eta2=0.05)
    starts = {**plant_starts(params, (0.0, 0.0, 0.0, 0.05, 0.02, -0.03)), "tan0_param": "eta1"}
    mag = REC.magnet({"kind": "radial", "f": 5.0, "p": 0.075, "moment": 18.89, "offset_mode": True})
    got, warnings, outcome = {}, {}, {}
    for m in PAIR:
        inst = FmuInstance(unzipped[m], {**starts, **magnet_inputs(mag)}, name=m)
        try:
            got[m] = _steps(inst, mag, 0, 30)
            warnings[m] = [t for s, t in inst.messages if s == 1]
            outcome[m] = _messages_and_outcome(inst)
        finally:
            inst.close()
    assert_close(got["HelixPlantNative"], got["HelixPlant"], "error-controlled steps")
    assert outcome["HelixPlantNative"] == outcome["HelixPlant"]
    assert outcome["HelixPlant"]["n_rhs"] > 30 * 4 * 2  # refined beyond ceil(h / max_step) = 2
    assert outcome["HelixPlant"]["outcome"] == 2 and not outcome["HelixPlant"]["valid"]
    assert len(warnings["HelixPlantNative"]) == 1 and "Stokes regime" in warnings["HelixPlantNative"][0]
    assert _same_messages(warnings["HelixPlantNative"], warnings["HelixPlant"])
    reasons = {}
    for m in PAIR:
        inst = FmuInstance(unzipped[m], {**starts, **magnet_inputs(mag), "max_substeps": 3}, name="u")
        try:
            inst.set(magnet_inputs(mag))
            try:
                inst.fmu.doStep(0.0, 0.01)
            except FMICallException:
                pass
            reasons[m] = [t for s, t in inst.messages if s >= 3]
        finally:
            inst.fmu.freeInstance()
    why = "cannot meet the tolerance"
    assert all(any(why in t for t in reasons[m]) for m in PAIR), reasons
    cut = lambda ts: [t[t.index("failed:"):].split("\n")[0] for t in ts if why in t][0]  # noqa: E731
    assert cut(reasons["HelixPlantNative"]) == cut(reasons["HelixPlant"]).replace("FmuInputError: ", "")


def test_reaching_the_magnet_ends_the_run_as_in_the_pythonfmu_plant(unzipped):
    """A magnet held 3 cm above the robot (absolute position) pulls it up to its body (a 17.5 mm x
    20 mm disk): the contact ends the run (terminated, outcome 1 at the contact time, one
    warning); later steps hold the state and the outputs."""
    params = PlantParams(eta1=5.0, eta2=5.0, position_mode=0)
    # (max_reynolds raised: pulled at up to ~0.1 m/s the robot leaves the Stokes regime first)
    starts = {**plant_starts(params, (0.0,) * 6), "tan0_param": "eta1", "max_reynolds": 1e9}
    mag = REC.magnet({"kind": "radial", "f": 2.0, "p": 0.03, "moment": 18.89, "offset_mode": False})
    got, warnings, outcome = {}, {}, {}
    for m in PAIR:
        inst = FmuInstance(unzipped[m], {**starts, **magnet_inputs(mag)}, name=m)
        try:
            got[m] = _steps(inst, mag, 0, 200)
            warnings[m] = [t for s, t in inst.messages if s == 1]
            outcome[m] = _messages_and_outcome(inst)
        finally:
            inst.close()
    assert outcome["HelixPlant"]["terminated"] and outcome["HelixPlant"]["outcome"] == 1, outcome
    assert outcome["HelixPlantNative"] == outcome["HelixPlant"]
    assert_close(got["HelixPlantNative"], got["HelixPlant"], "contact")
    assert any("reached the magnet" in w for w in warnings["HelixPlantNative"])
    assert _same_messages(warnings["HelixPlantNative"], warnings["HelixPlant"])
    held = got["HelixPlantNative"][-5:]
    assert np.array_equal(held, np.repeat(held[:1], 5, axis=0))  # the state and outputs are held


def test_packaged_start_values_are_applied_at_instantiation(fmu_path, tmp_path):
    """An SSP package's copy of the FMU (helixcosim export-ssp: resources/helixcosim_starts.json)
    starts at its packaged parameter values in a host that sets none, as the pythonfmu plant
    does; a bad file is a refused instantiation with the reason logged."""
    from helixcosim.cosim.export import fmu_with_starts
    values = {"eta1": 2.5, "interface_x": 0.004, "gravity": False, "n_segments": 48, "tan0_param": "eta1"}
    mag = REC.magnet({"kind": "radial", "f": 5.0, "p": 0.075, "moment": 18.89, "offset_mode": True})
    rows = {}
    for m in PAIR:
        copy = tmp_path / f"{m}.fmu"
        copy.write_bytes(fmu_with_starts(fmu_path(m), values))
        inst = FmuInstance(Path(extract(str(copy), str(tmp_path / m))), magnet_inputs(mag), name=m)
        try:
            assert inst.get(["eta1", "interface_x"]) == [2.5, 0.004]
            assert inst.fmu.getString([inst.vr["tan0_param"].valueReference]) == [b"eta1"]
            rows[m] = _steps(inst, mag, 0, 20)
        finally:
            inst.close()
    assert_close(rows["HelixPlantNative"], rows["HelixPlant"], "packaged starts")
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(fmu_path("HelixPlantNative")) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item.filename))
        dst.writestr("resources/helixcosim_starts.json", '{"x": 1.0}')  # an output
    from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
    md = read_model_description(str(bad))
    texts = []
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, inst, status, cat, msg: texts.append(msg.decode()))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(bad), str(tmp_path / "bad")),
                    modelIdentifier="HelixPlantNative", instanceName="bad")
    fmu.instantiate(callbacks=cb, loggingOn=True)
    try:
        with pytest.raises(FMICallException):  # the instance is failed: its next call is refused
            fmu.setupExperiment(startTime=0.0)
    finally:
        fmu.freeInstance()
    assert any("cannot apply the packaged start values" in t and "x is an output, not a parameter" in t
               for t in texts), texts


def test_the_native_header_takes_the_tables_value_references():
    """VR_<name> is each variable's own value reference (Var.vr), and a table whose references
    have a gap is refused: the C plant indexes its arrays by them."""
    import dataclasses
    import re as _re
    from helixcosim.cosim.native_build import variables_header
    from helixcosim.units import slave_class
    table = slave_class("HelixPlant").VARIABLES
    header = variables_header("guid")
    got = dict(_re.findall(r"#define VR_(\w+) (\d+)", header))
    assert got == {var.name: str(var.vr) for var in table}
    gapped = tuple(dataclasses.replace(v, vr=v.vr + 1) if v.vr >= 3 else v for v in table)
    with pytest.raises(ValueError, match="without gap"):
        variables_header("guid", gapped)
