"""Long file: the engine's client side and the worker side whose reports it reads belong together.

The study engine: the one place where the runs of every multi-run command are scheduled.

Sweeps (``run`` with a ``[sweep]``), the finite-difference runs of ``sensitivity``, the grids of
``reproduce`` and the Sobol'/Morris designs of ``gsa`` all hand their runs to :class:`Engine`:

- **where**: a dask.distributed ``LocalCluster`` of single-thread worker processes on this
  machine (``workers``, default :func:`usable_cpus`), or an existing cluster (``scheduler``,
  e.g. ``tcp://10.0.0.5:8786``, started with ``dask scheduler`` / ``dask worker`` or
  dask-jobqueue).  One worker, no scheduler: the runs go one after the other in this process
  (no cluster to start; the run's own wall-clock alarm works there).  Every pythonfmu FMU in a
  process shares one interpreter, so a worker has one thread; each worker keeps its pool of
  FMU instances for its lifetime (:func:`helixcosim.studies.pools.worker_pool`), freed by
  :class:`helixcosim.studies.daskplugin.WorkerPlugin` when it closes;
- **stalls and deaths**: a run still going ``limit`` x 1.1 + :data:`KILL_GRACE` s after its
  first step (the per-run ``timeout``; a call that never returns, e.g. in compiled code), or
  still loading and initialising its units :data:`~helixcosim.cosim.master.LOAD_TIMEOUT` x 1.1 + :data:`KILL_GRACE` s
  after it began (a cold start on a loaded machine is not run time: it has this budget), is
  recorded as failed with the unit, call and simulated time it was in and the rows it had
  recorded (when its worker still answers), its task cancelled and its worker restarted by its
  nanny; a run whose worker dies is recorded the same way, from the worker's last report.  The
  study goes on.  The workers report the runs in progress to the scheduler twice a second
  (:data:`EVENT_TOPIC`), which is how the client knows where a run is even when its worker
  stops answering;
- **order and determinism**: results are handed back by task index; the same tasks give the
  same numbers wherever they ran (tests compare a two-worker command-line cluster with local
  runs bit for bit).

The checkpoint and the progress display are in :mod:`helixcosim.studies.checkpoint` and
:class:`Progress`; the designs (sweep grid, finite differences, Sobol'/Morris) are the
callers'.
"""
from __future__ import annotations

import logging
import os
import sys
import threading
import time as _time
from collections.abc import Callable, Sequence
from typing import Any

from helixcosim.cosim.interrupts import check

__all__ = ["Engine", "EngineError", "Progress", "usable_cpus", "KILL_GRACE", "EVENT_TOPIC", "CHUNK_SECONDS",
           "MAX_CHUNK"]

#: seconds (plus 10 % of the limit) a run gets past its timeout before its worker is restarted:
#: the run normally ends itself at the timeout (it is checked after every call)
KILL_GRACE = 2.0
#: the scheduler event topic on which workers report their runs in progress
EVENT_TOPIC = "helixcosim-running"
_REPORT_MS = 500
#: the wall time [s] of the work a chunk of short tasks is made of (``chunking`` of
#: :meth:`Engine.run`): a Dask task costs a few ms of scheduling, shared by the runs of a chunk
CHUNK_SECONDS = 0.25
#: the most tasks in one chunk
MAX_CHUNK = 16
#: the Dask configuration of the engine's local cluster (set the same on a cluster of your own)
LOCAL_CONFIG = {"distributed.scheduler.allowed-failures": 0,
                "distributed.worker.profile.enabled": False}


class EngineError(ValueError):
    """A bad engine option (worker count, scheduler address): a usage error."""


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; the CPU count where there is none)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def check_workers(workers: Any) -> int:
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise EngineError(f"--workers {workers!r} must be an integer >= 1")
    return workers


def check_scheduler(scheduler: Any) -> str:
    """A scheduler address must be ``tcp://host:port`` (or ``tls://``, ``inproc://``,
    ``ucx://``), or ``host:port``."""
    s = str(scheduler).strip()
    import re
    if not re.fullmatch(r"(?:(?:tcp|tls|ucx|inproc)://)?[A-Za-z0-9_.\-\[\]:]+:\d{1,5}(?:/[\w.\-]*)?", s):
        raise EngineError(f"--scheduler {scheduler!r} is not a scheduler address "
                          "(tcp://HOST:PORT, as `dask scheduler` prints)")
    return s


def check_options(workers: Any = None, scheduler: Any = None, timeout: Any = None) -> dict[str, Any]:
    """The engine's command-line options (``--workers``, ``--scheduler``, ``--timeout``) checked,
    as the keywords of :func:`helixcosim.studies.study.run_many`; an :class:`EngineError` names a bad one."""
    if workers is not None:
        check_workers(workers)
    if scheduler is not None:
        check_scheduler(scheduler)
    if timeout is not None and not (timeout > 0 and timeout != float("inf")):
        raise EngineError(f"--timeout {timeout!r} must be a positive number of seconds")
    return {"workers": workers, "scheduler": scheduler, "timeout": timeout}


# ------------------------------------------------------------------ worker side
_RUNNING: dict[tuple[str, int], dict[str, Any]] = {}
_RUN_LOCK = threading.Lock()


class _Monitor:
    """The run's window for the engine: ``where`` (unit, call, step) and, when asked, the rows.

    With the engine's scratch folder visible here (a local cluster, or a shared file system)
    both go to files in it as they change: ``<i>.where`` (3 int64, memory-mapped) and
    ``<i>.names`` / ``<i>.rows`` (float64 rows, flushed one by one), which the client reads when
    this process dies or stops answering.  Elsewhere they stay in memory (rows fetched from a
    worker that still answers)."""

    def __init__(self, rec: dict[str, Any], keep_rows: bool, scratch: str | None = None,
                 i: int = 0):
        self._rec, self._fh, self._base = rec, None, None
        self._mm = None
        if scratch and os.path.isdir(scratch):
            import ctypes
            import mmap
            self._base = os.path.join(scratch, str(i))
            for ext in (".names", ".rows"):  # a run again (its chunk failed): not the old rows
                try:
                    os.unlink(self._base + ext)
                except OSError:
                    pass
            with open(self._base + ".where", "w+b") as fh:
                fh.write(b"\0" * 24)
                fh.flush()
                self._mm = mmap.mmap(fh.fileno(), 24)
            # a ctypes view: item assignment costs ~0.1 us (a numpy memmap's, ~1 us, slowed
            # a 0.1 s run by 20 %)
            w = (ctypes.c_int64 * 3).from_buffer(self._mm)
            w[0], w[1], w[2] = rec["where"]
            rec["where"] = w
        self.where = rec["where"]
        if not keep_rows:
            self.row = None

    def started(self) -> None:
        """The run's units are loaded and initialised: its run clock starts now (the parent's
        kill timer counts the run's ``limit`` from here, the loading had :data:`~helixcosim.cosim.master.LOAD_TIMEOUT`)."""
        self._rec["start"] = _time.time()
        self._rec["phase"] = 1

    def row(self, names, row) -> None:  # replaced by None when the rows are not kept
        if self._base is not None:
            import numpy as np
            if self._fh is None:
                import json
                with open(self._base + ".names", "w") as fh:
                    json.dump(list(names), fh)
                self._fh = open(self._base + ".rows", "ab")
            self._fh.write(np.asarray(row, dtype=np.float64).tobytes())
            self._fh.flush()
            return
        if self._rec.get("names") is None:
            self._rec["names"] = list(names)
        self._rec["rows"].append(list(row))

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
        if self._base is not None:
            self.where = self._rec["where"] = list(map(int, self.where))
            if self._mm is not None:
                try:
                    self._mm.close()
                except BufferError:  # a view still held: closed when it is collected
                    pass
            for ext in (".where", ".names", ".rows"):
                try:
                    os.unlink(self._base + ext)
                except OSError:
                    pass


def _task(fn: Callable, token: str, i: int, payload: Any, keep_rows: bool,
          scratch: str | None = None) -> Any:
    """Run ``fn(payload, monitor)`` on a worker, registered as in progress meanwhile."""
    rec = {"i": i, "start": _time.time(), "phase": 0, "where": [-1, 0, 0], "names": None, "rows": []}
    mon = _Monitor(rec, keep_rows, scratch, i)
    with _RUN_LOCK:
        _RUNNING[(token, i)] = rec
    try:
        return fn(payload, mon)
    finally:
        with _RUN_LOCK:
            _RUNNING.pop((token, i), None)
        mon.close()


def _chunk_task(fn: Callable, token: str, indices: Sequence[int], payloads: Sequence[Any],
                keep_rows: Sequence[bool], scratch: str | None = None) -> list[tuple[Any, float]]:
    """Several runs in one task, one after the other, each registered as itself (its own monitor,
    scratch files and in-progress record, as :func:`_task`): [(result, seconds on this worker)],
    in the order of ``indices``."""
    out = []
    for i, payload, keep in zip(indices, payloads, keep_rows):
        t0 = _time.perf_counter()
        res = _task(fn, token, i, payload, keep, scratch)
        out.append((res, _time.perf_counter() - t0))
    return out


def _from_scratch(scratch: str | None, i: int):
    """(where, rows) a dead or stalled run left in the scratch folder, each None if absent."""
    if not scratch:
        return None, None
    import json
    import numpy as np
    base = os.path.join(scratch, str(i))
    where = rows = None
    try:
        where = [int(v) for v in np.fromfile(base + ".where", dtype=np.int64)[:3]]
    except (OSError, ValueError):
        pass
    try:
        with open(base + ".names") as fh:
            names = json.load(fh)
        data = np.fromfile(base + ".rows", dtype=np.float64)
        k = len(names)
        if k and data.size >= k:
            rows = (names, data[: (data.size // k) * k].reshape(-1, k).tolist())
    except (OSError, ValueError):
        pass
    return where, rows


def _snapshot() -> list[dict[str, Any]]:
    now = _time.time()
    with _RUN_LOCK:
        return [{"token": t, "i": i, "elapsed": now - r["start"], "phase": r.get("phase", 1),
                 "where": [int(v) for v in r["where"]]} for (t, i), r in _RUNNING.items()]


def _rows_of(token: str, i: int) -> tuple[list[str], list[list[float]]] | None:
    """The rows a run in progress on this worker has recorded (asked for before a restart)."""
    with _RUN_LOCK:
        r = _RUNNING.get((token, i))
        return None if r is None or r["names"] is None else (list(r["names"]), [list(x) for x in r["rows"]])


# ------------------------------------------------------------------ progress
class Progress:
    """One line on stderr: ``label [####....] done/total, rate /s, ETA`` (and failures),
    refreshed at most every 0.2 s; the final call ends the line."""

    def __init__(self, label: str, quiet: bool = False, stream=None):
        self.label, self.quiet = label, quiet
        self.stream = stream if stream is not None else sys.stderr
        self._last, self._t0, self._k0 = 0.0, None, 0

    def __call__(self, done: int, total: int, failed: int = 0) -> None:
        now = _time.monotonic()
        if self._t0 is None:
            self._t0, self._k0 = now, done
        if self.quiet or (now - self._last < 0.2 and done < total):
            return
        self._last = now
        width = 30
        k = int(width * done / total) if total else width
        rate = (done - self._k0) / (now - self._t0) if now > self._t0 else 0.0
        eta = f", ETA {(total - done) / rate:.0f} s" if rate > 0 and done < total else ""
        self.stream.write(f"\r{self.label} [{'#' * k}{'.' * (width - k)}] {done}/{total}"
                          + (f", {rate:.3g}/s" if rate > 0 else "") + eta
                          + (f", {failed} failed" if failed else "") + "   ")
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()


# ------------------------------------------------------------------ the engine
class Engine:
    """Where a study's runs go (see the module's docstring).

    Parameters
    ----------
    workers : int, optional
        Worker processes of the local cluster (default :func:`usable_cpus`); 1 without a
        scheduler: the runs go in this process.
    scheduler : str, optional
        Use the cluster of this scheduler instead (its workers need helixcosim installed).
    client : distributed.Client, optional
        Use this client (not closed here).
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None, client=None):
        self.workers = check_workers(usable_cpus() if workers is None else workers)
        self.scheduler = None if scheduler is None else check_scheduler(scheduler)
        self._client, self._owned = client, []
        self.serial = client is None and self.scheduler is None and self.workers == 1
        self.token = f"{os.getpid()}-{id(self):x}-{_time.time_ns()}"
        self.log: list[str] = []
        self._scratch: str | None = None

    # -- the cluster
    @property
    def client(self):
        if self._client is None:
            self._client = self._open()
        return self._client

    def _open(self):
        import dask
        from distributed import Client, LocalCluster
        _quiet_dask_logs()
        if self.scheduler is not None:
            try:
                c = Client(self.scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise EngineError(f"--scheduler {self.scheduler!r}: cannot connect ({exc})") from None
            self._owned.append(c)
        else:
            # a run that kills its worker is a failed run, not one to retry on the next worker;
            # no statistical profiler in the workers (it samples every thread's stack every 10 ms,
            # taking the GIL from the runs: 20-40 % of a short run's time)
            with dask.config.set(LOCAL_CONFIG):
                cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=None,
                                       # CRITICAL: a worker's heartbeat racing the cluster's
                                       # shutdown on a loaded machine logs an ERROR traceback
                                       # ("Failed to communicate with scheduler") on the user's
                                       # terminal; the engine reports every run's failure itself
                                       silence_logs=logging.CRITICAL)
            c = Client(cluster)
            self._owned += [c, cluster]
        try:
            from helixcosim.studies.daskplugin import WorkerPlugin
            c.register_plugin(WorkerPlugin(_snapshot, EVENT_TOPIC, _REPORT_MS), name=WorkerPlugin.name)
        except Exception as exc:  # noqa: BLE001 - then stalls are found only by the timeout
            self.log.append(f"worker plugin not registered: {exc}")
        return c

    def n_slots(self) -> int:
        if self.serial:
            return 1
        try:
            return max(1, sum(self.client.nthreads().values()))
        except Exception:  # noqa: BLE001
            return 1

    def close(self) -> None:
        if self._scratch is not None:
            import shutil
            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None
        for thing in self._owned:  # the client first, then its cluster (no closed-comm noise)
            try:
                thing.close()
            except Exception:  # noqa: BLE001
                pass
        self._owned.clear()
        self._client = None

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the runs
    def run(self, fn: Callable, tasks: Sequence[Any], *, limits: Sequence[float | None] | None = None,
            done: Callable[[int, Any], None], lost: Callable[[int, list[int], str, Any], Any],
            window: int | None = None, keep_rows: bool = False, broadcast: Any = None,
            chunking: bool = False) -> None:
        """Run ``fn(task, monitor)`` for every task; call ``done(i, result)`` as each completes
        (in completion order).

        Parameters
        ----------
        fn : callable(task, monitor) -> result
            Module-level (it is pickled to the workers); ``monitor.where`` is the run's
            [unit index, call code, step] and ``monitor.row(names, row)`` (or None) records rows.
        tasks : sequence
        limits : sequence of float or None, optional
            Per-task wall-clock limit [s] after which a stalled task is failed and its worker
            restarted (None: no limit), counted from the run's first step when the task's
            monitor says so (``started()``), before that the load budget :data:`~helixcosim.cosim.master.LOAD_TIMEOUT`.
        done : callable(i, result)
        lost : callable(i, where, why, rows) -> result
            The result of a task whose worker died or was restarted (``rows`` is
            (names, rows) or None); handed to ``done`` like any other.
        window : int, optional
            Tasks kept in flight (default 2 per worker thread).
        keep_rows : bool
            Keep each run's rows on its worker too, so a stalled run's rows can be fetched.
        chunking : bool
            On a cluster, hand short tasks out several at a time (:class:`_ClusterRun`: about
            :data:`CHUNK_SECONDS` of work per Dask task, measured on the first ones, at most
            :data:`MAX_CHUNK`), so that the scheduler's cost per task is shared.  Each task still
            runs, is watched and is reported as itself; the tasks of a chunk that failed on the
            cluster are run again one by one, so that the one that failed is reported as itself.
        """
        n = len(tasks)
        limits = list(limits) if limits is not None else [None] * n
        if self.serial:
            for i, t in enumerate(tasks):
                check()
                done(i, _task(fn, self.token, i, t, False))  # no scratch: nothing to recover here
            return
        from distributed import wait
        from distributed.client import FIRST_COMPLETED
        cl = self.client
        if self._scratch is None:
            import tempfile
            self._scratch = tempfile.mkdtemp(prefix="helixcosim_engine_")
        batch = _ClusterRun(self, cl, fn, tasks, limits, done, lost, keep_rows, chunking, self.n_slots())
        batch.fill(window or 2 * self.n_slots())
        last_poll = 0.0
        any_limit = any(x is not None for x in limits)
        try:
            while batch.futures:
                check()  # a signal: the finally below cancels what is in flight
                try:
                    ready = wait(list(batch.futures), timeout=0.5, return_when=FIRST_COMPLETED).done
                except TimeoutError:
                    ready = ()
                for f in ready:
                    batch.collect(f)
                now = _time.monotonic()
                if now - last_poll >= 0.5:
                    last_poll = now
                    self._track(batch.seen, now)
                    if any_limit:
                        batch.fail_overdue(now)
        finally:
            batch.cancel()

    def _track(self, seen: dict, now: float) -> None:
        """Update ``seen`` from the workers' latest reports of their runs in progress."""
        try:
            events = self.client.get_events(EVENT_TOPIC)
        except Exception:  # noqa: BLE001
            return
        latest: dict[str, dict] = {}
        for _, msg in events[-200:]:
            if isinstance(msg, dict) and "worker" in msg:
                latest[msg["worker"]] = msg
        for addr, msg in latest.items():
            for r in msg.get("running", ()):
                if r.get("token") != self.token:
                    continue
                i = int(r["i"])
                prev = seen.get(i)
                phase = int(r.get("phase", 1))
                start = (prev[0] if prev is not None and prev[1] == addr and prev[3] == phase
                         else now - float(r["elapsed"]))
                seen[i] = (start, addr, list(r["where"]), phase)

    def _fetch_rows(self, addr: str, i: int):
        """The rows of a stalled run, if its worker still answers within 5 s."""
        box: list[Any] = [None]

        def ask() -> None:
            try:
                box[0] = self.client.run(_rows_of, self.token, i, workers=[addr]).get(addr)
            except Exception:  # noqa: BLE001
                box[0] = None

        t = threading.Thread(target=ask, daemon=True)
        t.start()
        t.join(5.0)
        return box[0]

    def _restart(self, addr: str) -> None:
        try:
            self.client.restart_workers([addr], timeout=60, raise_for_error=False)
        except Exception as exc:  # noqa: BLE001 - the scheduler then loses it by itself
            self.log.append(f"restart of {addr} failed: {exc}")


class _ClusterRun:
    """One :meth:`Engine.run` on a cluster: the tasks in flight (``futures``: future -> the task
    indices of its chunk, one or several), those finished, where each run is (``seen``: i ->
    (start of its phase on our clock, worker, where, phase: 0 loading, 1 running)), and what to do
    as they end.

    With ``chunking`` the first tasks go one per Dask task; from their wall times on the workers
    the next ones go in chunks of about :data:`CHUNK_SECONDS` (at most :data:`MAX_CHUNK`, and no
    more than an even share of what is left per slot).  A chunk that failed on the cluster (its
    worker died, a task raised) has its unfinished tasks queued again one by one: the failing one
    then fails alone and is reported as itself.  A stalled task of a chunk (the one of its tasks
    that started last) is failed as before, and the rest of its chunk queued again one by one.
    A task lost before it started (queued on a worker that another task killed) is queued once
    more instead of being failed."""

    def __init__(self, engine: Engine, client, fn: Callable, tasks: Sequence[Any],
                 limits: list[float | None], done: Callable[[int, Any], None],
                 lost: Callable[[int, list[int], str, Any], Any], keep_rows: bool,
                 chunking: bool = False, slots: int = 1):
        self.engine, self.client, self.fn, self.tasks, self.limits = engine, client, fn, tasks, limits
        self.done, self.lost, self.keep_rows = done, lost, keep_rows
        self.chunking, self.slots = chunking, max(1, slots)
        self.scratch = engine._scratch
        self.queue: list[int] = list(range(len(tasks)))[::-1]  # popped from the end
        self.singles: set[int] = set()  # queued again after their chunk failed: alone from now on
        self.retried: set[int] = set()  # lost on the cluster before they started: queued once more
        self.futures: dict[Any, list[int]] = {}
        self.finished: set[int] = set()
        self.seen: dict[int, tuple[float, str, list[int], int]] = {}
        self._measured = [0, 0.0]  # tasks timed on the workers, their seconds
        self._n_submitted = 0

    def chunk_size(self) -> int:
        """How many queued tasks the next Dask task takes (1 until some were timed)."""
        n, secs = self._measured
        if not self.chunking or n == 0 or not self.queue or self.queue[-1] in self.singles:
            return 1
        per_task = max(secs / n, 1e-6)
        share = -(-len(self.queue) // self.slots)  # ceil: the rest spread over the slots
        return max(1, min(MAX_CHUNK, int(CHUNK_SECONDS / per_task), share))

    def submit(self, indices: list[int]) -> None:
        """Submit the tasks ``indices`` to the cluster as one Dask task."""
        keep = [bool(self.keep_rows and self.limits[i] is not None) for i in indices]
        self._n_submitted += 1
        f = self.client.submit(_chunk_task, self.fn, self.engine.token, indices,
                               [self.tasks[i] for i in indices], keep, self.scratch, pure=False,
                               key=f"helixcosim-{self.engine.token}-{indices[0]}-{self._n_submitted}")
        self.futures[f] = indices

    def _take(self) -> list[int]:
        """The next chunk from the queue (a task queued again goes alone)."""
        size = self.chunk_size()
        out: list[int] = []
        while self.queue and len(out) < size:
            if out and self.queue[-1] in self.singles:
                break
            out.append(self.queue.pop())
            if out[-1] in self.singles:
                break
        return out

    def fill(self, window: int) -> None:
        """Submit the first ``window`` chunks."""
        while self.queue and len(self.futures) < window:
            self.submit(self._take())

    def submit_next(self) -> None:
        """Submit the next chunk in the queue, if any is left."""
        if self.queue:
            self.submit(self._take())

    def _requeue(self, indices: Sequence[int]) -> None:
        """Queue the unfinished ``indices`` again, next, one by one."""
        again = [i for i in indices if i not in self.finished]
        self.singles.update(again)
        self.queue.extend(reversed(again))

    def collect(self, f) -> None:
        """A chunk that ended: each task's result to ``done`` (or, for a task alone that failed on
        the cluster, ``lost``'s), a failed chunk's tasks queued again one by one, the next chunk in."""
        indices = self.futures.pop(f)
        if f.status == "finished":
            for i, (out, secs) in zip(indices, f.result()):
                self._measured[0] += 1
                self._measured[1] += secs
                if i not in self.finished:
                    self.finished.add(i)
                    self.done(i, out)
            f.release()
            self.submit_next()
            return
        if len(indices) > 1:
            f.release()
            self._requeue(indices)
            self.submit_next()
            return
        i = indices[0]
        if i in self.finished:
            f.release()
            return
        where, rows = _from_scratch(self.scratch, i)
        if where is None and i not in self.seen and i not in self.retried:
            # it never started: queued on a worker that another task killed; run it once more
            f.release()
            self.retried.add(i)
            self._requeue([i])
            self.submit_next()
            return
        self.finished.add(i)
        exc = f.exception() if f.status == "error" else None
        if where is None:
            where = self.seen.get(i, (0, "", [-1, 0, 0], 1))[2]
        why = (("the worker process died during this call"
                + ("; the rows recorded until then are kept" if rows else ""))
               if _killed(exc)
               else f"the task failed on the cluster: {type(exc).__name__}: {exc}"
               if exc is not None else f"the task was {f.status}")
        out = self.lost(i, where, why, rows)
        f.release()
        self.done(i, out)
        self.submit_next()

    def _current(self, indices: list[int]) -> int | None:
        """The task of a chunk that is running: the one that started last (they run in turn)."""
        started = [i for i in indices if i in self.seen and i not in self.finished]
        return max(started, key=lambda i: self.seen[i][0]) if started else None

    def fail_overdue(self, now: float) -> None:
        """Fail every run past its limit (or its load budget) by more than the grace, with the
        rows it recorded, restart its worker and queue the rest of its chunk again."""
        from helixcosim.cosim.master import LOAD_TIMEOUT
        for f, indices in list(self.futures.items()):
            i = self._current(indices)
            if i is None or self.limits[i] is None:
                continue
            lim = self.limits[i]
            start, addr, where, phase = self.seen[i]
            over = now - start
            budget = lim if phase else LOAD_TIMEOUT
            if over > budget * 1.1 + KILL_GRACE:
                w2, rows = _from_scratch(self.scratch, i)
                where = w2 if w2 is not None else where
                if rows is None:
                    rows = self.engine._fetch_rows(addr, i)
                self.finished.add(i)
                self.futures.pop(f)
                f.cancel()
                what = (f"the run overstayed its wall-clock timeout of {lim} s" if phase
                        else f"loading the units overstayed the load budget of {budget} s")
                why = (f"{what} by more than {KILL_GRACE:g} s + 10 % (this call never "
                       "returned): its worker process was killed and restarted"
                       + ("; the rows recorded until then are kept" if rows else ""))
                self.done(i, self.lost(i, where, why, rows))
                self.engine._restart(addr)
                self._requeue(indices)
                self.submit_next()

    def cancel(self) -> None:
        """Cancel what is still in flight (after an interruption)."""
        if self.futures:
            try:
                self.client.cancel(list(self.futures))
            except Exception:  # noqa: BLE001 - cleaning up after an interruption
                pass


def _quiet_dask_logs() -> None:
    """Dask's own INFO and WARNING lines (a comm closed at shutdown, a worker restarted) are not
    this command's output: only its errors reach stderr.  The engine reports what happened to
    the runs itself."""
    for name in ["distributed"] + [n for n in logging.root.manager.loggerDict if n.startswith("distributed.")]:
        lg = logging.getLogger(name)
        if lg.level < logging.ERROR:
            lg.setLevel(logging.ERROR)


def _killed(exc: BaseException | None) -> bool:
    if exc is None:
        return False
    try:
        from distributed.scheduler import KilledWorker
    except ImportError:  # pragma: no cover
        return False
    return isinstance(exc, KilledWorker)
