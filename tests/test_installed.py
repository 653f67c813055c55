"""The package as a user gets it: a wheel installed non-editable in a fresh virtual
environment, used from a folder that is not the checkout.

Every subcommand runs there, the FMUs it builds go to the user's cache folder, ``fmpy simulate``
runs the freshly built HelixPlant.fmu, and the install tree (the venv's site-packages, every file
and folder with its size, mode and modification time) is the same afterwards as before: nothing
is compiled, cached or written into it at run time.

Needs the environment variable ``HELIXCOSIM_INSTALLED_VENV``: the folder of a venv with the
wheel installed (``.ci/packaging-smoke`` makes one); skipped without it.
"""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

VENV = os.environ.get("HELIXCOSIM_INSTALLED_VENV")
pytestmark = pytest.mark.skipif(not VENV, reason="HELIXCOSIM_INSTALLED_VENV not set "
                                "(.ci/packaging-smoke installs a wheel and sets it)")
CHECKOUT = Path(__file__).resolve().parents[1]


def _bin(name: str) -> str:
    return str(Path(VENV) / "bin" / name)


def _site_packages() -> Path:
    py = _bin("python")
    out = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                         check=True, capture_output=True, text=True).stdout.strip()
    return Path(out)


def snapshot(root: Path) -> dict[str, tuple]:
    """Every file and folder under ``root``: (kind, size, mode, mtime_ns)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = p.lstat()
            kind = "d" if p.is_dir() and not p.is_symlink() else "f"
            out[str(p.relative_to(root))] = (kind, st.st_size if kind == "f" else 0, st.st_mode,
                                             st.st_mtime_ns if kind == "f" else 0)
    return out


def _diff(before: dict, after: dict) -> list[str]:
    lines = [f"added {k}" for k in sorted(after.keys() - before.keys())]
    lines += [f"removed {k}" for k in sorted(before.keys() - after.keys())]
    lines += [f"changed {k}: {before[k]} -> {after[k]}" for k in sorted(before.keys() & after.keys())
              if before[k] != after[k]]
    return lines


@pytest.fixture(scope="module")
def user(tmp_path_factory):
    """A working folder outside the checkout and a user environment with its own cache folder."""
    work = tmp_path_factory.mktemp("user")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV", "HELIXCOSIM_"))}
    env.update(XDG_CACHE_HOME=str(work / "cache"), HOME=str(work / "home"), MPLBACKEND="Agg",
               PATH=f"{Path(VENV) / 'bin'}{os.pathsep}{env.get('PATH', '')}")
    (work / "home").mkdir()
    (work / "run").mkdir()
    return work / "run", env


def _run(args, user, timeout=600) -> subprocess.CompletedProcess:
    cwd, env = user
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{args}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


def test_installed_from_a_wheel_not_the_checkout(user):
    cwd, env = user
    proc = subprocess.run([_bin("python"), "-c", "import helixcosim, helixcosim.units.plant.helixplant.kernels as k; "
                           "print(helixcosim.__file__); print(k.library_path())"],
                          cwd=cwd, env=env, capture_output=True, text=True, check=True)
    pkg, lib = proc.stdout.split()
    site = _site_packages()
    assert Path(pkg).is_relative_to(site) and Path(lib).is_relative_to(site)
    assert not Path(pkg).is_relative_to(CHECKOUT)
    # one top-level import package: the generic names are not installed
    for name in ("orchestrator", "helixplant", "rpmactuator", "camtracker", "helixcosim_fmuglue"):
        r = subprocess.run([_bin("python"), "-c", f"import {name}"], cwd=cwd, env=env,
                           capture_output=True, text=True)
        assert r.returncode != 0, f"{name} is importable from the installed package"
    # numba is not a dependency any more
    r = subprocess.run([_bin("python"), "-c", "import numba"], cwd=cwd, env=env, capture_output=True)
    assert r.returncode != 0


def test_every_subcommand_leaves_the_install_tree_unchanged(user):
    cwd, env = user
    site = _site_packages()
    before = snapshot(site)
    assert any(k.startswith("helixcosim/units/plant/helixplant/_libhelixplant") for k in before)

    out = _run([_bin("helixcosim"), "build"], user)
    fmus = Path(env["XDG_CACHE_HOME"]) / "helixcosim" / "fmus"
    # the three pythonfmu FMUs and the native plant, compiled from the C sources the wheel carries
    # (this venv has no ziglang: the host's binaries only, and it says so)
    assert out.stdout.count("built ") == 4 and str(fmus) in out.stdout + out.stderr
    assert "HelixPlantNative.fmu" in out.stdout and "this host's binaries only" in out.stderr
    again = _run([_bin("helixcosim"), "build"], user)
    assert again.stdout.count("up to date ") == 4 and "built " not in again.stdout
    assert "everything was up to date" in again.stderr

    (cwd / "short.toml").write_text('extends = "fig2"\nname = "short"\n[experiment]\nstop = 2.0\n')
    run = _run([_bin("helixcosim"), "run", "short.toml", "--quiet"], user)
    summary = json.loads((cwd / "results" / "short" / "summary.json").read_text())
    assert summary["complete"] is True and "building" not in run.stderr  # the FMUs were built

    sim = _run([_bin("fmpy"), "simulate", str(fmus / "HelixPlant.fmu"), "--stop-time", "2",
                "--output-file", "plant.csv"], user)
    rows = (cwd / "plant.csv").read_text().splitlines()
    assert len(rows) > 10, sim.stdout

    (cwd / "sens.toml").write_text('extends = "fig5"\nname = "sens"\n[experiment]\nstop = 0.5\n')
    _run([_bin("helixcosim"), "sensitivity", "sens.toml", "--params", "f,eta1", "--jobs", "1",
          "--quiet", "--out", "sens"], user)
    assert json.loads((cwd / "sens" / "sensitivity.json").read_text())
    _run([_bin("helixcosim"), "export-fmu", "short.toml", "--out", "sys.fmu", "--quiet"], user)
    _run([_bin("helixcosim"), "export-ssp", "short.toml", "--out", "sys.ssp", "--quiet"], user)
    _run([_bin("helixcosim"), "run", "sys.ssp", "--out", "ssp", "--quiet"], user)
    _run([_bin("helixcosim"), "gsa", "short.toml", "--stop", "1", "--t-skip", "0.2", "--params",
          "actuator.f=3:5,plant.eta1=4:6", "--n", "2", "--workers", "1", "--quiet", "--out", "gsa"], user)
    assert (cwd / "gsa" / "indices.json").is_file()
    _run([_bin("helixcosim"), "closed-loop", "line", "--stop", "1", "--quiet", "--out", "cl"], user)
    assert (cwd / "cl" / "metrics.json").is_file()
    _run([_bin("helixcosim"), "reproduce", "--quick", "--jobs", "1", "--quiet", "--out", "repro"],
         user, timeout=1200)
    assert (cwd / "repro" / "report.md").is_file()
    _run([_bin("python"), "-m", "helixcosim", "--version"], user)
    _run([_bin("python"), "-m", "helixcosim.hostcheck"], user)

    after = snapshot(site)
    assert _diff(before, after) == []
