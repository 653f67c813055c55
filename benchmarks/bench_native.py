"""Benchmark: the native C plant FMU (HelixPlantNative) against the pythonfmu
HelixPlant, side by side in one run.

- cold load: in a fresh process, the time from a fresh extraction of the FMU to the end of its
  first step (extract, instantiate, initialise, one doStep; the imports of fmpy before that are
  not counted);
- plant FMU step through fmpy with fig2's inputs (the ideal-radial-control magnet at 5 Hz,
  7.5 cm above the robot, set before each step, the outputs read after it): time per step;
- fig2, 30 s, through the three FMUs (the master, Jacobi, h = 0.01 s) with each plant: wall time
  and real-time factor (simulated / wall).

Targets: native cold load <= 10 ms (pythonfmu: ~0.2 s); native step >= 20x faster.

Usage: python benchmarks/bench_native.py [--repeat 3] [--steps 2000] [--stop 30] [--json FILE]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from helixcosim.cosim.build import FMUS, build_fmu
from helixcosim.cosim.fileio import write_json

PLANTS = ("HelixPlantNative", "HelixPlant")

_COLD = textwrap.dedent("""
    import sys, tempfile, time
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    path = sys.argv[1]
    t_md = time.perf_counter()
    md = read_model_description(path)
    t0 = time.perf_counter()
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path, tempfile.mkdtemp()),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
    print(time.perf_counter() - t0, t0 - t_md)
    sys.stdout.flush()
    import os; os._exit(0)
""")


def cold_load(path: Path, repeat: int) -> tuple[float, float]:
    """Best of ``repeat`` fresh processes: extraction to the end of the first step [s], and
    fmpy's read_model_description before it [s]."""
    best, md = float("inf"), float("inf")
    for _ in range(repeat):
        out = subprocess.run([sys.executable, "-c", _COLD, str(path)], capture_output=True, text=True,
                             check=True).stdout
        a, b = map(float, out.strip().splitlines()[-1].split())
        best, md = min(best, a), min(md, b)
    return best, md


def step_time(path: Path, steps: int, repeat: int, raw: bool = False) -> float:
    """Best of ``repeat``: seconds per plant step through fmpy with fig2's magnet inputs: set the
    12 magnet inputs, doStep, get the 45 Real outputs; with ``raw``, through fmpy's fmi2SetReal /
    fmi2DoStep / fmi2GetReal with ctypes arrays made once (without fmpy's per-call list
    conversions, which cost about 35 us a step whatever the FMU)."""
    import ctypes
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from helixcosim.units.plant.helixplant import radial_magnet
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ins = [vr[f"magnet_{n}"] for n in ("x", "y", "z", "vx", "vy", "vz", "mx", "my", "mz", "wx", "wy", "wz")]
    outs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    mag = radial_magnet(5.0, 0.075, 18.89, sense=1.0, offset_mode=True)
    h = 0.01
    values = [np.concatenate([m.pos, m.vel, m.moment, m.spin]).tolist()
              for m in (mag.advanced(k * h, derivatives=False) for k in range(steps))]
    best = float("inf")
    with tempfile.TemporaryDirectory() as tmp:
        unzip = extract(str(path), tmp)
        for r in range(repeat):
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                            modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"p{r}")
            fmu.instantiate()
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.setReal([vr["eta1"], vr["eta2"], vr["interface_x"]], [5.0, 10.0, 0.034])
            fmu.exitInitializationMode()
            if raw:
                c_in = (ctypes.c_uint * len(ins))(*ins)
                c_out = (ctypes.c_uint * len(outs))(*outs)
                v_out = (ctypes.c_double * len(outs))()
                v_in = [(ctypes.c_double * 12)(*v) for v in values]
                comp = fmu.component
                t0 = time.perf_counter()
                for k in range(steps):
                    fmu.fmi2SetReal(comp, c_in, len(ins), v_in[k])
                    fmu.fmi2DoStep(comp, k * h, h, 1)
                    fmu.fmi2GetReal(comp, c_out, len(outs), v_out)
            else:
                t0 = time.perf_counter()
                for k in range(steps):
                    fmu.setReal(ins, values[k])
                    fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
                    fmu.getReal(outs)
            best = min(best, (time.perf_counter() - t0) / steps)
            fmu.terminate()
            fmu.freeInstance()
    return best


def c_host_step_time(path: Path, steps: int, repeat: int) -> float | None:
    """Seconds per step of the native plant in the C host tests/chost/fmi2host.c (no Python in
    the process): (wall of steps + 100 steps - wall of 100 steps) / steps, best of ``repeat``;
    None without a C compiler."""
    import shutil
    import zipfile
    import fmpy
    from fmpy import read_model_description
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    here = Path(__file__).resolve().parents[1] / "tests" / "chost"
    md = read_model_description(str(path))
    with tempfile.TemporaryDirectory() as tmp:
        host = Path(tmp) / "fmi2host"
        subprocess.run([cc, "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-O2",
                        f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(host),
                        str(here / "fmi2host.c"), "-ldl"], check=True, capture_output=True)
        unzip = Path(tmp) / "x"
        with zipfile.ZipFile(path) as z:
            z.extractall(unzip)
        vr = str(next(v.valueReference for v in md.modelVariables if v.name == "x"))

        def wall(n: int) -> float:
            t0 = time.perf_counter()
            subprocess.run([str(host), str(unzip), md.coSimulation.modelIdentifier, md.guid, str(n),
                            "0.01", vr], check=True, capture_output=True, env={})
            return time.perf_counter() - t0
        return min((wall(steps + 100) - wall(100)) / steps for _ in range(repeat))


def fig2(plant: str, fmu_dir: Path, stop: float) -> dict:
    from helixcosim.cosim.master import run_scenario
    from helixcosim.cosim.scenario import parse_scenario, raw_scenario
    raw = raw_scenario("fig2")
    raw["components"]["plant"]["fmu"] = plant
    raw["experiment"]["stop"] = stop
    t0 = time.perf_counter()
    res = run_scenario(parse_scenario(raw), fmu_dir=fmu_dir)
    wall = time.perf_counter() - t0
    if not res.complete:
        raise RuntimeError(f"fig2 with {plant} did not complete: {res.error}")
    return {"wall_s": wall, "real_time_factor": stop / wall, "x_end_m": float(res.columns["plant.x"][-1])}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="repetitions, best kept (default 3)")
    ap.add_argument("--steps", type=int, default=2000, help="plant steps timed (default 2000)")
    ap.add_argument("--stop", type=float, default=30.0, help="fig2 stop time [s] (default 30)")
    ap.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        fmu_dir = Path(tmp)
        paths = {m: build_fmu(FMUS[m], fmu_dir) for m in PLANTS + ("RpmActuator", "Tracker")}
        res: dict = {"cold_load_s": {}, "read_model_description_s": {}, "step_s": {},
                     "step_raw_s": {}, "fig2": {}}
        for m in PLANTS:
            res["cold_load_s"][m], res["read_model_description_s"][m] = cold_load(paths[m], args.repeat)
            res["step_s"][m] = step_time(paths[m], args.steps, args.repeat)
            res["step_raw_s"][m] = step_time(paths[m], args.steps, args.repeat, raw=True)
        res["c_host_step_s"] = c_host_step_time(paths["HelixPlantNative"], 10 * args.steps, args.repeat)
        for m in PLANTS:
            res["fig2"][m] = fig2(m, fmu_dir, args.stop)
    res["step_speedup"] = res["step_s"]["HelixPlant"] / res["step_s"]["HelixPlantNative"]
    res["step_raw_speedup"] = res["step_raw_s"]["HelixPlant"] / res["step_raw_s"]["HelixPlantNative"]
    res["cold_load_speedup"] = res["cold_load_s"]["HelixPlant"] / res["cold_load_s"]["HelixPlantNative"]
    print(f"{'':26s} {'native':>12s} {'pythonfmu':>12s}")
    print(f"{'cold load [ms]':26s} {1e3 * res['cold_load_s']['HelixPlantNative']:12.2f} "
          f"{1e3 * res['cold_load_s']['HelixPlant']:12.2f}")
    print(f"{'read_model_description [ms]':26s} {1e3 * res['read_model_description_s']['HelixPlantNative']:12.2f} "
          f"{1e3 * res['read_model_description_s']['HelixPlant']:12.2f}")
    print(f"{'plant step, fmpy [us]':26s} {1e6 * res['step_s']['HelixPlantNative']:12.1f} "
          f"{1e6 * res['step_s']['HelixPlant']:12.1f}   (x{res['step_speedup']:.1f})")
    print(f"{'plant step, raw fmi2 [us]':26s} {1e6 * res['step_raw_s']['HelixPlantNative']:12.1f} "
          f"{1e6 * res['step_raw_s']['HelixPlant']:12.1f}   (x{res['step_raw_speedup']:.1f})")
    if res["c_host_step_s"] is not None:
        print(f"{'plant step, C host [us]':26s} {1e6 * res['c_host_step_s']:12.1f} {'-':>12s}   "
              f"(x{res['step_raw_s']['HelixPlant'] / res['c_host_step_s']:.0f} vs pythonfmu raw fmi2)")
    print(f"{f'fig2 {args.stop:g} s wall [s]':26s} {res['fig2']['HelixPlantNative']['wall_s']:12.2f} "
          f"{res['fig2']['HelixPlant']['wall_s']:12.2f}")
    print(f"{'fig2 real-time factor':26s} {res['fig2']['HelixPlantNative']['real_time_factor']:12.1f} "
          f"{res['fig2']['HelixPlant']['real_time_factor']:12.1f}")
    if args.json:
        write_json(args.json, res)
    return res


if __name__ == "__main__":
    main()
