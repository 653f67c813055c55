"""Benchmark: the study engine, side by side in one run.

1. The same sweep, the same sensitivity study and the same Sobol' study on a local cluster of one
   worker process and of two (target: two workers >= 1.8x one, each).  Each cluster is started and
   warmed up (one run per worker: FMUs extracted, kernels loaded) before the timing; both must give
   bit-identical results.
2. The engine's overhead per run against a bare ``run_scenario`` loop in one process, for the same
   ``--n-overhead`` runs (default 200) of a 0.5 s scenario (target <= 1.15x): the engine on a
   one-worker cluster against a loop that keeps its units in a pool (as a worker does), and the
   engine's serial path (``--workers 1``: in this process, fresh units) against a fresh loop.

"run on worker" is the mean wall time of one run inside its worker: if it grows with the worker
count, the two CPUs are shared with something else and the speed-up is bounded by the free cores.

Usage: python benchmarks/bench_engine.py [--stop 0.5] [--n-sweep 40] [--n-overhead 200] [--json FILE]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from helixcosim.studies import designs, evaluators, gsa, study
from helixcosim.studies.engine import Engine, usable_cpus
from helixcosim.cosim.master import run_scenario
from helixcosim.cosim.scenario import Component, load_scenario
from helixcosim.studies.sensitivity import local_sensitivity


def _short(name: str, stop: float):
    sc = load_scenario(name)
    return dataclasses.replace(sc, experiment=dataclasses.replace(sc.experiment, stop=stop), sweep={})


def _points(sc, n: int):
    """n runs of ``sc``, the field frequency varied from 2 to 5 Hz."""
    out = []
    for f in np.linspace(2.0, 5.0, n):
        comps = dict(sc.components)
        a = comps["actuator"]
        comps["actuator"] = Component(a.name, a.fmu, a.every, {**a.parameters, "f": float(f)})
        out.append(({"actuator.f": float(f)}, dataclasses.replace(sc, components=comps)))
    return out


def _cluster(k: int):
    from distributed import Client, LocalCluster
    import dask
    from helixcosim.studies.engine import LOCAL_CONFIG
    with dask.config.set(LOCAL_CONFIG):  # the engine's own local cluster
        cluster = LocalCluster(n_workers=k, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.ERROR)
    return cluster, Client(cluster)


def _overhead(sc, n: int) -> dict:
    """The engine's overhead per run: ``n`` runs of ``sc`` in a bare loop (fresh units, and with a
    pool), through the engine serially and on one worker, and whether all give the same numbers."""
    many = _points(sc, n)
    a = time.perf_counter()
    bare = [run_scenario(s, point=p) for p, s in many]
    t_bare = time.perf_counter() - a
    from helixcosim.cosim.fmufiles import fmu_file
    from helixcosim.cosim.units import UnitPool
    pool = UnitPool(fmu_file)
    run_scenario(many[0][1], point=many[0][0], pool=pool)  # warm: FMUs extracted once
    a = time.perf_counter()
    pooled = [run_scenario(s, point=p, pool=pool) for p, s in many]
    t_pooled = time.perf_counter() - a
    pool.close()
    a = time.perf_counter()
    serial = study.run_many(many, workers=1)
    t_serial = time.perf_counter() - a
    cluster, client = _cluster(1)
    eng = Engine(client=client)
    try:
        study.run_many(many[:1], engine=eng)
        a = time.perf_counter()
        on1 = study.run_many(many, engine=eng)
        t_one = time.perf_counter() - a
    finally:
        eng.close()
        client.close()
        cluster.close()
    same = all(np.array_equal(b.columns["plant.x"], s.columns["plant.x"])
               and np.array_equal(b.columns["plant.x"], o.columns["plant.x"])
               for b, s, o in zip(bare, serial, on1))
    same &= all(np.array_equal(b.columns["plant.x"], q.columns["plant.x"]) for b, q in zip(bare, pooled))
    return {"n_runs": n, "bare_loop_s": t_bare,
            "bare_pooled_loop_s": t_pooled,
            "engine_serial_s": t_serial, "engine_one_worker_s": t_one,
            "ratio_serial": t_serial / t_bare, "ratio_one_worker": t_one / t_bare,
            "ratio_one_worker_vs_pooled": t_one / t_pooled,
            "identical_results": same}


def _print(doc: dict) -> None:
    """The benchmark's table and lines on stdout."""
    print(f"{'workers':>8s} {'sweep s':>9s} {'sens s':>8s} {'gsa s':>8s} {'run on worker s':>16s}")
    for k, c in doc["clusters"].items():
        print(f"{k:8d} {c['sweep_s']:9.2f} {c['sensitivity_s']:8.2f} {c['gsa_s']:8.2f} "
              f"{c['sweep_run_on_worker_s']:16.3f}")
    print("speed-up 2 vs 1: " + ", ".join(f"{w} {v:.2f}x" for w, v in doc["speedup"].items())
          + f"; identical results: {doc.get('identical_results')}")
    o = doc["overhead"]
    print(f"{o['n_runs']} runs: bare loop {o['bare_loop_s']:.2f} s (fresh units; with a pool "
          f"{o['bare_pooled_loop_s']:.2f} s), engine serial {o['engine_serial_s']:.2f} s "
          f"({o['ratio_serial']:.3f}x the fresh loop), engine on one worker {o['engine_one_worker_s']:.2f} s "
          f"({o['ratio_one_worker_vs_pooled']:.3f}x the pooled loop); identical: {o['identical_results']}")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=0.5, help="simulated time of each run [s]")
    ap.add_argument("--n-sweep", type=int, default=40)
    ap.add_argument("--n-gsa", type=int, default=8, help="Sobol' base sample (runs = N (D + 2))")
    ap.add_argument("--n-overhead", type=int, default=200)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    sc = _short("fig2", args.stop)
    pts = _points(sc, args.n_sweep)
    sens_sc = _short("fig5", args.stop)
    gstudy = designs.Study("sobol", designs.parse_params("actuator.f=3:7,plant.eta1=3:8"), args.n_gsa,
                           "mean_speed", seed=0)
    ev = evaluators.ScenarioEvaluator(sc, tuple(gstudy.names), "mean_speed", t_skip=0.1).resolved()
    study.run_many(pts[:1], workers=1)  # builds the FMUs outside the timings
    doc: dict = {"cpus": usable_cpus(), "simulated_s_per_run": args.stop, "clusters": {}}
    ref: dict = {}
    with tempfile.TemporaryDirectory(prefix="bench_engine_") as tmp:
        for k in (1, 2):
            t0 = time.perf_counter()
            cluster, client = _cluster(k)
            eng = Engine(client=client)
            study.run_many(pts[:k], engine=eng)  # warm-up: one run per worker, for each kind
            evaluators.warm_up(client, ev, [5.0, 5.5])
            t1 = time.perf_counter()
            row: dict = {"startup_and_warm_up_s": t1 - t0}
            try:
                a = time.perf_counter()
                res = study.run_many(pts, engine=eng)
                row["sweep_s"] = time.perf_counter() - a
                row["sweep_run_on_worker_s"] = float(np.mean([r.wall_time for r in res]))
                a = time.perf_counter()
                sens = local_sensitivity(sens_sc, ("f", "p", "moment", "eta1"), engine=eng)
                row["sensitivity_s"] = time.perf_counter() - a
                a = time.perf_counter()
                g = gsa.run_study(gstudy, ev, Path(tmp) / f"gsa{k}", engine=eng)
                row["gsa_s"] = time.perf_counter() - a
            finally:
                eng.close()
                client.close()
                cluster.close()
            doc["clusters"][k] = row
            out = ([r.columns["plant.x"] for r in res], np.stack([sens.fd[e] for e in sorted(sens.fd)]), g.y)
            if ref:
                same = all(np.array_equal(x, y) for x, y in zip(ref["sweep"], out[0]))
                same &= bool(np.array_equal(ref["sens"], out[1], equal_nan=True))
                same &= bool(np.array_equal(ref["gsa"], out[2], equal_nan=True))
                doc["identical_results"] = same
            ref = {"sweep": out[0], "sens": out[1], "gsa": out[2]}
        c1, c2 = doc["clusters"][1], doc["clusters"][2]
        doc["speedup"] = {w: c1[f"{w}_s"] / c2[f"{w}_s"] for w in ("sweep", "sensitivity", "gsa")}

        # 2. overhead per run
        doc["overhead"] = _overhead(sc, args.n_overhead)
    _print(doc)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2, default=float))
    return doc


if __name__ == "__main__":
    main()
