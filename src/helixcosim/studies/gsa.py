"""Global sensitivity analysis of a scenario output: Sobol' and Morris designs run on Dask.

A study varies ``D`` scenario parameters ("unit.parameter", each uniform on [LOW, HIGH]),
samples them with SALib (Saltelli's extension of the Sobol' sequence, or Morris
trajectories), evaluates one scalar output per sample on a Dask cluster, and analyses the
outputs with SALib (Sobol' first-order, total and optionally second-order indices with
bootstrap confidence intervals; Morris μ, μ*, σ and the confidence interval of μ*).

The pieces, each usable alone:

- :func:`~helixcosim.studies.designs.parse_params` reads ``NAME=LOW:HIGH,...``;
  :class:`~helixcosim.studies.designs.Study` is the study definition (method, parameters, N, seed,
  output, ...), and :func:`~helixcosim.studies.designs.sample` its design matrix, shape (n_runs, D);
- an *evaluator* (:class:`~helixcosim.studies.evaluators.Evaluator`) maps one row of the design to
  one float: a scenario run reduced to a quantity (:class:`~helixcosim.studies.evaluators.ScenarioEvaluator`)
  or a test function (:class:`~helixcosim.studies.evaluators.IshigamiEvaluator`).  Both go through
  the same path (sampling, Dask evaluation, checkpoint, analysis), so the Ishigami function's
  analytic indices check the whole machinery;
- :func:`run_study` evaluates the design on Dask, appending every completed run to the
  checkpoint, then :func:`~helixcosim.studies.designs.analyse` computes the indices and :func:`write_outputs`
  writes ``indices.json``, ``indices.png`` and ``samples.npz``.

Outputs (``--output``), all computed after the initial transient ``t_skip`` (default
:data:`helixcosim.analysis.T_SKIP` = 0.5 s):

``mean_speed``
    Mean speed along x in medium 1, Δx/Δt over the medium-1 phase
    (``mean_speed_per_medium()["medium1"]["speed_x"]``) [m/s].  Medium 1 only, not
    the whole run: the paper's Fig. 2 speeds are per medium, and a run that meets the
    interface would otherwise mix two media.  A run with no medium-1 phase fails.
``rmse``
    Eq. 12 rotation-rate RMSE about the lab x axis over all samples
    (:func:`helixcosim.analysis.rotation_rmse`) [rad/s].
``lateral_drift``
    Lateral drift per unit of x travelled: the least-squares slopes dy/dx and dz/dx of
    the centre-of-mass path, combined as sqrt((dy/dx)² + (dz/dx)²) [m/m].  Fitting the
    whole path (rather than taking end points) averages out the y–z wobble.  A run that
    does not travel along x fails.
any key path into :func:`helixcosim.analysis.summary`
    Dot-separated, list positions as integers, e.g. ``speed.medium1.speed_x`` or
    ``spectrum.peaks_robot.0.freq``; a run for which the value is None fails.

Failures.  A run that raises, that :func:`~helixcosim.cosim.master.run_scenario` reports
incomplete, that a unit terminated or marked invalid (units/OUTCOMES.md: not scorable), or
whose output is not a finite number is recorded with its parameters and
reason and never stops the study.  Sobol' estimators need every run of the Saltelli
design, so a Sobol' analysis with failed runs is *refused* (``indices.json`` then has
``"indices": null``, the reason naming the failed runs, and the failures); fix or narrow
the bounds and rerun with ``--resume --retry-failed``.  Morris trajectories are
independent, so a Morris analysis drops the trajectories that contain a failed run and
analyses the rest (at least 2), reporting how many were used.

Checkpoint.  ``checkpoint.jsonl`` in the output folder: one JSON header line (the study
definition and its SHA-256 digest), then one line per completed run
``{"i", "x", "y"}`` or ``{"i", "x", "error"}`` (and the worker and wall time), written,
flushed and fsync'd as each Dask task completes.  A later run with ``resume=True``
skips the runs already recorded; a checkpoint of a different study is refused naming the
keys that differ; a torn last line (a process killed while writing) is dropped and that
run evaluated again.  Floats are written with ``repr`` precision, so a resumed study's
indices equal an uninterrupted one's bit for bit.

Workers.  The runs go through the study engine (:mod:`helixcosim.studies.engine`): a local cluster of
single-thread worker processes, or an existing one (``--scheduler``), each worker keeping one
:class:`~helixcosim.cosim.units.UnitPool` per (FMU files, mode) for its lifetime
(:func:`helixcosim.studies.pools.worker_pool`).  The pieces live in their own modules:
:mod:`helixcosim.studies.designs` (parameters, the study, SALib's samples and analyses),
:mod:`helixcosim.studies.evaluators` (a design row -> a number), :mod:`helixcosim.studies.checkpoint`
(import each name from its module); this module runs a study and writes its outputs.
"""
from __future__ import annotations

import argparse
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from helixcosim.studies.checkpoint import CHECKPOINT, Checkpoint, dist_version
from helixcosim.studies.designs import GsaError, Study, analyse, digest, failure_summary, is_int, parse_params, sample
from helixcosim.studies.engine import Progress
from helixcosim.studies.evaluators import Evaluator, ScenarioEvaluator, check_quantity, evaluate_chunk, with_stop

__all__ = ["StudyResult", "run_study", "write_outputs", "main_gsa"]


# ---------------------------------------------------------------------------
# running a study
# ---------------------------------------------------------------------------
@dataclass
class StudyResult:
    """A study's state after :func:`run_study`.

    Attributes
    ----------
    study : Study
    X : ndarray, shape (n_runs, D)
        The design.
    y : ndarray, shape (n_runs,)
        Outputs; NaN where the run failed or is not done (see ``failed`` and ``done``).
    failed, done : ndarray of bool, shape (n_runs,)
    reasons : dict of int to str
        Failure reason per failed run.
    n_evaluated : int
        Runs evaluated by this call (the others came from the checkpoint).
    analysis : dict or None
        :func:`analyse`'s result once every run is done, else None.
    paths : dict of str to Path
        Files written (``checkpoint``, and when complete ``indices``, ``plot``, ``samples``).
    wall_time : float
        Seconds this call took.
    """

    study: Study
    X: np.ndarray
    y: np.ndarray
    failed: np.ndarray
    done: np.ndarray
    reasons: dict[int, str]
    n_evaluated: int
    analysis: dict[str, Any] | None
    paths: dict[str, Path]
    wall_time: float
    definition: dict[str, Any] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return bool(self.done.all())

    @property
    def indices(self) -> dict[str, Any] | None:
        return None if self.analysis is None else self.analysis["indices"]


def _arrays(n: int, records: Mapping[int, Mapping[str, Any]]):
    y = np.full(n, np.nan)
    done = np.zeros(n, bool)
    failed = np.zeros(n, bool)
    reasons: dict[int, str] = {}
    for i, r in records.items():
        done[i] = True
        if "error" in r:
            failed[i] = True
            reasons[i] = str(r["error"])
        else:
            y[i] = float(r["y"])
    return y, done, failed, reasons


def _gsa_task(payload, monitor) -> list[dict[str, Any]]:
    """One chunk of design rows on an engine worker."""
    evaluator, indices, rows = payload
    return evaluate_chunk(evaluator, indices, rows)


def run_study(study: Study, evaluator: Evaluator, out: str | Path, *, client=None,
              scheduler: str | None = None, workers: int | None = None, batch: int | None = None,
              resume: bool = False, retry_failed: bool = False, max_runs: int | None = None,
              progress: Callable[[int, int, int], None] | None = None,
              write: bool = True, timeout: float | None = None, engine=None) -> StudyResult:
    """Sample the study, evaluate the runs not yet in the checkpoint on the study engine
    (:class:`helixcosim.studies.engine.Engine`), and analyse.

    Parameters
    ----------
    study : Study
    evaluator : Evaluator
        Maps a design row to the output (see :class:`ScenarioEvaluator`; call its
        :meth:`~ScenarioEvaluator.resolved` first, or let this function do it).
    out : str or Path
        Output folder: ``checkpoint.jsonl``, and when complete ``indices.json``,
        ``indices.png``, ``samples.npz``.
    client : distributed.Client, optional
        Use this client (not closed here).
    scheduler : str, optional
        Else connect to this scheduler address, e.g. ``tcp://host:8786``.
    workers : int, optional
        Else a local cluster of this many single-threaded worker processes (default: the
        usable CPUs; 1: the runs go in this process).
    batch : int, optional
        Tasks kept in flight (default 2 per worker thread); a new task is submitted as each one
        completes.  Each task evaluates ``evaluator.chunk`` runs.
    resume : bool
        Continue the study in ``out``'s checkpoint (a different study's is refused).
    retry_failed : bool
        With ``resume``, evaluate the runs recorded as failed again.
    max_runs : int, optional
        Evaluate at most this many new runs, then stop (the study stays incomplete and
        can be resumed).
    progress : callable(done, total, failed), optional
        Called as runs complete (done includes the checkpoint's).
    write : bool
        Write the outputs when the study is complete.
    timeout : float, optional
        Per-run wall-clock limit [s]: a task still going after ``timeout`` x its runs (+ the
        engine's grace) is failed and its worker restarted.
    engine : Engine, optional
        Use this engine instead of opening one.

    Returns
    -------
    StudyResult
    """
    from helixcosim.studies.engine import Engine, EngineError
    t0 = _time.perf_counter()
    out = Path(out)
    if isinstance(evaluator, ScenarioEvaluator) and not evaluator.inprocess and not evaluator.paths:
        evaluator = evaluator.resolved()
    chunk = _checked_run(study, evaluator, max_runs, batch, timeout)
    try:  # the engine's options are checked before anything is written
        eng = engine if engine is not None else Engine(workers=workers, scheduler=scheduler,
                                                       client=client)
    except EngineError as exc:
        raise GsaError(str(exc)) from None
    X = sample(study)
    n = X.shape[0]
    definition = study.definition(evaluator)
    try:
        if engine is None and not eng.serial:
            eng.client  # connect (or start the local cluster) before the checkpoint is created
    except EngineError as exc:
        raise GsaError(str(exc)) from None
    try:
        with Checkpoint.open(out, definition, X, resume=resume) as ck:
            n_evaluated = _evaluate(eng, ck, evaluator, X, chunk, retry_failed, max_runs, progress, timeout,
                                    batch)
            y, done_mask, failed, reasons = _arrays(n, ck.records)
            paths = {"checkpoint": ck.path}
    finally:
        if engine is None:
            eng.close()
    analysis = None
    if done_mask.all():
        analysis = analyse(study, X, y, failed)
    res = StudyResult(study, X, y, failed, done_mask, reasons, n_evaluated, analysis, paths,
                      _time.perf_counter() - t0, definition)
    if analysis is not None and write:
        res.paths.update(write_outputs(res, out))
    return res


def _checked_run(study: Study, evaluator: Evaluator, max_runs: int | None, batch: int | None,
                 timeout: float | None) -> int:
    """Check the evaluator against the study (and prepare it) and the run options (a
    :class:`~helixcosim.studies.designs.GsaError` names a bad one); returns the evaluator's chunk
    (runs per task)."""
    ev_output = getattr(evaluator, "output", study.output)
    if ev_output != study.output:
        raise GsaError(f"the evaluator computes {ev_output!r} but the study's output is {study.output!r}")
    evaluator.check(study.params)
    evaluator.prepare()
    if max_runs is not None and (not is_int(max_runs) or max_runs < 0):
        raise GsaError(f"max_runs = {max_runs!r} must be an integer >= 0")
    if batch is not None and (not is_int(batch) or batch < 1):
        raise GsaError(f"--batch {batch!r} must be an integer >= 1")
    if timeout is not None and not (isinstance(timeout, (int, float)) and timeout > 0):
        raise GsaError(f"--timeout {timeout!r} must be a positive number of seconds")
    chunk = int(getattr(evaluator, "chunk", 1))
    if chunk < 1:
        raise GsaError(f"evaluator.chunk = {chunk!r} must be >= 1")
    return chunk


def _evaluate(eng, ck: Checkpoint, evaluator: Evaluator, X: np.ndarray, chunk: int, retry_failed: bool,
              max_runs: int | None, progress: Callable[[int, int, int], None] | None,
              timeout: float | None, batch: int | None) -> int:
    """Evaluate the design rows the checkpoint does not hold yet (or holds as failed, with
    ``retry_failed``; at most ``max_runs``) on the engine, in tasks of ``chunk`` rows, appending
    each task's records to the checkpoint as it completes; returns the number evaluated."""
    n = X.shape[0]
    todo = [i for i in range(n) if i not in ck.records
            or (retry_failed and "error" in ck.records[i])]
    if max_runs is not None:
        todo = todo[:max_runs]
    redo = set(todo)
    n_evaluated = 0
    n_done = sum(1 for i in ck.records if i not in redo)
    n_failed = sum(1 for i, r in ck.records.items() if "error" in r and i not in redo)
    if progress is not None:
        progress(n_done, n, n_failed)
    groups = [todo[k:k + chunk] for k in range(0, len(todo), chunk)]
    # arrays, not lists: Dask would walk every element of a nested list
    tasks = [(evaluator, np.asarray(g, dtype=np.int64), X[g]) for g in groups]

    def done(j: int, recs: list[dict[str, Any]]) -> None:
        nonlocal n_evaluated, n_done, n_failed
        ck.append(recs)
        n_evaluated += len(recs)
        n_done += len(recs)
        n_failed += sum("error" in r for r in recs)
        if progress is not None:
            progress(n_done, n, n_failed)

    def lost(j: int, where, why: str, rows) -> list[dict[str, Any]]:
        return [{"i": int(i), "x": X[i].tolist(), "error": why} for i in groups[j]]

    if tasks:
        limits = None if timeout is None else [timeout * len(g) for g in groups]
        eng.run(_gsa_task, tasks, limits=limits, done=done, lost=lost, window=batch)
    return n_evaluated


# ---------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------
def write_outputs(res: StudyResult, out: str | Path) -> dict[str, Path]:
    """Write ``indices.json``, ``samples.npz`` and (when indices exist) ``indices.png``
    into ``out``, each atomically.

    ``indices.json``: the study (method, parameters with bounds, N, seed, output, n_runs,
    the evaluator), its digest, ``indices`` (see :func:`analyse`) or null and ``refused``,
    and ``failures`` (``count``, ``indices``, ``examples`` with parameters and reason,
    ``reasons`` with counts).  ``samples.npz``: ``X`` (n_runs, D), ``y`` (n_runs,) with
    NaN exactly where ``failed`` (n_runs,) is True, and ``names``.
    """
    from helixcosim.cosim.fileio import write_atomic, write_json
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    st = res.study
    a = res.analysis or {"indices": None, "refused": "study incomplete"}
    doc = {"method": st.method, "output": st.output,
           "params": [{"name": p.name, "low": p.low, "high": p.high} for p in st.params],
           "N": st.n, "n_runs": st.n_runs, "seed": st.seed, "second_order": st.second_order,
           "num_levels": st.num_levels if st.method == "morris" else None,
           "conf_level": st.conf_level, "num_resamples": st.num_resamples,
           "digest": digest(res.definition) if res.definition else None,
           "evaluator": {k: v for k, v in res.definition.get("evaluator", {}).items() if k != "scenario"},
           "scenario": (res.definition.get("evaluator", {}).get("scenario") or {}).get("name"),
           "indices": a["indices"], "refused": a["refused"],
           "failures": failure_summary(st, res.X, res.reasons),
           "salib": dist_version("SALib")}
    paths = {"indices": write_json(out / "indices.json", doc)}

    def npz(p: Path) -> None:
        with open(p, "wb") as fh:
            np.savez(fh, X=res.X, y=res.y, failed=res.failed, names=np.array(st.names))
    paths["samples"] = write_atomic(out / "samples.npz", npz)
    if a["indices"] is not None:
        paths["plot"] = write_atomic(out / "indices.png", lambda p: _plot(res, p))
    return paths


def _plot(res: StudyResult, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    st, ind = res.study, res.indices
    d = len(st.params)
    pos = np.arange(d)
    conf = f"{100 * st.conf_level:g} % CI"
    if st.method == "sobol":
        fig = Figure(figsize=(max(4.0, 1.2 * d + 2), 3.6), dpi=150, layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        w = 0.38
        ax.bar(pos - w / 2, ind["S1"], w, yerr=ind["S1_conf"], capsize=4, label="S1 (first order)")
        ax.bar(pos + w / 2, ind["ST"], w, yerr=ind["ST_conf"], capsize=4, label="ST (total)")
        ax.axhline(0.0, color="0.3", lw=0.8)
        ax.set_ylabel("Sobol' index [1]")
        ax.set_title(f"Sobol' indices of {st.output} (N = {st.n}, {st.n_runs} runs; bars: {conf})",
                     fontsize=9)
        ax.legend(fontsize=8)
    else:
        fig = Figure(figsize=(max(7.0, 1.2 * d + 5), 3.6), dpi=150, layout="constrained")
        FigureCanvasAgg(fig)
        ax, ax2 = fig.subplots(1, 2)
        ax.bar(pos, ind["mu_star"], 0.6, yerr=ind["mu_star_conf"], capsize=4, label="μ*")
        ax.set_ylabel(f"μ* of {st.output}")
        ax.set_title(f"Morris μ* ({ind['trajectories_used']} of {st.n} trajectories; bars: {conf})",
                     fontsize=9)
        ax2.errorbar(ind["mu_star"], ind["sigma"], xerr=ind["mu_star_conf"], fmt="o", capsize=3)
        for name, xm, s in zip(st.names, ind["mu_star"], ind["sigma"]):
            ax2.annotate(name, (xm, s), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax2.set_xlabel("μ*")
        ax2.set_ylabel("σ")
        ax2.set_title("σ against μ* (non-linearity / interactions)", fontsize=9)
    ax.set_xticks(pos, st.names, rotation=20 if d > 3 else 0, fontsize=8)
    fig.savefig(path, format="png")


# ---------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------
def _table(res: StudyResult) -> str:
    ind, st = res.indices, res.study
    w = max(len(n) for n in st.names) + 2
    if st.method == "sobol":
        lines = [f"{'parameter':{w}s} {'S1':>8s} {'± conf':>8s} {'ST':>8s} {'± conf':>8s}"]
        lines += [f"{n:{w}s} {a:8.4f} {b:8.4f} {c:8.4f} {e:8.4f}" for n, a, b, c, e in
                  zip(st.names, ind["S1"], ind["S1_conf"], ind["ST"], ind["ST_conf"])]
    else:
        lines = [f"{'parameter':{w}s} {'mu':>11s} {'mu*':>11s} {'± conf':>11s} {'sigma':>11s}"]
        lines += [f"{n:{w}s} {a:11.4g} {b:11.4g} {c:11.4g} {e:11.4g}" for n, a, b, c, e in
                  zip(st.names, ind["mu"], ind["mu_star"], ind["mu_star_conf"], ind["sigma"])]
    return "\n".join(lines)


def main_gsa(args: argparse.Namespace) -> int:
    """Run ``helixcosim gsa``: 0 = indices written, no failure; 1 = runs failed (Morris
    analysed the rest, or Sobol' refused); 2 = bad input; 130 = interrupted."""
    from helixcosim.cosim.scenario import ScenarioError, load_scenario
    prog = "helixcosim gsa"
    out: Path | None = None
    study: Study | None = None
    try:
        if args.retry_failed and not args.resume:
            raise GsaError("--retry-failed needs --resume")
        from helixcosim.studies.engine import EngineError, check_options
        try:  # the engine's options first: nothing is printed or written for a bad one
            check_options(args.workers, args.scheduler, getattr(args, "timeout", None))
        except EngineError as exc:
            raise GsaError(str(exc)) from None
        params = parse_params(args.params)
        sc = with_stop(load_scenario(args.scenario), args.stop)
        study = Study(args.method, params, args.n, check_quantity(args.output), args.seed,
                      args.second_order, args.levels)
        if study.n_runs > args.max_runs:
            raise GsaError(f"--n {args.n}: the design has {study.n_runs} runs, more than --max-runs "
                           f"{args.max_runs} (pass a larger --max-runs to allow it)")
        out = Path(args.out) if args.out else Path("results") / f"gsa-{sc.name}-{args.method}"
        from helixcosim.cosim.fileio import UsageError, check_output_folder
        try:
            check_output_folder(out)
        except UsageError as exc:
            raise GsaError(str(exc)) from None
        ev = ScenarioEvaluator(sc, tuple(study.names), study.output, args.t_skip, args.inprocess,
                               str(Path(args.fmu_dir).resolve()) if args.fmu_dir else None)
        if not args.quiet:
            print(f"{prog}: {study.method}, {len(params)} parameters, {study.n_runs} runs of "
                  f"{sc.name} ({sc.experiment.stop - sc.experiment.start:g} s each) -> {out}",
                  file=sys.stderr)
        res = run_study(study, ev, out, scheduler=args.scheduler, workers=args.workers,
                        batch=args.batch, resume=args.resume, retry_failed=args.retry_failed,
                        progress=Progress("gsa runs", args.quiet), timeout=getattr(args, "timeout", None))
    except (GsaError, ScenarioError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        status = getattr(exc, "exit_status", 130)  # a SIGTERM/SIGHUP too (helixcosim.cosim.interrupts)
        ck = None if out is None else out / CHECKPOINT
        if ck is None or study is None or not ck.is_file():
            print(f"\n{prog}: interrupted before any run was recorded", file=sys.stderr)
        else:
            n_rec = max(0, len(ck.read_bytes().splitlines()) - 1)
            print(f"\n{prog}: interrupted; {n_rec} of {study.n_runs} runs are recorded in {ck}; "
                  "continue with --resume", file=sys.stderr)
        return status
    a = res.analysis
    if a is None:  # pragma: no cover - run_study completes unless interrupted
        print(f"{prog}: study incomplete; continue with --resume", file=sys.stderr)
        return 1
    n_fail = int(res.failed.sum())
    if n_fail:
        ex = failure_summary(study, res.X, res.reasons, 3)["examples"]
        print(f"{prog}: {n_fail} of {study.n_runs} runs failed, e.g. "
              + "; ".join(f"run {e['index']} {e['params']}: {e['reason']}" for e in ex), file=sys.stderr)
    if a["refused"]:
        print(f"{prog}: no indices: {a['refused']}", file=sys.stderr)
    if not args.quiet:
        print(f"{study.n_runs} runs ({n_fail} failed, {res.n_evaluated} evaluated now) in "
              f"{res.wall_time:.1f} s; results in {out}")
        if a["indices"] is not None:
            print(_table(res))
    return 1 if (n_fail or a["refused"]) else 0
