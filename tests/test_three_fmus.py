"""The three FMUs in one fmpy process, wired by name (issue 3): the actuator drives the plant,
the tracker watches it, and the actuator's published derivatives carry the plant's
sensitivities to f, p and the moment (checked against central differences of whole runs)."""
from __future__ import annotations

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

MAGNET = [f"magnet_{c}" for c in ("x", "y", "z", "vx", "vy", "vz", "mx", "my", "mz", "wx", "wy", "wz")]
STATES = ["x", "y", "z", "alpha", "beta", "gamma"]


class Unit:
    def __init__(self, path, tmp, name, start):
        md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.type = {v.name: v.type for v in md.modelVariables}
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path), unzipdir=str(tmp / name)),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for k, v in start.items():
            {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
             "Boolean": self.fmu.setBoolean}[self.type[k]]([self.vr[k]], [v])
        self.fmu.exitInitializationMode()

    def get(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def set(self, names, values):
        self.fmu.setReal([self.vr[n] for n in names], list(values))

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def cosim(fmu_path, tmp, f=2.0, p=0.075, moment=18.89, n=50, h=0.01, sens=()):
    act = Unit(fmu_path("RpmActuator"), tmp, "act", {"mode": 2, "f": f, "p": p, "moment": moment})
    plant = Unit(fmu_path("HelixPlant"), tmp, "plant",
                 {"position_mode": 1, **{f"sens_{q}": True for q in sens}})
    cam = Unit(fmu_path("Tracker"), tmp, "cam", {"seed": 3})
    dnames = [f"d{m}_d{q}" for q in ("f", "p", "moment") for m in MAGNET]
    rows, meas = [], []
    try:
        for k in range(n):
            t = k * h
            # tracker sees the plant at t, plant gets the magnet at t, actuator the robot at t
            cam.set(STATES, plant.get(STATES))
            plant.set(MAGNET + dnames, act.get(MAGNET + dnames))
            act.set(["robot_x", "robot_y", "robot_z"], plant.get(["x", "y", "z"]))
            for u in (cam, plant, act):
                u.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            rows.append(plant.get(STATES + [f"S_{s}_{q}" for q in sens for s in STATES]))
            meas.append(cam.get(["est_x", "est_y", "est_z"]))
    finally:
        for u in (cam, plant, act):
            u.free()
    return np.array(rows), np.array(meas)


def test_three_fmus_swim_and_track(fmu_path, tmp_path):
    rows, meas = cosim(fmu_path, tmp_path, n=100)
    x = rows[:, 0]
    assert x[-1] > 1e-3  # spin_sign = +1 in ideal radial control drives a right-handed helix along +x
    # the fused camera estimate follows the robot within a few noise sigmas and one frame of motion
    late = slice(10, None)
    assert np.abs(meas[late, 0] - x[late]).max() < 2e-3


@pytest.mark.parametrize("q,step", [("f", 1e-5), ("p", 1e-7), ("moment", 1e-4)])
def test_chained_sensitivities_match_cosim_differences(fmu_path, tmp_path, q, step):
    nominal = {"f": 2.0, "p": 0.075, "moment": 18.89}
    rows, _ = cosim(fmu_path, tmp_path / "n", **nominal, n=30, sens=(q,))
    plus, _ = cosim(fmu_path, tmp_path / "p", **{**nominal, q: nominal[q] + step}, n=30)
    minus, _ = cosim(fmu_path, tmp_path / "m", **{**nominal, q: nominal[q] - step}, n=30)
    fd = (plus[:, :6] - minus[:, :6]) / (2 * step)
    an = rows[:, 6:12]
    for i in range(6):
        scale = np.abs(fd[:, i]).max()
        assert np.abs(an[:, i] - fd[:, i]).max() <= 1e-5 * scale + 1e-12, (q, STATES[i])
