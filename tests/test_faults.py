"""Fault injection in the master (issue 8, hardening): a unit that fails, stalls or returns NaN
mid-run is reported with the unit, the call and the simulated time; the rows recorded up to then
are kept and the written files say incomplete; a study records the failed run and goes on.

The faults come from a Python unit (``python:test_faults:Faulty``, run in this process or in a
study's worker processes) and from a small pythonfmu FMU without the project's glue
(``FaultyFmu``, built once per module), through fmpy like any FMU.  Both are wired to the
Tracker FMU, so a fault also meets a real FMU downstream.

What can be interrupted: a call running Python code (a Python unit, the slave code inside a
pythonfmu FMU) is interrupted by the run's wall-clock alarm (SIGALRM, in the main thread); a call
that never returns to the interpreter cannot be, in the same process -- in a study's worker it is
ended by killing the worker after the run's timeout plus a grace period.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace

import numpy as np
import pytest

from helixcosim.cosim.master import INCOMPLETE_MARKER, run_scenario
from helixcosim.cosim.scenario import parse_scenario
from helixcosim.studies.study import run_many, run_sweep, write_sweep
from helixcosim.cosim.contract import VarInfo
from helixcosim.cosim.units import CosimError

#: fault kinds (the ``kind`` parameter of both faulty units)
OK, RAISE, DISCARD, SLEEP, NAN_OUT, NAN_INIT, STALL, CRASH, GET_RAISES = range(9)


class Faulty:
    """A Python unit with one injectable fault from ``fault_time`` on: y = t at the end of each
    step (and z = 1) until then."""

    def __init__(self, name):
        self.name, self.model, self.messages = name, "Faulty", []
        self.variables = {
            "kind": VarInfo("kind", 0, "Integer", "parameter", "fixed", "fault kind", OK),
            "fault_time": VarInfo("fault_time", 1, "Real", "parameter", "fixed", "from when [s]", 1e9),
            "sleep": VarInfo("sleep", 2, "Real", "parameter", "fixed", "stall length [s]", 30.0),
            "y": VarInfo("y", 3, "Real", "output", "continuous", "time [s]"),
            "z": VarInfo("z", 4, "Real", "output", "continuous", "one [1]"),
        }
        self.values = {"kind": OK, "fault_time": 1e9, "sleep": 30.0, "y": 0.0, "z": 1.0}

    def outputs(self):
        return ["y", "z"]

    def _due(self, t) -> bool:
        return t is not None and t >= self.values["fault_time"] - 1e-9

    def initialize(self, start_values, t0, stop=None):
        self.values.update(start_values)
        if self.values["kind"] == NAN_INIT:
            self.values["y"] = math.nan

    def setter(self, names):
        return lambda values, time=None: self.values.update(zip(names, values))

    def getter(self, names):
        def get(time=None):
            if self.values["kind"] == GET_RAISES and self._due(time):
                raise RuntimeError("injected failure in the getter")
            return [self.values[n] for n in names]
        return get

    def set(self, names, values, time=None):
        self.setter(names)(values)

    def get(self, names, time=None):
        return self.getter(names)(time)

    def do_step(self, t, h):
        kind = self.values["kind"]
        if self._due(t):
            if kind == RAISE:
                raise RuntimeError(f"injected exception at t = {t}")
            if kind == DISCARD:
                raise CosimError(self.name, "do_step", t, "injected discard")
            if kind == SLEEP:
                time.sleep(self.values["sleep"])
            if kind == NAN_OUT:
                self.values["y"] = math.nan
                return
            if kind == STALL:  # a call no signal interrupts (as compiled code would be)
                old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
                try:
                    time.sleep(self.values["sleep"])
                finally:
                    signal.pthread_sigmask(signal.SIG_SETMASK, old)
            if kind == CRASH:
                os._exit(3)
        self.values["y"] = t + h

    def reset(self):
        pass

    def free(self):
        pass


def scenario(kind=OK, fault_time=0.05, stop=0.1, timeout=None, sleep=30.0, fmu="python:test_faults:Faulty",
             sweep=None):
    data = {"name": "faults",
            "experiment": {"stop": stop, "step": 0.01, "order": ["fault", "tracker"]},
            "components": {"fault": {"fmu": fmu, "parameters": {"kind": kind, "fault_time": fault_time,
                                                               "sleep": sleep}},
                           "tracker": {"fmu": "Tracker", "parameters": {"seed": 1}}},
            "connections": [{"from": "fault.y", "to": "tracker.x"}],
            "outputs": {"variables": ["fault.y", "tracker.x", "tracker.est_x"]}}
    if timeout is not None:
        data["experiment"]["timeout"] = timeout
    if sweep:
        data["sweep"] = sweep
    return parse_scenario(data)


@pytest.fixture(scope="module")
def fmus(fmu_path):
    return fmu_path("Tracker").parent


def assert_written_incomplete(res, out) -> dict:
    paths = res.write(out)
    doc = json.loads(paths["summary"].read_text())
    assert doc["complete"] is False and doc["error"] == res.error
    assert doc["n_samples"] == len(res.columns.get("time", []))
    assert res.error in (out / INCOMPLETE_MARKER).read_text()
    assert not [p for p in out.iterdir() if ".partial" in p.name]
    return doc


def assert_rows_until(res, t_fail: float) -> None:
    """The rows are the run's grid up to the start of the failed step."""
    t = res.columns["time"]
    assert t[-1] == pytest.approx(t_fail)
    np.testing.assert_allclose(t, np.arange(len(t)) * 0.01, atol=1e-12)
    assert np.all(np.isfinite(res.columns["fault.y"]))


# ---------------------------------------------------------------- in this process
@pytest.mark.parametrize("kind,message", [
    (RAISE, "fault: do_step failed at t = 0.05 s: RuntimeError: injected exception at t = 0.05"),
    (DISCARD, "fault: do_step failed at t = 0.05 s: injected discard"),
    (NAN_OUT, "fault: do_step failed at t = 0.05 s: output y = nan is not finite after the step to t = 0.06 s"),
])
def test_python_unit_fault_is_reported_and_results_kept(fmus, tmp_path, private_tmp, kind, message):
    res = run_scenario(scenario(kind), fmu_dir=fmus)
    assert not res.complete
    assert res.error == message
    assert_rows_until(res, 0.05)
    # the NaN never reached the tracker: the master caught it after the step that made it
    assert np.all(np.isfinite(res.columns["tracker.x"]))
    assert_written_incomplete(res, tmp_path / "out")
    assert list(private_tmp.iterdir()) == []  # the tracker FMU was freed


def test_nan_at_initialisation(fmus):
    res = run_scenario(scenario(NAN_INIT), fmu_dir=fmus)
    assert res.error == "fault: initialize failed at t = 0 s: output y = nan is not finite after the " \
                        "initialisation at t = 0 s"
    assert res.columns == {}


def test_failing_getter_names_the_get(fmus):
    res = run_scenario(scenario(GET_RAISES), fmu_dir=fmus)
    assert res.error == "fault: get failed at t = 0.05 s: RuntimeError: injected failure in the getter"
    assert res.columns["time"][-1] == pytest.approx(0.04)


def test_stall_is_interrupted_at_the_timeout(fmus, tmp_path):
    t0 = time.perf_counter()
    res = run_scenario(scenario(SLEEP, timeout=1.0, sleep=60.0), fmu_dir=fmus)
    assert time.perf_counter() - t0 < 10.0  # not the 60 s of the stall
    assert res.error.startswith("fault: do_step failed at t = 0.05 s: wall-clock timeout of 1.0 s exceeded "
                                "during this call")
    assert_rows_until(res, 0.05)
    assert_written_incomplete(res, tmp_path / "out")
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)  # the alarm is gone
    assert signal.getsignal(signal.SIGALRM) == signal.SIG_DFL


def test_timeout_is_configurable_per_run(fmus):
    sc = scenario(SLEEP, sleep=3.0)  # no experiment.timeout
    res = run_scenario(sc, fmu_dir=fmus, timeout=0.5)
    assert "wall-clock timeout of 0.5 s exceeded" in res.error and res.error.startswith("fault: do_step")
    assert run_scenario(scenario(OK), fmu_dir=fmus, timeout=60.0).complete


def test_uninterruptible_call_is_reported_when_it_returns(fmus):
    """A call the alarm cannot interrupt ends the run as soon as it returns, named as the one
    that overran (in a study's worker it would be killed instead, see below)."""
    t0 = time.perf_counter()
    res = run_scenario(scenario(STALL, timeout=0.5, sleep=2.0), fmu_dir=fmus)
    assert 2.0 <= time.perf_counter() - t0 < 10.0
    assert res.error.startswith("fault: do_step failed at t = 0.05 s: wall-clock timeout of 0.5 s exceeded")
    assert_rows_until(res, 0.05)


# --------------------------------------------------------------- a faulty FMU (fmpy)
FAULTY_FMU = '''
import math
import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status


class FaultyFmu(Fmi2Slave):
    """Faults from fault_time on (kind as in tests/test_faults.py); y = t after each step."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.kind, self.fault_time, self.sleep, self.y = 0, 1e9, 30.0, 0.0
        for name, cls in (("kind", Integer), ("fault_time", Real), ("sleep", Real)):
            self.register_variable(cls(name, causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        if t >= self.fault_time - 1e-9:
            if self.kind == 1:
                raise RuntimeError("injected exception")
            if self.kind == 2:
                self.log(f"injected discard at t = {t}", Fmi2Status.error)
                return False
            if self.kind == 3:
                time.sleep(self.sleep)
            if self.kind == 4:
                self.y = math.nan
                return True
        self.y = t + h
        return True
'''


@pytest.fixture(scope="module")
def faulty_fmu(tmp_path_factory):
    """FaultyFmu.fmu, built in a child process (as helixcosim.cosim.build does)."""
    folder = tmp_path_factory.mktemp("faulty_fmu")
    (folder / "FaultyFmu.py").write_text(textwrap.dedent(FAULTY_FMU))
    code = ("from pythonfmu.builder import FmuBuilder; import sys; "
            "print(FmuBuilder.build_FMU(sys.argv[1], dest=sys.argv[2]))")
    proc = subprocess.run([sys.executable, "-c", code, str(folder / "FaultyFmu.py"), str(folder)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return folder / "FaultyFmu.fmu"


@pytest.mark.parametrize("kind,message", [
    (DISCARD, "fault: fmi2DoStep failed at t = 0.05 s: injected discard at t = 0.05"),
    (NAN_OUT, "fault: fmi2DoStep failed at t = 0.05 s: output y = nan is not finite after the step to t = 0.06 s"),
    (RAISE, "fault: fmi2DoStep failed at t = 0.05 s: "),  # pythonfmu: fmi2Fatal, the instance is not freed
])
def test_faulty_fmu_is_reported_and_results_kept(fmus, faulty_fmu, tmp_path, kind, message):
    res = run_scenario(scenario(kind, fmu=str(faulty_fmu)), fmu_dir=fmus)
    assert not res.complete
    assert res.error.startswith(message), res.error
    assert_rows_until(res, 0.05)
    assert_written_incomplete(res, tmp_path / "out")


def test_stall_inside_an_fmu_step_is_interrupted(fmus, faulty_fmu):
    """The alarm reaches the slave's Python code inside fmi2DoStep: the FMU returns an error
    status after the timeout instead of sleeping 60 s."""
    t0 = time.perf_counter()
    res = run_scenario(scenario(SLEEP, fmu=str(faulty_fmu), timeout=1.0, sleep=60.0), fmu_dir=fmus)
    assert time.perf_counter() - t0 < 10.0
    assert res.error.startswith("fault: fmi2DoStep failed at t = 0.05 s: wall-clock timeout of 1.0 s exceeded")
    assert_rows_until(res, 0.05)


def test_stall_inside_a_glue_fmu_step_is_a_discard(fmus, monkeypatch):
    """In the project's FMUs the alarm's exception is caught by the glue like any failed step
    (fmi2Discard, logged), so the instance is freed normally: here the Tracker FMU's step is
    slowed down by a sleep in its physics.  The FMU imports ``camtracker``: a process keeps the
    first copy it imported (the slave class is created once per process), else it is the copy
    the FMU bundles, which this test makes this process's own; every copy is patched."""
    import sys
    from helixcosim.units.tracker import camtracker
    for name, mod in list(sys.modules.items()):
        if name == "helixcosim.units.tracker.camtracker" or name.startswith("helixcosim.units.tracker.camtracker."):
            monkeypatch.setitem(sys.modules, name[len("helixcosim."):], mod)

    def patch(cls):
        real = cls.advance

        def slow(self, t, h, *args):
            if t >= 0.05 - 1e-9:
                time.sleep(60.0)
            return real(self, t, h, *args)
        monkeypatch.setattr(cls, "advance", slow)

    import gc
    for cls in [o for o in gc.get_objects() if isinstance(o, type) and o.__name__ == "StereoTracker"]:
        patch(cls)  # this process's and any copy an FMU imported before (kept by its slave class)
    t0 = time.perf_counter()
    res = run_scenario(scenario(OK, timeout=1.0), fmu_dir=fmus)
    assert time.perf_counter() - t0 < 10.0
    assert res.error.startswith("tracker: fmi2DoStep failed at t = 0.05 s: wall-clock timeout of 1.0 s")
    assert_rows_until(res, 0.05)


# ----------------------------------------------------------------------- studies
def test_study_records_the_failed_runs_and_finishes_the_others(fmus, tmp_path):
    sc = scenario(sweep={"fault.kind": [OK, RAISE, NAN_OUT, OK]})
    results = run_sweep(sc, jobs=2, fmu_dir=fmus)
    assert [r.complete for r in results] == [True, False, False, True]
    assert results[1].error.startswith("fault: do_step failed at t = 0.05 s: RuntimeError: injected exception")
    assert results[2].error.startswith("fault: do_step failed at t = 0.05 s: output y = nan")
    for r in results[1:3]:
        assert_rows_until(r, 0.05)
    for r in (results[0], results[3]):
        assert r.columns["time"][-1] == pytest.approx(0.1)
    write_sweep(results, tmp_path / "sweep")
    index = json.loads((tmp_path / "sweep" / "runs.json").read_text())
    assert [r["complete"] for r in index["runs"]] == [True, False, False, True]
    assert index["failed"] == 2 and index["runs"][1]["error"] == results[1].error
    assert (tmp_path / "sweep" / "fault.kind=1" / INCOMPLETE_MARKER).is_file()
    assert not (tmp_path / "sweep" / "fault.kind=0" / INCOMPLETE_MARKER).exists()


def test_study_kills_a_stalled_worker_and_goes_on(fmus):
    """A call that no signal interrupts, in a worker: killed after the per-run timeout (plus the
    grace), named with its unit, call and time, its rows kept; the other runs complete."""
    sc = scenario(sweep={"fault.kind": [OK, STALL, OK]}, sleep=600.0)
    t0 = time.perf_counter()
    results = run_sweep(sc, jobs=2, fmu_dir=fmus, timeout=2.0)
    assert time.perf_counter() - t0 < 120.0  # not the 600 s of the stall
    assert [r.complete for r in results] == [True, False, True]
    err = results[1].error
    assert err.startswith("fault: do_step failed at t = 0.05 s: the run overstayed its wall-clock timeout "
                          "of 2.0 s"), err
    assert "worker process was killed and restarted" in err
    assert_rows_until(results[1], 0.05)  # streamed from the worker as they were recorded


def test_study_survives_a_worker_that_dies(fmus):
    sc = scenario(sweep={"fault.kind": [CRASH, OK]})
    results = run_many(sc.runs(), jobs=2, fmu_dir=fmus, timeout=60.0)
    assert [r.complete for r in results] == [False, True]
    # the engine's worker died: named from the files the run kept in the engine's scratch folder
    assert results[0].error.startswith("fault: do_step failed at t = 0.05 s: the worker process died "
                                       "during this call; the rows recorded until then are kept")
    assert_rows_until(results[0], 0.05)


def test_a_run_that_kills_its_worker_inside_a_chunk_is_reported_as_itself(fmus):
    """Short runs go several per Dask task (the engine's chunking): the worker dying in one of
    them fails that run alone (with its own rows, no others'), the rest of its chunk completes."""
    kinds = [OK] * 12
    kinds[9] = CRASH
    results = run_many(scenario(sweep={"fault.kind": kinds}).runs(), jobs=2, fmu_dir=fmus, timeout=60.0)
    assert [r.complete for r in results] == [k == OK for k in kinds]
    assert results[9].error.startswith("fault: do_step failed at t = 0.05 s: the worker process died "
                                       "during this call; the rows recorded until then are kept")
    assert_rows_until(results[9], 0.05)
    for r in results[:9] + results[10:]:
        assert r.columns["time"][-1] == pytest.approx(0.1)


def test_study_interrupts_a_python_stall_itself(fmus):
    """Inside a worker the run's own alarm ends an interruptible stall at the timeout: the result
    is the run's own (every row, the unit's error), the worker lives on for the next run."""
    sc = scenario(sweep={"fault.kind": [SLEEP, OK, OK]}, sleep=600.0)
    results = run_sweep(sc, jobs=1, fmu_dir=fmus, timeout=1.5)
    assert [r.complete for r in results] == [False, True, True]
    assert results[0].error.startswith("fault: do_step failed at t = 0.05 s: wall-clock timeout of 1.5 s")
    assert_rows_until(results[0], 0.05)


# ---------------------------------------------------------- result files, all or nothing
def test_a_failed_write_leaves_the_previous_set_and_no_partial_file(tmp_path, monkeypatch):
    sc = scenario()
    cols = {"time": np.arange(3) * 0.01, "fault.y": np.ones(3)}
    from helixcosim.cosim.master import RunResult
    out = tmp_path / "out"
    RunResult(sc, cols, True).write(out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def broken(fh, **arrays):
        fh.write(b"PK\x03\x04 half an archive")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", broken)
    with pytest.raises(OSError, match="No space left"):
        RunResult(sc, {k: v * 2 for k, v in cols.items()}, False, "x: do_step failed").write(out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # untouched: no half of a new set


def test_non_finite_summary_values_are_written_as_null(tmp_path):
    from helixcosim.cosim.master import RunResult
    res = RunResult(scenario(), {"time": np.zeros(1)}, False, "x: failed")
    paths = res.write(tmp_path, summary={"mean_speed": math.nan, "peak": np.float64(math.inf), "n": np.int64(3)})
    doc = json.loads(paths["summary"].read_text())
    assert doc["summary"] == {"mean_speed": None, "peak": None, "n": 3}


def test_a_complete_write_removes_a_stale_incomplete_marker(tmp_path):
    from helixcosim.cosim.master import RunResult
    sc = scenario()
    cols = {"time": np.zeros(2)}
    RunResult(sc, cols, False, "x: failed").write(tmp_path)
    assert (tmp_path / INCOMPLETE_MARKER).is_file()
    RunResult(replace(sc), cols, True).write(tmp_path)
    assert not (tmp_path / INCOMPLETE_MARKER).exists()
    assert json.loads((tmp_path / "summary.json").read_text())["complete"] is True
