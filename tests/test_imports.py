"""Imports paid by the commands that need them: what a child interpreter holds in ``sys.modules``
after building the command line, ``helixcosim --help``, a single short run, and importing the
scenario and the tangent protocol.  (No timings here: ``benchmarks/`` has none of this either;
the report gives ``--help`` before and after.)"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

#: what ``--help`` and building the parser must not import (the command line is standard library only)
HEAVY_FOR_HELP = ("distributed", "dask", "SALib", "matplotlib", "control", "scipy.signal", "scipy",
                  "numpy", "pythonfmu", "fmpy", "helixcosim.studies.gsa", "helixcosim.control.closedloop")
#: what a single run that writes no figure must not import
HEAVY_FOR_RUN = ("distributed", "dask", "SALib", "matplotlib")
ALL = sorted(set(HEAVY_FOR_HELP) | set(HEAVY_FOR_RUN) | {"helixcosim.units.glue.slave"})


def _child(code: str, cwd: Path | None = None) -> dict:
    """Run ``code`` in a fresh interpreter; it leaves its result in ``out`` (a dict), to which the
    modules of :data:`ALL` that it holds are added under ``"loaded"``."""
    prog = textwrap.dedent(code) + textwrap.dedent(f"""
        import json as _json, sys as _sys
        out["loaded"] = [m for m in {ALL!r} if m in _sys.modules]
        print("RESULT" + _json.dumps(out))
        """)
    proc = subprocess.run([sys.executable, "-c", "out = {}\n" + prog], capture_output=True, text=True,
                          cwd=cwd, timeout=600)
    assert proc.returncode == 0, proc.stderr
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")][-1]
    return json.loads(line[len("RESULT"):])


def test_help_imports_nothing_heavy():
    res = _child("""
        import contextlib, io
        from helixcosim import cli
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            try:
                cli.main(["--help"])
            except SystemExit as exc:
                out["code"] = exc.code
        out["help"] = buf.getvalue()
        """)
    assert res["code"] == 0
    assert "closed-loop" in res["help"] and "gsa" in res["help"] and "usage: helixcosim" in res["help"]
    assert [m for m in res["loaded"] if m in HEAVY_FOR_HELP] == []


def test_lazy_subcommand_parsers_build_on_first_use():
    """Building the parser imports neither gsa nor closed-loop; parsing a gsa command line adds its
    arguments (the handler is main_gsa itself) and then imports SALib/Dask still not."""
    res = _child("""
        import sys
        from helixcosim import cli
        p = cli.make_parser()
        out["after_build"] = [m for m in ("helixcosim.studies.gsa", "helixcosim.control.closedloop")
                              if m in sys.modules]
        args = p.parse_args(["gsa", "fig2", "--params", "plant.eta1=3:8", "--n", "4", "--method", "morris"])
        from helixcosim.studies import gsa
        out["func_is_main_gsa"] = args.func is gsa.main_gsa
        out["gsa_args"] = [args.method, args.n, args.params, args.t_skip]
        args = p.parse_args(["closed-loop", "curve", "--stop", "2"])
        out["cl"] = [args.scenario, args.stop, args.func.__name__]
        """)
    assert res["after_build"] == []
    assert res["func_is_main_gsa"] is True
    assert res["gsa_args"] == ["morris", 4, ["plant.eta1=3:8"], 0.5]  # T_SKIP = 0.5 s, the analysis default
    assert res["cl"] == ["curve", 2.0, "_closed_loop_or_robustness"]
    assert not {"distributed", "dask", "SALib", "matplotlib"} & set(res["loaded"])


def test_a_single_run_imports_no_dask_salib_or_matplotlib(tmp_path):
    src = Path(__file__).resolve().parents[1] / "src" / "helixcosim" / "scenarios" / "fig2.toml"
    text = src.read_text()
    assert "stop = 30.0" in text
    (tmp_path / "short.toml").write_text(text.replace("stop = 30.0", "stop = 0.1", 1))
    res = _child("""
        from helixcosim import cli
        out["rc"] = cli.main(["run", "short.toml", "--inprocess", "--quiet", "--out", "res"])
        """, cwd=tmp_path)
    assert res["rc"] == 0
    summary = json.loads((tmp_path / "res" / "summary.json").read_text())
    assert summary["complete"] is True and summary["mode"] == "inprocess"
    assert summary["summary"]["t_end"] == pytest.approx(0.1)
    assert [m for m in res["loaded"] if m in HEAVY_FOR_RUN] == []


def test_the_tangent_protocol_and_the_scenario_import_no_pythonfmu():
    res = _child("""
        from helixcosim.cosim import scenario
        from helixcosim.units.glue import tangents
        out["n_tan"] = [tangents.N_TAN, scenario.N_TAN]
        import sys
        out["before"] = "pythonfmu" in sys.modules
        from helixcosim.units import glue
        out["table_slave"] = glue.TableSlave.__module__
        out["same"] = glue.TableSlave is glue.slave.TableSlave and glue.guard_library_exit is \\
            glue.pythonfmu_fixes.guard_library_exit
        try:
            glue.no_such_name
        except AttributeError as exc:
            out["missing"] = str(exc)
        """)
    assert res["n_tan"][0] == res["n_tan"][1] == 4  # 4 tangent directions per run (TANGENTS.md)
    assert res["before"] is False
    assert res["table_slave"] == "helixcosim.units.glue.slave"
    assert res["same"] is True
    assert res["missing"] == "module 'helixcosim.units.glue' has no attribute 'no_such_name'"
    assert "pythonfmu" in res["loaded"] and "helixcosim.units.glue.slave" in res["loaded"]


def test_a_vendored_glue_imports_every_module_at_once(tmp_path):
    """A copy of the glue under an FMU's own name (as the build vendors it) imports slave and
    pythonfmu_fixes with the package: an extraction whose folder goes later still has them."""
    from helixcosim.units import glue
    shutil.copytree(Path(glue.__file__).parent, tmp_path / "probe_fmuglue",
                    ignore=shutil.ignore_patterns("__pycache__"))
    res = _child("""
        import sys
        import probe_fmuglue
        out["mods"] = sorted(m for m in sys.modules if m.startswith("probe_fmuglue."))
        out["bound"] = probe_fmuglue.__dict__.get("TableSlave") is probe_fmuglue.slave.TableSlave
        """, cwd=tmp_path)
    assert "probe_fmuglue.slave" in res["mods"] and "probe_fmuglue.pythonfmu_fixes" in res["mods"]
    assert res["bound"] is True


def test_the_worker_plugin_is_dask_s_and_pickles_by_reference():
    res = _child("""
        import pickle, sys
        from helixcosim.studies import engine, gsa
        out["before"] = "distributed" in sys.modules
        from distributed.diagnostics.plugin import WorkerPlugin as Dask
        from helixcosim.studies.daskplugin import WorkerPlugin
        out["sub"] = issubclass(WorkerPlugin, Dask)
        back = pickle.loads(pickle.dumps(WorkerPlugin(engine._snapshot, engine.EVENT_TOPIC, 500)))
        out["pickle"] = back.__class__ is WorkerPlugin and back.snapshot is engine._snapshot
        out["snap"] = back.snapshot()
        out["name"] = WorkerPlugin.name
        """)
    assert res["before"] is False
    assert res["sub"] is True and res["pickle"] is True and res["name"] == "helixcosim-engine"
    assert res["snap"] == []  # no run in progress in that process
