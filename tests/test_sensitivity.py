"""Local sensitivity studies: the plant's analytic sensitivities against central
differences of whole co-simulations, through the three FMUs."""
from __future__ import annotations

import json

import numpy as np
import pytest

from helixcosim.cosim.scenario import ScenarioError, parse_scenario
from helixcosim.studies.sensitivity import local_sensitivity
from helixcosim.studies.sensitivity_report import fig5_claim, overall_verdict, write_study


def short(f=2.0, eta2=10.0, stop=0.5, interface_x=0.0005):
    return parse_scenario({
        "name": "sens-short",
        "experiment": {"stop": stop, "step": 0.01},
        "components": {
            "plant": {"fmu": "HelixPlant", "parameters": {"eta1": 5.0, "eta2": eta2,
                                                          "interface_x": interface_x,
                                                          "interface_width": 1e-3}},
            "actuator": {"fmu": "RpmActuator", "parameters": {"mode": 2, "f": f, "p": 0.075}},
        }})


@pytest.fixture(scope="module")
def study(fmu_path):
    for m in ("HelixPlant", "RpmActuator"):
        d = fmu_path(m).parent
    return local_sensitivity(short(), ["f", "p", "eta1", "eta2"], jobs=2, fmu_dir=d)


def test_analytic_matches_central_differences_below_step_out(study):
    assert not study.step_out["step_out"]
    assert not study.failures
    judged = [r for r in study.comparison if r["verdict"] != "pass"]
    assert judged == []
    for r in study.comparison:
        if r["scale"] > 1e-12:
            assert r["max_rel_diff"] <= 1e-5
    # the robot straddles the plane (the head leads, its front 0.84 mm ahead of the CoM, the plane at
    # 0.5 mm), so eta2 matters
    j = study.params.index("eta2")
    assert np.abs(study.analytic[:, 0, j]).max() > 1e-6


def test_outputs_are_written_and_json_clean(study, tmp_path):
    paths = write_study(study, tmp_path)
    doc = json.loads(paths["json"].read_text())
    assert doc["verdict"] == "pass"
    assert {(r["state"], r["param"]) for r in doc["comparison"]} == {
        (s, q) for s in ("x", "y", "z", "alpha", "beta", "gamma") for q in ("f", "p", "eta1", "eta2")}
    assert set(doc["ranking"]) == {"x", "y", "z", "alpha", "beta", "gamma"}
    data = np.load(paths["npz"])
    assert np.abs(data["normalised"]).max() == pytest.approx(1.0)
    assert paths["figure"].stat().st_size > 10_000
    assert "Verdict: pass" in paths["report"].read_text()
    assert not list(tmp_path.glob(".*partial"))


def test_fig5_claim_is_evaluated(study):
    claim = fig5_claim(study)
    assert claim["checked"] and set(claim["per_state"]) == {"x", "y", "z", "alpha", "beta", "gamma"}
    # recomputed from the analytic arrays: max_t |S_f| f against max_t |S_p| p, state by state
    jf, jp = study.params.index("f"), study.params.index("p")
    for i, s in enumerate(("x", "y", "z", "alpha", "beta", "gamma")):
        f_scaled = np.abs(study.analytic[:, i, jf]).max() * 2.0
        p_scaled = np.abs(study.analytic[:, i, jp]).max() * 0.075
        assert claim["per_state"][s]["f"] == pytest.approx(f_scaled, rel=1e-12)
        assert claim["per_state"][s]["f_dominates"] == bool(f_scaled > p_scaled)
        assert claim["agrees"][s] == (bool(f_scaled > p_scaled) == (s not in ("beta", "gamma")))


def test_past_step_out_is_still_judged(fmu_path):
    """At 9 Hz the robot steps out; its sensitivities grow, but the differences still resolve
    them, so the check is made (measured: 3e-7 for f, 6e-7 for p over 1 s)."""
    d = fmu_path("HelixPlant").parent
    fmu_path("RpmActuator")
    st = local_sensitivity(short(f=9.0, stop=1.0, interface_x=10.0), ["f", "p"], jobs=1, fmu_dir=d)
    assert st.step_out["step_out"]
    assert {r["verdict"] for r in st.comparison} == {"pass"}
    for r in st.comparison:
        assert r["max_rel_diff"] <= 1e-5 and r["fd_truncation"] < 1e-6


def _differences(fun, lam, t, eps):
    d = eps * lam
    return (fun(lam + d, t) - fun(lam - d, t)) / (2 * d)


@pytest.mark.parametrize("case", ["pass", "fail", "not applicable"])
def test_verdicts_are_made_only_where_the_differences_resolve_S(case):
    """x(λ, t) = sin(λ t) on 0..T: S = t cos(λ t) exactly; the differences' error is ε²λ²t³/6.
    Small T: resolved; a wrong S fails.  Large T: the step's error exceeds the tolerance."""
    from helixcosim.studies.sensitivity import compare

    T = {"pass": 1.0, "fail": 1.0, "not applicable": 3e3}[case]
    t = np.linspace(0.0, T, 2001)
    fun = lambda lam, t: np.sin(lam * t)  # noqa: E731
    exact = t * np.cos(t)
    an = exact * (1 + 1e-3) if case == "fail" else exact
    fine, coarse = _differences(fun, 1.0, t, 1e-5), _differences(fun, 1.0, t, 1e-4)
    row = compare(t, an, fine, coarse, 10.0, 1e-5)
    assert row["verdict"] == case
    true_error = np.max(np.abs(fine - exact)) / np.max(np.abs(fine))
    # the bound covers the fine differences' true error whether rounding (small T: 1e-11) or
    # truncation (large T) dominates
    assert true_error <= row["fd_error"]
    if case != "not applicable":
        assert row["fd_error"] < 1e-8
    else:
        # truncation dominates: the two-step estimate is the fine differences' true error to 2 %
        assert row["fd_truncation"] == pytest.approx(true_error, rel=0.02)
        assert "cannot judge" in row["reason"] and f"{row['fd_error']:.1e}" in row["reason"]


@pytest.mark.parametrize("params,message", [
    (["viscosity"], "'viscosity' is not one of"),
    ([], "at least one parameter"),
])
def test_bad_parameters_refused(params, message):
    with pytest.raises(ScenarioError, match=message):
        local_sensitivity(short(), params)


def test_parameter_of_a_missing_unit_refused():
    sc = parse_scenario({"experiment": {"stop": 0.1}, "components": {"plant": {"fmu": "HelixPlant"}}})
    with pytest.raises(ScenarioError, match="belongs to the unit 'actuator'"):
        local_sensitivity(sc, ["f"])


def test_cli_writes_the_study(tmp_path, fmu_path):
    from helixcosim.cli import main
    d = fmu_path("HelixPlant").parent
    fmu_path("RpmActuator")
    toml = tmp_path / "s.toml"
    toml.write_text('extends = "fig5"\nname = "s"\n[experiment]\nstop = 0.3\n')
    rc = main(["sensitivity", str(toml), "--params", "f,eta1", "--out", str(tmp_path / "out"),
               "--quiet", "--jobs", "1", "--fmu-dir", str(d)])
    assert rc == 0
    doc = json.loads((tmp_path / "out" / "sensitivity.json").read_text())
    assert doc["params"] == ["f", "eta1"] and doc["verdict"] == "pass"
    assert main(["sensitivity", str(toml), "--params", "nope", "--quiet"]) == 2


def test_rows_resting_on_a_run_that_left_its_model_are_flagged(fmu_path, monkeypatch):
    """A finite-difference run marked invalid (units/OUTCOMES.md) is not scored as if it were
    valid: the rows of its parameter say "not comparable" with the run, the others are judged."""
    import helixcosim.studies.sensitivity as sens
    real = sens.run_many

    def marking(runs, **kw):
        results = real(runs, **kw)
        for r in results:
            if r.point.get("param") == "p" and r.point.get("sign") == 1:
                r.invalid = {"unit": "plant", "time": 0.2, "code": 2, "reason": "Re = 2 > 0.1 at t = 0.2 s"}
        return results
    monkeypatch.setattr(sens, "run_many", marking)
    d = fmu_path("HelixPlant").parent
    fmu_path("RpmActuator")
    st = local_sensitivity(short(stop=0.2), ["f", "p"], jobs=1, fmu_dir=d)
    by = {(r["state"], r["param"]): r for r in st.comparison}
    assert all(by[(s, "p")]["verdict"] == "not comparable" and by[(s, "p")]["scorable"] is False
               for s in ("x", "y", "z"))
    assert "the run is invalid from t = 0.2 s (plant: Re = 2 > 0.1" in by[("x", "p")]["reason"]
    assert all(by[(s, "f")]["verdict"] == "pass" for s in ("x", "y", "z"))
    assert overall_verdict(st).startswith("not comparable: 6 of 12 rows")
