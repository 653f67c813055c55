"""The robustness table: d(RMS cross-track error)/dλ from the closed loop's tangents,
checked against central differences of the RMS of whole closed-loop runs, open loop beside it."""
from __future__ import annotations

import dataclasses

import pytest

from helixcosim.control.closedloop import closed_and_open_scenarios, reference_of
from helixcosim.cosim.master import run_scenario
from helixcosim.control.pathmetrics import path_metrics
from helixcosim.control.pathtangents import max_error_tangent, rms_error_tangent
from helixcosim.studies.robustness import robustness, robustness_markdown
from helixcosim.studies.sensitivity import with_parameter, without_pixel_rounding


@pytest.mark.parametrize("q,value,step", [("actuator.moment", 18.89, 1e-3), ("controller.bias_yaw", 0.0523598775598, 1e-6),
                                          ("controller.y_ref", 0.0, 1e-7)])
def test_rms_error_tangent_matches_differences_of_the_rms(fmu_dir, q, value, step):
    scs, data = closed_and_open_scenarios("line", None, 1.0)
    sc = without_pixel_rounding(scs["closed"])
    ref = reference_of(data)
    res = run_scenario(dataclasses.replace(sc, tangents=(q,)), fmu_dir=fmu_dir)
    rms, drms = rms_error_tangent(res.columns, ref, 0, q)
    mx, dmx = max_error_tangent(res.columns, ref, 0, q)
    assert rms == pytest.approx(path_metrics(res.columns, ref)["rms_error"], rel=1e-12)
    assert mx == pytest.approx(path_metrics(res.columns, ref)["max_error"], rel=1e-12)
    unit, var = q.split(".", 1)
    r, m = [], []
    for sign in (1, -1):
        run = run_scenario(with_parameter(sc, unit, var, value + sign * step), fmu_dir=fmu_dir)
        ref_s = dict(ref, y0=value + sign * step) if q == "controller.y_ref" else ref
        r.append(path_metrics(run.columns, ref_s)["rms_error"])
        m.append(path_metrics(run.columns, ref_s)["max_error"])
    fd = (r[0] - r[1]) / (2 * step)
    assert drms == pytest.approx(fd, rel=1e-5), (drms, fd)
    assert drms != 0.0
    # the maximum: the same sample stays the largest under the small perturbation
    assert dmx == pytest.approx((m[0] - m[1]) / (2 * step), rel=1e-5)


def test_robustness_table_for_a_short_line(fmu_dir):
    doc = robustness("line", ("actuator.moment", "controller.bias_yaw"), stop=2.0, fmu_dir=fmu_dir)
    assert [r["param"] for r in doc["table"]] == ["actuator.moment", "controller.bias_yaw"]
    for loop in ("closed", "open"):
        assert doc["loops"][loop]["tangent_breaks"] == []
    for r in doc["table"]:
        assert r["closed_d_rms"] != 0 and r["open_d_rms"] != 0 and r["reduction"] > 0
    assert "| actuator.moment |" in robustness_markdown(doc)
