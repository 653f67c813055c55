"""A real cluster, started from the command line as a lab would on two machines: ``dask
scheduler`` and two ``dask worker`` processes (bound to 127.0.0.1), then a sweep and a sensitivity
study run on it with ``--scheduler``; their results must equal the local ones bit for bit.  The
scheduler and the workers are stopped by the test."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

BIN = Path(sys.executable).parent
SWEEP = ('extends = "fig2"\nname = "csweep"\n[experiment]\nstop = 0.5\n'
         '[sweep]\n"actuator.f" = [3.0, 4.0, 5.0]\n')
SENS = 'extends = "fig5"\nname = "csens"\n[experiment]\nstop = 0.5\n'


def _start(args: list[str], log: Path) -> subprocess.Popen:
    fh = open(log, "wb")
    return subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + 30
    for p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """(address, [processes]): a scheduler and two single-thread workers, all on 127.0.0.1."""
    d = tmp_path_factory.mktemp("cluster")
    sched_file = d / "scheduler.json"
    procs = [_start([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                     "--no-dashboard", "--scheduler-file", str(sched_file)], d / "scheduler.log")]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        addr = json.loads(sched_file.read_text())["address"]
        for k in range(2):
            procs.append(_start([str(BIN / "dask"), "worker", addr, "--nthreads", "1", "--nworkers", "1",
                                 "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{k}",
                                 "--local-directory", str(d / f"w{k}")], d / f"worker{k}.log"))
        from distributed import Client
        with Client(addr, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield addr, procs
    finally:
        _stop(procs)
        assert all(p.poll() is not None for p in procs)


def _cli(args: list[str], cwd: Path, fmu_dir: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "HELIXCOSIM_FMU_DIR": str(fmu_dir)}
    res = subprocess.run([str(BIN / "helixcosim"), *args], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    return res


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def test_sweep_and_sensitivity_on_a_command_line_cluster_equal_local(cluster, tmp_path, fmu_dir):
    addr, procs = cluster
    (tmp_path / "sweep.toml").write_text(SWEEP)
    (tmp_path / "sens.toml").write_text(SENS)
    _cli(["run", "sweep.toml", "--scheduler", addr, "--out", "remote", "--quiet"], tmp_path, fmu_dir)
    _cli(["run", "sweep.toml", "--workers", "1", "--out", "local", "--quiet"], tmp_path, fmu_dir)
    index = json.loads((tmp_path / "remote" / "runs.json").read_text())
    assert index["complete"] == 3 and index["failed"] == 0
    for run in index["runs"]:
        remote = _arrays(tmp_path / "remote" / run["folder"] / "results.npz")
        local = _arrays(tmp_path / "local" / run["folder"] / "results.npz")
        assert remote.keys() == local.keys() and len(remote["time"]) > 10
        for k in remote:
            assert np.array_equal(remote[k], local[k]), (run["folder"], k)

    _cli(["sensitivity", "sens.toml", "--params", "f,eta1", "--scheduler", addr, "--out", "sremote",
          "--quiet"], tmp_path, fmu_dir)
    _cli(["sensitivity", "sens.toml", "--params", "f,eta1", "--workers", "1", "--out", "slocal",
          "--quiet"], tmp_path, fmu_dir)
    remote, local = (_arrays(tmp_path / d / "sensitivities.npz") for d in ("sremote", "slocal"))
    assert remote.keys() == local.keys()
    for k in remote:
        assert np.array_equal(remote[k], local[k]), k
    # the runs really went to the cluster's two workers (3 sweep points, 1 + 2 x 2 x 2 sensitivity
    # runs), each keeping its FMU pool, and the workers are still alive
    from distributed import Client
    from helixcosim.studies.pools import pool_stats
    with Client(addr, timeout="30s") as c:
        stats = c.run(pool_stats)
    assert sum(s["runs"] for s in stats.values()) == 12 and all(s["runs"] > 0 for s in stats.values())
    assert all(p.poll() is None for p in procs)
