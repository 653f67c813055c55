"""A component's ``fmu`` entry as a file, and the building of the built-in FMUs before a run.

Building is an explicit step: the callers of :func:`helixcosim.cosim.master.run_scenario` (the
command line, the study engine, the closed loop, the paper's reproduction) call :func:`ensure_built`
first, and a run only looks its FMUs up (:func:`built_fmu`), never builds them.  :func:`fmu_file`
resolves one entry and builds it if need be, for the code that resolves paths before runs (a study's
client, a worker's pool, the exports).
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable, Iterable

from helixcosim.cosim.build import FMUS, build_fmus, default_fmu_dir, stale, up_to_date
from helixcosim.cosim.scenario import Scenario, ScenarioError
from helixcosim.cosim.units import PYTHON_PREFIX

__all__ = ["fmu_file", "built_fmu", "ensure_built", "announce_on_stderr"]

def announce_on_stderr(message: str) -> None:
    """The default announcement of a build: one line on stderr."""
    print(message, file=sys.stderr, flush=True)


def _folder(fmu_dir: Path | None) -> Path:
    return Path(fmu_dir) if fmu_dir else default_fmu_dir()


def _not_a_built_in(model_or_path: str) -> Path:
    """The path of an ``fmu`` entry that is not a built-in model (a ScenarioError if none)."""
    if model_or_path.startswith(PYTHON_PREFIX):
        raise ScenarioError(f"fmu: {model_or_path!r} is a Python unit, not an FMU file")
    path = Path(model_or_path)
    if not path.is_file():
        raise ScenarioError(f"fmu: {model_or_path!r} is neither a built-in model "
                            f"({', '.join(FMUS)}) nor an existing .fmu file")
    return path


def built_fmu(model_or_path: str, fmu_dir: Path | None = None) -> Path:
    """The FMU file of a built-in model as built in ``fmu_dir`` (default
    :func:`~helixcosim.cosim.build.default_fmu_dir`), or the given path; never builds.

    Raises
    ------
    ScenarioError
        A Python unit, a path that is no file, or a built-in model not built (or built from other
        sources) in that folder: the message says to build it first (:func:`ensure_built`).
    """
    if model_or_path not in FMUS:
        return _not_a_built_in(model_or_path)
    folder = _folder(fmu_dir)
    path = FMUS[model_or_path].fmu_path(folder)
    if not up_to_date(FMUS[model_or_path], path):
        why = "not built yet" if not path.is_file() else "built from other sources"
        raise ScenarioError(f"fmu: {model_or_path!r}: {path.name} in {folder.resolve()} is {why}; build it "
                            "before the run (helixcosim build, or helixcosim.cosim.fmufiles.ensure_built)")
    return path


def fmu_file(model_or_path: str, fmu_dir: Path | None = None,
             announce: Callable[[str], None] = announce_on_stderr) -> Path:
    """The FMU file for a built-in model name, built into ``fmu_dir`` (default
    :func:`~helixcosim.cosim.build.default_fmu_dir`) if missing or not built from the installed
    sources, or the given path.  A build is announced through ``announce`` (the models and the
    folder): every pythonfmu FMU of the folder that is stale (a run uses all three), and a native
    one when it is the one asked for."""
    if model_or_path not in FMUS:
        return _not_a_built_in(model_or_path)
    folder = _folder(fmu_dir)
    path = FMUS[model_or_path].fmu_path(folder)
    if not up_to_date(FMUS[model_or_path], path):
        todo = [s for s in stale(folder) if not s.native or s.model == model_or_path]
        why = "not built yet" if not path.is_file() else "built from other sources"
        announce(f"helixcosim: building {', '.join(s.model + '.fmu' for s in todo)} into "
                 f"{folder.resolve()} ({why}; about a second, once)")
        build_fmus(todo, folder)
    return path


def ensure_built(scenarios: Scenario | Iterable[Scenario], fmu_dir: Path | None = None, *,
                 inprocess: bool = False,
                 announce: Callable[[str], None] = announce_on_stderr) -> dict[str, Path]:
    """Build the built-in FMUs that the components of ``scenarios`` (one or several) name and that
    are missing from ``fmu_dir`` or stale, before their runs (nothing with ``inprocess``: those
    runs use the slave classes).  Returns {model: FMU file}.  A component whose ``fmu`` is a path
    or a Python unit is left to the run (it refuses a bad one with the component's key)."""
    if inprocess:
        return {}
    if isinstance(scenarios, Scenario):
        scenarios = [scenarios]
    paths: dict[str, Path] = {}
    for sc in scenarios:
        for c in sc.components.values():
            if c.fmu in FMUS and c.fmu not in paths:
                paths[c.fmu] = fmu_file(c.fmu, fmu_dir, announce)
    return paths
