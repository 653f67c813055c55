"""Building happens before a run: run_scenario never builds an FMU, ensure_built does (announced
through the caller's callback)."""
from __future__ import annotations

import pytest

from helixcosim.cosim.fmufiles import built_fmu, ensure_built
from helixcosim.cosim.master import run_scenario
from helixcosim.cosim.scenario import ScenarioError, parse_scenario, raw_scenario


def _short():
    d = raw_scenario("fig2")
    d["experiment"]["stop"] = 0.05
    return parse_scenario(d)


def test_a_run_refuses_an_fmu_that_is_not_built_and_builds_nothing(tmp_path):
    with pytest.raises(ScenarioError, match=r"components\.\w+\.fmu: '\w+': \w+\.fmu in .* is not built yet; "
                                            r"build it before the run .*ensure_built"):
        run_scenario(_short(), fmu_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_ensure_built_builds_the_scenarios_fmus_once_and_announces_it(tmp_path):
    said: list[str] = []
    sc = _short()
    assert ensure_built(sc, tmp_path, inprocess=True, announce=said.append) == {}
    assert said == [] and list(tmp_path.iterdir()) == []
    paths = ensure_built(sc, tmp_path, announce=said.append)
    assert sorted(paths) == ["HelixPlant", "RpmActuator", "Tracker"]
    assert len(said) == 1 and "building HelixPlant.fmu, RpmActuator.fmu, Tracker.fmu into" in said[0]
    assert all(built_fmu(m, tmp_path) == p for m, p in paths.items())
    assert ensure_built([sc, sc], tmp_path, announce=said.append) == paths and len(said) == 1  # up to date
    res = run_scenario(sc, fmu_dir=tmp_path)
    assert res.complete, res.error


def test_built_fmu_refuses_a_python_unit_and_a_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="is a Python unit, not an FMU file"):
        built_fmu("python:m:C", tmp_path)
    with pytest.raises(ScenarioError, match="is neither a built-in model"):
        built_fmu(str(tmp_path / "none.fmu"), tmp_path)
