"""The three FMUs in one fmpy process, wired by name: the actuator drives the plant,
the tracker watches it, and the tangents (units/TANGENTS.md) carry the plant's sensitivities to
f, p and the moment: the actuator seeds a direction, its magnet tangents feed the plant's input
tangents (checked against central differences of whole runs)."""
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
            {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger, "String": self.fmu.setString,
             "Boolean": self.fmu.setBoolean}[self.type[k]]([self.vr[k]], [v])
        self.fmu.exitInitializationMode()

    def get(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def get_int(self, names):
        return self.fmu.getInteger([self.vr[n] for n in names])

    def set(self, names, values):
        self.fmu.setReal([self.vr[n] for n in names], list(values))

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def cosim(fmu_path, tmp, f=2.0, p=0.075, moment=18.89, n=50, h=0.01, sens=()):
    # direction k: the actuator's parameter sens[k], carried to the plant by the magnet tangents
    act = Unit(fmu_path("RpmActuator"), tmp, "act", {"mode": 2, "f": f, "p": p, "moment": moment,
                                                      **{f"tan{k}_param": q for k, q in enumerate(sens)}})
    plant = Unit(fmu_path("HelixPlant"), tmp, "plant", {"position_mode": 1})
    cam = Unit(fmu_path("Tracker"), tmp, "cam", {"seed": 3})
    dnames = [f"tan{k}_{m}" for k in range(len(sens)) for m in MAGNET]
    rows, meas, seen = [], [], []
    try:
        for k in range(n):
            t = k * h
            # tracker sees the plant at t, plant gets the magnet at t, actuator the robot at t
            seen.append(plant.get(STATES))
            cam.set(STATES, seen[-1])
            plant.set(MAGNET + dnames, act.get(MAGNET + dnames))
            act.set(["robot_x", "robot_y", "robot_z"], plant.get(["x", "y", "z"]))
            for u in (cam, plant, act):
                u.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            rows.append(plant.get(STATES + [f"tan{k}_{s}" for k in range(len(sens)) for s in STATES]))
            meas.append(cam.get(["est_x", "est_y", "est_z"]) + cam.get_int(["cam1_frame", "cam2_frame"]))
    finally:
        for u in (cam, plant, act):
            u.free()
    return np.array(rows), np.array(meas), np.array(seen)


def test_three_fmus_swim_and_track(fmu_path, tmp_path):
    """The tracker's fused estimate is the robot's true position at each frame's capture time
    plus the camera noise: per coordinate σ² + q²/12 (σ = 0.2 mm, q = 0.1 m / 1920 px), y fused
    from both cameras at half that variance.  Checked on the frames shown (one per 1/60 s,
    each matched to the state the tracker held when it took the frame)."""
    h = 0.01
    rows, meas, seen = cosim(fmu_path, tmp_path, n=200, h=h)
    x = rows[:, 0]
    assert x[-1] > 2e-3  # spin_sign = +1 in ideal radial control drives a right-handed helix along +x
    var = 0.2e-3**2 + (0.1 / 1920) ** 2 / 12
    # each frame once: where the shown frame number changes
    frame1, frame2 = meas[:, 3].astype(int), meas[:, 4].astype(int)
    assert np.array_equal(frame1, frame2)   # equal clocks and latencies
    new = np.flatnonzero((frame1 >= 0) & np.diff(frame1, prepend=-1).astype(bool))
    assert len(new) >= 100
    # frame k, taken at k/60 s, shows the input held at the latest communication point <= k/60
    held = np.floor(frame1[new] / 60.0 / h + 1e-6).astype(int)
    resid = meas[new, :3] - seen[held, :3]
    n = len(new)
    for i, v in enumerate((var, var / 2, var)):
        sd = np.sqrt(v)
        assert abs(resid[:, i].mean()) < 4 * sd / np.sqrt(n), ("xyz"[i], resid[:, i].mean())
        # the sample variance of n Gaussian residuals lies within 4 standard errors
        assert abs(resid[:, i].var() / v - 1) < 4 * np.sqrt(2 / n), ("xyz"[i], resid[:, i].std())
    # latency: each frame appears one frame period (1/60 s) after it was taken, at the first
    # communication point at or after that, never earlier
    shown_at = new * h + h   # meas[k] is read after the step to (k + 1) h
    lag = shown_at - frame1[new] / 60.0
    assert np.all(lag >= 1 / 60 - 1e-9) and np.all(lag < 1 / 60 + h + 1e-9)


@pytest.mark.parametrize("q,step", [("f", 1e-5), ("p", 1e-7), ("moment", 1e-4)])
def test_chained_sensitivities_match_cosim_differences(fmu_path, tmp_path, q, step):
    nominal = {"f": 2.0, "p": 0.075, "moment": 18.89}
    rows, _, _ = cosim(fmu_path, tmp_path / "n", **nominal, n=30, sens=(q,))
    plus, _, _ = cosim(fmu_path, tmp_path / "p", **{**nominal, q: nominal[q] + step}, n=30)
    minus, _, _ = cosim(fmu_path, tmp_path / "m", **{**nominal, q: nominal[q] - step}, n=30)
    fd = (plus[:, :6] - minus[:, :6]) / (2 * step)
    an = rows[:, 6:12]
    for i in range(6):
        scale = np.abs(fd[:, i]).max()
        assert np.abs(an[:, i] - fd[:, i]).max() <= 1e-5 * scale + 1e-12, (q, STATES[i])
