"""Worker-side pools of FMU instances: each study worker process keeps one pool per (FMU files,
mode) for its lifetime, so FMUs are extracted once per worker and reset between runs."""
from __future__ import annotations

import atexit
import os
import threading
from collections import Counter
from pathlib import Path
from typing import Any, Mapping

__all__ = ["POOL_LOCK", "worker_pool", "count_run", "pool_stats", "close_pools"]

# (the engine's worker plugin, helixcosim.studies.daskplugin.WorkerPlugin, frees them when a worker closes)

# ------------------------------------------------------------- worker-side pools
_POOLS: dict[tuple, Any] = {}
#: held while a pool's units run or close: a pool is not thread-safe (and FMUs in one process share
#: one interpreter)
POOL_LOCK = threading.Lock()
_STATS: Counter = Counter()


class _Resolver:
    """The pool's ``fmu_file``: the client-resolved path if this worker sees it, else a
    build of its own; counts every FMU extraction (:func:`pool_stats`)."""

    def __init__(self, paths: Mapping[str, str], fmu_dir: str | None):
        self.paths, self.fmu_dir = dict(paths), fmu_dir

    def __call__(self, model: str) -> Path:
        _STATS["extractions"] += 1
        p = self.paths.get(model)
        if p is not None and Path(p).is_file():
            return Path(p)
        from helixcosim.cosim.fmufiles import fmu_file
        return fmu_file(model, Path(self.fmu_dir) if self.fmu_dir else None)


def worker_pool(paths: Mapping[str, str], inprocess: bool = False, fmu_dir: str | None = None):
    """This process's :class:`~helixcosim.cosim.units.UnitPool` for these FMU files (created once).

    Parameters
    ----------
    paths : mapping of str to str
        Component ``fmu`` entry -> resolved ``.fmu`` path.
    inprocess : bool
        Pool in-process slave instances instead of FMUs.
    fmu_dir : str, optional
        Where a worker that cannot see ``paths`` builds the FMUs.
    """
    from helixcosim.cosim.units import UnitPool
    key = (tuple(sorted(paths.items())), bool(inprocess), fmu_dir)
    pool = _POOLS.get(key)
    if pool is None:
        pool = _POOLS[key] = UnitPool(_Resolver(paths, fmu_dir), inprocess=inprocess)
        _STATS["pools"] += 1
    return pool


def count_run() -> None:
    """Count one run on this process's pools (the ``runs`` of :func:`pool_stats`)."""
    _STATS["runs"] += 1


def pool_stats() -> dict[str, Any]:
    """This process's pools: ``pid``, ``pools`` created, FMU ``extractions``, ``runs``."""
    return {"pid": os.getpid(), "pools": _STATS["pools"], "extractions": _STATS["extractions"],
            "runs": _STATS["runs"], "live_pools": len(_POOLS)}


def close_pools() -> None:
    """Free every pooled unit of this process (worker teardown, interpreter exit)."""
    with POOL_LOCK:
        for pool in _POOLS.values():
            pool.close()
        _POOLS.clear()


atexit.register(close_pools)
