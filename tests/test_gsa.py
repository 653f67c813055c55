"""Global sensitivity studies (helixcosim.studies.gsa): SALib designs evaluated on a local Dask
cluster of two worker processes, checkpointed, resumed and analysed.

Known answers: the Ishigami function's analytic Sobol' indices (through the whole
machinery) and a linear function's Morris elementary effects.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import SALib  # noqa: F401,E402 - declared dependencies: missing, the tests fail
import distributed  # noqa: E402
import cloudpickle  # noqa: E402 - installed with distributed

from helixcosim.studies import checkpoint, designs, evaluators, gsa, pools  # noqa: E402
from helixcosim.cosim.scenario import load_scenario  # noqa: E402

# The evaluators defined here travel to the workers by value (the workers cannot import
# this test module).
cloudpickle.register_pickle_by_value(sys.modules[__name__])

ISHIGAMI_TOL = 0.02
SCENARIO_PARAMS = "actuator.f=3:7,plant.eta1=3:8"


# ---------------------------------------------------------------------------
# evaluators for the tests
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Counting(evaluators.Evaluator):
    """Wraps an evaluator; appends each evaluated row to ``log`` (one JSON line)."""

    inner: evaluators.Evaluator
    log: str
    chunk: int = 1

    def __call__(self, x: np.ndarray) -> float:
        with open(self.log, "a") as fh:
            fh.write(json.dumps(x.tolist()) + "\n")
        return self.inner(x)

    def describe(self) -> dict:
        return self.inner.describe()

    def check(self, params) -> None:
        self.inner.check(params)


@dataclass(frozen=True)
class Linear(evaluators.Evaluator):
    """y = sum(c_i x_i); Morris elementary effects on the unit cube are c_i (high - low)."""

    coef: tuple[float, ...]
    chunk: int = 64

    def __call__(self, x: np.ndarray) -> float:
        return float(np.dot(self.coef, x))

    def describe(self) -> dict:
        return {"kind": "linear", "coef": list(self.coef)}


@dataclass(frozen=True)
class FailsAbove(evaluators.Evaluator):
    """Ishigami, but raises for x1 > ``limit``."""

    limit: float
    chunk: int = 32

    def __call__(self, x: np.ndarray) -> float:
        if x[0] > self.limit:
            raise designs.RunFailure(f"x1 = {x[0]!r} is above {self.limit!r}")
        return evaluators.IshigamiEvaluator()(x)

    def describe(self) -> dict:
        return {"kind": "fails-above", "limit": self.limit}


def _log_rows(path: Path) -> list[list[float]]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


# ---------------------------------------------------------------------------
# fixtures
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client():
    """A local Dask cluster of two single-threaded worker processes, for the whole module."""
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.ERROR)
    cl = distributed.Client(cluster)
    yield cl
    cl.close()
    cluster.close()


@pytest.fixture(scope="module")
def short_scenario():
    """fig2 cut to 1 s (0.5 s transient + 0.5 s of medium 1)."""
    return evaluators.with_stop(load_scenario("fig2"), 1.0)


@pytest.fixture(scope="module")
def scenario_evaluator(short_scenario, fmu_dir):
    names = tuple(p.name for p in designs.parse_params(SCENARIO_PARAMS))
    return evaluators.ScenarioEvaluator(short_scenario, names, "mean_speed", fmu_dir=str(fmu_dir)).resolved()


@pytest.fixture(scope="module")
def scenario_study():
    return designs.Study("sobol", designs.parse_params(SCENARIO_PARAMS), 4, "mean_speed", seed=0)


@pytest.fixture(scope="module")
def scenario_run(client, scenario_study, scenario_evaluator, tmp_path_factory):
    """The uninterrupted scenario study (16 runs) and the workers' pool statistics after it."""
    out = tmp_path_factory.mktemp("gsa_scenario")
    res = gsa.run_study(scenario_study, scenario_evaluator, out, client=client)
    return res, client.run(pools.pool_stats), out


# ---------------------------------------------------------------------------
# known answers
# ---------------------------------------------------------------------------
def test_ishigami_indices_through_the_study_machinery(client, tmp_path):
    """Sampling, Dask evaluation, checkpoint and analysis recover the analytic indices."""
    study = designs.Study("sobol", evaluators.ishigami_params(), 4096, "ishigami", seed=0)
    res = gsa.run_study(study, evaluators.IshigamiEvaluator(), tmp_path, client=client)
    assert res.complete and not res.failed.any() and res.n_evaluated == study.n_runs == 20480
    ind = res.indices
    np.testing.assert_allclose(ind["S1"], designs.ISHIGAMI_S1, atol=ISHIGAMI_TOL)
    np.testing.assert_allclose(ind["ST"], designs.ISHIGAMI_ST, atol=ISHIGAMI_TOL)
    assert all(0 < c < 0.1 for c in ind["S1_conf"] + ind["ST_conf"])
    doc = json.loads((tmp_path / "indices.json").read_text())
    assert doc["indices"]["S1"] == ind["S1"] and doc["N"] == 4096 and doc["failures"]["count"] == 0
    assert [p["name"] for p in doc["params"]] == ["x1", "x2", "x3"]
    assert doc["params"][0]["low"] == -math.pi and doc["params"][0]["high"] == math.pi
    assert (tmp_path / "indices.png").stat().st_size > 0


def test_morris_linear_function_elementary_effects(client, tmp_path):
    """y = 3 x1 - 2 x2 + 0 x3 on [0, 2]^3: mu = (6, -4, 0), mu* = |mu|, sigma = 0."""
    params = tuple(designs.ParamRange(f"x{i}", 0.0, 2.0) for i in (1, 2, 3))
    study = designs.Study("morris", params, 10, "linear", seed=0)
    res = gsa.run_study(study, Linear((3.0, -2.0, 0.0)), tmp_path, client=client)
    ind = res.indices
    np.testing.assert_allclose(ind["mu"], [6.0, -4.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(ind["mu_star"], [6.0, 4.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(ind["sigma"], [0.0, 0.0, 0.0], atol=1e-9)
    assert ind["trajectories_used"] == 10
    assert (tmp_path / "indices.png").is_file()


def test_seed_zero_is_honoured():
    """Sampling and the bootstrap intervals are reproducible with seed 0, and differ for seed 1
    (SALib's sobol.analyze alone would ignore a 0 seed)."""
    study0 = designs.Study("sobol", evaluators.ishigami_params(), 64, "ishigami", seed=0)
    study1 = designs.Study("sobol", evaluators.ishigami_params(), 64, "ishigami", seed=1)
    X0 = designs.sample(study0)
    assert np.array_equal(X0, designs.sample(study0)) and not np.array_equal(X0, designs.sample(study1))
    f = evaluators.IshigamiEvaluator()
    y = np.array([f(x) for x in X0])
    ok = np.zeros(len(y), bool)
    a, b = designs.analyse(study0, X0, y, ok), designs.analyse(study0, X0, y, ok)
    c = designs.analyse(study1, X0, y, ok)
    assert a == b
    assert a["indices"]["S1"] == c["indices"]["S1"] and a["indices"]["S1_conf"] != c["indices"]["S1_conf"]


# ---------------------------------------------------------------------------
# scenario studies on the cluster
# ---------------------------------------------------------------------------
def test_scenario_study_on_two_worker_processes(scenario_run, scenario_study):
    res, stats, out = scenario_run
    assert res.complete and not res.failed.any() and res.n_evaluated == scenario_study.n_runs == 16
    assert np.all(np.isfinite(res.y)) and np.all(res.y > 0)  # it swims forward [m/s]
    assert all(math.isfinite(v) for k in ("S1", "S1_conf", "ST", "ST_conf") for v in res.indices[k])
    recs = [json.loads(line) for line in (out / checkpoint.CHECKPOINT).read_text().splitlines()[1:]]
    assert sorted(r["i"] for r in recs) == list(range(16))
    assert len({r["worker"] for r in recs}) == 2  # both worker processes ran scenarios
    # each worker extracted the three FMUs once and reused the instances for all its runs
    assert all(s["extractions"] == 3 and s["pools"] == 1 for s in stats.values())
    assert sum(s["runs"] for s in stats.values()) == 16
    doc = json.loads((out / "indices.json").read_text())
    assert doc["scenario"] == "fig2" and doc["evaluator"]["output"] == "mean_speed"


def test_pooled_runs_equal_a_fresh_run(scenario_run, scenario_evaluator):
    """A run on a worker's reused instances gives the same output as a fresh run here."""
    from helixcosim.cosim.master import run_scenario
    res = scenario_run[0]
    i = 11
    fresh = run_scenario(scenario_evaluator.scenario_at(res.X[i]), fmu_dir=Path(scenario_evaluator.fmu_dir))
    assert fresh.complete
    assert evaluators.quantity(fresh.columns, "mean_speed") == res.y[i]


class _Interrupt:
    """A progress callback that raises KeyboardInterrupt once ``after`` runs are done."""

    def __init__(self, after: int):
        self.after = after

    def __call__(self, done: int, total: int, failed: int) -> None:
        if done >= self.after:
            raise KeyboardInterrupt


@pytest.mark.parametrize("kind", ["ishigami", "scenario"])
def test_resume_after_interruption(kind, client, tmp_path, scenario_run, scenario_study,
                                   scenario_evaluator):
    if kind == "ishigami":
        study = designs.Study("sobol", evaluators.ishigami_params(), 256, "ishigami", seed=0)
        inner: evaluators.Evaluator = evaluators.IshigamiEvaluator(chunk=64)
        reference = gsa.run_study(study, inner, tmp_path / "ref", client=client)
        chunk = 64
    else:
        study, inner, reference, chunk = scenario_study, scenario_evaluator, scenario_run[0], 1
    log = tmp_path / "evaluations.jsonl"
    ev = Counting(inner, str(log), chunk=chunk)
    out = tmp_path / "study"
    with pytest.raises(KeyboardInterrupt):
        gsa.run_study(study, ev, out, client=client, batch=2, progress=_Interrupt(study.n_runs // 2))
    recorded = [json.loads(line) for line in (out / checkpoint.CHECKPOINT).read_text().splitlines()[1:]]
    done = {r["i"] for r in recorded}
    assert study.n_runs // 2 <= len(done) < study.n_runs
    n_before = len(_log_rows(log))
    with pytest.raises(designs.GsaError, match="already exists"):  # not without --resume
        gsa.run_study(study, ev, out, client=client)
    res = gsa.run_study(study, ev, out, client=client, resume=True)
    resumed = _log_rows(log)[n_before:]
    X = designs.sample(study)
    # no completed (recorded) run was evaluated again, and every other run was evaluated; a
    # chunk that was still running on a worker when the client was interrupted may finish
    # after the interruption (it was not recorded, so the resume evaluates it too)
    unrecorded = {tuple(X[i]) for i in range(study.n_runs) if i not in done}
    recorded_rows = {tuple(X[i]) for i in done}
    evaluated = set(map(tuple, resumed))
    assert not evaluated & recorded_rows
    assert unrecorded <= evaluated
    assert len(resumed) - len(unrecorded) <= 2 * chunk * 2  # at most the in-flight batches
    assert res.n_evaluated == study.n_runs - len(done)
    assert res.complete
    # bit for bit the uninterrupted study's outputs and indices
    assert np.array_equal(res.y, reference.y)
    assert res.indices == reference.indices
    # and a second resume has nothing left to do
    again = gsa.run_study(study, ev, out, client=client, resume=True)
    assert again.n_evaluated == 0 and again.indices == reference.indices


def test_failing_scenario_runs_are_recorded(client, tmp_path, short_scenario, fmu_dir):
    """Negative viscosities are refused by the plant: those runs are recorded with their
    parameters and reason, and the Sobol' analysis is refused naming them.  A viscosity so low
    that the robot's Reynolds number passes 0.1 (0.37 Pa s: 15 mm/s in the release transient) is
    no failure of the plant but a run outside its model: not scored either, with that reason."""
    params = designs.parse_params("actuator.f=3:7,plant.eta1=-4:8")
    study = designs.Study("sobol", params, 4, "mean_speed", seed=0)
    ev = evaluators.ScenarioEvaluator(short_scenario, tuple(study.names), "mean_speed", fmu_dir=str(fmu_dir))
    res = gsa.run_study(study, ev, tmp_path, client=client)
    bad = np.flatnonzero(res.X[:, 1] <= 0)
    failed = np.flatnonzero(res.failed)
    assert bad.size > 0 and set(bad) <= set(failed)
    for i in sorted(set(failed) - set(bad)):  # outside Stokes flow: the low viscosities only
        assert 0 < res.X[i, 1] < 1.0 and "Reynolds number" in res.reasons[i], (res.X[i], res.reasons[i])
    assert all("eta1" in res.reasons[i] and "plant" in res.reasons[i] for i in bad)
    bad = failed
    assert res.complete and res.indices is None and np.all(np.isnan(res.y[bad]))
    recs = [json.loads(line) for line in (tmp_path / checkpoint.CHECKPOINT).read_text().splitlines()[1:]]
    failed = {r["i"]: r for r in recs if "error" in r}
    assert sorted(failed) == bad.tolist()
    assert all(failed[i]["x"] == res.X[i].tolist() for i in bad)
    doc = json.loads((tmp_path / "indices.json").read_text())
    assert doc["indices"] is None and f"{bad.size} of 16 runs failed" in doc["refused"]
    assert str(bad[0]) in doc["refused"]
    assert doc["failures"]["count"] == bad.size
    ex = doc["failures"]["examples"][0]
    assert ex["index"] == bad[0] and ex["params"]["plant.eta1"] == res.X[bad[0], 1]
    assert ("eta1" in ex["reason"]) if res.X[bad[0], 1] <= 0 else ("Reynolds number" in ex["reason"])
    assert not (tmp_path / "indices.png").exists()


def test_morris_analyses_the_trajectories_without_failures(client, tmp_path):
    params = evaluators.ishigami_params()
    study = designs.Study("morris", params, 12, "ishigami", seed=3)
    res = gsa.run_study(study, FailsAbove(2.5), tmp_path, client=client)
    traj_failed = res.failed.reshape(12, 4).any(axis=1)
    assert 0 < traj_failed.sum() < 11
    assert res.indices["trajectories_used"] == 12 - traj_failed.sum()
    doc = json.loads((tmp_path / "indices.json").read_text())
    assert doc["failures"]["count"] == res.failed.sum() > 0
    assert "above 2.5" in doc["failures"]["examples"][0]["reason"]


# ---------------------------------------------------------------------------
# checkpoint integrity
# ---------------------------------------------------------------------------
def _ishigami_small(seed: int = 0, n: int = 8) -> designs.Study:
    return designs.Study("sobol", evaluators.ishigami_params(), n, "ishigami", seed=seed)


@pytest.mark.parametrize("change, key", [({"seed": 1}, "seed"), ({"n": 16}, "n")])
def test_mismatched_checkpoint_is_refused(change, key, client, tmp_path):
    gsa.run_study(_ishigami_small(), evaluators.IshigamiEvaluator(), tmp_path, client=client, max_runs=8)
    other = designs.Study(**{**_ishigami_small().__dict__, **change})
    with pytest.raises(designs.GsaError, match=rf"belongs to a different study \({key}: checkpoint"):
        gsa.run_study(other, evaluators.IshigamiEvaluator(), tmp_path, client=client, resume=True)
    with pytest.raises(designs.GsaError, match="different study"):  # another evaluator, too
        gsa.run_study(_ishigami_small(), evaluators.IshigamiEvaluator(a=6.0), tmp_path, client=client,
                      resume=True)


def test_torn_last_line_is_redone_and_corrupt_line_refused(client, tmp_path):
    study = _ishigami_small()
    full = gsa.run_study(study, evaluators.IshigamiEvaluator(), tmp_path / "full", client=client)
    path = tmp_path / "full" / checkpoint.CHECKPOINT
    lines = path.read_bytes().split(b"\n")
    torn = tmp_path / "torn"
    torn.mkdir()
    (torn / checkpoint.CHECKPOINT).write_bytes(b"\n".join(lines[:-2]) + b"\n" + lines[-2][:25])
    res = gsa.run_study(study, evaluators.IshigamiEvaluator(), torn, client=client, resume=True)
    assert res.n_evaluated == 1 and res.indices == full.indices
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / checkpoint.CHECKPOINT).write_bytes(b"\n".join(lines[:3] + [b"{not json"] + lines[4:]))
    with pytest.raises(designs.GsaError, match="line 4 is not valid JSON"):
        gsa.run_study(study, evaluators.IshigamiEvaluator(), bad, client=client, resume=True)


# ---------------------------------------------------------------------------
# input checking
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("text, fragment", [
    ("plant.eta1=5", "entry 'plant.eta1=5': bounds '5' must be LOW:HIGH"),
    ("plant.eta1", "entry 'plant.eta1': expected NAME=LOW:HIGH"),
    ("eta1=1:2", "entry 'eta1=1:2': name 'eta1' must be 'unit.parameter'"),
    ("plant.eta1=a:3", "entry 'plant.eta1=a:3': LOW 'a' is not a number"),
    ("plant.eta1=1:3x", "entry 'plant.eta1=1:3x': HIGH '3x' is not a number"),
    ("plant.eta1=3:1", "entry 'plant.eta1=3:1': LOW = 3.0 must be less than HIGH = 1.0"),
    ("plant.eta1=1:inf", "entry 'plant.eta1=1:inf': HIGH 'inf' must be finite"),
    ("plant.eta1=1:2,plant.eta1=2:3", "entry 'plant.eta1=2:3': 'plant.eta1' is given twice"),
    ("plant.eta1=1:2,,actuator.f=3:4", "empty entry"),
    ("", "names no parameter"),
])
def test_bad_params_syntax_refused(text, fragment):
    with pytest.raises(designs.GsaError) as info:
        designs.parse_params(text)
    assert fragment in str(info.value)


def test_good_params_parsed():
    assert designs.parse_params(["plant.x0=-1e-3:1e-3", "actuator.f=3:7"]) == (
        designs.ParamRange("plant.x0", -1e-3, 1e-3), designs.ParamRange("actuator.f", 3.0, 7.0))


@pytest.mark.parametrize("kwargs, fragment", [
    ({"method": "fast"}, "--method 'fast'"),
    ({"n": 100}, "--n 100: Sobol' sampling needs a power of two (e.g. 64 or 128)"),
    ({"seed": -1}, "--seed -1"),
    ({"method": "morris", "num_levels": 3}, "--levels 3"),
])
def test_bad_study_refused(kwargs, fragment):
    base = {"method": "sobol", "params": evaluators.ishigami_params(), "n": 64}
    with pytest.raises(designs.GsaError) as info:
        designs.Study(**{**base, **kwargs})
    assert fragment in str(info.value)


def _cli(argv: list[str]) -> argparse.Namespace:
    from helixcosim.cli import make_parser
    return make_parser().parse_args(argv)


@pytest.mark.parametrize("params, output, fragment", [
    ("plant.eta1=1:x", "mean_speed", "--params entry 'plant.eta1=1:x': HIGH 'x' is not a number"),
    ("plant.etaa=1:2", "mean_speed", "--params plant.etaa: HelixPlant has no such variable"),
    ("actuator.mode=1:2", "mean_speed", "--params actuator.mode: is an Integer of RpmActuator"),
    ("camera.f=1:2", "mean_speed", "--params camera.f: names unit 'camera'"),
    ("plant.eta1=1:2", "speedy", "--output 'speedy' must be one of mean_speed"),
])
def test_cli_refuses_bad_input(params, output, fragment, tmp_path, fmu_dir, capsys):
    args = _cli(["gsa", "fig2", "--params", params, "--output", output, "--n", "4", "--stop", "1",
                 "--out", str(tmp_path), "--fmu-dir", str(fmu_dir)])
    assert gsa.main_gsa(args) == 2
    err = capsys.readouterr().err
    assert "helixcosim gsa: error:" in err and fragment in err
    assert not (tmp_path / checkpoint.CHECKPOINT).exists()


def test_cli_runs_a_study_on_an_existing_scheduler(client, tmp_path, fmu_dir, capsys):
    args = _cli(["gsa", "fig2", "--stop", "1", "--params", SCENARIO_PARAMS, "--n", "2",
                 "--output", "speed.medium1.speed_x", "--scheduler", client.scheduler.address,
                 "--out", str(tmp_path), "--fmu-dir", str(fmu_dir), "--quiet"])
    assert args.func is gsa.main_gsa
    assert gsa.main_gsa(args) == 0
    doc = json.loads((tmp_path / "indices.json").read_text())
    assert doc["n_runs"] == 8 and doc["output"] == "speed.medium1.speed_x" and doc["failures"]["count"] == 0
    assert len(doc["indices"]["S1"]) == 2 and (tmp_path / "indices.png").is_file()
    with np.load(tmp_path / "samples.npz") as z:
        assert z["X"].shape == (8, 2) and not z["failed"].any()


# ---------------------------------------------------------------------------
# output quantities on synthetic runs
# ---------------------------------------------------------------------------
def _synthetic(n: int = 201) -> dict[str, np.ndarray]:
    t = np.linspace(0.0, 2.0, n)
    x = 4e-3 * t
    return {"time": t, "plant.x": x, "plant.y": 0.1 * x + 2e-3, "plant.z": -0.05 * x,
            "plant.tail_fraction": np.zeros(n), "plant.head_medium": np.ones(n)}


def test_quantities_on_a_synthetic_run():
    cols = _synthetic()
    assert evaluators.quantity(cols, "mean_speed") == pytest.approx(4e-3, rel=1e-12)  # [m/s]
    assert evaluators.quantity(cols, "lateral_drift") == pytest.approx(math.hypot(0.1, 0.05), rel=1e-12)
    assert evaluators.quantity(cols, "speed.medium1.speed_x") == pytest.approx(4e-3, rel=1e-12)
    with pytest.raises(designs.RunFailure, match="summary key 'speed.medium2' is None"):
        evaluators.quantity(cols, "speed.medium2.speed_x")
    with pytest.raises(designs.RunFailure, match="column 'plant.wx' is missing"):
        evaluators.quantity(cols, "rmse")
    still = {**cols, "plant.x": np.zeros_like(cols["time"])}
    with pytest.raises(designs.RunFailure, match="did not travel along x"):
        evaluators.quantity(still, "lateral_drift")
    with pytest.raises(designs.GsaError, match="--output 'speeed.medium1'"):
        evaluators.check_quantity("speeed.medium1")
