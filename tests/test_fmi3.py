"""FMI 3.0 variants of the three FMUs (issue 7, optional part): HelixPlant3, RpmActuator3 and
Tracker3, built with pythonfmu3 from the FMI 2 slave classes (units/glue/fmi3.py).

Each is valid (fmpy validate), declares the FMI 2 FMU's variables (same names, value references,
causalities, variabilities, start values, descriptions, SI units, output dependencies) plus the
independent variable ``time`` that FMI 3 requires, and gives bit-identical results to the FMI 2
FMU under fmpy for the same parameters, inputs and steps; refusals are logged errors with a
non-OK status and the host carries on; state save/restore and reset reproduce a run exactly.
"""
from __future__ import annotations

import importlib.util
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from helixcosim.units.plant import helixplant
from helixcosim.units.glue import SI_UNITS
from helixcosim.units.glue.fmi3 import FMI3_TYPES, TIME
from helixcosim.cosim.build import FMI_VERSIONS, FMUS, FMUS3, build_fmu
from helixcosim.cosim.units import load_slave_class

MODELS = tuple(FMUS)
MAGNET = ["magnet_x", "magnet_y", "magnet_z", "magnet_vx", "magnet_vy", "magnet_vz",
          "magnet_mx", "magnet_my", "magnet_mz", "magnet_wx", "magnet_wy", "magnet_wz"]


@pytest.fixture(scope="session")
def fmu3_path(tmp_path_factory):
    """``fmu3_path("HelixPlant")`` builds HelixPlant3.fmu once per session."""
    out = tmp_path_factory.mktemp("fmus3")
    cache: dict[str, Path] = {}

    def get(model: str) -> Path:
        if model not in cache:
            cache[model] = build_fmu(FMUS[model], out, fmi=3)
        return cache[model]

    return get


@pytest.fixture(scope="module")
def unzipped(tmp_path_factory):
    """One extraction per FMU file (``unzipped(path)`` -> folder)."""
    cache: dict[str, str] = {}

    def get(path: Path) -> str:
        if str(path) not in cache:
            cache[str(path)] = extract(str(path), unzipdir=str(tmp_path_factory.mktemp(path.stem)))
        return cache[str(path)]

    return get


class Instance:
    """A low-level fmpy instance of an FMI 2 or FMI 3 co-simulation FMU, variables by name.

    ``messages`` collects (status, text) from the FMU's logger; close() terminates and frees."""

    def __init__(self, path: Path, unzip: str, name: str = "inst", start: dict | None = None):
        self.md = md = read_model_description(str(path))
        self.fmi = int(md.fmiVersion[0])
        self.vars = {v.name: v for v in md.modelVariables}
        self.messages: list[tuple[int, str]] = []

        def log(*args):  # FMI 2: (env, instance, status, category, msg); FMI 3: (env, status, category, msg)
            self.messages.append((int(args[-3]), args[-1].decode(errors="replace")))

        self._log = log
        kw = dict(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
        if self.fmi == 2:
            from fmpy import calloc, free
            from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                                   fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(log)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            self._cb = cb
            self.fmu = FMU2Slave(**kw)
            self.fmu.instantiate(loggingOn=True, callbacks=cb)
            self.fmu.setupExperiment(startTime=0.0)
        else:
            from fmpy.fmi3 import FMU3Slave
            self.fmu = FMU3Slave(**kw)
            self.fmu.instantiate(loggingOn=True, logMessage=log)
        self.fmu.enterInitializationMode(**({"startTime": 0.0} if self.fmi == 3 else {}))
        for k, v in (start or {}).items():
            self.set({k: v})

    def _fns(self, typ: str, op: str):
        fmi3 = {"Real": "Float64", "Integer": "Int32"}.get(typ, typ)
        name = f"{op}{typ if self.fmi == 2 else fmi3}"
        return getattr(self.fmu, name)

    @staticmethod
    def _type2(v) -> str:
        return {"Float64": "Real", "Int32": "Integer"}.get(v.type, v.type)

    def set(self, values: dict) -> None:
        groups: dict[str, tuple[list, list]] = {}
        for n, x in values.items():
            v = self.vars[n]
            g = groups.setdefault(self._type2(v), ([], []))
            g[0].append(v.valueReference)
            g[1].append(x)
        for typ, (vrs, xs) in groups.items():
            conv = {"Real": float, "Integer": int, "Boolean": bool, "String": str}[typ]
            self._fns(typ, "set")(vrs, [conv(x) for x in xs])

    def get(self, names) -> np.ndarray:
        """The values of ``names`` as floats (Int32/Boolean converted), in that order."""
        out = {}
        by_type: dict[str, list[str]] = {}
        for n in names:
            by_type.setdefault(self._type2(self.vars[n]), []).append(n)
        for typ, ns in by_type.items():
            vals = self._fns(typ, "get")([self.vars[n].valueReference for n in ns])
            out.update(zip(ns, vals))
        return np.array([float(out[n]) for n in names])

    def outputs(self) -> list[str]:
        return [v.name for v in self.md.modelVariables if v.causality == "output"]

    def exit_init(self) -> None:
        self.fmu.exitInitializationMode()

    def step(self, t: float, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def get_state(self):
        return self.fmu.getFMUState() if self.fmi == 3 else self.fmu.getFMUstate()

    def set_state(self, state) -> None:
        (self.fmu.setFMUState if self.fmi == 3 else self.fmu.setFMUstate)(state)

    def serialize(self, state) -> bytes:
        return (self.fmu.serializeFMUState if self.fmi == 3 else self.fmu.serializeFMUstate)(state)

    def deserialize(self, blob: bytes):
        return (self.fmu.deserializeFMUState if self.fmi == 3 else self.fmu.deSerializeFMUstate)(blob)

    def errors(self) -> list[str]:
        return [m for s, m in self.messages if s >= 3]

    def close(self) -> None:
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()


# ------------------------------------------------------------------ scenarios
# One run per model: parameters, and inputs as a function of the step, the same for both FMUs.
_MAG = helixplant.radial_magnet(3.0, 0.075, 18.89, sense=-1.0, offset_mode=True)


def _plant_inputs(k: int, h: float) -> dict:
    m = _MAG.advanced(k * h)
    vals = dict(zip(MAGNET, np.concatenate([m.pos, m.vel, m.moment, m.spin]).tolist()))
    # directions 0 and 2: f and the moment, through the input tangents (direction 1: eta1, seeded)
    for k, q_i in ((0, 0), (2, 2)):
        d = np.concatenate([m.d_pos[:, q_i], m.d_vel[:, q_i], m.d_moment[:, q_i], m.d_spin[:, q_i]])
        vals.update(zip((f"tan{k}_{n}" for n in MAGNET), d.tolist()))
    return vals


def _actuator_inputs(k: int, h: float) -> dict:
    t = k * h
    # direction 2: an input tangent (directions 0 and 1 are seeded by motor_wn and the moment)
    return {"f_cmd": 3.0 + 0.5 * math.sin(2 * math.pi * t), "tan2_f_cmd": math.cos(2 * math.pi * t)}


def _tracker_inputs(k: int, h: float) -> dict:
    t = k * h
    # direction 1: input tangents of the robot's state (direction 0 is seeded by cam1_sigma)
    return {"x": 1e-3 * t, "y": 2e-4 * math.sin(5 * t), "z": -3e-4 * t, "alpha": 2 * math.pi * 3 * t,
            "beta": 0.1 * math.sin(t), "gamma": 0.05 * t, "tan1_x": t, "tan1_y": math.cos(5 * t),
            "tan1_beta": 0.3}


SCENARIOS = {
    # model: (parameters, inputs(k, h), step size, steps)
    "HelixPlant": ({"tan1_param": "eta1", "position_mode": 1},
                   _plant_inputs, 0.01, 40),
    "RpmActuator": ({"use_f_cmd": True, "start_at_rest": True, "preset": 0, "tan0_param": "motor_wn",
                     "tan1_param": "moment"}, _actuator_inputs, 0.01, 100),
    "Tracker": ({"seed": 7, "cam1_p_drop": 0.1, "cam2_p_outlier": 0.1, "cam2_latency": 0.03,
                 "tan0_param": "cam1_sigma"},
                _tracker_inputs, 0.005, 200),
}
SCENARIOS["HelixPlantNative"] = SCENARIOS["HelixPlant"]  # the native C plant: the same variables


def run(inst: Instance, model: str, k0: int = 0, n: int | None = None) -> np.ndarray:
    """Step ``inst`` through the model's scenario (from step k0); the outputs after each step."""
    _, inputs, h, n_all = SCENARIOS[model]
    names = inst.outputs()
    out = []
    for k in range(k0, k0 + (n_all if n is None else n)):
        inst.set(inputs(k, h))
        inst.step(k * h, h)
        out.append(inst.get(names))
    return np.array(out)


def _pair(model, fmu_path, fmu3_path, unzipped, name="inst", start=None):
    params = SCENARIOS[model][0] if start is None else start
    p2, p3 = fmu_path(model), fmu3_path(model)
    return (Instance(p2, unzipped(p2), name, params), Instance(p3, unzipped(p3), name, params))


# ----------------------------------------------------------------------- tests
@pytest.mark.parametrize("model", MODELS)
def test_fmi3_fmu_is_valid(model, fmu3_path):
    path = fmu3_path(model)
    assert path.name == f"{model}3.fmu"
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    assert md.fmiVersion == "3.0"
    assert md.modelName == md.coSimulation.modelIdentifier == f"{model}3"
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate  # fmpy spelling
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    assert md.defaultExperiment is not None
    assert FMUS3[f"{model}3"] is FMUS[model]


@pytest.mark.parametrize("model", MODELS)
def test_variables_and_units_equal_the_fmi2_fmus(model, fmu_path, fmu3_path):
    md2 = read_model_description(str(fmu_path(model)))
    md3 = read_model_description(str(fmu3_path(model)))
    table = {v.name: v for v in load_slave_class(model).VARIABLES}

    v3 = list(md3.modelVariables)
    time_var = v3.pop()  # the independent variable, after the table's variables
    assert (time_var.name, time_var.causality, time_var.type, time_var.unit) == \
        (TIME, "independent", "Float64", "s")
    assert time_var.valueReference == len(md2.modelVariables)
    assert [v.name for v in v3] == [v.name for v in md2.modelVariables] == list(table)

    def row(v, fmi):
        typ = FMI3_TYPES[v.type] if fmi == 2 else v.type
        return (v.name, v.valueReference, v.causality, v.variability, v.initial, typ, v.description)
    assert [row(v, 3) for v in v3] == [row(v, 2) for v in md2.modelVariables]

    for a, b in zip(md2.modelVariables, v3):
        var = table[a.name]
        if var.causality in ("parameter", "input"):
            conv = {"Real": float, "Integer": int, "Boolean": lambda x: str(x).lower() == "true",
                    "String": str}[var.type]
            a_start = a.start if var.type != "Real" else var.start  # FMI 2 Reals: checked below
            assert conv(b.start) == conv(var.start) == conv(a_start), b.name
            # (FMI 3: Float64 start values exact, written with repr)
            if var.type == "Real":  # FMI 2 (pythonfmu): 16 significant digits
                assert math.isclose(float(a.start), var.start, rel_tol=1e-15, abs_tol=0), a.name
        else:
            assert b.start is None and a.start is None, b.name
        if var.type == "Real":  # a tangent has no unit (units/TANGENTS.md): None in both
            assert a.unit == b.unit == (var.unit or None), b.name
        if var.unit:
            assert b.description.endswith(f"[{var.unit}]")
        else:
            assert "[" not in b.description[-6:], b.name

    def units(md):
        keys = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
        return {u.name: {k: getattr(u.baseUnit, k) for k in keys if getattr(u.baseUnit, k, 0)}
                for u in md.unitDefinitions}
    u3 = units(md3)
    assert u3 == {**units(md2), "s": {"s": 1}}
    assert all(u3[name] == SI_UNITS[name] for name in u3)

    def structure(unknowns):
        return [(u.variable.name, sorted(d.name for d in (u.dependencies or []))) for u in unknowns]
    assert structure(md3.outputs) == structure(md2.outputs)
    assert structure(md3.initialUnknowns) == structure(md2.initialUnknowns)
    outputs = [n for n, v in table.items() if v.causality == "output"]
    assert [name for name, _ in structure(md3.outputs)] == outputs


@pytest.mark.parametrize("model", MODELS)
def test_results_are_bit_identical_to_the_fmi2_fmu(model, fmu_path, fmu3_path, unzipped):
    a, b = _pair(model, fmu_path, fmu3_path, unzipped)
    try:
        a.exit_init()
        b.exit_init()
        assert b.outputs() == a.outputs()
        init2, init3 = a.get(a.outputs()), b.get(b.outputs())
        t0 = time.perf_counter()
        r2 = run(a, model)
        t1 = time.perf_counter()
        r3 = run(b, model)
        t2 = time.perf_counter()
        _, _, h, n = SCENARIOS[model]
        assert b.get([TIME])[0] == (n - 1) * h + h  # the end of the last step
    finally:
        a.close()
        b.close()
    print(f"\n{model}: {r2.shape[0]} steps x {r2.shape[1]} outputs; "
          f"fmi2 {t1 - t0:.3f} s, fmi3 {t2 - t1:.3f} s")
    assert np.all(np.isfinite(r2))
    assert np.array_equal(init3, init2)
    assert np.array_equal(r3, r2)  # bit-identical, not just close
    assert not any(s >= 3 for s, _ in a.messages + b.messages), a.messages + b.messages
    assert [m for _, m in b.messages] == [m for _, m in a.messages]  # same log (no fmi2 names)
    assert r2.std(axis=0).max() > 0  # the scenario does move something
    # the tangents (units/TANGENTS.md) through an FMI 3 host: String seeds, input and output
    # tangents, every direction the scenario uses moving
    names = a.outputs()
    used = {"HelixPlant": (0, 1, 2), "HelixPlantNative": (0, 1, 2), "RpmActuator": (0, 1, 2), "Tracker": (0, 1)}[model]
    for k in used:
        cols = [i for i, n in enumerate(names) if n.startswith(f"tan{k}_")]
        assert cols and np.abs(r2[:, cols]).max() > 0, (model, k)


def test_fmpy_simulate_fmu_gives_the_fmi2_result(fmu_path, fmu3_path):
    runs = {}
    for fmi, path in ((2, fmu_path("HelixPlant")), (3, fmu3_path("HelixPlant"))):
        t0 = time.perf_counter()
        runs[fmi] = simulate_fmu(str(path), stop_time=0.3, output_interval=0.01,
                                 start_values={"internal_magnet": True, "magnet_wx": -2 * np.pi * 3.0},
                                 output=list(helixplant.STATE_NAMES) + ["n_rhs", "head_medium"])
        print(f"\nsimulate_fmu HelixPlant fmi{fmi}: {time.perf_counter() - t0:.3f} s")
    assert runs[3].dtype.names == runs[2].dtype.names
    for name in runs[2].dtype.names:
        assert np.array_equal(runs[3][name], runs[2][name]), name
    ref = helixplant.simulate(helixplant.PlantModel(helixplant.PlantParams(position_mode=1)), np.zeros(6),
                              _MAG, 0.3, 0.01)
    got = np.column_stack([runs[3][n] for n in helixplant.STATE_NAMES])
    assert np.allclose(got[-1], ref["x"][-1], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("model,name,value,pattern", [
    ("HelixPlant", "eta1", -1.0, "eta1 = -1.0"),
    ("HelixPlant", "n_segments", 2, "n_segments = 2"),
    ("RpmActuator", "mode", 9, "mode = 9"),
    ("Tracker", "seed", -1, "seed = -1"),
])
def test_bad_parameter_is_a_logged_error_and_every_step_is_refused(model, name, value, pattern, fmu3_path,
                                                                    unzipped):
    path = fmu3_path(model)
    inst = Instance(path, unzipped(path), start={name: value})
    try:
        inst.exit_init()  # pythonfmu3 returns fmi3OK here whatever Python does: the refusal is logged
        refusal = inst.errors()
        with pytest.raises(FMICallException, match="fmi3DoStep") as exc:
            inst.step(0.0, 0.01)
        assert exc.value.status == 2  # fmi3Discard, as the FMI 2 FMU's fmi2Discard
        with pytest.raises(FMICallException, match="fmi3DoStep"):
            inst.step(0.0, 0.01)
    finally:
        inst.close()  # the host stays alive and can terminate and free the instance
    assert any(pattern in m for m in refusal), inst.messages
    later = [m for m in inst.errors()[len(refusal):] if "fmi3DoStep" in m]
    assert len(later) == 2 and all(pattern in m for m in later), inst.messages
    assert not any("fmi2" in m for _, m in inst.messages), inst.messages


def test_bad_input_and_misuse_are_logged_errors(fmu3_path, unzipped):
    path = fmu3_path("HelixPlant")
    inst = Instance(path, unzipped(path))
    try:
        inst.exit_init()
        inst.step(0.0, 0.01)
        inst.set({"magnet_x": float("nan")})
        with pytest.raises(FMICallException, match="fmi3DoStep"):
            inst.step(0.01, 0.01)
        x_after = inst.get(list(helixplant.STATE_NAMES))
    finally:
        inst.close()
    assert any("magnet_x = nan" in m for m in inst.errors()), inst.messages
    assert np.all(np.isfinite(x_after))

    inst = Instance(path, unzipped(path))
    try:
        inst.exit_init()
        vr_n = inst.vars["n_segments"].valueReference
        inst.fmu.setFloat64([vr_n], [3.0])  # an Int32 variable through fmi3SetFloat64
        inst.fmu.setFloat64([inst.vars[TIME].valueReference], [5.0])  # the independent variable
        n_errors = len(inst.errors())
        with pytest.raises(FMICallException, match="fmi3DoStep"):  # the refusal fails the next step
            inst.step(0.0, 0.01)
    finally:
        inst.close()
    errors = inst.errors()
    assert n_errors >= 2
    assert any("fmi3SetFloat64" in m and "n_segments" in m for m in errors[:n_errors]), inst.messages
    assert any("fmi3SetFloat64" in m and f"{TIME} " in m and "independent" in m
               for m in errors), inst.messages
    assert not any("fmi2" in m for m in errors), errors


@pytest.mark.parametrize("model", ("HelixPlant", "HelixPlantNative", "Tracker"))
def test_state_save_restore_and_reset_reproduce_the_run(model, fmu3_path, unzipped):
    path = fmu3_path(model)
    params = SCENARIOS[model][0]
    inst = Instance(path, unzipped(path), start=params)
    try:
        inst.exit_init()
        run(inst, model, 0, 10)
        state = inst.get_state()
        blob = inst.serialize(state)
        first = run(inst, model, 10, 10)
        inst.set_state(state)
        again = run(inst, model, 10, 10)
        inst.set_state(inst.deserialize(blob))
        third = run(inst, model, 10, 10)
        inst.fmu.freeFMUState(state)
        whole = run(inst, model, 20, 5)

        inst.fmu.reset()  # fmi3Reset: a new instance, initialised again from scratch
        inst.fmu.enterInitializationMode(startTime=0.0)
        inst.set(params)
        inst.exit_init()
        fresh = run(inst, model, 0, 25)
    finally:
        inst.close()
    assert np.array_equal(first, again)
    assert np.array_equal(first, third)
    assert np.array_equal(fresh[10:20], first)
    assert np.array_equal(fresh[20:], whole)
    assert inst.errors() == []


@pytest.mark.parametrize("model", ("HelixPlant", "HelixPlantNative"))
@pytest.mark.parametrize("source", (2, 3))
def test_serialized_states_are_interchangeable_between_fmi2_and_fmi3(source, model, fmu_path, fmu3_path,
                                                                     unzipped):
    """Both variants serialise the same state: the bytes restore into the other one."""
    a, b = _pair(model, fmu_path, fmu3_path, unzipped)
    if source == 3:
        a, b = b, a
    try:
        a.exit_init()
        b.exit_init()
        run(a, model, 0, 10)
        blob = a.serialize(a.get_state())
        ref = run(a, model, 10, 10)
        b.set_state(b.deserialize(blob))
        got = run(b, model, 10, 10)
    finally:
        a.close()
        b.close()
    assert (a.fmi, b.fmi) == ((2, 3) if source == 2 else (3, 2))
    assert np.array_equal(got, ref)
    assert b.errors() == []


def test_the_fmi3_class_runs_from_the_source_tree():
    """The FMI 3 script outside an FMU: its FMI 2 class comes from the script next to it."""
    script = FMUS["Tracker"].script_for(3)
    spec = importlib.util.spec_from_file_location("_test_tracker3_source", script)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        slave = module.Tracker3(instance_name="src", resources=None)
        assert slave.FMI2_CLASS.__name__ == "Tracker"
        assert len(slave.vars) == len(slave.FMI2_CLASS.VARIABLES) + 1
        slave.enter_initialization_mode()
        slave.exit_initialization_mode()
        assert slave.do_step(0.0, 0.01).status == 0
        assert slave.get_float64([slave.time_vr]) == [0.01]
        root = slave.to_xml()
        assert root.get("fmiVersion") == "3.0" and root.find("UnitDefinitions") is not None
        assert [m.status for m in slave.log_queue if m.status >= 3] == []
    finally:
        sys.modules.pop(spec.name, None)


def test_cli_builds_the_fmi3_variants(tmp_path, capsys):
    from helixcosim.cli import main
    assert FMI_VERSIONS == (2, 3)
    assert main(["build", "--fmi", "3", "--only", "Tracker,RpmActuator", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "Tracker3.fmu" in out and "RpmActuator3.fmu" in out
    assert sorted(p.name for p in tmp_path.glob("*.fmu")) == ["RpmActuator3.fmu", "Tracker3.fmu"]
    assert validate_fmu(str(tmp_path / "Tracker3.fmu")) == []
