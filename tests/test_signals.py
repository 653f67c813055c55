"""A signal ends every command the same way (issue 16, cases 1, 2 and 15): the work in flight is
stopped, the results so far are kept and marked incomplete, temporary folders are removed, one
line on stderr, exit status 128 + the signal."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

LONG = 'extends = "fig2"\nname = "long"\n[experiment]\nstop = 3000.0\n'
SWEEP = ('extends = "fig2"\nname = "sw"\n[experiment]\nstop = 40.0\n'
         '[sweep]\n"actuator.f" = [2.0, 2.5, 3.0, 3.5, 4.0, 4.5]\n')


def _start(args, cwd: Path, fmu_dir: Path) -> subprocess.Popen:
    tmp = cwd / "tmp"
    tmp.mkdir(exist_ok=True)
    env = {**os.environ, "HELIXCOSIM_FMU_DIR": str(fmu_dir), "TMPDIR": str(tmp)}
    return subprocess.Popen([sys.executable, "-m", "helixcosim.cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(cond, timeout=120.0) -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError
        time.sleep(0.1)


@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_ends_a_run_keeping_its_rows(sig, status, tmp_path, fmu_path, fmu_dir):
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    (tmp_path / "long.toml").write_text(LONG)
    proc = _start(["run", "long.toml", "--out", "res", "--quiet", "--fmu-dir", str(fmu_dir)], tmp_path, fmu_dir)
    time.sleep(4.0)  # loaded and stepping
    assert proc.poll() is None
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == status, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"interrupted by {signal.Signals(sig).name}" in lines[0], err
    summary = json.loads((tmp_path / "res" / "summary.json").read_text())
    assert summary["complete"] is False and "interrupted by" in summary["error"]
    assert summary["n_samples"] > 10 and (tmp_path / "res" / "INCOMPLETE").is_file()
    assert [p.name for p in (tmp_path / "tmp").iterdir() if p.name.startswith("helixcosim_")] == []


def test_sigterm_stops_a_sweeps_workers_and_the_sweep_resumes(tmp_path, fmu_path, fmu_dir):
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    (tmp_path / "sw.toml").write_text(SWEEP)
    args = ["run", "sw.toml", "--out", "res", "--workers", "2", "--fmu-dir", str(fmu_dir), "--quiet"]
    proc = _start(args, tmp_path, fmu_dir)
    ck = tmp_path / "res" / "checkpoint.jsonl"
    _wait_for(lambda: ck.is_file() and len(ck.read_text().splitlines()) >= 2)  # one run recorded
    children = psutil.Process(proc.pid).children(recursive=True)
    assert len(children) >= 2  # the local cluster's worker processes
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "interrupted by SIGTERM" in err and "Traceback" not in err
    gone, alive = psutil.wait_procs(children, timeout=30)
    assert alive == []  # no worker outlives the command
    recorded = len(ck.read_text().splitlines()) - 1
    assert 1 <= recorded < 6
    assert [p.name for p in (tmp_path / "tmp").iterdir() if p.name.startswith("helixcosim_")] == []
    again = subprocess.run([sys.executable, "-m", "helixcosim.cli", "run", "sw.toml", "--out", "res",
                            "--workers", "1", "--resume", "--fmu-dir", str(fmu_dir), "--quiet"],
                           cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    index = json.loads((tmp_path / "res" / "runs.json").read_text())
    assert index["complete"] == 6
