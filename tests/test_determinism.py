"""Determinism: the same scenario and seed give bit-identical result files run twice in
one process, in a fresh process (the ``helixcosim run`` command) and on Dask worker processes;
and saving the state of all three FMUs mid-run and restoring it (also serialised to bytes and
restored into new instances) continues bit-identically.

The scenario is fig2 cut to 2 s with the tracker's noise on (0.2 mm per camera) and, to draw
more from its random generator, dropped frames and outliers; every output of every unit is
recorded at every step.  Result files are compared byte for byte; the only field allowed to
differ is ``wall_time_s`` in ``summary.json`` (the run's wall-clock time).
"""
from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helixcosim.cosim.loop import recorded_by_default
from helixcosim.cosim.fmufiles import fmu_file
from helixcosim.cosim.master import run_scenario
from helixcosim.cosim.scenario import load_scenario, start_values
from helixcosim.cosim.units import FmuUnit

SCENARIO = """\
extends = "fig2"
name = "determinism"
[experiment]
stop = 2.0
[components.tracker.parameters]
seed = 7
cam1_p_drop = 0.05
cam2_p_drop = 0.05
cam1_p_outlier = 0.02
cam2_p_outlier = 0.02
[outputs]
decimate = 1
"""
FILES = ("results.csv", "results.npz", "summary.json")
WALL_CLOCK = re.compile(rb'"wall_time_s": [-+0-9.eE]+')


# ---------------------------------------------------------------------------- helpers
def _bits(a: np.ndarray) -> bytes:
    """The exact bytes of an array (so -0.0 != 0.0 and NaN payloads count)."""
    return np.ascontiguousarray(a).tobytes()


def assert_columns_identical(got: dict, ref: dict) -> None:
    assert list(got) == list(ref)
    for name in ref:
        assert got[name].dtype == ref[name].dtype, name
        assert got[name].shape == ref[name].shape, name
        if _bits(got[name]) != _bits(ref[name]):
            i = int(np.flatnonzero(got[name] != ref[name])[0]) if got[name].shape else 0
            raise AssertionError(f"{name} differs first at row {i}: {got[name][i]!r} != {ref[name][i]!r}")


def assert_files_identical(out: Path, ref: Path) -> None:
    """Byte-identical result files; in summary.json only the wall-clock time may differ."""
    for f in FILES:
        a, b = (out / f).read_bytes(), (ref / f).read_bytes()
        if f == "summary.json":
            da, db = json.loads(a), json.loads(b)
            assert {k for k in da.keys() | db.keys() if da.get(k) != db.get(k)} <= {"wall_time_s"}
            a, b = WALL_CLOCK.sub(b'"wall_time_s": X', a), WALL_CLOCK.sub(b'"wall_time_s": X', b)
        assert a == b, f"{f} differs from the reference run's"


@pytest.fixture(scope="module")
def fmus(fmu_path):
    """The folder holding the three built FMUs."""
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        path = fmu_path(m)
    return path.parent


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("determinism") / "determinism.toml"
    path.write_text(SCENARIO)
    return path


@pytest.fixture(scope="module")
def reference(fmus, scenario_file, tmp_path_factory):
    """The reference run, in this process: (result, folder with its files)."""
    res = run_scenario(load_scenario(str(scenario_file)), fmu_dir=fmus)
    assert res.complete, res.error
    out = tmp_path_factory.mktemp("reference")
    res.write(out)
    return res, out


# ------------------------------------------------------------------------------ runs
def test_the_scenario_draws_noise(reference, fmus, scenario_file):
    """Not vacuous: the tracker's estimate is noisy, and another seed changes it (and nothing else)."""
    res, _ = reference
    cols = res.columns
    assert len(cols["time"]) == 201
    valid = cols["tracker.est_valid"] > 0
    err = cols["tracker.est_x"][valid] - cols["plant.x"][valid]
    assert 1e-5 < np.std(err) < 1e-2
    sc = load_scenario(str(scenario_file))
    from dataclasses import replace
    t = sc.components["tracker"]
    other = replace(sc, components={**sc.components, "tracker": replace(
        t, parameters={**t.parameters, "seed": 8})})
    res8 = run_scenario(other, fmu_dir=fmus)
    assert not np.array_equal(res8.columns["tracker.est_x"], cols["tracker.est_x"])
    assert _bits(res8.columns["plant.x"]) == _bits(cols["plant.x"])


def test_twice_in_one_process(reference, fmus, scenario_file, tmp_path):
    res, ref = reference
    again = run_scenario(load_scenario(str(scenario_file)), fmu_dir=fmus)
    assert again.complete, again.error
    assert_columns_identical(again.columns, res.columns)
    again.write(tmp_path)
    assert_files_identical(tmp_path, ref)


def test_in_a_fresh_process(reference, fmus, scenario_file, tmp_path):
    """``helixcosim run`` (python -m helixcosim.cli) in a new interpreter."""
    _, ref = reference
    out = tmp_path / "cli"
    proc = subprocess.run([sys.executable, "-m", "helixcosim.cli", "run", str(scenario_file),
                           "--out", str(out), "--quiet", "--fmu-dir", str(fmus)],
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONHASHSEED": "12345"})  # other str hashes
    assert proc.returncode == 0, proc.stderr
    assert_files_identical(out, ref)


def _run_on_worker(scenario_file: str, fmu_dir: str, out: str) -> dict:
    """On a Dask worker: run the scenario, write its files into ``out``, return the columns and
    the worker's process id."""
    from helixcosim.cosim.master import run_scenario
    from helixcosim.cosim.scenario import load_scenario
    res = run_scenario(load_scenario(scenario_file), fmu_dir=Path(fmu_dir))
    if not res.complete:
        raise RuntimeError(res.error)
    res.write(Path(out))
    return {"pid": os.getpid(), "columns": res.columns}


@pytest.mark.slow
def test_on_dask_workers(reference, fmus, scenario_file, tmp_path):
    """Once on each of two Dask worker processes (and a second time on the first)."""
    import distributed
    import cloudpickle
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests/
    res, ref = reference
    # rebuild here if the sources changed since the fixture built the FMUs: two workers finding
    # them stale at once would both rebuild into one folder (helixcosim.cosim.fmufiles.fmu_file)
    for model in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_file(model, fmus)
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.ERROR)
    client = distributed.Client(cluster)
    try:
        workers = sorted(client.scheduler_info()["workers"])
        assert len(workers) == 2
        jobs = [(workers[0], "w0"), (workers[1], "w1"), (workers[0], "w0-again")]
        futures = [client.submit(_run_on_worker, str(scenario_file), str(fmus), str(tmp_path / label),
                                 workers=[w], allow_other_workers=False, pure=False)
                   for w, label in jobs]
        results = client.gather(futures)
    finally:
        client.close()
        cluster.close()
    assert len({r["pid"] for r in results} | {os.getpid()}) == 3  # two other processes
    for (_, label), r in zip(jobs, results):
        assert_columns_identical(r["columns"], res.columns)
        assert_files_identical(tmp_path / label, ref)


# ---------------------------------------------------------------------------- state
class Cosim:
    """The three FMUs as :func:`helixcosim.cosim.master.run_scenario` wires and steps them
    (Gauss-Seidel in the scenario's order, every unit every step, every output recorded),
    one macro step at a time, so that the run can be stopped, saved and restored."""

    def __init__(self, scenario, fmu_dir: Path, initialize: bool = True):
        self.sc, ex = scenario, scenario.experiment
        assert all(c.every == 1 for c in scenario.components.values()) and not scenario.events
        assert ex.algorithm == "gauss-seidel"
        self.h, self.t0 = ex.step, ex.start
        starts = start_values(scenario)
        self.units = {n: FmuUnit(fmu_file(c.fmu, fmu_dir), n) for n, c in scenario.components.items()}
        if initialize:
            for n, u in self.units.items():
                u.initialize(starts[n], ex.start, ex.stop)
        self.order = [self.units[n] for n in ex.order]
        self.links = {n: [] for n in self.units}
        conns = scenario.connections
        for dst in self.units:
            by_src: dict[str, tuple[list, list]] = {}
            for c in conns:
                if c.dst_unit == dst:
                    g = by_src.setdefault(c.src_unit, ([], []))
                    g[0].append(c.src_var)
                    g[1].append(c.dst_var)
            for src, (svars, dvars) in by_src.items():
                self.links[dst].append((self.units[src].getter(svars), self.units[dst].setter(dvars)))
        outs = {n: recorded_by_default(u.outputs()) for n, u in self.units.items()}
        self.names = ["time"] + [f"{n}.{v}" for n, vs in outs.items() for v in vs]
        self.rec = [u.getter(outs[n]) for n, u in self.units.items()]

    def row(self, k: int) -> list[float]:
        t = self.t0 + k * self.h
        out = [t]
        for g in self.rec:
            out.extend(g(t))
        return out

    def run(self, k0: int, k1: int) -> np.ndarray:
        """Macro steps k0 .. k1 - 1; the rows after each (k0 + 1 .. k1)."""
        rows = []
        for k in range(k0, k1):
            t = self.t0 + k * self.h
            for u in self.order:
                for get, set_ in self.links[u.name]:
                    set_(get(t), t)
                u.do_step(t, self.h)
            rows.append(self.row(k + 1))
        return np.array(rows, dtype=float)

    def get_states(self) -> dict:
        return {n: u.get_state() for n, u in self.units.items()}

    def set_states(self, states: dict) -> None:
        for n, u in self.units.items():
            u.set_state(states[n])

    def serialize(self, states: dict) -> dict[str, bytes]:
        return {n: bytes(u.fmu.serializeFMUstate(states[n])) for n, u in self.units.items()}

    def deserialize(self, blobs: dict[str, bytes]) -> dict:
        return {n: u.fmu.deSerializeFMUstate(blobs[n]) for n, u in self.units.items()}

    def free_states(self, states: dict) -> None:
        for n, u in self.units.items():
            u.fmu.freeFMUstate(states[n])

    def free(self) -> None:
        for u in self.units.values():
            u.free()


def _equal_rows(got: np.ndarray, ref: np.ndarray, names: list[str], what: str) -> None:
    assert got.shape == ref.shape, what
    if _bits(got) != _bits(ref):
        r, c = np.argwhere(~((got == ref) | (np.isnan(got) & np.isnan(ref))))[0]
        raise AssertionError(f"{what}: {names[c]} differs first at row {r}: {got[r, c]!r} != {ref[r, c]!r}")


def test_save_and_restore_all_three_mid_run(reference, fmus, scenario_file):
    sc = load_scenario(str(scenario_file))
    n, mid = sc.experiment.n_steps, 97
    res, _ = reference
    a = Cosim(sc, fmus)
    try:
        full = np.vstack([[a.row(0)], a.run(0, n)])
    finally:
        a.free()
    # the loop is the master's: the same numbers as run_scenario
    ref = np.column_stack([res.columns[c] for c in a.names])
    _equal_rows(full, ref, a.names, "hand-written loop vs run_scenario")

    b = Cosim(sc, fmus)
    c = None
    try:
        b.run(0, mid)
        states = b.get_states()
        blobs = b.serialize(states)
        _equal_rows(b.run(mid, n), full[mid + 1:], b.names, "run on after saving the states")
        # restore the saved states and continue again
        b.set_states(states)
        _equal_rows(b.run(mid, n), full[mid + 1:], b.names, "continued after fmi2SetFMUstate")
        # the same from the serialised bytes, into these instances ...
        # (the bytes themselves are pickles, which need not be equal for equal states: pickle
        # records which objects are shared, and a restored state shares differently)
        restored = b.deserialize(blobs)
        b.set_states(restored)
        _equal_rows(b.run(mid, n), full[mid + 1:], b.names, "continued after deserialising")
        b.free_states(restored)
        # ... and into new instances that never ran (instantiated, not initialised)
        c = Cosim(sc, fmus, initialize=False)
        fresh = c.deserialize(blobs)
        c.set_states(fresh)
        _equal_rows(c.run(mid, n), full[mid + 1:], c.names, "new instances from the serialised states")
        c.free_states(fresh)
        b.free_states(states)
    finally:
        b.free()
        if c is not None:
            c.free()
