"""Resource use: many instantiate/run/free cycles of each FMU in one process with flat
memory and no temporary folder left behind, and a 1-hour simulated run without drift in time or
growth in memory.

The measurements are those of ``benchmarks/bench_resources.py`` (one definition), here with
bounds that a real leak breaks:

- before the fixes of issue 8 every fmi2Instantiate kept a new copy of the slave class alive
  (pythonfmu 0.7 re-executes the slave script and leaks its MRO list: 16, 32 and 70 KiB per
  instance for Tracker, RpmActuator and HelixPlant, i.e. 16-70 MiB per 1000 cycles; see
  ``helixcosim.units.glue.pythonfmu_fixes.OnceSlaveMeta``).  The copies and the references to the slave module's
  globals are counted exactly; RSS growth over 1000 cycles must stay below :data:`RSS_BOUND_MIB`
  (what pythonfmu still leaks per instance, about 1-5 KiB of repr strings and a ``sys.path``
  entry, is about 1-5 MiB per 1000);
- every FmuUnit removes its extracted folder, unloads its library once and takes its
  ``resources`` folder off ``sys.path`` again.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

import psutil  # noqa: F401,E402 - a declared test dependency: missing, the tests fail

MODELS = ("HelixPlant", "RpmActuator", "Tracker")
CYCLES = 1000           # measured cycles per FMU and mode
WARMUP = 200            # instance cycles before the first RSS reading (allocator and caches settle)
UNIT_WARMUP = 50        # the same for the (slower) FmuUnit cycles
RSS_BOUND_MIB = 8.0     # RSS growth allowed over CYCLES cycles (the old leak: 16-70 MiB)
LONG_RUN_RSS_BOUND_MIB = 2.0  # first vs last quarter of the 1-hour run (72000 macro steps)


def _load_bench():
    path = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_resources.py"
    spec = importlib.util.spec_from_file_location("bench_resources", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("bench_resources", module)
    spec.loader.exec_module(module)
    return module


bench = _load_bench()


@pytest.fixture(scope="module")
def fmus(fmu_path):
    """The folder holding the three built FMUs."""
    for m in MODELS:
        path = fmu_path(m)
    return path.parent


def _describe(r) -> str:
    return (f"{r.model} {r.mode}: RSS {r.rss_warm_mib:.1f} -> {r.rss_end_mib:.1f} MiB "
            f"(+{r.growth_mib:.2f} MiB, {r.growth_kib_per_cycle:.2f} KiB/cycle) over {r.cycles} "
            f"cycles in {r.wall_s:.1f} s; slave class copies {r.class_copies_growth:+d}, module "
            f"globals refs {r.globals_refcount_growth:+d}, sys.path {r.sys_path_growth:+d}, "
            f"temporary entries left {r.leaked_tmp}")


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_instance_cycles_keep_memory_flat(fmus, model):
    """fmi2Instantiate -> initialise -> 5 doSteps -> terminate -> fmi2FreeInstance, CYCLES times on
    one loaded copy of the FMU."""
    r = bench.measure_cycles(fmus / f"{model}.fmu", model, "instance", CYCLES, warmup=WARMUP)
    print(_describe(r))
    assert r.outputs_identical, "a cycle gave other outputs than the first"
    assert r.class_copies_growth == 0, _describe(r)
    assert r.globals_refcount_growth == 0, _describe(r)
    assert r.leaked_tmp == [], _describe(r)
    assert r.growth_mib < RSS_BOUND_MIB, _describe(r)


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_unit_cycles_leave_nothing_behind(fmus, model):
    """The orchestrator's whole unit life CYCLES times: FmuUnit (extract into a new temporary
    folder, load the library, instantiate, initialise, 5 steps) and free (instance, library,
    folder)."""
    r = bench.measure_cycles(fmus / f"{model}.fmu", model, "unzip", CYCLES, warmup=UNIT_WARMUP)
    print(_describe(r))
    assert r.outputs_identical, "a cycle gave other outputs than the first"
    assert r.leaked_tmp == [], _describe(r)
    assert r.sys_path_growth == 0, _describe(r)
    assert r.mapped_files_growth <= 0, _describe(r)  # every library unloaded again
    assert r.class_copies_growth == 0, _describe(r)
    assert r.globals_refcount_growth == 0, _describe(r)
    assert r.growth_mib < RSS_BOUND_MIB, _describe(r)


def test_run_scenario_leaves_no_temporary_folder_or_path(fmus):
    """A whole co-simulation (three units) and a failing one leave no folder and no sys.path entry."""
    from dataclasses import replace

    from helixcosim.cosim.master import run_scenario
    from helixcosim.cosim.scenario import Component, load_scenario

    sc = load_scenario("fig2")
    sc = replace(sc, experiment=replace(sc.experiment, stop=0.1))
    a = sc.components["actuator"]
    bad = replace(sc, components={**sc.components, "actuator": Component(
        a.name, a.fmu, a.every, {**a.parameters, "ws_xmax": 1e-4})})  # fails in its second step
    with bench.private_tmpdir() as tmp:
        path0 = list(sys.path)
        ok = run_scenario(sc, fmu_dir=fmus)
        failed = run_scenario(bad, fmu_dir=fmus)
        assert ok.complete, ok.error
        assert not failed.complete and "workspace" in failed.error
        assert list(tmp.iterdir()) == []
        assert sys.path == path0


@pytest.mark.slow
def test_one_hour_run_without_drift_or_growth(fmus):
    """3600 s of fig2 (h = 0.05 s, 72000 macro steps) through the three FMUs: the last recorded
    time is exactly the stop time, every recorded time is start + k h, the tracker's frame
    clock keeps step with the master's, and RSS is the same in the last quarter as in the first."""
    r, cols = bench.long_run(hours=1.0, scenario="fig2", step=0.05, samples=12, fmu_dir=fmus)
    summary = (f"{r.n_steps} steps in {r.wall_s:.1f} s; RSS by simulated time "
               f"{[(t, round(m, 1)) for t, m in r.samples]}; growth {r.growth_mib:+.2f} MiB")
    print(summary)
    assert r.complete, r.error
    assert r.n_steps == 72000
    assert r.last_time_s == 3600.0, r.last_time_s
    assert r.times_exact
    assert r.n_rows == 61  # one row per simulated minute, and the last step
    # frames are taken at k / 60 s inside the tracker: frame counter - 60 t is constant
    assert r.frame_lag == [0.0, 0.0], r.frame_lag
    assert cols["tracker.cam1_frame"][-1] > 0.99 * 60 * 3600
    assert r.growth_mib < LONG_RUN_RSS_BOUND_MIB, summary
