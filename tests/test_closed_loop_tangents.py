"""Sensitivities through the closed loop: the tangents carried along every connection
(tracker -> controller -> actuator -> plant -> tracker, units/TANGENTS.md) against central
differences of whole closed-loop FMU co-simulations (tracker noise on, the same seed in every
run, pixel rounding off), with the LQR and with the PID."""
from __future__ import annotations

import dataclasses

import pytest

from helixcosim.cosim.scenario import load_scenario
from helixcosim.studies.sensitivity import local_sensitivity
from helixcosim.studies.sensitivity_report import write_study


def short_line(controller: str, stop: float = 1.0):
    """``line`` for ``stop`` s with the oil/gel interface 2 mm ahead of the CoM: the robot
    straddles it, so the gel's parameters act from the start."""
    sc = load_scenario("line")
    comps = dict(sc.components)
    plant = comps["plant"]
    comps["plant"] = dataclasses.replace(plant, parameters={**plant.parameters, "interface_x": 0.027})
    ctrl = comps["controller"]
    comps["controller"] = dataclasses.replace(ctrl, fmu=f"python:helixcosim.control.controllers:{controller}")
    return dataclasses.replace(sc, components=comps,
                               experiment=dataclasses.replace(sc.experiment, stop=stop))


@pytest.mark.parametrize("controller,gain", [("LqrUnit", "design_eta1"), ("PidUnit", "kp")])
def test_closed_loop_tangents_match_differences_of_whole_runs(fmu_dir, tmp_path, controller, gain):
    params = ["plant.eta_gel", "plant.E_gel", "actuator.moment", f"controller.{gain}"]
    # relative steps 1e-4 and 1e-3: the differences' rounding noise grows as 1/ε, and at 1e-5 it
    # reaches 1.1e-6 for eta_gel (measured; 4.6e-8 at 1e-4), more than the tolerance checked
    st = local_sensitivity(short_line(controller), params, workers=2, fmu_dir=fmu_dir, tol=1e-6,
                           eps=(1e-3, 1e-4))
    assert st.tangent_breaks == []           # the chain is closed: every unit carries tangents
    bad = [(r["state"], r["param"], r["max_rel_diff"], r["verdict"]) for r in st.comparison
           if r["verdict"] != "pass"]
    assert not bad, bad
    worst = max(r["max_rel_diff"] for r in st.comparison)
    assert worst < 1e-6
    # the loop matters: each parameter moves the robot
    for j, q in enumerate(params):
        assert abs(st.analytic[:, :, j]).max() > 0, q
    # the path metrics: d(RMS)/dλ and d(max)/dλ from the tangents against central
    # differences of the metric over the same perturbed runs, beside the open-loop twin's
    assert [r["param"] for r in st.path] == params
    for r in st.path:
        c = r["closed"]
        assert c["rel_diff_rms"] < 1e-5, (r["param"], c)
        assert abs(c["d_max"] - c["d_max_fd"]) <= 1e-5 * abs(c["d_max_fd"]), (r["param"], c)
        assert r["open"]["rms_error_m"] > r["closed"]["rms_error_m"]
    paths = write_study(st, tmp_path)
    report = paths["report"].read_text()
    assert "Verdict: pass" in report and "Each parameter is a tangent direction" in report
    assert "## Path metrics" in report and "reduction" in report
