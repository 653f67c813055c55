"""Long file: the command line, one handler and one parser function per subcommand.

The ``helixcosim`` command-line program: :func:`make_parser` (the subcommands' parsers, ``gsa``'s and
``closed-loop``'s arguments added on first use) and :func:`main` (the handler of the subcommand,
its errors mapped to one line on stderr and an exit status).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from helixcosim import __version__
from helixcosim.cosim.build import FMUS, build_all, default_fmu_dir
from helixcosim.studies.engine import Progress

# Building the parser and --help import the standard library only; each handler imports its
# implementation, the gsa and closed-loop parsers add their arguments on first use (_LazyParser).


def _cmd_build(args: argparse.Namespace) -> int:
    from helixcosim.cosim.fileio import check_output_folder
    names = args.only.split(",") if args.only else None
    if names:
        unknown = [n for n in names if n not in FMUS]
        if unknown:
            print(f"helixcosim build: unknown FMU {unknown[0]!r}; known: {', '.join(FMUS)}",
                  file=sys.stderr)
            return 2
    out = Path(args.out) if args.out else default_fmu_dir()
    check_output_folder(out)
    if not args.quiet:
        print(f"building into {out.resolve()} ...", file=sys.stderr, flush=True)
    done = build_all(out, names, fmi=args.fmi, force=args.force, cross=False if args.host_only else None)
    for path, built in done:
        print(f"{'built' if built else 'up to date'} {path}")
    if not any(built for _, built in done) and not args.quiet:
        print("everything was up to date (--force rebuilds)", file=sys.stderr)
    return 0


def _first_line(text: str | None) -> str:
    lines = str(text).strip().splitlines()
    return lines[0] + (" [...]" if len(lines) > 1 else "") if lines else ""


def _cmd_run(args: argparse.Namespace) -> int:
    from helixcosim.studies.designs import GsaError
    from helixcosim.cosim.fmufiles import ensure_built
    from helixcosim.cosim.master import check_step, run_scenario
    from helixcosim.cosim.scenario import load_scenario
    from helixcosim.studies.study import run_sweep, write_sweep
    from helixcosim.cosim.fileio import check_output_folder
    import contextlib
    import tempfile
    stack = contextlib.ExitStack()
    engine_kw = _engine_kw(args)  # checked before anything is written
    try:
        if args.scenario is not None and str(args.scenario).lower().endswith(".ssp"):
            from helixcosim.cosim.export import load_ssp  # the FMUs are extracted for the run's duration
            sc = load_ssp(args.scenario, stack.enter_context(tempfile.TemporaryDirectory(prefix="helixcosim_ssp_")))
        else:
            sc = load_scenario(args.scenario)
        out = Path(args.out) if args.out else Path("results") / sc.name
        check_output_folder(out)
        check_step(sc, args.step)  # a sweep's points differ in parameters only
        kw = dict(inprocess=args.inprocess, step=args.step,
                  fmu_dir=Path(args.fmu_dir) if args.fmu_dir else None)
        ensure_built(sc, kw["fmu_dir"], inprocess=args.inprocess)  # the FMUs are built before the run
        if sc.sweep:
            results = run_sweep(sc, progress=Progress(f"{sc.name} runs", args.quiet), **engine_kw,
                                out=out, resume=args.resume, **kw)
            write_sweep(results, out, written=True)
            failed = [r for r in results if r.outcome == "failed"]
            for r in results:
                if r.outcome == "failed":
                    print(f"helixcosim run: {sc.name} {r.point}: {_first_line(r.error)}", file=sys.stderr)
                elif not r.scorable()[0]:
                    print(f"helixcosim run: {sc.name} {r.point}: {r.scorable()[1]}", file=sys.stderr)
            if not args.quiet:
                ended = sum(r.outcome == "terminated" for r in results)
                invalid = sum(not r.valid for r in results)
                print(f"{sum(r.complete for r in results)}/{len(results)} runs complete"
                      + (f", {ended} terminated" if ended else "") + (f", {invalid} invalid" if invalid else "")
                      + (f", {len(failed)} failed" if failed else "") + f"; results in {out}")
            return 1 if failed else 0
        res = run_scenario(sc, progress=Progress(sc.name, args.quiet), timeout=engine_kw["timeout"], **kw)
        paths = res.write(out)
    except GsaError as exc:  # --resume with another run list's checkpoint
        print(f"helixcosim run: {exc}", file=sys.stderr)
        return 2
    finally:
        stack.close()
    if res.outcome == "failed":
        print(f"helixcosim run: run incomplete: {_first_line(res.error)} (results up to then kept in "
              f"{out}, the full error in summary.json)", file=sys.stderr)
        return 1
    ok, why = res.scorable()
    if not ok:  # ended early (a unit terminated it) or left its model: said, not a failure
        print(f"helixcosim run: {why} (summary.json says so: outcome {res.outcome!r}, valid {res.valid}; "
              f"results in {out})", file=sys.stderr)
    if not args.quiet:
        print(f"{sc.name}: {res.columns['time'][-1]:g} s simulated in {res.wall_time:.2f} s; "
              f"results in {paths['csv'].parent}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from helixcosim.paper.quantities import verdict_counts
    from helixcosim.paper.reproduce import reproduce
    from helixcosim.cosim.fileio import check_output_folder
    out = Path(args.out)
    check_output_folder(out)
    engine_kw = _engine_kw(args)
    doc = reproduce(out, quick=args.quick, **engine_kw,
                    progress=lambda label: Progress(label, args.quiet),
                    fmu_dir=Path(args.fmu_dir) if args.fmu_dir else None)
    for e in doc["errors"]:
        print(f"helixcosim reproduce: {e}", file=sys.stderr)
    if not args.quiet:
        n = len(doc["quantities"])
        c = verdict_counts(doc["quantities"])
        print(f"of {n} paper quantities: {c['agrees']} agree, {c['differs']} differ, "
              f"{c['not comparable']} not comparable, {c['not measured']} not measured"
              f"{' (quick run: not the reproduction)' if doc['quick'] else ''}; "
              f"{doc['wall_time_s']:.1f} s; report in {out / 'report.md'}")
    return 1 if doc["errors"] else 0


def _cmd_sensitivity(args: argparse.Namespace) -> int:
    from helixcosim.studies.designs import GsaError
    from helixcosim.cosim.scenario import load_scenario
    from helixcosim.studies.sensitivity import local_sensitivity
    from helixcosim.studies.sensitivity_report import write_study
    from helixcosim.cosim.fileio import check_output_folder
    try:
        sc = load_scenario(args.scenario)
        params = [q.strip() for q in args.params.split(",") if q.strip()]
        out = Path(args.out) if args.out else Path("results") / f"{sc.name}-sensitivity"
        check_output_folder(out)
        study = local_sensitivity(sc, params, **_engine_kw(args), out=out, resume=args.resume,
                                  eps=(args.eps, args.eps / 10),
                                  tol=args.tol, inprocess=args.inprocess,
                                  fmu_dir=Path(args.fmu_dir) if args.fmu_dir else None,
                                  progress=Progress(f"{sc.name} sensitivity runs", args.quiet))
        paths = write_study(study, out)
    except RuntimeError as exc:
        print(f"helixcosim sensitivity: {exc}", file=sys.stderr)
        return 1
    except GsaError as exc:  # --resume with another study's checkpoint
        print(f"helixcosim sensitivity: {exc}", file=sys.stderr)
        return 2
    verdicts = [r["verdict"] for r in study.comparison]
    if not args.quiet:
        worst = max((r.get("max_rel_diff") or 0.0 for r in study.comparison), default=0.0)
        print(f"{sc.name}: {verdicts.count('pass')}/{len(verdicts)} state-parameter pairs agree "
              f"within {args.tol:g} (worst relative difference {worst:.2e}); report in {paths['report']}")
    return 1 if ("fail" in verdicts or "failed" in verdicts) else 0


def _cmd_export(args: argparse.Namespace) -> int:
    from helixcosim.cosim.export import export_fmu, export_ssp
    from helixcosim.cosim.scenario import load_scenario
    from helixcosim.cosim.fileio import check_output_file
    fmu_dir = Path(args.fmu_dir) if args.fmu_dir else None
    try:
        sc = load_scenario(args.scenario)
        check_output_file(Path(args.out))
        if args.kind == "fmu":
            path = export_fmu(sc, Path(args.out), fmu_dir=fmu_dir, step=args.step)
        else:
            path = export_ssp(sc, Path(args.out), fmu_dir=fmu_dir, for_fmpy=not args.strict_magnet)
    except OSError as exc:
        print(f"helixcosim export-{args.kind}: cannot write {args.out!r}: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"{sc.name}: wrote {path}")
    return 0


def _engine_options(p: argparse.ArgumentParser, runs: str = "runs") -> None:
    """--workers, --scheduler and --timeout: where a multi-run command's runs go (the study
    engine, :mod:`helixcosim.studies.engine`), the same for every such command."""
    p.add_argument("--workers", "--jobs", dest="workers", type=int, default=None, metavar="N",
                   help=f"local worker processes for the {runs} (default: the usable CPUs; 1: one "
                        "after the other in this process); --jobs is the same option")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help=f"run the {runs} on an existing Dask cluster, e.g. tcp://host:8786 (started "
                        "with `dask scheduler` and `dask worker`; see the README)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="per-run wall-clock limit [s] (default: the scenario's experiment.timeout): "
                        "a run still going after it (+10 %% and 2 s) is failed and its worker restarted")


def _engine_kw(args: argparse.Namespace) -> dict:
    from helixcosim.studies.engine import check_options
    return check_options(args.workers, args.scheduler, args.timeout)


def _common_options(p: argparse.ArgumentParser) -> None:
    """--quiet and --fmu-dir, shared by the commands that run scenarios."""
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.add_argument("--fmu-dir", default=None, metavar="DIR",
                   help="where built-in FMUs are found or built (default $HELIXCOSIM_FMU_DIR, else "
                        "helixcosim/fmus in the user's cache folder)")


def make_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="helixcosim",
        description="FMI co-simulation of magnetically driven helical microrobots.")
    parser.add_argument("--version", action="version", version=f"helixcosim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_LazyParser)
    sub.required = True

    _add_build(sub)
    _add_run(sub)
    _add_reproduce(sub)
    _add_sensitivity(sub)
    _add_export_fmu(sub)
    _add_export_ssp(sub)
    _add_gsa(sub)
    _add_closed_loop(sub)
    return parser


def _add_build(subparsers) -> None:
    """The ``build`` subcommand."""
    p = subparsers.add_parser("build", help="build the FMUs (HelixPlant, HelixPlantNative, RpmActuator, Tracker)",
                       description="Build every FMU the project has into DIR.")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default $HELIXCOSIM_FMU_DIR, else helixcosim/fmus in the "
                        "user's cache folder, where the other commands look for them)")
    p.add_argument("--force", action="store_true", help="rebuild FMUs that are up to date")
    p.add_argument("--quiet", action="store_true", help="only the built/up-to-date lines")
    p.add_argument("--only", default=None, metavar="NAMES",
                   help=f"comma-separated subset of {','.join(FMUS)}")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="FMI version: 2 (pythonfmu, default) or 3 (pythonfmu3: the variants "
                        "<NAME>3.fmu, same variables and physics)")
    p.add_argument("--host-only", action="store_true",
                   help="the native plant with this machine's binary only (default: also win64, darwin64 "
                        "and aarch64, cross-compiled with zig cc when the ziglang package is installed)")
    p.set_defaults(func=_cmd_build)


def _add_run(subparsers) -> None:
    """The ``run`` subcommand."""
    p = subparsers.add_parser("run", help="run a scenario (built-in name or TOML file)",
                       description="Run a co-simulation scenario and write results.csv, "
                                   "results.npz and summary.json.")
    p.add_argument("scenario", nargs="?", default=None,
                   help="built-in scenario name, a .toml file or an .ssp package (default fig2)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default results/NAME)")
    p.add_argument("--inprocess", action="store_true",
                   help="run the same physics in this process, without the FMI layer")
    p.add_argument("--step", type=float, default=None, metavar="H",
                   help="override the communication step [s]")
    _engine_options(p, "runs of a sweep")
    p.add_argument("--resume", action="store_true",
                   help="a sweep: continue the one checkpointed in --out (runs already recorded "
                        "are read back, not run again)")
    _common_options(p)
    p.set_defaults(func=_cmd_run)


def _add_reproduce(subparsers) -> None:
    """The ``reproduce`` subcommand."""
    p = subparsers.add_parser("reproduce", help="rerun the paper's Figs. 2, 3, 4, 7, 8 and compare with its numbers",
                       description="Run the built-in scenarios fig2, fig3, fig4 (the 60-run grid, in "
                                   "parallel), fig7 and fig8, and write report.md and report.json (paper "
                                   "vs ours, the ratio and why they differ), the figures as PNGs and every "
                                   "run's results under DIR/runs.")
    p.add_argument("--out", default=str(Path("results") / "reproduce"), metavar="DIR",
                   help="output folder (default results/reproduce)")
    _engine_options(p, "runs of the grids")
    p.add_argument("--quick", action="store_true",
                   help="short runs and a 2 x 2 x 2 grid (tests the machinery; not the reproduction)")
    _common_options(p)
    p.set_defaults(func=_cmd_reproduce)


def _add_sensitivity(subparsers) -> None:
    """The ``sensitivity`` subcommand."""
    p = subparsers.add_parser("sensitivity", help="analytic sensitivities checked against central differences",
                       description="Run the scenario with the plant's analytic sensitivities for PARAMS "
                                   "and perturbed co-simulations (central differences at two steps, in "
                                   "parallel); write sensitivity.json, sensitivities.npz, report.md and "
                                   "fig5.png (states and the normalised sensitivities of Eq. 19).")
    p.add_argument("scenario", nargs="?", default="fig5",
                   help="built-in scenario name or .toml file (default fig5: eta = 5 Pa s, f = 3 Hz, p = 7.5 cm)")
    p.add_argument("--params", default="f,p", metavar="LIST",
                   help="comma-separated parameters: the short names f, p, moment (the actuator's), "
                        "eta1, eta2, eta_gel, E_gel, m_head (the plant's), or 'unit.parameter' (any "
                        "Real parameter of any unit, e.g. plant.eta_gel,controller.kp); each is a "
                        "tangent direction carried through the loop (4 per analytic run; default f,p)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default results/NAME-sensitivity)")
    _engine_options(p, "perturbed runs")
    p.add_argument("--resume", action="store_true",
                   help="continue the study checkpointed in --out/runs (recorded runs are read back)")
    p.add_argument("--eps", type=float, default=1e-4,
                   help="relative difference step; a second estimate uses eps/10 (default 1e-4)")
    p.add_argument("--tol", type=float, default=1e-5,
                   help="largest relative difference analytic vs finite differences (default 1e-5)")
    p.add_argument("--inprocess", action="store_true", help="run the physics without the FMI layer")
    _common_options(p)
    p.set_defaults(func=_cmd_sensitivity)


def _add_export_fmu(subparsers) -> None:
    """The ``export-fmu`` subcommand."""
    p = subparsers.add_parser("export-fmu", help="the open-loop system as one FMU (an fmpy container FMU)",
                       description="Write the scenario's components, wiring and parameters as one FMI 2.0 "
                                   "co-simulation FMU (fmpy's container; Jacobi exchange after each step "
                                   "of H, the parts' outputs passed during initialisation).")
    p.add_argument("scenario", nargs="?", default=None, help="built-in scenario name or .toml file (default fig2)")
    p.add_argument("--out", default="HelixSystem.fmu", metavar="FILE", help="output file (default HelixSystem.fmu)")
    p.add_argument("--step", type=float, default=None, metavar="H",
                   help="internal step [s] (default the scenario's step)")
    _common_options(p)
    p.set_defaults(func=_cmd_export, kind="fmu")


def _add_export_ssp(subparsers) -> None:
    """The ``export-ssp`` subcommand."""
    p = subparsers.add_parser("export-ssp", help="the system as an SSP 1.0 package (SystemStructure.ssd + FMUs)",
                       description="Write the scenario as a System Structure and Parameterization package: "
                                   "SystemStructure.ssd (components, connections, parameter values, "
                                   "experiment) and the FMUs under resources/.  `helixcosim run X.ssp` runs it.")
    p.add_argument("scenario", nargs="?", default=None, help="built-in scenario name or .toml file (default fig2)")
    p.add_argument("--out", default="HelixSystem.ssp", metavar="FILE", help="output file (default HelixSystem.ssp)")
    p.add_argument("--strict-magnet", action="store_true",
                   help="keep the plant's refusal of a zero magnet moment (fmpy's SSP simulator then "
                        "fails at its first step, where it passes 0.0 on every connection)")
    _common_options(p)
    p.set_defaults(func=_cmd_export, kind="ssp")


def _add_gsa(subparsers) -> argparse.ArgumentParser:
    """The ``gsa`` subcommand (run by :func:`helixcosim.studies.gsa.main_gsa`; its arguments are
    added on first use, by :func:`_gsa_arguments`)."""
    return subparsers.add_parser(
        "gsa", help="global sensitivity analysis (Sobol', Morris) of a scenario output on Dask",
        description="Sample scenario parameters with SALib, run the scenario once per sample on a "
                    "Dask cluster (checkpointed; --resume continues), and write indices.json, "
                    "indices.png and samples.npz.",
        epilog="Outputs: mean_speed = mean speed along x in medium 1 [m/s]; rmse = Eq. 12 "
               "rotation-rate RMSE about x [rad/s]; lateral_drift = |(dy/dx, dz/dx)| of the path "
               "[m/m]; or a key path into the run summary, e.g. speed.medium1.speed_x. "
               "Example: helixcosim gsa fig2 --stop 2 --params actuator.f=3:7,plant.eta1=3:8 "
               "--n 32 --output mean_speed",
        build=_gsa_arguments)


def _gsa_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``gsa`` (their help names the methods, the outputs and T_SKIP)."""
    from helixcosim.analysis import T_SKIP
    from helixcosim.studies.designs import METHODS
    from helixcosim.studies.evaluators import QUANTITIES
    p.add_argument("scenario", nargs="?", default=None,
                   help="built-in scenario name or path to a .toml file (default fig2)")
    p.add_argument("--method", choices=METHODS, default="sobol", help="design and analysis (default sobol)")
    p.add_argument("--params", required=True, action="append", metavar="NAME=LOW:HIGH,...",
                   help="varied parameters, uniform on [LOW, HIGH], e.g. plant.eta1=3:8,actuator.f=3:7")
    p.add_argument("--n", type=int, default=64, metavar="N",
                   help="sobol: base sample size, a power of two (N(D+2) runs); morris: trajectories "
                        "(N(D+1) runs) (default 64)")
    p.add_argument("--output", default="mean_speed", metavar="QUANTITY",
                   help=f"{', '.join(QUANTITIES)} or a summary key path (default mean_speed)")
    p.add_argument("--second-order", action="store_true", help="sobol: also estimate S2 (N(2D+2) runs)")
    p.add_argument("--levels", type=int, default=4, metavar="L", help="morris: grid levels (default 4)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of the sampling and the confidence intervals (default 0)")
    p.add_argument("--stop", type=float, default=None, metavar="T",
                   help="override the scenario's stop time [s] (shorter runs for studies)")
    p.add_argument("--t-skip", type=float, default=T_SKIP, metavar="T",
                   help=f"initial transient left out of the output [s] (default {T_SKIP:g})")
    _engine_options(p)
    p.add_argument("--max-runs", type=int, default=100_000, metavar="N",
                   help="refuse a design of more runs than this (default 100000)")
    p.add_argument("--batch", type=int, default=None, metavar="B",
                   help="runs kept in flight on the cluster (default 4 per worker)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default results/gsa-NAME-METHOD)")
    p.add_argument("--resume", action="store_true",
                   help="continue the study checkpointed in DIR (skips completed runs)")
    p.add_argument("--retry-failed", action="store_true", help="with --resume: run failed runs again")
    p.add_argument("--inprocess", action="store_true",
                   help="run the physics in the workers without the FMI layer")
    p.add_argument("--fmu-dir", default=None, metavar="DIR",
                   help="where built-in FMUs are found or built (default $HELIXCOSIM_FMU_DIR, else helixcosim/fmus in the user's cache folder)")
    p.add_argument("--quiet", action="store_true", help="no progress display or table")
    from helixcosim.studies.gsa import main_gsa
    p.set_defaults(func=main_gsa)


def _add_closed_loop(subparsers) -> argparse.ArgumentParser:
    """The ``closed-loop`` subcommand (run by :func:`helixcosim.control.closedloop.main_closed_loop`;
    its description and arguments are added on first use, by :func:`_closed_loop_arguments`)."""
    return subparsers.add_parser("closed-loop", help="path following: closed loop vs open loop",
                                 build=_closed_loop_arguments)


def _closed_loop_arguments(p: argparse.ArgumentParser) -> None:
    """The description and arguments of ``closed-loop`` (from :mod:`helixcosim.control.closedloop`)."""
    from helixcosim.control import closedloop
    p.description = closedloop.__doc__.split("\n\n")[0]
    p.add_argument("scenario", nargs="?", default="line", help="built-in (line, curve, turn) or .toml (default line)")
    p.add_argument("--controller", default=None, metavar="|".join(closedloop._BUILTIN) + "|module:attr",
                   help="controller (default: the scenario's own: " + _builtin_controllers() + ")")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default results/closed-loop/NAME)")
    p.add_argument("--stop", type=float, default=None, help="override the stop time [s]")
    p.add_argument("--cosim", action="store_true", help="run through the FMUs (default: in-process)")
    p.add_argument("--robustness", default=None, metavar="LIST",
                   help="instead: the sensitivity of the RMS cross-track error to up to 4 "
                        "'unit.parameter' names, closed loop vs open loop, from the tangents carried "
                        "through the FMUs (robustness.md, robustness.json)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=_closed_loop_or_robustness)


def _builtin_controllers() -> str:
    """Which controller each built-in closed-loop scenario runs, read from the scenario files
    (so that --help names the real default)."""
    from helixcosim.cosim.scenario import raw_scenario
    out = []
    for name in ("line", "curve", "turn"):
        fmu = raw_scenario(name)["components"]["controller"]["fmu"]
        out.append(f"{fmu.rsplit(':', 1)[-1]} in {name}")
    return ", ".join(out)


def _closed_loop_or_robustness(args: argparse.Namespace) -> int:
    """``closed-loop``: the closed/open study, or with ``--robustness`` the robustness table."""
    if args.robustness:
        from helixcosim.studies.robustness import main_robustness
        return main_robustness(args)
    from helixcosim.control.closedloop import main_closed_loop
    return main_closed_loop(args)


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line on stderr (exit status 2), not the usage text."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _LazyParser(_Parser):
    """A subcommand's parser whose arguments ``build(parser)`` adds on first use (parsing, help,
    usage), so that building the command line imports no implementation module; without
    ``build`` an ordinary :class:`_Parser`."""

    def __init__(self, *args, build=None, **kwargs):
        super().__init__(*args, **kwargs)
        self._build = build

    def _built(self) -> None:
        if self._build is not None:
            build, self._build = self._build, None
            build(self)

    def parse_known_args(self, args=None, namespace=None):
        self._built()
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:
        self._built()
        return super().format_usage()

    def format_help(self) -> str:
        self._built()
        return super().format_help()


def main(argv: list[str] | None = None) -> int:
    import os
    parser = make_parser()
    args = parser.parse_args(argv)
    from helixcosim.studies.engine import EngineError
    from helixcosim.cosim.scenario import ScenarioError
    from helixcosim.cosim.fileio import UsageError
    fd = getattr(args, "fmu_dir", None)
    if fd is not None and Path(fd).exists() and not Path(fd).is_dir():
        print(f"helixcosim {args.command}: error: --fmu-dir {fd!r} exists and is not a folder",
              file=sys.stderr)
        return 2
    from helixcosim.cosim import interrupts
    try:
        with interrupts.handling():
            rc = args.func(args)
            sig = interrupts.pending()
        # a run ended early by a signal has said so (its results are kept, marked incomplete)
        return 128 + sig if sig is not None else rc
    except interrupts.Interrupted as exc:
        print(f"helixcosim {args.command}: interrupted by {exc.name}; what was complete is kept "
              "(a sweep or study in --out continues with --resume)", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        print(f"helixcosim {args.command}: interrupted", file=sys.stderr)
        return 130
    except (EngineError, UsageError) as exc:  # --workers, --scheduler, --timeout, --out: usage errors
        print(f"helixcosim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ScenarioError as exc:  # every subcommand: a scenario (or its use) that cannot run
        print(f"helixcosim {args.command}: scenario error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - one line, no traceback (HELIXCOSIM_TRACEBACK=1 for it)
        if os.environ.get("HELIXCOSIM_TRACEBACK", "0") == "1":
            raise
        print(f"helixcosim {args.command}: error: {type(exc).__name__}: {_first_line(exc)} "
              "(HELIXCOSIM_TRACEBACK=1 shows where)", file=sys.stderr)
        return 1


def console_main() -> None:
    """The ``helixcosim`` entry point: :func:`main`, then the normal interpreter exit with its
    status.  (A process that had loaded pythonfmu FMUs used to abort in glibc at exit, because
    pythonfmu's wrapper releases a destroyed ``shared_ptr`` from a library destructor; the glue
    now resets it first, see :func:`helixcosim.units.glue.guard_library_exit`, so no ``os._exit``
    guard hides a crash at shutdown any more.)"""
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    console_main()
