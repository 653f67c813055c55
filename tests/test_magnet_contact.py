"""The robot driven into the magnet, as the `curve` scenario's open loop does: the
magnet travels along the plan without following the robot, the robot climbs towards it and, in
the oil at 5 Pa s, reaches its 35 mm x 20 mm body after 46.7 s.

Before the magnet had a body and the integration an error control, that run went on to 8.5 mm from
the magnet's centre, jumped 0.2 m between two samples (7 m/s) and was reported complete, and the
closed loop's 101x / 152x ratios rested on it.  Now the run ends at the contact with the named
outcome, no recorded speed exceeds 0.05 m/s, and it is invalid only for the last tenth of a second,
where the robot's Reynolds number passes 0.1 (it is pulled at 4 cm/s: physics leaving Stokes flow).
"""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from helixcosim.control.closedloop import closed_and_open_scenarios
from helixcosim.cosim.master import run_scenario


@pytest.fixture(scope="module")
def open_loop():
    scs, _ = closed_and_open_scenarios("curve", "pid", 60.0, {"tracker.seed": 7})
    sc = scs["open"]
    return run_scenario(replace(sc, outputs=replace(sc.outputs, variables=None)), inprocess=True)


def test_the_robot_reaches_the_magnet_with_the_named_outcome(open_loop, tmp_path):
    r = open_loop
    assert r.error is None and not r.complete
    assert r.outcome == "terminated" and r.outcome_unit == "plant"
    assert r.outcome_reason.startswith("the robot reached the magnet at t = 46.7"), r.outcome_reason
    t = r.columns["time"]
    assert 46.0 < r.outcome_time < 47.5 and t[-1] < 47.5  # the run ends there, not at 60 s
    assert r.columns["plant.terminated"][-1] == 1 and r.columns["plant.outcome"][-1] in (1, 2)
    # the head touched the disk: within the head radius of its surface (the disk 17.5 mm x 20 mm)
    assert "its head touched" in r.outcome_reason or "a point of its tail touched" in r.outcome_reason
    files = r.write(tmp_path / "out")
    doc = json.loads(files["summary"].read_text())
    assert doc["outcome"] == "terminated" and doc["complete"] is False and doc["error"] is None
    assert "reached the magnet" in doc["outcome_reason"]
    assert not (tmp_path / "out" / "INCOMPLETE").exists()


def test_no_jump_anywhere_in_the_recorded_trajectory(open_loop):
    """While the run is valid neither the plant's velocity outputs nor the differences of its
    recorded positions exceed 0.05 m/s.  Past that, in the last tenth of a second, the robot is
    pulled onto the disk at up to about 0.1 m/s, a Reynolds number above 0.1 that the run is
    marked invalid for: a resolved acceleration, not a jump (every sample-to-sample displacement
    agrees with the velocities at its two ends, where the old run moved 0.2 m in 33 ms, 7 m/s,
    and then froze)."""
    r = open_loop
    c = r.columns
    t = c["time"]
    pos = np.column_stack([c["plant.x"], c["plant.y"], c["plant.z"]])
    assert np.all(np.isfinite(pos))
    speed_fd = np.linalg.norm(np.diff(pos, axis=0), axis=1) / np.diff(t)
    speed = np.linalg.norm(np.column_stack([c["plant.vx"], c["plant.vy"], c["plant.vz"]]), axis=1)
    valid = t < r.invalid["time"] - 1e-9
    assert speed[valid].max() < 0.05 and speed_fd[valid[1:]].max() < 0.05
    # resolved everywhere: each displacement's mean speed is of the order of the speeds at its
    # two ends (twice, plus 5 mm/s for the wobble within a sample; the old jump was 20 000 times)
    ends = np.maximum(speed[:-1], speed[1:])
    assert np.all(speed_fd <= 2.0 * ends + 0.005), np.max(speed_fd - 2.0 * ends)
    assert speed.max() < 0.2 and speed_fd.max() < 0.2


def test_invalid_only_where_the_physics_leaves_the_model(open_loop):
    """The Reynolds number (speed x length x density / viscosity) passes 0.1 only in the last
    moments of the pull; before it the run is valid, and the recorded Reynolds numbers agree with
    the formula on the recorded speeds."""
    r = open_loop
    c = r.columns
    assert not r.valid and r.invalid["unit"] == "plant" and "Reynolds number" in r.invalid["reason"]
    t_inv = r.invalid["time"]
    assert r.outcome_time - 0.5 < t_inv < r.outcome_time  # within half a second of the contact
    before = c["time"] < t_inv - 1e-9
    assert np.all(c["plant.valid"][before] == 1) and np.all(c["plant.reynolds"][before] <= 0.1)
    speed = np.linalg.norm(np.column_stack([c["plant.vx"], c["plant.vy"], c["plant.vz"]]), axis=1)
    length, rho, eta = 11.7e-3 + 2 * 0.5715e-3, 971.0, 5.0  # the robot wholly in the oil
    assert np.allclose(c["plant.reynolds"][1:], speed[1:] * length * rho / eta, rtol=1e-9)
    # the physics rows the studies score stop before the event
    mask = r.physics_mask()
    assert mask.sum() == before.sum()
