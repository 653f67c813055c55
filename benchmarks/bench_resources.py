"""Benchmark: resource use of the FMUs and the orchestrator over many runs.

Two measurements, each reported as a short table:

1. **Cycles.**  For each FMU (HelixPlant, RpmActuator, Tracker), ``--cycles`` cycles of

   - ``instance``: on one extracted copy with its library loaded once, fmpy
     instantiate -> setupExperiment -> enter/exit initialisation (parameters and inputs set)
     -> ``--steps`` doSteps -> getReal -> terminate -> the bare fmi2FreeInstance (fmpy's
     ``freeInstance()`` also unloads the library);
   - ``unzip``: the orchestrator's whole unit life, :class:`helixcosim.cosim.units.FmuUnit`
     (read the model description, extract the FMU into a fresh temporary folder, load the
     library, instantiate, initialise, step, free the instance, unload the library, remove
     the folder).

   The resident set size (psutil RSS) is taken after ``--warmup`` cycles and after the last
   one; growth is reported in MiB and KiB per cycle.  Temporary folders: the cycles run with
   ``TMPDIR`` (and :data:`tempfile.tempdir`) pointed at a private empty folder, and whatever is
   left in it afterwards is a leak.  Also reported: growth of ``sys.path`` (pythonfmu 0.7 adds
   the FMU's ``resources`` folder at every fmi2Instantiate; FmuUnit takes it off again), of the
   process's mapped files (a library never unmapped would show there), of the live copies of
   the slave class and of the references to its module's globals (pythonfmu re-executes the
   slave script at every fmi2Instantiate; see ``helixcosim.units.glue.pythonfmu_fixes.OnceSlaveMeta``).

2. **Long run.**  ``--hours`` of simulated time of an open-loop scenario (default ``fig2``, see
   :func:`long_run_scenario`: stop time and step overridden, the robot, est_x and the tracker's
   frame counters recorded once per simulated minute so that stored results do not hide a
   leak, the actuator's workspace widened) through the three FMUs.  Reported: RSS at
   ``--samples`` points through the run (from the master's progress callback), the growth
   between the first and the last quarter, the last recorded time against the stop time
   (communication times are ``start + k h`` with an integer step counter, so the last one must
   be the stop time exactly), and whether the tracker's frame clock (frames at k / 60 s inside
   the FMU) kept step with the master's.

Usage: python benchmarks/bench_resources.py [--cycles 1000] [--warmup 200] [--steps 5]
       [--models HelixPlant,RpmActuator,Tracker] [--modes instance,unzip]
       [--hours 1] [--scenario fig2] [--step 0.05] [--samples 12] [--json FILE]
       (``--cycles 0`` or ``--hours 0`` skips that part)
"""
from __future__ import annotations

import argparse
import gc
import os
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Iterator

import numpy as np
import psutil

MIB = 1024.0 * 1024.0
MODELS = ("HelixPlant", "RpmActuator", "Tracker")
MODES = ("instance", "unzip")

# parameters and constant inputs per FMU, so that a single FMU can step on its own
# (the same as tests/test_libcosim.py's single-FMU comparisons)
SINGLE = {
    # a magnet 75 mm above the robot, moment along x, spinning about y at 2 Hz
    "HelixPlant": ({"eta1": 5.0, "position_mode": 1},
                   {"magnet_z": 0.075, "magnet_mx": 18.89, "magnet_wy": 2 * np.pi * 2.0}),
    "RpmActuator": ({"mode": 2, "f": 2.0, "p": 0.075, "moment": 18.89},
                    {"robot_x": 1e-3, "robot_y": -2e-4, "robot_z": 0.0}),
    "Tracker": ({"seed": 3},
                {"x": 1e-3, "y": 2e-4, "z": -3e-4, "alpha": 0.3, "beta": 0.05, "gamma": -0.02}),
}


def rss_mib() -> float:
    """This process's resident set size [MiB] after a garbage collection."""
    gc.collect()
    return psutil.Process().memory_info().rss / MIB


def n_mapped_files() -> int:
    """Distinct files mapped into this process (shared libraries among them)."""
    try:
        return len({m.path for m in psutil.Process().memory_maps(grouped=True) if m.path.startswith("/")})
    except (psutil.Error, NotImplementedError):  # pragma: no cover - not Linux
        return -1


@contextmanager
def private_tmpdir(prefix: str = "bench_resources_") -> Iterator[Path]:
    """Point ``TMPDIR`` and :data:`tempfile.tempdir` at a new empty folder for the duration
    (so that temporary folders made by Python or C code can be counted, whatever else runs
    on the machine); the folder is removed afterwards."""
    root = Path(tempfile.mkdtemp(prefix=prefix))
    saved_env, saved_tempdir = os.environ.get("TMPDIR"), tempfile.tempdir
    os.environ["TMPDIR"] = str(root)
    tempfile.tempdir = str(root)
    try:
        yield root
    finally:
        tempfile.tempdir = saved_tempdir
        if saved_env is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = saved_env
        shutil.rmtree(root, ignore_errors=True)


# ----------------------------------------------------------------------- cycles
class InstanceCycler:
    """One extracted copy of an FMU with its library loaded once; :meth:`cycle` runs one
    instantiate -> initialise -> steps -> terminate -> freeInstance on it."""

    def __init__(self, path: str | Path, model: str, folder: Path):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.type = {v.name: v.type for v in md.modelVariables}
        self.outputs = [v.valueReference for v in md.modelVariables
                        if v.causality == "output" and v.type == "Real"]
        self.params, self.inputs = SINGLE[model]
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path), str(folder)),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=model)

    def _set(self, name: str, value) -> None:
        typ = self.type[name]
        fn = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
              "Boolean": self.fmu.setBoolean}[typ]
        conv = {"Real": float, "Integer": int, "Boolean": bool}[typ]
        fn([self.vr[name]], [conv(value)])

    def cycle(self, n_steps: int, h: float = 0.01) -> list[float]:
        fmu = self.fmu
        fmu.instantiate()
        try:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            for k, v in {**self.params, **self.inputs}.items():
                self._set(k, v)
            fmu.exitInitializationMode()
            for k in range(n_steps):
                fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            out = fmu.getReal(self.outputs)
            fmu.terminate()
        finally:
            # the bare fmi2FreeInstance: fmpy's freeInstance() would also unload the library
            fmu.fmi2FreeInstance(fmu.component)
        return out

    def close(self) -> None:
        self.fmu.freeLibrary()


def unit_cycle(path: str | Path, model: str, n_steps: int, h: float = 0.01) -> list[float]:
    """One whole :class:`~helixcosim.cosim.units.FmuUnit` life: extract, load, instantiate,
    initialise, step, free (instance, library and extracted folder)."""
    from helixcosim.cosim.units import FmuUnit

    params, inputs = SINGLE[model]
    unit = FmuUnit(path, model)
    try:
        unit.initialize({**params, **inputs}, 0.0)
        for k in range(n_steps):
            unit.do_step(k * h, h)
        return unit.get(unit.outputs())
    finally:
        unit.free()


def slave_module_counts(model: str) -> tuple[int, int]:
    """(live classes named ``model`` defined in module ``model``, references to that module's
    globals): the slave script pythonfmu imports under the model's name."""
    gc.collect()
    module = sys.modules.get(model)
    copies = sum(1 for o in gc.get_objects()
                 if isinstance(o, type) and o.__name__ == model and o.__module__ == model)
    return copies, (sys.getrefcount(vars(module)) if module is not None else 0)


@dataclass
class CycleReport:
    model: str
    mode: str
    cycles: int
    warmup: int
    steps: int
    wall_s: float
    rss_start_mib: float      # before the first cycle
    rss_warm_mib: float       # after the warm-up cycles
    rss_end_mib: float        # after the last cycle
    growth_mib: float         # end - warm
    growth_kib_per_cycle: float
    leaked_tmp: list[str]     # entries left in the private temporary folder
    sys_path_growth: int
    mapped_files_growth: int
    class_copies_growth: int  # live copies of the slave class (pythonfmu re-executes its script)
    globals_refcount_growth: int  # references to the slave module's globals
    outputs_identical: bool   # every cycle gave the same outputs as the first

    @property
    def ms_per_cycle(self) -> float:
        return 1e3 * self.wall_s / max(1, self.cycles)


def measure_cycles(path: str | Path, model: str, mode: str, cycles: int, warmup: int = 50,
                   steps: int = 5, h: float = 0.01) -> CycleReport:
    """Run ``warmup`` + ``cycles`` cycles of ``mode`` ("instance" or "unzip") of one FMU in
    this process and report memory, temporary folders and time (see the module docstring)."""
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} is not one of {MODES}")
    path = Path(path).resolve()
    with private_tmpdir() as tmp:
        rss0 = rss_mib()
        # the instance mode's one extracted copy lives outside the counted folder
        keep = Path(tempfile.mkdtemp(prefix=f"keep_{model}_", dir=str(tmp.parent))) \
            if mode == "instance" else None
        before = set(os.listdir(tmp))
        cycler = InstanceCycler(path, model, keep) if keep else None
        try:
            def one() -> list[float]:
                return cycler.cycle(steps, h) if cycler else unit_cycle(path, model, steps, h)

            first = one()
            for _ in range(max(0, warmup - 1)):
                one()
            (copies0, refs0), paths0, maps0 = slave_module_counts(model), len(sys.path), n_mapped_files()
            rss_warm = rss_mib()
            same = True
            t0 = time.perf_counter()
            for _ in range(cycles):
                same &= one() == first
            wall = time.perf_counter() - t0
            rss_end = rss_mib()
            (copies1, refs1), paths1, maps1 = slave_module_counts(model), len(sys.path), n_mapped_files()
            leaked = sorted(set(os.listdir(tmp)) - before)
        finally:
            if cycler:
                cycler.close()
            if keep:
                shutil.rmtree(keep, ignore_errors=True)
    growth = rss_end - rss_warm
    return CycleReport(model, mode, cycles, warmup, steps, wall, rss0, rss_warm, rss_end, growth,
                       1024.0 * growth / max(1, cycles), leaked, paths1 - paths0, maps1 - maps0,
                       copies1 - copies0, refs1 - refs0, same)


# --------------------------------------------------------------------- long run
#: what the long run records (one row per simulated minute): the robot, and the tracker's frame
#: counters, a clock inside an FMU (frames are taken at k / fps) to compare with the master's
LONG_RUN_OUTPUTS = ("plant.x", "plant.y", "plant.z", "tracker.est_x", "tracker.cam1_frame",
                    "tracker.cam2_frame")


def long_run_scenario(hours: float = 1.0, scenario: str = "fig2", step: float = 0.05,
                      record_every: float = 60.0):
    """The scenario of the long run: ``scenario`` with its stop time ``start + hours`` h, the
    communication step ``step``, only :data:`LONG_RUN_OUTPUTS` recorded every ``record_every``
    seconds (so that memory taken by the results does not hide a leak), and the actuator's
    workspace box widened to +-5 m (at h = 0.05 s fig2's robot swims about 0.4 mm/s along x and
    drifts along y: it leaves the default +-0.5 m box after about 22 min)."""
    from helixcosim.cosim.scenario import Component, Outputs, load_scenario

    sc = load_scenario(scenario)
    ex = replace(sc.experiment, stop=sc.experiment.start + 3600.0 * hours, step=step)
    comps = dict(sc.components)
    if "actuator" in comps and comps["actuator"].fmu == "RpmActuator":
        a = comps["actuator"]
        box = {f"ws_{c}{b}": s * 5.0 for c in "xyz" for b, s in (("min", -1.0), ("max", 1.0))}
        comps["actuator"] = Component(a.name, a.fmu, a.every, {**box, **a.parameters})
    wanted = tuple(v for v in LONG_RUN_OUTPUTS if v.split(".", 1)[0] in comps)
    decimate = max(1, int(round(record_every / step)))
    return replace(sc, experiment=ex, components=comps, outputs=Outputs(wanted, decimate))


@dataclass
class LongRunReport:
    scenario: str
    stop_s: float
    step_s: float
    n_steps: int
    wall_s: float
    complete: bool
    error: str | None
    n_rows: int
    last_time_s: float
    time_error_s: float                 # last recorded time - stop
    times_exact: bool                   # every recorded time == start + k h exactly
    frame_lag: list[float]              # per camera: spread of (frame counter - fps * t) over the run
    samples: list[tuple[float, float]]  # (simulated time [s], RSS [MiB])
    rss_first_quarter_mib: float        # mean RSS over the first quarter of the run's samples
    rss_last_quarter_mib: float         # ... and over the last quarter
    growth_mib: float                   # last quarter - first quarter


def long_run(hours: float = 1.0, scenario: str = "fig2", step: float = 0.05, samples: int = 12,
             fmu_dir: Path | None = None, fps: float = 60.0) -> tuple[LongRunReport, dict]:
    """``hours`` of simulated time of an open-loop scenario through the three FMUs
    (:func:`long_run_scenario`), with RSS sampled ``samples`` times through the run; returns
    the report and the recorded columns."""
    from helixcosim.cosim.fmufiles import ensure_built
    from helixcosim.cosim.master import run_scenario

    sc = long_run_scenario(hours, scenario, step)
    ensure_built(sc, fmu_dir)  # built outside the measurement
    ex = sc.experiment
    n = ex.n_steps
    marks = {int(round(n * (i + 1) / samples)) for i in range(samples)}
    seen: list[tuple[float, float]] = []
    proc = psutil.Process()

    def progress(k: int, total: int) -> None:
        if k in marks:
            seen.append((ex.start + k * step, proc.memory_info().rss / MIB))

    seen.append((ex.start, rss_mib()))
    t0 = time.perf_counter()
    res = run_scenario(sc, fmu_dir=fmu_dir, progress=progress)
    wall = time.perf_counter() - t0
    t = res.columns.get("time", np.zeros(0))
    ks = np.arange(len(t)) * sc.outputs.decimate
    if len(ks) and res.complete:
        ks[-1] = n  # the last step is always recorded
    exact = bool(len(t)) and bool(np.array_equal(t, ex.start + ks * step))
    lag = []
    for cam in ("tracker.cam1_frame", "tracker.cam2_frame"):
        if cam in res.columns and len(t) > 2:
            d = res.columns[cam][1:] - fps * t[1:]  # (the first row is before any frame)
            lag.append(float(d.max() - d.min()))
    q = max(1, (len(seen) - 1) // 4)
    first = float(np.mean([r for _, r in seen[1:1 + q]]))
    last = float(np.mean([r for _, r in seen[-q:]]))
    last_t = float(t[-1]) if len(t) else float("nan")
    rep = LongRunReport(sc.name, ex.stop, step, n, wall, res.complete, res.error, len(t), last_t,
                        last_t - ex.stop, exact, lag, seen, first, last, last - first)
    return rep, res.columns


# ------------------------------------------------------------------------- main
def _fmu_paths(models, fmu_dir: Path | None) -> dict[str, Path]:
    from helixcosim.cosim.fmufiles import fmu_file
    return {m: fmu_file(m, fmu_dir) for m in models}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=1000, help="measured cycles per FMU and mode (default 1000)")
    ap.add_argument("--warmup", type=int, default=200, help="cycles before the first RSS reading (default 200)")
    ap.add_argument("--steps", type=int, default=5, help="doSteps per cycle (default 5)")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--hours", type=float, default=1.0, help="simulated hours of the long run (default 1)")
    ap.add_argument("--scenario", default="fig2", help="open-loop scenario of the long run (default fig2)")
    ap.add_argument("--step", type=float, default=0.05, help="communication step of the long run [s]")
    ap.add_argument("--samples", type=int, default=12, help="RSS readings through the long run")
    ap.add_argument("--fmu-dir", default=None, help="where the FMUs are found or built (default build/fmus)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    fmu_dir = Path(args.fmu_dir) if args.fmu_dir else None
    models = [m for m in args.models.split(",") if m]
    out: dict = {"cpus": os.cpu_count(), "python": sys.version.split()[0]}
    if args.cycles > 0:
        paths = _fmu_paths(models, fmu_dir)  # built outside the measurement
        reports = []
        print(f"{args.cycles} cycles per FMU and mode after {args.warmup} warm-up cycles, "
              f"{args.steps} doSteps each")
        print(f"{'FMU':12s} {'mode':9s} {'ms/cycle':>9s} {'RSS warm':>9s} {'RSS end':>8s} "
              f"{'growth':>7s} {'KiB/cycle':>10s} {'tmp left':>9s} {'sys.path':>9s} {'maps':>5s} "
              f"{'classes':>8s} {'globals':>8s} {'same':>5s}")
        for model in models:
            for mode in args.modes.split(","):
                r = measure_cycles(paths[model], model, mode, args.cycles, args.warmup, args.steps)
                reports.append(r)
                print(f"{model:12s} {mode:9s} {r.ms_per_cycle:9.2f} {r.rss_warm_mib:9.1f} "
                      f"{r.rss_end_mib:8.1f} {r.growth_mib:7.2f} {r.growth_kib_per_cycle:10.3f} "
                      f"{len(r.leaked_tmp):9d} {r.sys_path_growth:+9d} {r.mapped_files_growth:+5d} "
                      f"{r.class_copies_growth:+8d} {r.globals_refcount_growth:+8d} "
                      f"{'yes' if r.outputs_identical else 'NO':>5s}", flush=True)
        print("(RSS in MiB; growth = end - warm; tmp left = entries left in the private TMPDIR; "
              "sys.path / maps / classes / globals = growth of sys.path entries / mapped files / "
              "live copies of the slave class / references to its module's globals)")
        out["cycles"] = [{**asdict(r), "ms_per_cycle": r.ms_per_cycle} for r in reports]
    if args.hours > 0:
        r, _cols = long_run(args.hours, args.scenario, args.step, args.samples, fmu_dir)
        print(f"\n{r.scenario}: {r.stop_s:g} s simulated at h = {r.step_s:g} s ({r.n_steps} steps) in "
              f"{r.wall_s:.1f} s ({r.stop_s / r.wall_s:.0f}x real time); "
              f"{'complete' if r.complete else 'INCOMPLETE: ' + str(r.error)}")
        print(f"{'sim time [s]':>12s} {'RSS [MiB]':>10s}")
        for t, rss in r.samples:
            print(f"{t:12.1f} {rss:10.1f}")
        print(f"last recorded time {r.last_time_s!r} s (stop {r.stop_s!r} s, error {r.time_error_s:.3g} s); "
              f"recorded times {'all' if r.times_exact else 'NOT all'} exactly start + k h; "
              f"tracker frame counters - 60 t vary by {r.frame_lag} frames over the run")
        print(f"RSS first quarter {r.rss_first_quarter_mib:.1f} MiB, last quarter "
              f"{r.rss_last_quarter_mib:.1f} MiB: growth {r.growth_mib:+.2f} MiB")
        out["long_run"] = asdict(r)
    if args.json:
        from helixcosim.cosim.fileio import write_json
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
