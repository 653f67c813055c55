"""The built HelixPlant.fmu (issue 2, test 8): valid, equal to the in-process physics,
state save/restore bit-identical, independent instances, clear refusals."""
from __future__ import annotations

import numpy as np
import pytest
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                        fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.validation import validate_fmu

from helixcosim.units.plant.helixplant import PlantModel, PlantParams, STATE_NAMES, radial_magnet, simulate

MAGNET = ["magnet_x", "magnet_y", "magnet_z", "magnet_vx", "magnet_vy", "magnet_vz",
          "magnet_mx", "magnet_my", "magnet_mz", "magnet_wx", "magnet_wy", "magnet_wz"]


@pytest.fixture(scope="module")
def plant(fmu_path, tmp_path_factory):
    path = fmu_path("HelixPlant")
    md = read_model_description(str(path))
    unzip = extract(str(path), unzipdir=str(tmp_path_factory.mktemp("plant")))
    return path, md, unzip


def logging_callbacks(messages: list):
    """FMI 2 callbacks whose logger appends (status, message) to ``messages``.

    The caller must keep the returned object alive as long as the instance."""
    def log(_env, _inst, status, _cat, msg):
        messages.append((status, msg.decode(errors="replace")))

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(log)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    cb._log = log  # keep the Python function alive
    return cb


class Instance:
    """A low-level fmpy instance with variables by name, freed by close()."""

    def __init__(self, plant, name="plant", start=None, logger=None):
        path, md, unzip = plant
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: v.type for v in md.modelVariables}
        self.messages = []

        self.callbacks = logging_callbacks(self.messages)
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(loggingOn=True, callbacks=self.callbacks)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for k, v in (start or {}).items():
            self.set(k, v)

    def set(self, name, value):
        t = self.types[name]
        if t == "Real":
            self.fmu.setReal([self.vr[name]], [float(value)])
        elif t == "Integer":
            self.fmu.setInteger([self.vr[name]], [int(value)])
        elif t == "String":
            self.fmu.setString([self.vr[name]], [str(value)])
        else:
            self.fmu.setBoolean([self.vr[name]], [bool(value)])

    def get(self, names):
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def close(self):
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()


def test_fmu_is_valid(plant):
    path, md, _ = plant
    assert validate_fmu(str(path)) == []
    assert md.coSimulation.canGetAndSetFMUstate
    names = {v.name for v in md.modelVariables}
    for n in STATE_NAMES + ("tan0_x", "tan3_gamma", "tan0_param", "spin_rate", "Bx", "tail_fraction"):
        assert n in names
    # issue 17: the tangent directions are the only sensitivity interface (no sens_*, S_*, d*_d*)
    assert not [n for n in names if n.startswith(("sens_", "S_", "dmagnet_"))]
    for v in md.modelVariables:
        if v.name.startswith("tan"):  # units/TANGENTS.md: no unit attribute; the unit in words
            assert v.unit is None, v.name
            k = v.name[3]
            assert v.name == f"tan{k}_param" and v.type == "String" or (
                f"per unit of the parameter named by tan{k}_param" in v.description), v.name
            continue
        assert v.description and v.description.endswith("]"), v.name  # unit in the description
    assert md.defaultExperiment is not None


def test_readme_documents_every_variable(plant):
    from helixcosim.cosim.build import FMUS
    readme = (FMUS["HelixPlant"].folder / "README.md").read_text()
    _, md, _ = plant
    missing = [v.name for v in md.modelVariables
               if f"`{v.name}`" not in readme]
    assert missing == []


ACTUATION = ("f", "p", "moment")


def tangent_start(active):
    """Start values seeding direction k with ``active[k]``: a plant parameter seeds itself; f, p
    and moment (the actuator's) reach the plant only through the input tangents (drive sets them)."""
    return {f"tan{k}_param": ("" if q in ACTUATION else q) for k, q in enumerate(active)}


def drive(inst, mag, n_steps, h, active=()):
    """Step the FMU with the magnet inputs a perfect actuator would give, and for each direction
    k of ``active`` an actuation parameter's magnet derivatives as its input tangents; return the
    states and the state tangents of the directions, direction by direction."""
    out = []
    for k in range(n_steps):
        m = mag.advanced(k * h)
        vals = np.concatenate([m.pos, m.vel, m.moment, m.spin])
        inst.fmu.setReal([inst.vr[n] for n in MAGNET], list(vals))
        for j, q in enumerate(active):
            if q in ACTUATION:
                q_i = ACTUATION.index(q)
                d = np.concatenate([m.d_pos[:, q_i], m.d_vel[:, q_i], m.d_moment[:, q_i], m.d_spin[:, q_i]])
                inst.fmu.setReal([inst.vr[f"tan{j}_{n}"] for n in MAGNET], list(d))
        inst.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        out.append(inst.get(list(STATE_NAMES) + [f"tan{j}_{s}" for j in range(len(active))
                                                 for s in STATE_NAMES]))
    return np.array(out)


def test_fmu_matches_in_process_physics(plant):
    h, n = 0.01, 40
    mag = radial_magnet(3.0, 0.075, 18.89, sense=-1.0, offset_mode=True)
    active = ("f", "eta1")
    inst = Instance(plant, start={**tangent_start(active), "position_mode": 1})
    try:
        inst.fmu.exitInitializationMode()
        fmu = drive(inst, mag, n, h, active=active)
    finally:
        inst.close()
    # the pure package's tangents of the prescribed motion (its own f column, the θ column of eta1)
    ref = simulate(PlantModel(PlantParams(position_mode=1)), np.zeros(6), mag, n * h, h,
                   tangents=active)
    assert np.array_equal(fmu[:, :6], ref["x"][1:])
    got = fmu[:, 6:].reshape(n, 2, 6).transpose(0, 2, 1)
    assert np.abs(ref["T"][1:]).max(axis=(0, 1)).min() > 0  # both columns move
    assert np.allclose(got, ref["T"][1:], rtol=1e-13, atol=1e-13 * np.abs(ref["T"]).max())


def test_internal_magnet_mode_with_fmpy_simulate(plant):
    from fmpy import simulate_fmu
    path, _, _ = plant
    res = simulate_fmu(str(path), stop_time=0.3, output_interval=0.01,
                       start_values={"internal_magnet": True, "magnet_wx": -2 * np.pi * 3.0},
                       output=list(STATE_NAMES))
    mag = radial_magnet(3.0, 0.075, 18.89, sense=-1.0, offset_mode=True)
    ref = simulate(PlantModel(PlantParams(position_mode=1)), np.zeros(6), mag, 0.3, 0.01)
    got = np.column_stack([res[n] for n in STATE_NAMES])
    assert np.allclose(got[-1], ref["x"][-1], rtol=1e-12, atol=1e-15)


def test_state_save_restore_is_bit_identical(plant):
    h = 0.01
    mag = radial_magnet(3.0, 0.075, 18.89, sense=-1.0, offset_mode=True)
    inst = Instance(plant, start=tangent_start(("p",)))
    try:
        inst.fmu.exitInitializationMode()
        drive(inst, mag, 10, h, active=("p",))
        state = inst.fmu.getFMUstate()
        blob = inst.fmu.serializeFMUstate(state)
        first = drive_from(inst, mag, 10, 10, h)
        inst.fmu.setFMUstate(state)
        again = drive_from(inst, mag, 10, 10, h)
        restored = inst.fmu.deSerializeFMUstate(blob)
        inst.fmu.setFMUstate(restored)
        third = drive_from(inst, mag, 10, 10, h)
        inst.fmu.freeFMUstate(state)
    finally:
        inst.close()
    assert np.array_equal(first, again)
    assert np.array_equal(first, third)


def drive_from(inst, mag, k0, n, h):
    out = []
    for k in range(k0, k0 + n):
        m = mag.advanced(k * h)
        inst.fmu.setReal([inst.vr[x] for x in MAGNET], list(np.concatenate([m.pos, m.vel, m.moment, m.spin])))
        inst.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        out.append(inst.get(list(STATE_NAMES) + ["tan0_x", "tan0_z"]))
    return np.array(out)


def test_two_instances_are_independent(plant):
    h, n = 0.01, 15
    mag = radial_magnet(3.0, 0.075, 18.89, sense=-1.0, offset_mode=True)
    a = Instance(plant, "a", start={"eta1": 5.0})
    b = Instance(plant, "b", start={"eta1": 8.0})
    try:
        a.fmu.exitInitializationMode()
        b.fmu.exitInitializationMode()
        ra, rb = [], []
        for k in range(n):  # interleaved
            ra.append(drive_from(a, mag, k, 1, h)[0])
            rb.append(drive_from(b, mag, k, 1, h)[0])
    finally:
        a.close()
        b.close()
    for eta, got in ((5.0, ra), (8.0, rb)):
        ref = simulate(PlantModel(PlantParams(eta1=eta)), np.zeros(6), mag, n * h, h)
        assert np.array_equal(np.array(got)[:, :6], ref["x"][1:])


@pytest.mark.parametrize("name,value,pattern", [
    ("eta1", -1.0, "eta1 = -1.0"),
    ("length", 0.0, "length = 0.0"),
    ("n_segments", 2, "n_segments = 2"),
    ("filament_radius", 1e-3, "filament_radius"),
    ("beta0", np.pi / 2, "beta0"),
    ("eta2", float("nan"), "eta2 = nan"),
])
def test_bad_parameter_is_refused_with_its_name(plant, name, value, pattern):
    inst = Instance(plant, start={name: value})
    try:
        inst.fmu.exitInitializationMode()  # pythonfmu can only refuse here by logging an error
        refusal = [msg for status, msg in inst.messages if status == 3]
        with pytest.raises(FMICallException, match="fmi2DoStep"):  # and every step is refused
            inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
    finally:
        inst.close()  # the host stays alive and can free the instance
    assert any(pattern in msg for msg in refusal), inst.messages
    assert any(pattern in msg for _, msg in inst.messages[len(refusal):])


@pytest.mark.parametrize("name,value,pattern", [
    ("magnet_x", float("nan"), "magnet_x = nan"),
    ("magnet_wz", float("inf"), "magnet_wz = inf"),
    ("magnet_z", 0.0, "at the robot"),
])
def test_bad_input_fails_the_step_with_a_logged_reason(plant, name, value, pattern):
    inst = Instance(plant)
    try:
        inst.fmu.exitInitializationMode()
        inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
        inst.set(name, value)
        if name == "magnet_z":
            inst.set("magnet_y", 0.0)
        with pytest.raises(FMICallException, match="fmi2DoStep"):
            inst.fmu.doStep(currentCommunicationPoint=0.01, communicationStepSize=0.01)
        x_after = inst.get(list(STATE_NAMES))
    finally:
        inst.close()
    assert any(pattern in msg for _, msg in inst.messages), inst.messages
    assert np.all(np.isfinite(x_after))
