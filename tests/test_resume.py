"""Checkpointed run lists: a sweep or a sensitivity study interrupted and continued with
``--resume`` gives the results of an uninterrupted one, bit for bit, running only what was left."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from helixcosim.studies import study
from helixcosim.studies.checkpoint import CHECKPOINT
from helixcosim.studies.designs import GsaError
from helixcosim.cosim.scenario import load_scenario


def sweep(fs=(2.0, 3.0, 4.0, 5.0)):
    sc = load_scenario("fig2")
    sc = dataclasses.replace(sc, experiment=dataclasses.replace(sc.experiment, stop=0.3),
                             sweep={"actuator.f": list(fs)})
    return sc


class _StopAfter:
    def __init__(self, k: int):
        self.k, self.calls = k, []

    def __call__(self, done: int, total: int) -> None:
        self.calls.append(done)
        if done >= self.k:
            raise KeyboardInterrupt


@pytest.mark.parametrize("workers", [1, 2])
def test_an_interrupted_sweep_resumes_where_it_stopped(workers, tmp_path, fmu_dir):
    sc = sweep()
    ref = study.run_sweep(sc, workers=1, fmu_dir=fmu_dir)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        study.run_sweep(sc, workers=workers, fmu_dir=fmu_dir, out=out, progress=_StopAfter(2))
    recorded = (out / CHECKPOINT).read_text().splitlines()[1:]
    assert 2 <= len(recorded) < 4  # what completed is on disk
    seen = _StopAfter(99)
    res = study.run_sweep(sc, workers=workers, fmu_dir=fmu_dir, out=out, resume=True, progress=seen)
    assert seen.calls[0] == len(recorded)  # the recorded runs were read back, not run again
    assert len((out / CHECKPOINT).read_text().splitlines()) == 1 + 4
    for a, b in zip(ref, res):
        assert a.point == b.point and a.complete and b.complete
        assert a.columns.keys() == b.columns.keys()
        for k in a.columns:
            assert np.array_equal(a.columns[k], b.columns[k]), k


def test_resume_refuses_another_sweeps_checkpoint_and_a_new_run_replaces_it(tmp_path, fmu_dir):
    out = tmp_path / "out"
    study.run_sweep(sweep((2.0, 3.0)), workers=1, fmu_dir=fmu_dir, out=out)
    with pytest.raises(GsaError, match="belongs to a different study"):
        study.run_sweep(sweep((2.0, 4.0)), workers=1, fmu_dir=fmu_dir, out=out, resume=True)
    res = study.run_sweep(sweep((2.0, 4.0)), workers=1, fmu_dir=fmu_dir, out=out)  # no --resume
    assert [r.point["actuator.f"] for r in res] == [2.0, 4.0] and all(r.complete for r in res)
    header = json.loads((out / CHECKPOINT).read_text().splitlines()[0])
    assert header["kind"] == "helixcosim-runs-checkpoint"


def test_sensitivity_resume_reads_every_run_back(tmp_path, fmu_dir):
    from helixcosim.studies.sensitivity import local_sensitivity
    sc = load_scenario("fig5")
    sc = dataclasses.replace(sc, experiment=dataclasses.replace(sc.experiment, stop=0.3))
    out = tmp_path / "sens"
    first = local_sensitivity(sc, ("f",), workers=1, fmu_dir=fmu_dir, out=out)
    calls = []
    again = local_sensitivity(sc, ("f",), workers=1, fmu_dir=fmu_dir, out=out, resume=True,
                              progress=lambda k, n: calls.append(k))
    assert calls == [5]  # 1 analytic + 2 steps x 2 signs, all read back
    assert np.array_equal(first.analytic, again.analytic)
    for e in first.fd:
        assert np.array_equal(first.fd[e], again.fd[e])
