"""Benchmark: what a new user waits for, side by side in one run.

- cold load: a fresh process extracts HelixPlant.fmu into a new folder, instantiates it,
  initialises it and takes one step (the process's wall time, interpreter start included, and
  the time from the extraction to the end of that step);
- ``fmpy simulate HelixPlant.fmu --stop-time 2`` (wall time of the command);
- the first ``helixcosim run`` of a 2 s Fig. 2 scenario with an empty FMU folder (as after a fresh
  install: the three FMUs are built first) against the same run again (warm), each as a command.

Targets: cold load <= 1 s, fmpy simulate <= 3 s, first run / warm run <= 1.3.

Usage: python benchmarks/bench_cold_start.py [--repeat 3] [--json FILE]
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from helixcosim.cosim.build import FMUS, build_fmu
from helixcosim.cosim.fileio import write_json

_COLD = textwrap.dedent("""
    import sys, tempfile, time
    t0 = time.perf_counter()
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    path = sys.argv[1]
    md = read_model_description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path, tempfile.mkdtemp()),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
    print(time.perf_counter() - t0)
    sys.stdout.flush()
    import os; os._exit(0)
""")


def _wall(cmd, env=None, cwd=None) -> tuple[float, str]:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{cmd}: exit {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    return wall, proc.stdout


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="repetitions, best kept (default 3)")
    ap.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench_cold_start_"))
    try:
        plant = build_fmu(FMUS["HelixPlant"], work / "fmus")
        exe = Path(sys.executable).parent
        helixcosim = str(exe / "helixcosim") if (exe / "helixcosim").exists() else None
        fmpy = str(exe / "fmpy") if (exe / "fmpy").exists() else None
        (work / "short.toml").write_text('extends = "fig2"\nname = "short"\n[experiment]\nstop = 2.0\n')
        best = {"cold load, process wall [s]": float("inf"), "cold load, extract to first step [s]": float("inf"),
                "fmpy simulate --stop-time 2 [s]": float("inf"), "first helixcosim run [s]": float("inf"),
                "warm helixcosim run [s]": float("inf")}
        for k in range(args.repeat):
            wall, out = _wall([sys.executable, "-c", _COLD, str(plant)])
            best["cold load, process wall [s]"] = min(best["cold load, process wall [s]"], wall)
            best["cold load, extract to first step [s]"] = min(best["cold load, extract to first step [s]"],
                                                               float(out.strip().splitlines()[-1]))
            if fmpy:
                wall, _ = _wall([fmpy, "simulate", str(plant), "--stop-time", "2",
                                 "--output-file", str(work / "out.csv")], cwd=work)
                best["fmpy simulate --stop-time 2 [s]"] = min(best["fmpy simulate --stop-time 2 [s]"], wall)
            if helixcosim:
                env = dict(os.environ, HELIXCOSIM_FMU_DIR=str(work / f"cache{k}"))
                cmd = [helixcosim, "run", "short.toml", "--quiet", "--out", str(work / "res")]
                wall, _ = _wall(cmd, env=env, cwd=work)  # the FMU folder is empty: builds them
                best["first helixcosim run [s]"] = min(best["first helixcosim run [s]"], wall)
                wall, _ = _wall(cmd, env=env, cwd=work)
                best["warm helixcosim run [s]"] = min(best["warm helixcosim run [s]"], wall)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    out = {"python": sys.version.split()[0], "best_s": best,
           "ratio_first_to_warm_run": best["first helixcosim run [s]"] / best["warm helixcosim run [s]"]}
    for name, v in best.items():
        print(f"{name:40s} {v:8.3f}")
    print(f"first run / warm run: {out['ratio_first_to_warm_run']:.2f} (target <= 1.3)")
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
