"""Build the project's FMUs with pythonfmu.

The list of FMUs lives in :data:`FMUS` (one source of truth for the builder, the
CLI, the orchestrator and the tests).  Each FMU is built from its folder under
``fmus/``: the thin slave script ``<ModelName>.py``, its pure physics package,
and the shared glue package vendored under a name unique to the FMU.

Each FMU also has an FMI 3.0 co-simulation variant, ``<ModelName>3`` (``build_fmu(spec, out,
fmi=3)``, pythonfmu3): the script ``<ModelName>3.py`` whose slave drives the FMI 2 slave class
through :mod:`helixcosim.fmuglue.fmi3`, so the variables and the physics stay single-sourced.
"""
from __future__ import annotations

import functools
import importlib
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .fileio import write_atomic

__all__ = ["FmuSpec", "FMUS", "FMUS3", "FMI_VERSIONS", "BuildError", "build_fmu", "build_fmus", "build_all",
           "stale", "default_fmu_dir", "fmu_stamp", "up_to_date", "STAMP_FILE"]

#: the file in an FMU's resources that records what it was built from (see :func:`fmu_stamp`)
STAMP_FILE = "helixcosim_build.json"


def default_fmu_dir() -> Path:
    """Where built-in FMUs are built and found unless told otherwise: ``$HELIXCOSIM_FMU_DIR``,
    else ``helixcosim/fmus`` in the user's cache folder (``$XDG_CACHE_HOME`` or ``~/.cache``);
    never inside the installed package."""
    import os
    env = os.environ.get("HELIXCOSIM_FMU_DIR")
    if env:
        return Path(env)
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "helixcosim" / "fmus"

#: the FMI versions an FMU can be built for (2: pythonfmu, 3: pythonfmu3)
FMI_VERSIONS = (2, 3)


def _check_fmi(fmi: int) -> None:
    if fmi not in FMI_VERSIONS:
        versions = " or ".join(map(str, FMI_VERSIONS))
        raise ValueError(f"fmi = {fmi!r}: the FMUs can be built for FMI {versions}")


@dataclass(frozen=True)
class FmuSpec:
    """Where one FMU's sources are.

    Attributes
    ----------
    model : str
        Model name and identifier (``HelixPlant`` -> ``HelixPlant.fmu``).
    package : str
        Its pure physics package (never imports pythonfmu): installed as
        ``helixcosim.<package>``, bundled in the FMU under this unique top-level name.
    folder_name : str
        Its source folder under ``fmus/`` (installed as :mod:`helixcosim.fmus` package data).
    compiled : bool
        Its physics carries a compiled library (built for this machine's platform only).
    """

    model: str
    package: str
    folder_name: str
    compiled: bool = False

    @property
    def folder(self) -> Path:
        """The FMU's source folder (slave scripts and README)."""
        from .fmus import source_folder
        return source_folder(self.folder_name)

    @property
    def package_dir(self) -> Path:
        """The folder of the installed physics package."""
        pkg = importlib.import_module(f"helixcosim.{self.package}")
        return Path(pkg.__file__).resolve().parent

    @property
    def script(self) -> Path:
        return self.folder / f"{self.model}.py"

    def model_identifier(self, fmi: int = 2) -> str:
        """The model name and identifier of the FMI ``fmi`` build (``HelixPlant3`` for FMI 3)."""
        _check_fmi(fmi)
        return self.model if fmi == 2 else f"{self.model}3"

    def script_for(self, fmi: int = 2) -> Path:
        """The slave script of the FMI ``fmi`` build."""
        return self.folder / f"{self.model_identifier(fmi)}.py"

    @property
    def glue_name(self) -> str:
        return f"{self.package}_fmuglue"

    def sources(self, fmi: int = 2) -> list[Path]:
        """Every file the FMI ``fmi`` build bundles from this project (scripts, README, the
        physics package with its compiled library, the glue), sorted."""
        from . import fmuglue
        files = [self.script_for(fmi), self.script, self.folder / "README.md"]
        for root in (self.package_dir, Path(fmuglue.__file__).resolve().parent):
            files += [p for p in root.rglob("*") if p.is_file() and not _ignored(p)]
        return sorted(set(f for f in files if f.is_file()))

    def stamp(self, fmi: int = 2) -> str:
        """The build stamp of the FMI ``fmi`` FMU: a digest of the helixcosim version, the FMI
        version and every bundled source file's path and contents (an FMU whose stamp equals
        this one is up to date); computed once per process (the installed sources do not change
        under a running program)."""
        return _stamp(self, fmi)

    def fmu_path(self, out: Path, fmi: int = 2) -> Path:
        """Where the FMI ``fmi`` FMU is in the folder ``out``."""
        return Path(out) / f"{self.model_identifier(fmi)}.fmu"


@functools.lru_cache(maxsize=None)
def _stamp(spec: FmuSpec, fmi: int) -> str:
    import hashlib
    from . import __version__
    h = hashlib.sha256(f"helixcosim {__version__} fmi {fmi} {spec.model}\n".encode())
    for f in spec.sources(fmi):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def _ignored(path: Path) -> bool:
    return "__pycache__" in path.parts or path.suffix == ".pyc"


FMUS: dict[str, FmuSpec] = {
    "HelixPlant": FmuSpec("HelixPlant", "helixplant", "helix_plant", compiled=True),
    "RpmActuator": FmuSpec("RpmActuator", "rpmactuator", "rpm_actuator"),
    "Tracker": FmuSpec("Tracker", "camtracker", "tracker"),
}

#: the FMI 3.0 variants by their model identifier (``"HelixPlant3"`` -> the HelixPlant spec)
FMUS3: dict[str, FmuSpec] = {spec.model_identifier(3): spec for spec in FMUS.values()}


class BuildError(RuntimeError):
    """An FMU could not be built; the message carries the builder's output."""


def build_fmu(spec: FmuSpec, out: Path, fmi: int = 2) -> Path:
    """Build one FMU into ``out`` and return its path (FMI 2.0 with pythonfmu, or with
    ``fmi=3`` its FMI 3.0 variant ``<Model>3.fmu`` with pythonfmu3); see :func:`build_fmus`."""
    return build_fmus([spec], out, fmi)[0]


def build_fmus(specs: list[FmuSpec], out: Path, fmi: int = 2) -> list[Path]:
    """Build several FMUs into ``out`` in one child process and return their paths.

    The build runs in a child process: pythonfmu's builder imports and instantiates the slave
    script in the building process, which should not be the process that later loads the FMUs.
    One child builds them all (one interpreter start and one import of the builder: about
    0.3 s per FMU).  Each FMU is written to a temporary name and renamed on success, so a
    failed build never leaves a half-written ``.fmu`` behind.
    """
    import subprocess
    import sys

    out = Path(out)
    if not specs:
        return []
    names = [s.model_identifier(fmi) for s in specs]
    proc = subprocess.run([sys.executable, "-m", "helixcosim.build", str(out), str(fmi),
                           *[s.model for s in specs]], capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"building {', '.join(n + '.fmu' for n in names)} failed (exit "
                         f"{proc.returncode}):\n{proc.stderr.strip() or proc.stdout.strip()}")
    return [s.fmu_path(out, fmi) for s in specs]


def _build_here(spec: FmuSpec, out: Path) -> Path:
    """Build one FMU in this process (see :func:`build_fmu`)."""
    from pythonfmu.builder import FmuBuilder

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    script = spec.script
    if not script.is_file():
        raise FileNotFoundError(f"slave script for {spec.model} not found: {script}")
    with tempfile.TemporaryDirectory(prefix=f"build_{spec.model}_") as tmp:
        tmp = Path(tmp)
        doc = _stage(spec, tmp, [script])
        staging = tmp / "fmu"
        built = FmuBuilder.build_FMU(
            tmp / script.name,
            dest=staging,
            project_files=[tmp / spec.package, tmp / spec.glue_name, tmp / STAMP_FILE],
            documentation_folder=doc,
            canGetAndSetFMUstate=True,
            canSerializeFMUstate=True,
            canHandleVariableCommunicationStepSize=True,
        )
        final = spec.fmu_path(out)
        _install(built, final, spec)
    return final


def _build_here3(spec: FmuSpec, out: Path) -> Path:
    """Build the FMI 3.0 variant of one FMU in this process (see :func:`build_fmu`).

    The FMU bundles its FMI 3 script, the FMI 2 script it drives (under the FMI 2 FMU's module
    name), the physics package, the glue (with :mod:`~helixcosim_fmuglue.fmi3`) under the same
    unique name as in the FMI 2 FMU, and pythonfmu's Python files (the FMI 2 slave class derives
    from ``pythonfmu.Fmi2Slave``); pythonfmu3 adds itself."""
    import pythonfmu
    from pythonfmu3 import FmuBuilder

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    name = spec.model_identifier(3)
    script3, script2 = spec.script_for(3), spec.script
    for s in (script3, script2):
        if not s.is_file():
            raise FileNotFoundError(f"slave script for {name} not found: {s}")
    with tempfile.TemporaryDirectory(prefix=f"build_{name}_") as tmp:
        tmp = Path(tmp)
        doc = _stage(spec, tmp, [script3, script2], fmi=3)
        fmu2_dir = tmp / "pythonfmu"  # like pythonfmu's own builder: its top-level .py files
        fmu2_dir.mkdir()
        for f in Path(pythonfmu.__file__).resolve().parent.glob("*.py"):
            shutil.copy2(f, fmu2_dir / f.name)
        staging = tmp / "fmu"
        built = FmuBuilder.build_FMU(
            tmp / script3.name,
            dest=staging,
            project_files=[tmp / script2.name, tmp / spec.package, tmp / spec.glue_name, fmu2_dir,
                           tmp / STAMP_FILE],
            documentation_folder=doc,
            canGetAndSetFMUState=True,
            canSerializeFMUState=True,
            canHandleVariableCommunicationStepSize=True,
        )
        final = spec.fmu_path(out, 3)
        _install(built, final, spec)
    return final


def _stage(spec: FmuSpec, tmp: Path, scripts: list[Path], fmi: int = 2) -> Path:
    """Copy into ``tmp`` what an FMU bundles: its scripts, its physics package (with the plant's
    compiled library), the glue under the FMU's own name, the build stamp
    (``helixcosim_build.json``, see :func:`fmu_stamp`), and its README as the documentation folder
    (returned)."""
    import json
    from . import __version__, fmuglue

    glue_dir = Path(fmuglue.__file__).resolve().parent
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for script in scripts:
        shutil.copy2(script, tmp / script.name)
    shutil.copytree(spec.package_dir, tmp / spec.package, ignore=ignore)
    shutil.copytree(glue_dir, tmp / spec.glue_name, ignore=ignore)
    stamp = tmp / STAMP_FILE
    stamp.write_text(json.dumps({"helixcosim": __version__, "model": spec.model_identifier(fmi),
                                 "fmi": fmi, "sources_sha256": spec.stamp(fmi)}, indent=1))
    readme = spec.folder / "README.md"
    doc = tmp / "documentation"
    doc.mkdir()
    if readme.is_file():
        shutil.copy2(readme, doc / "README.md")
    return doc


def fmu_stamp(path: Path) -> str | None:
    """The build stamp recorded in a built FMU (``resources/helixcosim_build.json``), or None
    when the file is not such an FMU."""
    import json
    import zipfile
    try:
        with zipfile.ZipFile(path) as z:
            return json.loads(z.read(f"resources/{STAMP_FILE}"))["sources_sha256"]
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def up_to_date(spec: FmuSpec, path: Path, fmi: int = 2) -> bool:
    """Whether the FMU at ``path`` was built from exactly the installed sources."""
    return Path(path).is_file() and fmu_stamp(path) == spec.stamp(fmi)


def _install(built: Path, final: Path, spec: FmuSpec | None = None) -> None:
    """Copy ``built`` to ``final`` atomically (:func:`helixcosim.fileio.write_atomic`: a unique
    temporary sibling, renamed when complete), so processes building the same FMU into one folder
    at once never see or remove each other's half-written copy.  An FMU whose physics carries a
    compiled library (the plant's kernels) keeps only the binaries of this machine's platform:
    pythonfmu adds a win64 wrapper, but the kernels in it are built for this machine."""
    keep = platform_folders() if spec is not None and spec.compiled else None

    def write(tmp: Path) -> None:
        if keep is None:
            shutil.copy2(built, tmp)
            return
        import zipfile
        with zipfile.ZipFile(built) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
            for item in src.infolist():
                parts = item.filename.split("/")
                if parts[0] == "binaries" and len(parts) > 2 and parts[1] not in keep:
                    continue
                dst.writestr(item, src.read(item.filename))
    write_atomic(final, write)


def platform_folders() -> set[str]:
    """This machine's FMI binary folder names (FMI 2 and FMI 3 spelling)."""
    import platform
    import sys
    machine = platform.machine().lower()
    bits = "64" if sys.maxsize > 2**32 else "32"
    if sys.platform.startswith("linux"):
        return {f"linux{bits}", f"{'x86_64' if machine in ('x86_64', 'amd64') else machine}-linux"}
    if sys.platform == "darwin":
        return {f"darwin{bits}", f"{'x86_64' if machine == 'x86_64' else 'aarch64'}-darwin"}
    return {f"win{bits}", f"{'x86_64' if machine in ('x86_64', 'amd64') else machine}-windows"}


def stale(out: Path, names: list[str] | None = None, fmi: int = 2) -> list[FmuSpec]:
    """The FMUs (all, or those in ``names``) missing from ``out`` or not built from the installed
    sources."""
    specs = [FMUS[n] for n in names] if names else list(FMUS.values())
    return [s for s in specs if not up_to_date(s, s.fmu_path(out, fmi), fmi)]


def build_all(out: Path | None = None, names: list[str] | None = None, fmi: int = 2,
              force: bool = False) -> list[tuple[Path, bool]]:
    """Build every FMU the project has (or those in ``names``, FMI 2 model names) into ``out``
    (default :func:`default_fmu_dir`) for FMI ``fmi`` (2 or 3), skipping those already built
    from the same sources unless ``force``.  Returns (path, built) for each FMU: ``built`` is
    False for one that was up to date."""
    _check_fmi(fmi)
    out = Path(out) if out is not None else default_fmu_dir()
    specs = [FMUS[n] for n in names] if names else list(FMUS.values())
    todo = specs if force else stale(out, names, fmi)
    build_fmus(todo, out, fmi)
    return [(s.fmu_path(out, fmi), s in todo) for s in specs]


if __name__ == "__main__":  # python -m helixcosim.build OUT FMI MODEL... (used by build_fmus)
    import sys

    _out, _fmi = Path(sys.argv[1]), int(sys.argv[2])
    _check_fmi(_fmi)
    for _model in sys.argv[3:]:
        print((_build_here if _fmi == 2 else _build_here3)(FMUS[_model], _out))
