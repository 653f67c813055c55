"""Benchmark: wall time per closed-loop step of each controller (PID, LQR, LQR with the
Kalman filter, MPC) beside the plant FMU's step, side by side in one run (the controllers'
runs interleaved, best of ``--repeat`` per controller by mean controller step).

Every unit's ``do_step`` is timed (perf_counter) inside the real co-simulation of ``line``
through the FMUs (plant, actuator, tracker as FMUs; the controller a python unit, as in
``helixcosim closed-loop``).  The controller steps once per camera period (1/60 s = 16.7 ms
simulated); the plant every base step h (1/120 s), i.e. twice per camera period.  "Loop per
frame" is the wall time of all units' steps per camera period: below 16.7 ms the loop keeps up
with the cameras.  ``--slow-mpc`` adds the MPC with python-control's problem as built (finite
differences through simulations, ``mpc_fast = false``).

Usage: python benchmarks/bench_controllers.py [--stop 10] [--repeat 2] [--slow-mpc] [--json F]
"""
from __future__ import annotations

import argparse
import time
from collections import defaultdict
from dataclasses import replace

import numpy as np

from helixcosim.control import controllers as control
from helixcosim.control.closedloop import closed_and_open_scenarios
from helixcosim.cosim.fileio import write_json
from helixcosim.cosim.fmufiles import fmu_file
from helixcosim.cosim.master import run_scenario
from helixcosim.cosim.units import FmuUnit

CASES = {"PID": ("pid", {}), "LQR": ("lqr", {}), "LQR + Kalman": ("lqr", {"controller.kalman": True}),
         "MPC (+ Kalman)": ("mpc", {})}
SLOW = {"MPC, control.optimal as built": ("mpc", {"controller.mpc_fast": False})}

_times: dict[str, list[float]] = defaultdict(list)
_depth: dict[int, int] = defaultdict(int)


def _timed(fn):
    def do_step(self, t, h):
        key = id(self)
        _depth[key] += 1
        t0 = time.perf_counter()
        try:
            return fn(self, t, h)
        finally:
            _depth[key] -= 1
            if _depth[key] == 0:   # an overriding do_step calling super() is timed once
                _times[self.name].append(time.perf_counter() - t0)
    return do_step


def _instrument() -> None:
    for cls in (FmuUnit, control.ControllerUnit, control.MpcUnit):
        cls.do_step = _timed(cls.__dict__["do_step"])


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="line")
    ap.add_argument("--stop", type=float, default=10.0, help="simulated time [s] (default 10)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--slow-mpc", action="store_true", help="also the MPC as python-control builds it")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    _instrument()
    cases = {**CASES, **(SLOW if args.slow_mpc else {})}
    scen = {}
    for label, (ctl, ov) in cases.items():
        sc = closed_and_open_scenarios(args.scenario, ctl, args.stop, ov)[0]["closed"]
        scen[label] = sc
    for c in next(iter(scen.values())).components.values():
        if not c.fmu.startswith("python:"):
            fmu_file(c.fmu)   # built before any timing
    run_scenario(replace(scen["PID"], experiment=replace(scen["PID"].experiment, stop=0.5)))  # warm-up
    best: dict[str, dict] = {}
    for _ in range(args.repeat):
        for label, sc in scen.items():
            _times.clear()
            t0 = time.perf_counter()
            r = run_scenario(sc)
            wall = time.perf_counter() - t0
            if not r.complete:
                raise SystemExit(f"{label}: the run failed: {r.error}")
            h, every = sc.experiment.step, sc.components["controller"].every
            ctl = np.array(_times["controller"])
            row = {"controller_ms_mean": ctl.mean() * 1e3, "controller_ms_median": float(np.median(ctl)) * 1e3,
                   "controller_ms_p95": float(np.percentile(ctl, 95)) * 1e3,
                   "controller_steps": int(ctl.size), "sat_angle": float(r.columns["controller.sat_angle"][-1])}
            for u in ("plant", "actuator", "tracker"):
                row[f"{u}_ms_mean"] = float(np.mean(_times[u])) * 1e3
            n_frames = ctl.size
            row["loop_per_frame_ms"] = sum(np.sum(v) for v in _times.values()) / n_frames * 1e3
            row["run_wall_s"] = wall
            row["real_time_factor"] = wall / sc.experiment.stop
            row["camera_period_ms"] = every * h * 1e3
            row["plant_step_h_ms"] = h * 1e3
            if label not in best or row["controller_ms_mean"] < best[label]["controller_ms_mean"]:
                best[label] = row
    print(f"line, {args.stop:g} s simulated, best of {args.repeat}; camera period "
          f"{best['PID']['camera_period_ms']:.1f} ms, plant step h = {best['PID']['plant_step_h_ms']:.2f} ms "
          "(2 plant steps per frame)")
    head = (f"{'controller':32s} {'ctrl step [ms]':>15s} {'p95':>7s} {'plant FMU step':>15s} "
            f"{'actuator':>9s} {'tracker':>8s} {'loop/frame':>11s} {'x real time':>11s} {'clips':>6s}")
    print(head)
    for label, r in best.items():
        print(f"{label:32s} {r['controller_ms_mean']:15.3f} {r['controller_ms_p95']:7.2f} "
              f"{r['plant_ms_mean']:15.3f} {r['actuator_ms_mean']:9.3f} {r['tracker_ms_mean']:8.3f} "
              f"{r['loop_per_frame_ms']:11.2f} {r['real_time_factor']:11.2f} {r['sat_angle']:6.0f}")
    out = {"scenario": args.scenario, "simulated_s": args.stop, "repeat": args.repeat, "cases": best}
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
