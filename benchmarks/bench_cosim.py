"""Benchmark: the Fig. 2 scenario through the three FMUs against the in-process run of the
same physics (the same slave classes called directly, no FMI layer), side by side.

Reports wall time, real-time factor and the ratio co-simulation / in-process (best of
``--repeat``, interleaved).  Targets: ratio <= 1.25 and >= 50x faster than real time on one core.

Usage: python benchmarks/bench_cosim.py [--scenario fig2] [--repeat 3] [--json FILE]
"""
from __future__ import annotations

import argparse
import time

from helixcosim.cosim.fileio import write_json
from helixcosim.cosim.fmufiles import fmu_file
from helixcosim.cosim.master import run_scenario
from helixcosim.cosim.scenario import load_scenario


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="fig2")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    for c in sc.components.values():  # build outside the timing
        fmu_file(c.fmu)
    run_scenario(sc, inprocess=True)  # warm-up: compiled kernels loaded
    best = {"cosim": float("inf"), "inprocess": float("inf")}
    for _ in range(args.repeat):
        for mode in best:
            t0 = time.perf_counter()
            res = run_scenario(sc, inprocess=(mode == "inprocess"))
            wall = time.perf_counter() - t0
            if not res.complete:
                raise SystemExit(f"{mode} run failed: {res.error}")
            best[mode] = min(best[mode], wall)
    sim = sc.experiment.stop - sc.experiment.start
    out = {"scenario": sc.name, "simulated_s": sim, "step_s": sc.experiment.step}
    print(f"{'mode':12s} {'wall [s]':>9s} {'x real time':>12s}")
    for mode, wall in best.items():
        out[mode] = {"wall_s": wall, "realtime_factor": sim / wall}
        print(f"{mode:12s} {wall:9.3f} {sim / wall:12.1f}")
    out["ratio_cosim_to_inprocess"] = best["cosim"] / best["inprocess"]
    print(f"ratio co-simulation / in-process: {out['ratio_cosim_to_inprocess']:.2f} (target <= 1.25); "
          f"co-simulation {sim / best['cosim']:.0f}x real time (target >= 50)")
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
