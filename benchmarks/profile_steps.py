"""Benchmark: where a communication step's time goes, per unit and in the master.

For fig2 (30 s) and the closed loop ``line`` (20 s), in-process and through the FMUs (and fig2 with
the native plant ``HelixPlantNative``), prints the wall time and the real-time factor of the run loop
(an uninstrumented run, best of ``--repeat``), then, from an instrumented run, the cost of each
unit's ``do_step`` and of its gets and sets (the getters and setters the master prepared, and the
one-off ``get``/``set`` of events) and of the master itself (everything else in the loop), in µs per
communication step.

The units are timed by wrapping their methods with ``perf_counter`` accumulators here, in the
benchmark (the package has no timing hooks): a pool hands the run its units, each wrapped once.
The wrappers' own cost (calibrated on an empty call) is taken off the master's share and printed.

Usage: python benchmarks/profile_steps.py [--repeat 3] [--fig2-stop 30] [--line-stop 20] [--json FILE]
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from collections import defaultdict
from typing import Any, Callable

from helixcosim.control.closedloop import closed_and_open_scenarios
from helixcosim.cosim import loop
from helixcosim.cosim.fileio import write_json
from helixcosim.cosim.fmufiles import ensure_built, fmu_file
from helixcosim.cosim.master import run_scenario
from helixcosim.cosim.scenario import Scenario, load_scenario
from helixcosim.cosim.units import UnitPool


class Accumulators:
    """Seconds and calls per (unit, kind), kind one of "step", "get", "set"."""

    def __init__(self) -> None:
        self.seconds: dict[tuple[str, str], float] = defaultdict(float)
        self.calls: dict[tuple[str, str], int] = defaultdict(int)

    def clear(self) -> None:
        self.seconds.clear()
        self.calls.clear()

    def timed(self, key: tuple[str, str], fn: Callable) -> Callable:
        """``fn`` with its wall time added to ``key``'s accumulator at every call."""
        seconds, calls, clock = self.seconds, self.calls, time.perf_counter

        def wrapper(*args, **kwargs):
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                seconds[key] += clock() - t0
                calls[key] += 1
        return wrapper


def instrument(unit: Any, acc: Accumulators) -> Any:
    """Wrap ``unit``'s do_step, get, set and the getters and setters it makes, and an FMU's bulk
    readers and writers (once per unit)."""
    if getattr(unit, "_profile_steps", False):
        return unit
    n = unit.name
    getter, setter = unit.getter, unit.setter
    unit.do_step = acc.timed((n, "step"), unit.do_step)
    unit.get = acc.timed((n, "get"), unit.get)
    unit.set = acc.timed((n, "set"), unit.set)
    unit.getter = lambda names: acc.timed((n, "get"), getter(names))
    unit.setter = lambda names: acc.timed((n, "set"), setter(names))
    reader, writer = getattr(unit, "real_reader", None), getattr(unit, "real_writer", None)
    if reader is not None:  # an FMU's bulk calls (the master's links and recorder use them)
        def timed_reader(names):
            bulk = reader(names)
            return None if bulk is None else (acc.timed((n, "get"), bulk[0]), bulk[1])
        unit.real_reader = timed_reader
    if writer is not None:
        def timed_writer(names, buf):
            write = writer(names, buf)
            return None if write is None else acc.timed((n, "set"), write)
        unit.real_writer = timed_writer
    unit._profile_steps = True
    return unit


class TimedPool(UnitPool):
    """A pool whose units are instrumented (:func:`instrument`) when they are first handed out."""

    def __init__(self, acc: Accumulators, inprocess: bool):
        super().__init__(fmu_file, inprocess=inprocess)
        self.acc = acc

    def get(self, name: str, fmu: str):
        return instrument(super().get(name, fmu), self.acc)


class LoopTimer:
    """The wall time of :meth:`helixcosim.cosim.loop.SteppingLoop.run` (the run loop, from the first
    row to the last), and the accumulators cleared when it starts (initialisation not counted)."""

    def __init__(self, acc: Accumulators | None = None):
        self.acc, self.seconds, self.n_steps = acc, 0.0, 0
        self._orig = loop.SteppingLoop.run

    def __enter__(self) -> "LoopTimer":
        orig, timer = self._orig, self

        def run(self_loop) -> None:
            if timer.acc is not None:
                timer.acc.clear()
            t0 = time.perf_counter()
            try:
                orig(self_loop)
            finally:
                timer.seconds = time.perf_counter() - t0
                timer.n_steps = self_loop.n_steps
        loop.SteppingLoop.run = run
        return self

    def __exit__(self, *exc) -> None:
        loop.SteppingLoop.run = self._orig


def wrapper_cost(n: int = 200_000) -> float:
    """Seconds a :meth:`Accumulators.timed` wrapper adds to one call (against the bare call)."""
    acc = Accumulators()

    def bare() -> None:
        return None
    wrapped = acc.timed(("x", "step"), bare)
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(n):
            bare()
        t1 = time.perf_counter()
        for _ in range(n):
            wrapped()
        t2 = time.perf_counter()
        best = min(best, ((t2 - t1) - (t1 - t0)) / n)
    return max(best, 0.0)


def with_stop(sc: Scenario, stop: float) -> Scenario:
    return dataclasses.replace(sc, experiment=dataclasses.replace(sc.experiment, stop=stop))


def with_native_plant(sc: Scenario) -> Scenario:
    comps = dict(sc.components)
    comps["plant"] = dataclasses.replace(comps["plant"], fmu="HelixPlantNative")
    return dataclasses.replace(sc, name=f"{sc.name}-native", components=comps)


def cases(fig2_stop: float, line_stop: float) -> list[tuple[str, Scenario, bool]]:
    """(label, scenario, in-process) of every profiled run."""
    fig2 = with_stop(load_scenario("fig2"), fig2_stop)
    line = closed_and_open_scenarios("line", stop=line_stop)[0]["closed"]
    return [("fig2 in-process", fig2, True), ("fig2 FMUs", fig2, False),
            ("fig2 FMUs, native plant", with_native_plant(fig2), False),
            ("line closed in-process", line, True), ("line closed FMUs", line, False)]


def loop_seconds(sc: Scenario, inprocess: bool, repeat: int) -> float:
    """The best wall time of the run loop of ``sc`` over ``repeat`` uninstrumented runs [s]."""
    best = float("inf")
    for _ in range(repeat):
        with LoopTimer() as lt:
            res = run_scenario(sc, inprocess=inprocess)
        if not res.complete:
            raise SystemExit(f"{sc.name}: the run failed: {res.error}")
        best = min(best, lt.seconds)
    return best


def breakdown(sc: Scenario, inprocess: bool, per_call: float) -> dict[str, Any]:
    """One instrumented run: µs per communication step of each unit's step, get and set, and of
    the master (the loop's time less the units' and the wrappers' own)."""
    acc = Accumulators()
    pool = TimedPool(acc, inprocess)
    try:
        run_scenario(sc, inprocess=inprocess, pool=pool)  # warm: the units loaded once
        with LoopTimer(acc) as lt:
            res = run_scenario(sc, inprocess=inprocess, pool=pool)
    finally:
        pool.close()
    if not res.complete:
        raise SystemExit(f"{sc.name}: the instrumented run failed: {res.error}")
    n = lt.n_steps
    units = {}
    for name in sc.components:
        units[name] = {kind: 1e6 * acc.seconds.get((name, kind), 0.0) / n for kind in ("step", "get", "set")}
    wrappers = per_call * sum(acc.calls.values())
    master = lt.seconds - sum(acc.seconds.values()) - wrappers
    return {"n_steps": n, "instrumented_loop_s": lt.seconds, "units_us_per_step": units,
            "master_us_per_step": 1e6 * master / n, "wrappers_us_per_step": 1e6 * wrappers / n,
            "calls_per_step": sum(acc.calls.values()) / n}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fig2-stop", type=float, default=30.0)
    ap.add_argument("--line-stop", type=float, default=20.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    todo = cases(args.fig2_stop, args.line_stop)
    for _, sc, inprocess in todo:  # built outside the timings
        ensure_built([sc], inprocess=inprocess)
    per_call = wrapper_cost()
    doc: dict[str, Any] = {"wrapper_us_per_call": 1e6 * per_call, "runs": {}}
    print(f"(timing wrappers cost {1e6 * per_call:.2f} µs per call, taken off the master's share)")
    for label, sc, inprocess in todo:
        run_scenario(with_stop(sc, min(1.0, sc.experiment.stop)), inprocess=inprocess)  # warm-up
        wall = loop_seconds(sc, inprocess, args.repeat)
        sim = sc.experiment.stop - sc.experiment.start
        row = {"simulated_s": sim, "loop_wall_s": wall, "realtime_factor": sim / wall,
               **breakdown(sc, inprocess, per_call)}
        doc["runs"][label] = row
        print(f"\n{label}: {sim:g} s simulated, run loop {wall:.3f} s = {sim / wall:.1f}x real time, "
              f"{1e6 * wall / row['n_steps']:.1f} µs per step ({row['n_steps']} steps)")
        print(f"  {'unit':12s} {'do_step':>9s} {'get':>8s} {'set':>8s}   [µs per step]")
        for name, c in row["units_us_per_step"].items():
            print(f"  {name:12s} {c['step']:9.1f} {c['get']:8.1f} {c['set']:8.1f}")
        print(f"  {'master':12s} {row['master_us_per_step']:9.1f}   (the wrappers: "
              f"{row['wrappers_us_per_step']:.1f}, {row['calls_per_step']:.1f} calls per step; the "
              f"instrumented loop {1e6 * row['instrumented_loop_s'] / row['n_steps']:.1f} µs per step)")
    if args.json:
        write_json(args.json, doc)
    return doc


if __name__ == "__main__":
    main()
