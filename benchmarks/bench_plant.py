"""Benchmark: in-process plant integration at the paper's Fig. 2 conditions.

20 s of swimming at 5 Hz in 5 Pa s (ideal radial control, p = 7.5 cm), with and
without the analytic sensitivities for f, p, eta1, eta2, measured side by side
in one run (best of ``--repeat``).  Reports wall time, real-time factor,
right-hand-side evaluations and the ratio sensitivities / nominal (target <= 2;
a central-difference estimate of the same four sensitivities needs 9 runs).

Usage: python benchmarks/bench_plant.py [--t-end 20] [--repeat 3] [--json FILE]
"""
from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from helixcosim.units.plant.helixplant import PlantModel, PlantParams, radial_magnet, simulate
from helixcosim.cosim.fileio import write_json


def run(tangents: tuple[str, ...], t_end: float, h: float) -> tuple[float, int]:
    model = PlantModel(PlantParams(eta1=5.0, eta2=10.0, position_mode=1))
    mag = radial_magnet(5.0, 0.075, 18.89, sense=-1.0, offset_mode=True)
    t0 = time.perf_counter()
    res = simulate(model, np.zeros(6), mag, t_end=t_end, h=h, tangents=tangents, record_every=10)
    return time.perf_counter() - t0, res["n_rhs"]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=20.0, help="simulated time [s] (default 20)")
    ap.add_argument("--h", type=float, default=0.01, help="communication step [s] (default 0.01)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions, best kept (default 3)")
    ap.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    cases = {"nominal": (), "tangents f,p,eta1,eta2": ("f", "p", "eta1", "eta2")}
    best = {name: (np.inf, 0) for name in cases}
    for _ in range(args.repeat):  # interleaved, so both see the same machine state
        for name, tangents in cases.items():
            wall, n = run(tangents, args.t_end, args.h)
            if wall < best[name][0]:
                best[name] = (wall, n)
    out = {"python": platform.python_version(), "t_end_s": args.t_end, "cases": {}}
    print(f"{'case':32s} {'wall [s]':>9s} {'x real time':>12s} {'rhs evals':>10s} {'us/rhs':>8s}")
    for name, (wall, n) in best.items():
        rtf = args.t_end / wall
        out["cases"][name] = {"wall_s": wall, "realtime_factor": rtf, "rhs_evals": n}
        print(f"{name:32s} {wall:9.3f} {rtf:12.2f} {n:10d} {1e6 * wall / n:8.1f}")
    ratio = best["tangents f,p,eta1,eta2"][0] / best["nominal"][0]
    out["ratio_sens_to_nominal"] = ratio
    print(f"ratio sensitivities / nominal: {ratio:.2f} (target <= 2; central differences: 9 runs)")
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
