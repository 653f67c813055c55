"""Benchmark: one global sensitivity study on a local Dask cluster of one worker process
against two, side by side.

The same Sobol' study (default: fig2 cut to 2 s, actuator.f and plant.eta1 varied, N = 32,
so 128 scenario runs through the three FMUs) runs on each cluster.  Each worker is warmed
up first (FMUs extracted into its pool, compiled kernels loaded; reported separately), then
the study is timed from submission to indices.  Reports the wall time per cluster, runs per
second and the speed-up (target >= 1.8x on two workers), and checks that both clusters give
bit-identical outputs and indices (same seed).  "run on worker" is the mean wall time of
one run inside its worker: if it grows with the worker count, the CPUs are shared with
something else (the speed-up is then bounded by the free cores, not by Dask).

Usage: python benchmarks/bench_gsa.py [--scenario fig2] [--stop 2] [--n 32]
       [--params actuator.f=3:7,plant.eta1=3:8] [--workers 1,2] [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from helixcosim.studies import checkpoint, designs, evaluators, gsa
from helixcosim.cosim.fileio import write_json
from helixcosim.cosim.scenario import load_scenario


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="fig2")
    ap.add_argument("--stop", type=float, default=2.0, help="stop time of each run [s]")
    ap.add_argument("--n", type=int, default=32, help="Sobol' base sample (runs = N (D + 2))")
    ap.add_argument("--params", default="actuator.f=3:7,plant.eta1=3:8")
    ap.add_argument("--output", default="mean_speed")
    ap.add_argument("--workers", default="1,2", help="comma-separated cluster sizes")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from distributed import Client, LocalCluster

    sc = evaluators.with_stop(load_scenario(args.scenario), args.stop)
    study = designs.Study("sobol", designs.parse_params(args.params), args.n, args.output, seed=0)
    ev = evaluators.ScenarioEvaluator(sc, tuple(study.names), args.output).resolved()  # builds outside the timing
    mid = [0.5 * (p.low + p.high) for p in study.params]
    sizes = [int(k) for k in args.workers.split(",")]
    out: dict = {"scenario": sc.name, "simulated_s_per_run": args.stop, "n_runs": study.n_runs,
                 "params": study.names, "cpus": os.cpu_count(), "clusters": {}}
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench_gsa_") as tmp:
        for k in sizes:
            t0 = time.perf_counter()
            cluster = LocalCluster(n_workers=k, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR)
            client = Client(cluster)
            try:
                t1 = time.perf_counter()
                evaluators.warm_up(client, ev, mid)
                t2, cpu2 = time.perf_counter(), time.process_time()
                res = gsa.run_study(study, ev, Path(tmp) / f"w{k}", client=client, write=False)
                t3, cpu3 = time.perf_counter(), time.process_time()
            finally:
                client.close()
                cluster.close()
            if not res.complete or res.failed.any():
                raise SystemExit(f"{k} worker(s): {int(res.failed.sum())} runs failed, e.g. "
                                 f"{next(iter(res.reasons.values()), '')}")
            results[k] = res
            lines = (Path(tmp) / f"w{k}" / checkpoint.CHECKPOINT).read_text().splitlines()[1:]
            run_s = float(np.mean([json.loads(line)["wall_s"] for line in lines]))
            out["clusters"][k] = {"startup_s": t1 - t0, "warm_up_s": t2 - t1, "study_s": t3 - t2,
                                  "runs_per_s": study.n_runs / (t3 - t2), "mean_run_s": run_s,
                                  "client_cpu_s": cpu3 - cpu2}
    base = out["clusters"][sizes[0]]["study_s"]
    print(f"{study.n_runs} runs of {sc.name} ({args.stop:g} s simulated each), "
          f"{len(study.params)} parameters, on {os.cpu_count()} CPUs")
    print(f"{'workers':>7s} {'startup [s]':>12s} {'warm-up [s]':>12s} {'study [s]':>10s} "
          f"{'runs/s':>8s} {'speed-up':>9s} {'run on worker [s]':>18s} {'client CPU [s]':>15s}")
    for k in sizes:
        c = out["clusters"][k]
        c["speed_up"] = base / c["study_s"]
        print(f"{k:7d} {c['startup_s']:12.2f} {c['warm_up_s']:12.2f} {c['study_s']:10.2f} "
              f"{c['runs_per_s']:8.1f} {c['speed_up']:8.2f}x {c['mean_run_s']:18.3f} "
              f"{c['client_cpu_s']:15.2f}")
    ref = results[sizes[0]]
    out["identical"] = all(np.array_equal(r.y, ref.y) and r.indices == ref.indices
                           for r in results.values())
    if len(sizes) > 1:
        print(f"speed-up {sizes[-1]} vs {sizes[0]} worker(s): {out['clusters'][sizes[-1]]['speed_up']:.2f}x "
              f"(target >= 1.8x on 2); outputs and indices identical: {out['identical']}")
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
