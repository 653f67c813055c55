"""Outcomes and validity of a run (units/OUTCOMES.md, issue 24): a unit that declares ``valid``,
``terminated``, ``outcome`` and ``outcome_time`` is read after each step; a terminated unit ends
the run after that step's row, an invalid one marks the run invalid from the event; the files
and every study say so instead of scoring the run as if it were valid.

The units are Python units (``python:test_outcomes:Outcomer``): y = t at the end of each step,
and from ``event_time`` on the event of ``mode`` (1 terminate, 2 invalid, 3 both: invalid at
``event_time``, terminated at ``event_time2``; 4: terminated by its initialisation).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from helixcosim.cosim.master import INCOMPLETE_MARKER, RunResult, run_scenario
from helixcosim.cosim.scenario import ScenarioError, parse_scenario
from helixcosim.studies.study import read_run, run_sweep, write_sweep
from helixcosim.cosim.contract import PythonUnit, VarInfo

NONE, TERMINATE, INVALID, BOTH, AT_START = range(5)
H = 0.01


class Outcomer(PythonUnit):
    """A Python unit that follows the outcome contract; ``y`` = simulated time [s]."""

    model = "Outcomer"
    VARIABLES = (
        VarInfo("mode", 0, "Integer", "parameter", "fixed", "event kind [1]", NONE),
        VarInfo("event_time", 1, "Real", "parameter", "fixed", "time of the event [s]", 1e9),
        VarInfo("event_time2", 2, "Real", "parameter", "fixed", "time of the end (mode 3) [s]", 1e9),
        VarInfo("u", 3, "Real", "input", "continuous", "an input [1]", 0.0),
        VarInfo("y", 4, "Real", "output", "continuous", "time [s]", 0.0),
        VarInfo("valid", 5, "Boolean", "output", "discrete", "inside the model [1]", True),
        VarInfo("terminated", 6, "Boolean", "output", "discrete", "run ended [1]", False),
        VarInfo("outcome", 7, "Integer", "output", "discrete", "first event code [1]", 0),
        VarInfo("outcome_time", 8, "Real", "output", "discrete", "first event time [s]", 0.0),
    )

    def initialize(self, start_values, t0, stop=None):
        super().initialize(start_values, t0, stop)
        self.values["y"] = t0
        if self.values["mode"] == AT_START:
            self.values["terminated"] = True
            self._event(1, t0, "the robot starts inside the magnet")

    def _event(self, code, t, what):
        if not self.values["outcome"]:
            self.values["outcome"], self.values["outcome_time"] = code, t
        self.messages.append((1, f"{what} at t = {t:.6g} s"))

    def do_step(self, t, h):
        val = self.values
        if val["terminated"]:
            return  # held
        t1 = t + h
        mode = val["mode"]
        if mode in (TERMINATE, INVALID, BOTH) and t1 >= val["event_time"] - 1e-9 and not val["outcome"]:
            if mode == TERMINATE:
                val["terminated"] = True
                self._event(1, t1, "the robot reached the magnet")
            else:
                val["valid"] = False
                self._event(2, t1, "the Reynolds number exceeded 0.1")
        if mode == BOTH and t1 >= val["event_time2"] - 1e-9:
            val["terminated"] = True
            self.messages.append((1, f"the robot reached the magnet at t = {t1:.6g} s"))
        val["y"] = t1


class Half(Outcomer):
    """Declares only two of the four outcome outputs: refused."""

    def __init__(self, name):
        super().__init__(name)
        del self.variables["outcome"], self.variables["outcome_time"]


def scenario(mode=NONE, event_time=0.05, stop=0.1, event_time2=1e9, sweep=None, decimate=1, unit="Outcomer",
             recorded=("a.y", "b.y", "a.valid", "a.outcome")):
    data = {"name": "outcomes",
            "experiment": {"stop": stop, "step": H, "order": ["a", "b"]},
            "components": {"a": {"fmu": f"python:test_outcomes:{unit}",
                                 "parameters": {"mode": mode, "event_time": event_time,
                                                "event_time2": event_time2}},
                           "b": {"fmu": "python:test_outcomes:Outcomer"}},
            "connections": [{"from": "a.y", "to": "b.u"}],
            "outputs": {"variables": list(recorded), "decimate": decimate}}
    if sweep:
        data["sweep"] = sweep
    return parse_scenario(data)


def test_a_completed_run_is_valid_and_says_so(tmp_path):
    res = run_scenario(scenario())
    assert res.complete and res.valid and res.outcome == "completed" and res.scorable() == (True, "")
    doc = json.loads(res.write(tmp_path)["summary"].read_text())
    assert doc["valid"] is True and doc["invalid"] is None and doc["outcome"] == "completed"
    assert doc["outcome_reason"] is None and doc["outcome_unit"] is None
    assert doc["outcome_time"] == pytest.approx(0.1)
    assert doc["events"] == []


@pytest.mark.parametrize("decimate", [1, 4])
def test_a_terminated_unit_ends_the_run_after_its_step(tmp_path, decimate):
    res = run_scenario(scenario(TERMINATE, event_time=0.05, decimate=decimate))
    t = res.columns["time"]
    assert t[-1] == pytest.approx(0.05)  # the row of the terminating step is recorded (even decimated)
    if decimate == 1:
        np.testing.assert_allclose(t, np.arange(6) * H, atol=1e-12)
    # the other unit stepped in that macro step too (the row is consistent), then nothing
    assert res.columns["b.y"][-1] == pytest.approx(0.05)
    assert not res.complete and res.error is None and res.valid
    assert res.outcome == "terminated" and res.outcome_unit == "a"
    assert res.outcome_time == pytest.approx(0.05)
    assert res.outcome_reason == "the robot reached the magnet at t = 0.05 s"
    ok, why = res.scorable()
    assert not ok and why == "the run terminated at t = 0.05 s (a: the robot reached the magnet at t = 0.05 s)"
    assert res.events == [{"unit": "a", "time": pytest.approx(0.05), "code": 1,
                           "reason": "the robot reached the magnet at t = 0.05 s"}]
    paths = res.write(tmp_path)
    doc = json.loads(paths["summary"].read_text())
    assert doc["complete"] is False and doc["error"] is None and doc["valid"] is True
    assert doc["outcome"] == "terminated" and doc["outcome_unit"] == "a"
    assert doc["outcome_time"] == pytest.approx(0.05)
    assert doc["outcome_reason"].startswith("the robot reached the magnet")
    assert not (tmp_path / INCOMPLETE_MARKER).exists()  # nothing failed: no marker
    back = read_run(tmp_path, res.scenario, {})
    assert (back.outcome, back.outcome_time, back.outcome_unit, back.valid) == ("terminated", 0.05, "a", True)
    assert back.scorable() == res.scorable()
    with pytest.raises(RuntimeError, match=r"^the check's run cannot be scored: the run terminated at t = 0.05 s"):
        res.require_scorable("the check's run")


def test_an_invalid_unit_marks_the_run_invalid_from_the_event(tmp_path):
    res = run_scenario(scenario(INVALID, event_time=0.03))
    assert res.complete and res.error is None and res.columns["time"][-1] == pytest.approx(0.1)
    assert not res.valid and res.outcome == "completed"
    assert res.invalid == {"unit": "a", "time": pytest.approx(0.03), "code": 2,
                           "reason": "the Reynolds number exceeded 0.1 at t = 0.03 s"}
    np.testing.assert_array_equal(res.physics_mask(), res.columns["time"] < 0.03 - 1e-9)
    ok, why = res.scorable()
    assert not ok and why == "the run is invalid from t = 0.03 s (a: the Reynolds number exceeded 0.1 at t = 0.03 s)"
    with pytest.raises(RuntimeError, match=r"^x cannot be scored: the run is invalid from t = 0.03 s"):
        res.require_scorable("x")
    run_scenario(scenario(NONE)).require_scorable("a completed valid run")  # no error
    # the recorded valid flag turns false at the event's row, not before
    v = res.columns["a.valid"]
    assert v[:3].all() and not v[3:].any()
    doc = json.loads(res.write(tmp_path)["summary"].read_text())
    assert doc["complete"] is True and doc["valid"] is False and doc["outcome"] == "completed"
    assert doc["invalid"] == {"unit": "a", "time": pytest.approx(0.03),
                              "reason": "the Reynolds number exceeded 0.1 at t = 0.03 s"}
    back = read_run(tmp_path, res.scenario, {})
    assert not back.valid and back.scorable() == res.scorable()


def test_invalid_then_terminated_keeps_the_first_event():
    res = run_scenario(scenario(BOTH, event_time=0.02, event_time2=0.07))
    assert res.columns["time"][-1] == pytest.approx(0.07)
    assert res.invalid["time"] == pytest.approx(0.02) and res.invalid["code"] == 2
    assert res.outcome == "terminated" and res.outcome_time == pytest.approx(0.07)  # at the step that ended it
    assert res.terminated["code"] == 2  # the unit's outcome stays its first event's code
    assert len(res.events) == 1 and res.events[0]["time"] == pytest.approx(0.02)
    assert res.scorable()[1].startswith("the run terminated at t = 0.07 s")


def test_a_unit_terminated_by_its_initialisation_takes_no_step():
    res = run_scenario(scenario(AT_START))
    assert res.columns["time"].tolist() == [0.0] and res.columns["b.y"].tolist() == [0.0]
    assert res.outcome == "terminated" and res.outcome_time == 0.0
    assert res.outcome_reason == "the robot starts inside the magnet at t = 0 s"
    # an event in a unit's first step is at the end of that step
    res = run_scenario(scenario(TERMINATE, event_time=-1.0))
    assert res.columns["time"][-1] == pytest.approx(0.01) and res.outcome_time == pytest.approx(0.01)


def test_half_the_contract_is_refused():
    with pytest.raises(ScenarioError, match=r"a \(Outcomer\) declares the outcome outputs valid, "
                                            r"terminated but not outcome, outcome_time"):
        run_scenario(scenario(unit="Half", recorded=("a.y",)))


def test_a_failed_run_says_failed_with_its_unit_and_time():
    res = RunResult(scenario(), {"time": np.arange(3) * H}, False,
                    "a: do_step failed at t = 0.02 s: RuntimeError: boom")
    assert res.outcome == "failed" and res.outcome_unit == "a" and res.outcome_time == pytest.approx(0.02)
    assert res.scorable() == (False, "the run failed: a: do_step failed at t = 0.02 s: RuntimeError: boom")
    with pytest.raises(RuntimeError, match=r"^y failed: a: do_step failed at t = 0.02 s: RuntimeError: boom$"):
        res.require_scorable("y")


def test_a_sweep_with_one_terminated_point(tmp_path):
    sc = scenario(TERMINATE, sweep={"a.event_time": [1.0, 0.04, 0.5]})
    results = run_sweep(sc, jobs=1)
    assert [r.outcome for r in results] == ["completed", "terminated", "completed"]
    assert results[1].columns["time"][-1] == pytest.approx(0.04)
    write_sweep(results, tmp_path / "sweep")
    index = json.loads((tmp_path / "sweep" / "runs.json").read_text())
    assert [r["outcome"] for r in index["runs"]] == ["completed", "terminated", "completed"]
    assert index["runs"][1]["outcome_time"] == pytest.approx(0.04) and index["runs"][1]["outcome_unit"] == "a"
    assert index["failed"] == 0 and index["terminated"] == 1 and index["invalid"] == 0
    folder = tmp_path / "sweep" / index["runs"][1]["folder"]
    assert json.loads((folder / "summary.json").read_text())["outcome"] == "terminated"
    assert not (folder / INCOMPLETE_MARKER).exists()


def test_a_sweep_on_worker_processes_carries_the_outcomes(tmp_path):
    sc = scenario(INVALID, sweep={"a.event_time": [0.02, 1.0]})
    results = run_sweep(sc, jobs=2, timeout=60.0)
    assert [r.valid for r in results] == [False, True]
    assert results[0].invalid["time"] == pytest.approx(0.02) and results[0].complete


# ------------------------------------------------------------ the closed-loop comparison
REF = {"kind": 0, "y0": 0.0, "z_ref": 0.0}  # the x axis: the distance to it is hypot(y, z)


def _loop(t, y, **kw) -> RunResult:
    t = np.asarray(t, float)
    cols = {"time": t, "plant.x": 1e-3 * t, "plant.y": np.asarray(y, float), "plant.z": np.zeros_like(t)}
    return RunResult(scenario(), cols, kw.pop("complete", True), **kw)


def test_closed_loop_ratio_of_two_valid_runs_is_the_whole_runs():
    from helixcosim.control.closedloop import compare_loops
    t = np.arange(11) * 0.1
    m = compare_loops({"closed": _loop(t, np.full(11, 1e-3)), "open": _loop(t, 4e-3 * t)}, REF)
    rms_open = np.sqrt(np.mean((4e-3 * t) ** 2))
    assert m["comparable"] is True and m["ratio_note"] is None
    assert m["rms_ratio"] == pytest.approx(rms_open / 1e-3, rel=1e-12)


def test_closed_loop_ratio_with_an_open_loop_that_terminated_is_up_to_the_event():
    from helixcosim.control.closedloop import compare_loops, summary_text
    t = np.arange(11) * 0.1
    te = t[:6]  # the open loop reached the magnet at t = 0.5 s: its rows end there
    term = {"unit": "plant", "time": 0.5, "code": 1, "reason": "the robot reached the magnet at t = 0.5 s"}
    runs = {"closed": _loop(t, np.full(11, 1e-3)),
            "open": _loop(te, 4e-3 * te, complete=False, terminated=term)}
    m = compare_loops(runs, REF)
    assert m["comparable"] is False and m["rms_ratio_until"] == pytest.approx(0.5)
    assert m["rms_ratio"] == pytest.approx(np.sqrt(np.mean((4e-3 * te) ** 2)) / 1e-3, rel=1e-12)
    assert m["ratio_note"] == ("up to t = 0.5 s only: the open-loop run terminated at t = 0.5 s "
                               "(plant: the robot reached the magnet at t = 0.5 s)")
    assert m["open"]["outcome"] == "terminated" and m["closed"]["outcome"] == "completed"
    m.update(scenario="s", controller_name="PidUnit", stop=1.0)
    text = summary_text(m)
    assert "open   loop: terminated at t = 0.5 s (plant: the robot reached the magnet" in text
    assert "up to t = 0.5 s only" in text


def test_closed_loop_ratio_with_an_invalid_run_stops_before_it_left_its_model():
    from helixcosim.control.closedloop import compare_loops
    t = np.arange(11) * 0.1
    y = np.where(t < 0.35, 4e-3 * t, 1.0)  # garbage once it left the model
    inv = {"unit": "plant", "time": 0.4, "code": 2, "reason": "Re = 3 > 0.1 at t = 0.4 s"}
    m = compare_loops({"closed": _loop(t, np.full(11, 1e-3)), "open": _loop(t, y, invalid=inv)}, REF)
    ok = t < 0.4 - 1e-9
    assert m["rms_ratio_until"] == pytest.approx(0.3)
    assert m["rms_ratio"] == pytest.approx(np.sqrt(np.mean((4e-3 * t[ok]) ** 2)) / 1e-3, rel=1e-12)
    assert m["open"]["max_error"] == pytest.approx(4e-3 * 0.3)  # the garbage is not scored
    assert m["ratio_note"].startswith("up to t = 0.3 s only: the open-loop run is invalid from t = 0.4 s")


def test_closed_loop_ratio_with_a_failed_run_is_not_comparable():
    from helixcosim.control.closedloop import compare_loops, summary_text
    t = np.arange(11) * 0.1
    m = compare_loops({"closed": _loop(t, np.full(11, 1e-3)),
                       "open": _loop(t[:4], 4e-3 * t[:4], complete=False,
                                     error="plant: fmi2DoStep failed at t = 0.3 s: boom")}, REF)
    assert m["rms_ratio"] is None and m["comparable"] is False
    assert m["ratio_note"] == "not comparable: the open-loop run failed: plant: fmi2DoStep failed at t = 0.3 s: boom"
    m.update(scenario="s", controller_name="PidUnit", stop=1.0)
    assert "open/closed RMS ratio: not comparable: the open-loop run failed" in summary_text(m)


# ---------------------------------------------------------------- the other studies
@pytest.mark.parametrize("mode,why", [(TERMINATE, "the run terminated at t = 0.04 s (a: the robot reached"),
                                      (INVALID, "the run is invalid from t = 0.04 s (a: the Reynolds number")])
def test_a_gsa_point_whose_run_is_not_scorable_fails_with_the_reason(mode, why):
    from helixcosim.studies import designs, evaluators
    ev = evaluators.ScenarioEvaluator(scenario(mode, recorded=("a.y",)), ("a.event_time",), "mean_speed")
    with pytest.raises(designs.RunFailure) as exc:
        ev(np.array([0.04]))
    assert str(exc.value).startswith(why)


SCENARIO_TOML = """
name = "outcomes-cli"
[experiment]
stop = 0.1
step = 0.01
order = ["a", "b"]
[components.a]
fmu = "python:test_outcomes:Outcomer"
parameters = {{ mode = {mode}, event_time = 0.04 }}
[components.b]
fmu = "python:test_outcomes:Outcomer"
[[connections]]
from = "a.y"
to = "b.u"
"""


@pytest.mark.parametrize("mode,said", [
    (TERMINATE, "helixcosim run: the run terminated at t = 0.04 s (a: the robot reached the magnet at "
                "t = 0.04 s) (summary.json says so: outcome 'terminated', valid True"),
    (INVALID, "helixcosim run: the run is invalid from t = 0.04 s (a: the Reynolds number exceeded 0.1 at "
              "t = 0.04 s) (summary.json says so: outcome 'completed', valid False")])
def test_the_cli_prints_the_outcome(tmp_path, capsys, mode, said):
    from helixcosim.cli import main
    (tmp_path / "s.toml").write_text(SCENARIO_TOML.format(mode=mode))
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    assert said in capsys.readouterr().err
    doc = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert doc["outcome"] == ("terminated" if mode == TERMINATE else "completed")
    assert doc["n_samples"] == (5 if mode == TERMINATE else 11)


# ------------------------------------------------- the run clock starts at the first step
class SlowStart(Outcomer):
    """An Outcomer whose initialisation takes ``mode`` x 0.1 s of wall time (a cold start)."""

    def initialize(self, start_values, t0, stop=None):
        import time
        time.sleep(0.1 * start_values.get("mode", 0))
        super().initialize({**start_values, "mode": NONE}, t0, stop)


def test_a_slow_start_is_not_run_time():
    sc = scenario(mode=15, unit="SlowStart")  # 1.5 s to initialise, the run itself ~ms
    res = run_scenario(sc, timeout=1.0)
    assert res.outcome == "completed", res.error
    assert res.wall_time > 1.5  # the whole call, loading included
    res = run_scenario(sc, timeout=1.0, load_timeout=0.5)
    assert res.outcome == "failed" and "load budget of 0.5 s (loading and initialising the units)" in res.error
    assert res.columns == {}


def test_a_slow_start_in_a_worker_is_not_killed_as_a_stall():
    """The engine's kill timer (timeout x 1.1 + 2 s = 3.1 s) counts from the first step, so a
    worker that takes 4 s to initialise its units is not killed."""
    sc = scenario(unit="SlowStart", sweep={"a.mode": [40, 0]})
    results = run_sweep(sc, jobs=2, timeout=1.0)
    assert [r.outcome for r in results] == ["completed", "completed"], [r.error for r in results]


# ------------------------------------------------------------ through an FMU (fmpy)
OUTCOME_FMU = '''
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status


class OutcomeFmu(Fmi2Slave):
    """Terminates at event_time (code 1) when mode = 1, turns invalid (code 2) when mode = 2."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.mode, self.event_time, self.y = 0, 1e9, 0.0
        self.valid, self.terminated, self.outcome, self.outcome_time = True, False, 0, 0.0
        self.register_variable(Integer("mode", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("event_time", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        for name, cls in (("valid", Boolean), ("terminated", Boolean), ("outcome", Integer),
                          ("outcome_time", Real)):
            self.register_variable(cls(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))

    def do_step(self, t, h):
        if self.terminated:
            return True
        t1 = t + h
        if self.mode and not self.outcome and t1 >= self.event_time - 1e-9:
            self.outcome, self.outcome_time = self.mode, t1
            if self.mode == 1:
                self.terminated = True
                self.log(f"the robot reached the magnet at t = {t1:.6g} s", Fmi2Status.warning)
            else:
                self.valid = False
                self.log(f"the Reynolds number exceeded 0.1 at t = {t1:.6g} s", Fmi2Status.warning)
        self.y = t1
        return True
'''


@pytest.fixture(scope="module")
def outcome_fmu(tmp_path_factory):
    import subprocess
    import sys
    folder = tmp_path_factory.mktemp("outcome_fmu")
    (folder / "OutcomeFmu.py").write_text(OUTCOME_FMU)
    code = ("from pythonfmu.builder import FmuBuilder; import sys; "
            "print(FmuBuilder.build_FMU(sys.argv[1], dest=sys.argv[2]))")
    proc = subprocess.run([sys.executable, "-c", code, str(folder / "OutcomeFmu.py"), str(folder)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return folder / "OutcomeFmu.fmu"


@pytest.mark.parametrize("mode", [TERMINATE, INVALID])
def test_an_fmu_declaring_the_outcome_outputs(outcome_fmu, mode):
    sc = parse_scenario({
        "name": "outcome-fmu", "experiment": {"stop": 0.1, "step": H, "order": ["a", "b"]},
        "components": {"a": {"fmu": str(outcome_fmu), "parameters": {"mode": mode, "event_time": 0.04}},
                       "b": {"fmu": "python:test_outcomes:Outcomer"}},
        "connections": [{"from": "a.y", "to": "b.u"}]})
    res = run_scenario(sc)
    assert res.error is None
    if mode == TERMINATE:
        assert res.outcome == "terminated" and res.outcome_time == pytest.approx(0.04)
        assert res.columns["time"][-1] == pytest.approx(0.04) and res.valid
        assert res.outcome_reason == "the robot reached the magnet at t = 0.04 s"
        assert res.columns["a.terminated"][-1] == 1.0
    else:
        assert res.outcome == "completed" and res.columns["time"][-1] == pytest.approx(0.1)
        assert res.invalid == {"unit": "a", "time": pytest.approx(0.04), "code": 2,
                               "reason": "the Reynolds number exceeded 0.1 at t = 0.04 s"}
        # recorded by default, read through the bare Boolean / Integer calls
        np.testing.assert_array_equal(res.columns["a.valid"], (res.columns["time"] < 0.04 - 1e-9).astype(float))
        np.testing.assert_array_equal(res.columns["a.outcome"], np.where(res.columns["time"] < 0.04 - 1e-9, 0, 2))


def test_a_reproduce_row_resting_on_an_invalid_run_says_so(monkeypatch):
    from helixcosim.paper import paperdata, quantities as rr
    key = next(pv.key for pv in paperdata.PAPER if pv.key.startswith("fig2.") and pv.tol is not None
               and not isinstance(pv.paper, bool))
    other = next(pv.key for pv in paperdata.PAPER if pv.key.startswith("fig3.") and pv.tol is not None
                 and not isinstance(pv.paper, bool))
    paper = {pv.key: pv.paper for pv in paperdata.PAPER}

    def rows(ctx, rows_, short, bis):  # the paper's own value: it would "agree"
        rows_[key] = (paper[key], "Ours.", {})

    def rows3(ctx, rows_, short, bis):
        rows_[other] = (paper[other], "Ours.", {})
    monkeypatch.setattr(rr, "_fig2_rows", rows)
    monkeypatch.setattr(rr, "_fig3_rows", rows3)
    monkeypatch.setattr(rr, "_bisection", lambda ctx: None)
    why = "fig2 run: the run is invalid from t = 3 s (plant: Re = 2 > 0.1)"
    out = {q["key"]: q for q in rr.quantity_rows({"unscorable": {"fig2": [why]}}, quick=False)}
    assert out[key]["verdict"] == "not comparable" and out[key]["scorable"] is False
    assert out[key]["verdict_reason"] == f"rests on 1 run(s) that are not scorable: {why}"
    assert out[key]["rests_on"] == [why] and why in out[key]["explanation"]
    assert out[other]["verdict"] == "agrees" and out[other]["scorable"] is True  # another figure's row
