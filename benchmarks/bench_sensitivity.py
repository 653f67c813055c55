"""Benchmark (issues 5 and 17): the co-simulation with analytic sensitivities for four
parameters against the nominal co-simulation and the central-difference estimate (9 runs),
side by side in one run (best of ``--repeat``, interleaved).  Target: analytic <= 2x nominal.

Open loop (default): the tangents of f, p, eta1, eta2 on fig5.  ``--closed-loop``: the
tangents of plant.eta_gel, plant.E_gel, actuator.moment and controller.design_eta1 carried
along every connection of the ``line`` loop (units/TANGENTS.md).

Usage: python benchmarks/bench_sensitivity.py [--closed-loop] [--scenario NAME] [--stop 10] [--repeat 3]
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

from helixcosim.cosim.fileio import write_json
from helixcosim.cosim.fmufiles import fmu_file
from helixcosim.cosim.master import run_scenario
from helixcosim.cosim.scenario import load_scenario
from helixcosim.studies.sensitivity import difference_step, parameter_info, start_values, with_parameter

PARAMS = ("f", "p", "eta1", "eta2")
CLOSED = ("plant.eta_gel", "plant.E_gel", "actuator.moment", "controller.design_eta1")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=None, help="default fig5, or line with --closed-loop")
    ap.add_argument("--closed-loop", action="store_true", help="the closed-loop tangents on line")
    ap.add_argument("--stop", type=float, default=10.0, help="simulated time [s] (default 10)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario or ("line" if args.closed_loop else "fig5"))
    sc = replace(sc, experiment=replace(sc.experiment, stop=args.stop))
    for c in sc.components.values():
        if not c.fmu.startswith("python:"):
            fmu_file(c.fmu)
    params = CLOSED if args.closed_loop else PARAMS
    # one mechanism for both: each parameter a tangent direction along every connection
    analytic = replace(sc, tangents=tuple("{}.{}".format(*parameter_info(q)[:2]) for q in params))
    fd_runs = [sc]
    for q in params:
        unit, var, floor = parameter_info(q)
        v = float(sc.components[unit].parameters.get(var, start_values(sc.components[unit].fmu)[var]))
        d = difference_step(v, 1e-5, floor)
        fd_runs += [with_parameter(sc, unit, var, v + d), with_parameter(sc, unit, var, v - d)]
    run_scenario(sc)  # warm-up
    best = {"nominal": float("inf"), "analytic (4 params)": float("inf"),
            "central differences (9 runs)": float("inf")}
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        run_scenario(sc)
        best["nominal"] = min(best["nominal"], time.perf_counter() - t0)
        t0 = time.perf_counter()
        run_scenario(analytic)
        best["analytic (4 params)"] = min(best["analytic (4 params)"], time.perf_counter() - t0)
        t0 = time.perf_counter()
        for r in fd_runs:
            run_scenario(r)
        best["central differences (9 runs)"] = min(best["central differences (9 runs)"],
                                                   time.perf_counter() - t0)
    out = {"scenario": sc.name, "simulated_s": args.stop, "params": list(params), "wall_s": best}
    print(f"{'case':30s} {'wall [s]':>9s} {'x nominal':>10s}")
    for k, v in best.items():
        print(f"{k:30s} {v:9.3f} {v / best['nominal']:10.2f}")
    out["ratio_analytic_to_nominal"] = best["analytic (4 params)"] / best["nominal"]
    print(f"analytic / nominal = {out['ratio_analytic_to_nominal']:.2f} (target <= 2)")
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
