"""`helixcosim.paper.reproduce`: one quick reproduction (module fixture), checked file by file.

The quick run shortens every scenario and shrinks the Fig. 4 grid to 2 x 2 x 2, so the numbers
are not the reproduction; what is checked is the machinery: every paper quantity in both reports,
finite-or-None numbers, the figures, atomic writes, and the grid really run in 2 processes.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from helixcosim.studies import study
from helixcosim.cli import make_parser
from helixcosim.paper.paperdata import PAPER
from helixcosim.paper.reproduce import SCENARIOS, reproduce
from helixcosim.cosim.scenario import load_scenario

FIGURES = ("fig2", "fig3", "fig4", "fig7", "fig8")


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One quick reproduction; records every run_sweep call (scenario name, jobs, number of runs)."""
    out = tmp_path_factory.mktemp("reproduce")
    calls = []
    real = study.run_sweep

    def spy(scenario, jobs=1, progress=None, **kwargs):
        calls.append((scenario.name, jobs, len(scenario.runs())))
        return real(scenario, jobs=jobs, progress=progress, **kwargs)

    stages = []

    def progress(label):
        stages.append(label)
        return lambda k, n: None

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(study, "run_sweep", spy)
        doc = reproduce(out, jobs=2, quick=True, progress=progress)
    return {"out": out, "doc": doc, "calls": calls, "stages": stages}


def _numbers(obj, path="$"):
    """Every float/int in a JSON-like tree, with its path (bools excluded)."""
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return
    if isinstance(obj, (int, float)):
        yield path, obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, f"{path}[{i}]")


def test_paper_table_is_one_consistent_table():
    keys = [p.key for p in PAPER]
    assert len(keys) == len(set(keys))
    assert {p.figure for p in PAPER} == {"Fig. 2", "Fig. 3", "Fig. 4", "Fig. 7", "Fig. 8"}
    for p in PAPER:
        assert p.key.split(".")[0] in FIGURES
        assert p.source and p.quantity
        if isinstance(p.paper, bool):
            assert p.show == "trend" and p.unit == ""
        else:
            assert math.isfinite(p.paper) and p.paper > 0 and p.unit in ("m/s", "m", "Hz", "rad/s", "1")
    # a few of the paper's numbers, in SI
    by = {p.key: p.paper for p in PAPER}
    assert by["fig2.speed_eta1"] == pytest.approx(5.02e-3)
    assert by["fig3.spectra_10hz"] == pytest.approx(0.32)
    assert by["fig8.box_dz"] == pytest.approx(11e-3)


def test_reports_exist_and_hold_every_quantity(quick):
    out = quick["out"]
    md = (out / "report.md").read_text()
    doc = json.loads((out / "report.json").read_text())
    assert doc["quick"] is True and "QUICK RUN" in md
    rows = {q["key"]: q for q in doc["quantities"]}
    assert list(rows) == [p.key for p in PAPER]
    for p in PAPER:
        q = rows[p.key]
        for field in ("paper", "ours", "ratio", "explanation"):
            assert field in q, (p.key, field)
        assert q["paper"] == p.paper
        assert isinstance(q["explanation"], str) and q["explanation"].strip()
        if isinstance(p.paper, bool):
            assert q["ratio"] is None and q["ours"] in (None, True, False)
        elif q["ours"] is not None:
            assert q["ratio"] == pytest.approx(q["ours"] / p.paper)
        else:
            assert q["ratio"] is None
        # the table row and the explanation in the Markdown report
        assert f"`{p.key}` | {p.quantity} |" in md
        assert q["explanation"] in md
    # the quick run still measures something in every figure
    for fig in FIGURES:
        assert any(q["ours"] is not None for k, q in rows.items() if k.startswith(fig + ".")), fig
    assert quick["doc"]["quantities"] == doc["quantities"]


def test_numbers_are_finite_or_none(quick):
    doc = json.loads((quick["out"] / "report.json").read_text(),
                     parse_constant=lambda c: pytest.fail(f"non-finite {c} in report.json"))
    json.dumps(doc, allow_nan=False)
    json.dumps(quick["doc"], allow_nan=False)
    for path, v in _numbers(doc):
        assert math.isfinite(v), path


def test_figures_exist(quick):
    for name in FIGURES:
        png = quick["out"] / f"{name}.png"
        assert png.is_file(), png
        data = png.read_bytes()
        assert len(data) > 10_000 and data[:8] == b"\x89PNG\r\n\x1a\n"
    assert quick["doc"]["figures"] == {n: f"{n}.png" for n in FIGURES}


def test_no_partial_files_and_runs_written(quick):
    out = quick["out"]
    leftovers = [p for p in out.rglob("*") if p.name.endswith((".partial", ".tmp"))]
    assert not leftovers
    for name in ("fig2", "fig7", "fig8"):
        assert (out / "runs" / name / "results.npz").is_file()
        assert (out / "runs" / name / "summary.json").is_file()
    assert len(list((out / "runs" / "fig4").glob("*/summary.json"))) == 8
    assert len(list((out / "runs" / "fig3").glob("*/summary.json"))) == 4


def test_grid_ran_in_two_processes(quick):
    fig4 = [c for c in quick["calls"] if c[0] == "fig4"]
    assert fig4 == [("fig4", 2, 8)]
    par = quick["doc"]["fig4_parallel"]
    assert par["jobs"] == 2 and par["n_runs"] == 8
    pids = par["worker_pids"]
    assert len(set(pids)) == 2 and par["parent_pid"] not in pids
    assert len(quick["doc"]["fig4_grid"]) == 8
    assert all(g["complete"] for g in quick["doc"]["fig4_grid"])


def test_runs_complete_and_progress_per_stage(quick):
    doc = quick["doc"]
    assert doc["errors"] == []
    for name in SCENARIOS:
        s = doc["scenarios"][name]
        assert s["runs"] == s["complete"] >= 1
        assert "quick run" in s["changed"]
    assert {"fig2", "fig3 runs", "fig4 runs", "fig7", "fig8"} <= set(quick["stages"])


def test_builtin_scenarios_as_specified():
    f3, f4 = load_scenario("fig3"), load_scenario("fig4")
    f7, f8 = load_scenario("fig7"), load_scenario("fig8")
    assert f3.sweep == {"actuator.f": (3.0, 5.0, 7.0, 10.0)}
    assert f3.components["plant"].parameters["eta2"] == pytest.approx(1.8 * 5.0)
    assert len(f4.runs()) == 60
    assert f4.sweep["actuator.p"] == (0.075, 0.080, 0.085)
    assert [e / 5.0 for e in f4.sweep["plant.eta2"]] == pytest.approx([1.3, 1.5, 1.8, 2.0, 2.4])
    for sc in (f3, f4, f7, f8):
        assert sc.components["actuator"].parameters["mode"] == 2
        assert "ideal radial control" in " ".join(sc.description.split())
    for sc, f, p in ((f7, 2.0, 0.082), (f8, 3.0, 0.075)):
        act, plant = sc.components["actuator"].parameters, sc.components["plant"].parameters
        assert (act["f"], act["p"]) == (f, p)
        assert plant["medium2_model"] == 1 and plant["interface_x"] == pytest.approx(0.048)
        assert "tracker" in sc.components
        assert "open-loop radial travel (mode 1)" in " ".join(sc.description.split()).lower()


def test_cli_has_reproduce():
    args = make_parser().parse_args(["reproduce", "--quick", "--jobs", "3", "--quiet"])
    assert args.quick and args.workers == 3 and args.quiet
    assert Path(args.out) == Path("results") / "reproduce"
    with pytest.raises(SystemExit) as exc:
        make_parser().parse_args(["reproduce", "--help"])
    assert exc.value.code == 0


def test_step_out_frequency_is_measured_by_bisection(quick):
    """The reported step-out frequency is measured (analysis.step_out_frequency), not inverted from
    Adler's law, and a Stokes model's step-out scales as 1/eta between the two media."""
    doc = json.loads((quick["out"] / "report.json").read_text())
    row = {q["key"]: q for q in doc["quantities"]}["fig3.stepout_eta2"]
    assert row["ours"] is not None and "bisection" in row["explanation"]
    assert "Adler" not in row["explanation"]
    f2 = row["ours"]
    f1 = (row["detail"].get("bisection_eta1") or {}).get("f_step_out")
    assert row["detail"]["bisection_eta2"]["criterion"].startswith("mean spin rate / mean field rate < 0.98")
    if f1 is not None:  # quick runs: a 5 % bracket
        assert f1 / f2 == pytest.approx(9.0 / 5.0, rel=0.12)


def test_every_quantity_has_a_verdict(quick):
    """agrees (within the stated tolerance), differs (with its reason) or not comparable (why), or
    not measured; the table says which."""
    from helixcosim.paper.quantities import VERDICTS, verdict_counts
    doc = json.loads((quick["out"] / "report.json").read_text())
    md = (quick["out"] / "report.md").read_text()
    assert "| verdict |" in md
    for q in doc["quantities"]:
        assert q["verdict"] in VERDICTS, q["key"]
        if q["verdict"] in ("differs", "not comparable"):
            assert q["verdict_reason"], q["key"]
        if q["verdict"] == "agrees" and q["ratio"] is not None:
            assert abs(q["ratio"] - 1) <= q["tolerance"]
        if q["verdict"] == "differs" and q["ratio"] is not None:
            assert abs(q["ratio"] - 1) > q["tolerance"]
    counts = verdict_counts(doc["quantities"])
    assert sum(counts.values()) == len(doc["quantities"])
    assert counts["not comparable"] == 3  # the paper's undefined spectral percentages
