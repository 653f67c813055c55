"""The ``helixcosim`` command-line program."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__
from .build import DEFAULT_OUT, FMUS, build_all


def _cmd_build(args: argparse.Namespace) -> int:
    names = args.only.split(",") if args.only else None
    if names:
        unknown = [n for n in names if n not in FMUS]
        if unknown:
            print(f"helixcosim build: unknown FMU {unknown[0]!r}; known: {', '.join(FMUS)}",
                  file=sys.stderr)
            return 2
    for path in build_all(Path(args.out), names):
        print(f"built {path}")
    return 0


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="helixcosim",
        description="FMI co-simulation of magnetically driven helical microrobots.")
    parser.add_argument("--version", action="version", version=f"helixcosim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("build", help="build the FMUs (HelixPlant, RpmActuator, Tracker)",
                       description="Build every FMU the project has into DIR.")
    p.add_argument("--out", default=str(DEFAULT_OUT), metavar="DIR",
                   help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--only", default=None, metavar="NAMES",
                   help=f"comma-separated subset of {','.join(FMUS)}")
    p.set_defaults(func=_cmd_build)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
