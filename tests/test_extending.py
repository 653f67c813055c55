"""The "How to extend" examples of ARCHITECTURE.md, run as they are written there.

The examples live in tests/data/extending/; ARCHITECTURE.md shows each file verbatim in a fenced
block preceded by ``<!-- file: tests/data/extending/NAME -->``, and the first test checks that every
such block equals its file (and that every file is shown), so the document cannot drift from the
code that runs.  Each ``*.sh`` example is a list of ``helixcosim`` command lines: they run in this
process (through :func:`helixcosim.cli.main`) in a copy of the folder, with the folder on the import
path as their ``PYTHONPATH=.`` says, and their results are checked against known answers.  Every
run simulates at most 1 s.
"""
from __future__ import annotations

import json
import math
import re
import shlex
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from helixcosim import cli
from helixcosim.cosim.master import run_scenario
from helixcosim.cosim.scenario import load_scenario, parse_scenario, raw_scenario

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "tests" / "data" / "extending"
DOC = ROOT / "ARCHITECTURE.md"
BLOCK = re.compile(r"<!-- file: (?P<path>[^ ]+) -->\n```[a-z]*\n(?P<body>.*?)```\n", re.S)


def doc_blocks() -> dict[str, str]:
    return {m["path"]: m["body"] for m in BLOCK.finditer(DOC.read_text(encoding="utf-8"))}


def test_architecture_shows_every_example_file_verbatim():
    blocks = doc_blocks()
    files = {f"tests/data/extending/{p.name}" for p in EXAMPLES.iterdir() if p.is_file()}
    assert files, "no example files"
    assert files == set(blocks), (f"not shown in ARCHITECTURE.md: {sorted(files - set(blocks))}; "
                                  f"shown but missing: {sorted(set(blocks) - files)}")
    for path, body in blocks.items():
        assert body == (ROOT / path).read_text(encoding="utf-8"), f"ARCHITECTURE.md's {path} differs from the file"


def test_docs_cite_no_issue_numbers():
    for doc in [ROOT / "README.md", DOC, *sorted((ROOT / "src/helixcosim/units").glob("*.md"))]:
        hits = re.findall(r"[Ii]ssues? \d+", doc.read_text(encoding="utf-8"))
        assert not hits, f"{doc.name} cites {hits}"


def test_readme_keeps_the_test_command_and_its_order():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert ('python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[test,cross]" && python -m pytest'
            in text)  # .ci/run runs this line
    heads = [h for h in re.findall(r"^## (.+)$", text, re.M)]
    assert heads == ["Quick start", "Concepts", "How-to", "Reference"], heads


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A copy of the examples' folder as the working folder, on the import path (PYTHONPATH=.)."""
    work = tmp_path / "extending"
    shutil.copytree(EXAMPLES, work)
    monkeypatch.chdir(work)
    monkeypatch.syspath_prepend(str(work))
    for mod in ("spin_unit", "my_controller"):
        monkeypatch.delitem(sys.modules, mod, raising=False)
    return work


def run_commands(name: str) -> list[list[str]]:
    """Run the example's command lines (comments skipped); return their argument lists."""
    done = []
    for line in (EXAMPLES / name).read_text(encoding="utf-8").splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        argv = shlex.split(line)
        if argv[0] == "PYTHONPATH=.":  # the workdir fixture has put the folder on sys.path
            argv = argv[1:]
        assert argv[0] == "helixcosim", line
        assert cli.main(argv[1:]) == 0, line
        done.append(argv)
    assert done, f"{name} has no command"
    return done


def columns(folder: Path) -> dict[str, np.ndarray]:
    with np.load(folder / "results.npz") as z:
        return {k: z[k] for k in z.files}


def test_add_a_python_unit(workdir):
    run_commands("unit.sh")
    c = columns(workdir / "results" / "spin-ramp")
    t, f_cmd = c["time"], c["ramp.f_cmd"]
    f0, f1, ramp = 2.0, 4.0, 0.5  # spin_ramp.toml
    expected = np.where(t == 0.0, f0, f0 + (f1 - f0) * np.minimum(1.0, t / ramp))
    np.testing.assert_allclose(f_cmd, expected, rtol=1e-14, atol=0)
    # the actuator follows the unit's command, not its own parameter f (fig2's 5 Hz): 2 pi f1 at the end
    rate = np.abs(c["actuator.magnet_rate"])
    assert rate[-1] == pytest.approx(2 * math.pi * f1, rel=1e-3)
    summary = json.loads((workdir / "results" / "spin-ramp" / "summary.json").read_text())
    assert summary["complete"] and summary["scenario"] == "spin-ramp"


def test_add_a_scenario(workdir):
    run_commands("scenario.sh")
    got = columns(workdir / "results" / "thick-oil")
    # the independent path: fig2 as written, the same overrides merged by hand
    data = raw_scenario("fig2")
    data["experiment"]["stop"] = 1.0
    data["components"]["plant"].setdefault("parameters", {}).update(eta1=10.0, eta2=20.0)
    ref = run_scenario(parse_scenario(data), inprocess=True)
    assert ref.complete, ref.error
    assert set(got) == set(ref.columns)
    for k, v in ref.columns.items():
        np.testing.assert_array_equal(got[k], v, err_msg=k)
    assert got["time"][-1] == 1.0
    # and the viscosity matters: fig2 itself (5 / 10 Pa s) gives another trajectory
    base = raw_scenario("fig2")
    base["experiment"]["stop"] = 1.0
    other = run_scenario(parse_scenario(base), inprocess=True)
    assert not np.array_equal(other.columns["plant.x"], got["plant.x"])


def test_add_a_controller(workdir):
    import control as ct

    from my_controller import ProportionalUnit, proportional
    sys_ = proportional(1 / 60)
    np.testing.assert_array_equal(ct.ss(sys_).D, [[-2.0, 0.0], [0.0, 2.0]])
    assert ProportionalUnit("c").name == "c"
    run_commands("controller.sh")
    # the unit class in p_line.toml: the commands are the feed-forward plus D times the errors
    c = columns(workdir / "results" / "p-line")
    on = c["controller.active"] == 1.0
    assert on.sum() >= 10
    np.testing.assert_allclose(c["controller.u_yaw"][on],
                               c["controller.plan_heading"][on] - 2.0 * c["controller.err_y"][on],
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(c["controller.u_pitch"][on], 2.0 * c["controller.err_z"][on], rtol=0, atol=1e-15)
    assert np.any(c["controller.err_y"][on] != 0.0)  # the tracker's noise gives the controller work
    # the same system through --controller module:attr: closed loop beside its open-loop twin
    metrics = json.loads((workdir / "results" / "cl-p" / "metrics.json").read_text())
    assert metrics["controller"] == "my_controller:proportional"
    assert metrics["stop"] == 0.5 and metrics["summary"]["comparable"] is True
    assert 0.0 < metrics["summary"]["closed"]["rms_error_mm"] < 1.0  # 0.5 s from a start on the line
    assert (workdir / "results" / "cl-p" / "path.png").is_file()


def test_add_a_study(workdir):
    run_commands("study.sh")
    sweep = workdir / "results" / "thick-oil-sweep"
    runs = json.loads((sweep / "runs.json").read_text())
    assert len(runs["runs"] if isinstance(runs, dict) else runs) == 2
    for f in (2.0, 4.0):  # each point equals a single run of thick_oil.toml with that f, bit for bit
        data = raw_scenario(str(workdir / "thick_oil.toml"))
        data["components"]["actuator"].setdefault("parameters", {})["f"] = f
        ref = run_scenario(parse_scenario(data), inprocess=True)
        got = columns(sweep / f"actuator.f={f:g}")
        for k, v in ref.columns.items():
            np.testing.assert_array_equal(got[k], v, err_msg=f"f = {f}: {k}")
    # gsa: Morris' mu* recomputed from the design and outputs it saved (mean |elementary effect|,
    # each step normalised by its parameter's range)
    gsa = workdir / "results" / "gsa-thick-oil"
    indices = json.loads((gsa / "indices.json").read_text())
    assert indices["n_runs"] == 6 and indices["failures"]["count"] == 0
    with np.load(gsa / "samples.npz") as z:
        X, y = z["X"], z["y"]
    lo = np.array([p["low"] for p in indices["params"]])
    hi = np.array([p["high"] for p in indices["params"]])
    effects: dict[int, list[float]] = {0: [], 1: []}
    for r in range(2):
        Xt, yt = X[3 * r:3 * r + 3], y[3 * r:3 * r + 3]
        for j in range(2):
            d = Xt[j + 1] - Xt[j]
            k = int(np.flatnonzero(d)[0])
            effects[k].append((yt[j + 1] - yt[j]) / (d[k] / (hi[k] - lo[k])))
    mu_star = [np.mean(np.abs(effects[k])) for k in (0, 1)]
    np.testing.assert_allclose(indices["indices"]["mu_star"], mu_star, rtol=1e-12)
    assert load_scenario(str(workdir / "oil_sweep.toml")).name == "thick-oil-sweep"
