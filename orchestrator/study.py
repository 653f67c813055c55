"""Sweeps: one run per point of a scenario's grid, in parallel worker processes."""
from __future__ import annotations

import multiprocessing as mp
import re
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Callable

from .master import RunResult, run_scenario
from .scenario import Scenario

__all__ = ["run_sweep", "run_many", "point_label", "write_sweep"]


def point_label(point: dict[str, Any]) -> str:
    """A folder-safe label of a sweep point, e.g. ``actuator.f=3_plant.eta2=9``."""
    if not point:
        return "run"
    return re.sub(r"[^A-Za-z0-9_.=-]", "_", "_".join(f"{k}={v:g}" for k, v in point.items()))


def _run_point(args) -> RunResult:
    point, scenario, kwargs = args
    return run_scenario(scenario, point=point, **kwargs)


def run_sweep(scenario: Scenario, jobs: int = 1, progress: Callable[[int, int], None] | None = None,
              **kwargs) -> list[RunResult]:
    """Run every point of ``scenario.runs()``; with ``jobs`` > 1 in that many processes (spawned,
    so no FMU is ever shared across a fork).  Results come back in grid order; a failed point is
    a result with ``complete = False`` and its error, never an exception."""
    return run_many(scenario.runs(), jobs, progress, **kwargs)


def run_many(points: list[tuple[dict[str, Any], Scenario]], jobs: int = 1,
             progress: Callable[[int, int], None] | None = None, **kwargs) -> list[RunResult]:
    """Run a list of (point, scenario) pairs, in ``jobs`` spawned processes if > 1 (see
    :func:`run_sweep`); keyword arguments go to :func:`~orchestrator.master.run_scenario`."""
    runs = [(point, sc, kwargs) for point, sc in points]
    out: list[RunResult] = []
    if jobs <= 1 or len(runs) == 1:
        for i, r in enumerate(runs):
            out.append(_run_point(r))
            if progress:
                progress(i + 1, len(runs))
        return out
    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        for i, res in enumerate(pool.map(_run_point, runs)):
            out.append(res)
            if progress:
                progress(i + 1, len(runs))
    return out


def write_sweep(results: list[RunResult], out: Path) -> list[Path]:
    """Write each point's results into ``out/<point label>/``."""
    return [r.write(Path(out) / point_label(r.point))["summary"] for r in results]
