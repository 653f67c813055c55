"""Build the project's FMUs with pythonfmu.

The list of FMUs lives in :data:`FMUS` (one source of truth for the builder, the
CLI, the orchestrator and the tests).  Each FMU is built from its folder under
``fmus/``: the thin slave script ``<ModelName>.py``, its pure physics package,
and the shared glue package vendored under a name unique to the FMU.
"""
from __future__ import annotations

import importlib
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

__all__ = ["FmuSpec", "FMUS", "BuildError", "build_fmu", "build_all", "DEFAULT_OUT"]

DEFAULT_OUT = Path("build/fmus")


@dataclass(frozen=True)
class FmuSpec:
    """Where one FMU's sources are.

    Attributes
    ----------
    model : str
        Model name and identifier (``HelixPlant`` -> ``HelixPlant.fmu``).
    package : str
        Its pure physics package (unique module name, never imports pythonfmu).
    """

    model: str
    package: str

    @property
    def folder(self) -> Path:
        """The FMU's source folder (the physics package's parent)."""
        pkg = importlib.import_module(self.package)
        return Path(pkg.__file__).resolve().parent.parent

    @property
    def script(self) -> Path:
        return self.folder / f"{self.model}.py"

    @property
    def glue_name(self) -> str:
        return f"{self.package}_fmuglue"


FMUS: dict[str, FmuSpec] = {
    "HelixPlant": FmuSpec("HelixPlant", "helixplant"),
    "RpmActuator": FmuSpec("RpmActuator", "rpmactuator"),
    "Tracker": FmuSpec("Tracker", "camtracker"),
}


def _available(spec: FmuSpec) -> bool:
    try:
        return spec.script.is_file()
    except ModuleNotFoundError:
        return False


class BuildError(RuntimeError):
    """An FMU could not be built; the message carries the builder's output."""


def build_fmu(spec: FmuSpec, out: Path) -> Path:
    """Build one FMU into ``out`` and return its path.

    The build runs in a child process: pythonfmu's builder imports and instantiates the slave
    script in the building process, and a process that later also loads the FMUs it built can
    then crash at exit (seen with pythonfmu 0.7 as glibc heap corruption after interpreter
    shutdown).  The FMU is written to a temporary name and renamed on success, so a failed
    build never leaves a half-written ``.fmu`` behind.
    """
    import subprocess
    import sys

    out = Path(out)
    proc = subprocess.run([sys.executable, "-m", "orchestrator.build", spec.model, str(out)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"building {spec.model}.fmu failed (exit {proc.returncode}):\n"
                         f"{proc.stderr.strip() or proc.stdout.strip()}")
    return out / f"{spec.model}.fmu"


def _build_here(spec: FmuSpec, out: Path) -> Path:
    """Build one FMU in this process (see :func:`build_fmu`)."""
    from pythonfmu.builder import FmuBuilder

    import helixcosim_fmuglue

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    script = spec.script
    if not script.is_file():
        raise FileNotFoundError(f"slave script for {spec.model} not found: {script}")
    pkg_dir = Path(importlib.import_module(spec.package).__file__).resolve().parent
    glue_dir = Path(helixcosim_fmuglue.__file__).resolve().parent
    with tempfile.TemporaryDirectory(prefix=f"build_{spec.model}_") as tmp:
        tmp = Path(tmp)
        ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
        shutil.copy2(script, tmp / script.name)
        shutil.copytree(pkg_dir, tmp / spec.package, ignore=ignore)
        shutil.copytree(glue_dir, tmp / spec.glue_name, ignore=ignore)
        readme = spec.folder / "README.md"
        doc = tmp / "documentation"
        doc.mkdir()
        if readme.is_file():
            shutil.copy2(readme, doc / "README.md")
        staging = tmp / "fmu"
        built = FmuBuilder.build_FMU(
            tmp / script.name,
            dest=staging,
            project_files=[tmp / spec.package, tmp / spec.glue_name],
            documentation_folder=doc,
            canGetAndSetFMUstate=True,
            canSerializeFMUstate=True,
            canHandleVariableCommunicationStepSize=True,
        )
        final = out / f"{spec.model}.fmu"
        partial = out / f".{spec.model}.fmu.partial"
        shutil.copy2(built, partial)
        partial.replace(final)
    return final


def build_all(out: Path = DEFAULT_OUT, names: list[str] | None = None) -> list[Path]:
    """Build every FMU the project has (or those in ``names``) into ``out``."""
    specs = [FMUS[n] for n in names] if names else [s for s in FMUS.values() if _available(s)]
    return [build_fmu(s, Path(out)) for s in specs]


if __name__ == "__main__":  # python -m orchestrator.build MODEL OUT (used by build_fmu)
    import sys

    _model, _out = sys.argv[1], Path(sys.argv[2])
    print(_build_here(FMUS[_model], _out))
