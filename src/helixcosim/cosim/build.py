"""Build the project's FMUs with pythonfmu.

The list of FMUs lives in :data:`FMUS` (one source of truth for the builder, the
CLI, the orchestrator and the tests).  Each FMU is built from its folder under
``src/helixcosim/units/``: the thin slave script ``<ModelName>.py``, its pure physics package,
and the shared glue package vendored under a name unique to the FMU.

Each FMU also has an FMI 3.0 co-simulation variant, ``<ModelName>3`` (``build_fmu(spec, out,
fmi=3)``, pythonfmu3): the script ``<ModelName>3.py`` whose slave drives the FMI 2 slave class
through :mod:`helixcosim.units.glue.fmi3`, so the variables and the physics stay single-sourced.
"""
from __future__ import annotations

import functools
import importlib
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

__all__ = ["FmuSpec", "FMUS", "FMUS3", "FMI_VERSIONS", "BuildError", "build_fmu", "build_fmus", "build_all",
           "stale", "default_fmu_dir", "fmu_stamp", "fmu_record", "python_record", "up_to_date", "STAMP_FILE"]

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
        ``helixcosim.units.<folder_name>.<package>``, bundled in the FMU under this unique top-level name.
    folder_name : str
        Its unit's folder under ``src/helixcosim/units/`` (the sub-package :mod:`helixcosim.units.<folder_name>`).
    compiled : bool
        Its physics carries a compiled library (built for this machine's platform only).
    native : bool
        A C-only FMU (no Python in it: :mod:`helixcosim.cosim.native_build`), built with the system C
        compiler from ``<folder>/native`` and the physics package's C kernels; its variables are
        those of the pythonfmu model ``table_model``.
    """

    model: str
    package: str
    folder_name: str
    compiled: bool = False
    native: bool = False
    table_model: str = ""

    @property
    def folder(self) -> Path:
        """The FMU's source folder (slave scripts and README)."""
        from helixcosim.units import source_folder
        return source_folder(self.folder_name)

    @property
    def package_module(self) -> str:
        """The installed physics package's import name (``helixcosim.units.plant.helixplant``)."""
        return f"helixcosim.units.{self.folder_name}.{self.package}"

    @property
    def package_dir(self) -> Path:
        """The folder of the installed physics package."""
        pkg = importlib.import_module(self.package_module)
        return Path(pkg.__file__).resolve().parent

    @property
    def script(self) -> Path:
        """The pythonfmu slave script (a native FMU's: the one whose variable table it shares)."""
        return self.folder / f"{self.table_model or self.model}.py"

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
        from helixcosim.units import glue as fmuglue
        if self.native:
            from helixcosim.cosim import native_build
            from helixcosim.units.glue import model_description, variables
            files = [*native_build.native_sources(fmi), self.folder / "native" / "README.md",
                     self.script, Path(native_build.__file__), Path(variables.__file__),
                     Path(model_description.__file__), *native_build.fmi_header_files(fmi)]
            if fmi == 3:  # its description is the pythonfmu3 variant's
                from helixcosim.cosim import native_fmi3
                files += [self.folder / f"{self.table_model}3.py", Path(native_fmi3.__file__),
                          Path(fmuglue.__file__).parent / "fmi3.py"]
            return sorted(set(Path(f).resolve() for f in files))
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
    from helixcosim import __version__
    h = hashlib.sha256(f"helixcosim {__version__} fmi {fmi} {spec.model}\n".encode())
    for f in spec.sources(fmi):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def _ignored(path: Path) -> bool:
    return "__pycache__" in path.parts or path.suffix == ".pyc"


FMUS: dict[str, FmuSpec] = {
    "HelixPlant": FmuSpec("HelixPlant", "helixplant", "plant", compiled=True),
    "RpmActuator": FmuSpec("RpmActuator", "rpmactuator", "actuator"),
    "Tracker": FmuSpec("Tracker", "camtracker", "tracker"),
    # the plant in C only (no Python in the FMU): units/plant/native
    "HelixPlantNative": FmuSpec("HelixPlantNative", "helixplant", "plant", compiled=True,
                                native=True, table_model="HelixPlant"),
}

#: the FMI 3.0 variants by their model identifier (``"HelixPlant3"`` -> the HelixPlant spec)
FMUS3: dict[str, FmuSpec] = {spec.model_identifier(3): spec for spec in FMUS.values()}


class BuildError(RuntimeError):
    """An FMU could not be built; the message carries the builder's output."""


def build_fmu(spec: FmuSpec, out: Path, fmi: int = 2, cross: bool = False) -> Path:
    """Build one FMU into ``out`` and return its path (FMI 2.0 with pythonfmu, or with
    ``fmi=3`` its FMI 3.0 variant ``<Model>3.fmu`` with pythonfmu3); see :func:`build_fmus`."""
    return build_fmus([spec], out, fmi, cross)[0]


def build_fmus(specs: list[FmuSpec], out: Path, fmi: int = 2, cross: bool = False) -> list[Path]:
    """Build several FMUs into ``out`` in one child process and return their paths.

    ``cross``: a native (C only) FMU also carries the binaries of every other platform
    :mod:`helixcosim.cosim.crossbuild` knows (zig cc from the ``ziglang`` package; refused without it),
    else only this host's.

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
    proc = subprocess.run([sys.executable, "-m", "helixcosim.cosim.build", str(out), str(fmi),
                           "cross" if cross else "host", *[s.model for s in specs]],
                          capture_output=True, text=True)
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
    from helixcosim import __version__
    from helixcosim.units import glue as fmuglue

    glue_dir = Path(fmuglue.__file__).resolve().parent
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for script in scripts:
        shutil.copy2(script, tmp / script.name)
    record = {"helixcosim": __version__, "model": spec.model_identifier(fmi), "fmi": fmi,
              "sources_sha256": spec.stamp(fmi), **python_record()}
    if spec.compiled:
        record["kernel_library"] = _bundle_kernels(spec, tmp / spec.package)
    else:
        shutil.copytree(spec.package_dir, tmp / spec.package, ignore=ignore)
    shutil.copytree(glue_dir, tmp / spec.glue_name, ignore=ignore)
    (tmp / STAMP_FILE).write_text(json.dumps(record, indent=1))
    readme = spec.folder / "README.md"
    doc = tmp / "documentation"
    doc.mkdir()
    if readme.is_file():
        shutil.copy2(readme, doc / "README.md")
    return doc


def python_record() -> dict:
    """What the FMU's Python scripts need, as recorded in its ``resources/helixcosim_build.json``:
    ``python`` the minor version they were built (and imported, by pythonfmu's builder) with,
    ``requires_python`` the versions the project supports (its ``Requires-Python``).  Nothing
    bundled is tied to the minor version (the plant's kernels carry no interpreter tag), so any
    Python in ``requires_python`` with numpy and scipy runs them; ``python -m helixcosim.hostcheck``
    checks the host's Python against this record."""
    import sys
    from importlib import metadata
    try:
        requires = metadata.metadata("helixcosim")["Requires-Python"] or ""
    except metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
        requires = ""
    return {"python": f"{sys.version_info[0]}.{sys.version_info[1]}", "requires_python": requires}


def _bundle_kernels(spec: FmuSpec, dest: Path) -> str:
    """Copy the compiled physics package to ``dest`` with its kernel library under the untagged
    name (``libhelixplant.so``, ``.dylib``, ``.dll``) instead of the interpreter-tagged extension
    module name, which only a Python of the same minor version would look for; returns the
    library's path inside the FMU's resources."""
    from helixcosim.units.plant.helixplant import kernels
    lib = kernels.library_path(spec.package_dir)
    shutil.copytree(spec.package_dir, dest,
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc", f"{kernels.LIBRARY_STEM}*"))
    shutil.copy2(lib, dest / kernels.BUNDLED_LIBRARY)
    return f"{dest.name}/{kernels.BUNDLED_LIBRARY}"


def fmu_record(path: Path) -> dict | None:
    """The build record of a built FMU (``resources/helixcosim_build.json``: its build stamp
    ``sources_sha256``, the Python it needs, see :func:`python_record`), or None when the file is
    not such an FMU."""
    import json
    import zipfile
    try:
        with zipfile.ZipFile(path) as z:
            record = json.loads(z.read(f"resources/{STAMP_FILE}"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    return record if isinstance(record, dict) else None


def fmu_stamp(path: Path) -> str | None:
    """The build stamp recorded in a built FMU (see :func:`fmu_record`), or None when the file is
    not such an FMU."""
    record = fmu_record(path)
    stamp = record.get("sources_sha256") if record else None
    return stamp if isinstance(stamp, str) else None


def up_to_date(spec: FmuSpec, path: Path, fmi: int = 2, cross: bool = False) -> bool:
    """Whether the FMU at ``path`` was built from exactly the installed sources (and, with
    ``cross``, a native FMU carries every platform's binaries; a cross-built FMU is up to date for
    a host-only use too)."""
    if not (Path(path).is_file() and fmu_stamp(path) == spec.stamp(fmi)):
        return False
    if not (cross and spec.native):
        return True
    from helixcosim.cosim.crossbuild import TARGETS
    have = set((fmu_record(path) or {}).get("platforms") or ())
    want = {t.fmi2 if fmi == 2 else t.fmi3 for t in TARGETS.values()} - {None}
    return want <= have


def _install(built: Path, final: Path, spec: FmuSpec | None = None) -> None:
    """Copy ``built`` to ``final`` atomically (:func:`helixcosim.cosim.fileio.write_atomic`: a unique
    temporary sibling, renamed when complete), so processes building the same FMU into one folder
    at once never see or remove each other's half-written copy.  An FMU whose physics carries a
    compiled library (the plant's kernels) keeps only the binaries of this machine's platform:
    pythonfmu adds a win64 wrapper, but the kernels in it are built for this machine."""
    from helixcosim.cosim.fileio import write_atomic  # (here: this module imports only the standard library, so
    # python -m helixcosim.hostcheck reads FMUs' records in a Python without numpy)
    from helixcosim.cosim.crossbuild import platform_folders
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


def stale(out: Path, names: list[str] | None = None, fmi: int = 2, cross: bool = False) -> list[FmuSpec]:
    """The FMUs (all, or those in ``names``) missing from ``out`` or not built from the installed
    sources (with ``cross``: or a native one without every platform's binaries)."""
    specs = [FMUS[n] for n in names] if names else list(FMUS.values())
    return [s for s in specs if not up_to_date(s, s.fmu_path(out, fmi), fmi, cross)]


def build_all(out: Path | None = None, names: list[str] | None = None, fmi: int = 2,
              force: bool = False, cross: bool | None = None) -> list[tuple[Path, bool]]:
    """Build every FMU the project has (or those in ``names``, FMI 2 model names) into ``out``
    (default :func:`default_fmu_dir`) for FMI ``fmi`` (2 or 3), skipping those already built
    from the same sources unless ``force``.  Returns (path, built) for each FMU: ``built`` is
    False for one that was up to date.

    ``cross``: whether the native plant also carries the win64, darwin64 (and FMI 3: aarch64)
    binaries, cross-compiled with zig cc; None (the default of ``helixcosim build``): when the
    ``ziglang`` package is installed (``pip install helixcosim[cross]``), saying so when it is not."""
    _check_fmi(fmi)
    out = Path(out) if out is not None else default_fmu_dir()
    if cross is None:
        from helixcosim.cosim.crossbuild import zig_available
        cross = zig_available()
        if not cross and any(FMUS[n].native for n in (names or FMUS)):
            import sys
            print("helixcosim build: ziglang is not installed: the native plant carries this host's "
                  "binaries only (pip install 'helixcosim[cross]' adds win64, darwin64 and aarch64)",
                  file=sys.stderr)
    specs = [FMUS[n] for n in names] if names else list(FMUS.values())
    if not names and not c_compiler():
        import sys
        skipped = [s for s in specs if s.native]
        specs = [s for s in specs if not s.native]
        print(f"helixcosim build: no C compiler (cc) on PATH: {', '.join(s.model for s in skipped)} "
              "not built (install one, e.g. gcc)", file=sys.stderr)
    todo = specs if force or not specs else stale(out, [s.model for s in specs], fmi, cross)
    native = [s for s in todo if s.native]
    build_fmus([s for s in todo if not s.native], out, fmi)
    build_fmus(native, out, fmi, cross)
    return [(s.fmu_path(out, fmi), s in todo) for s in specs]


def c_compiler() -> str | None:
    """The system C compiler the native FMUs are built with (``$CC`` or ``cc``), None if absent."""
    import os
    import shutil
    return shutil.which(os.environ.get("CC") or "cc")


def _build_native_here(spec: FmuSpec, out: Path, fmi: int = 2, cross: bool = False) -> Path:
    """Build a native (C only) FMU in this process (see :mod:`helixcosim.cosim.native_build`)."""
    import json
    from helixcosim import __version__
    from helixcosim.cosim.native_build import build_native
    stamp = json.dumps({"helixcosim": __version__, "model": spec.model_identifier(fmi), "fmi": fmi,
                        "sources_sha256": spec.stamp(fmi)}, indent=1)
    cc = c_compiler()
    if cc is None:
        raise BuildError(f"{spec.model_identifier(fmi)} is compiled with the system C compiler, and "
                         "there is none on PATH (cc, or $CC): install one (e.g. gcc)")
    from helixcosim.cosim.crossbuild import TARGETS
    return build_native(Path(out), stamp, fmi, cc=(cc,), targets=list(TARGETS) if cross else None,
                        stamp_file=STAMP_FILE)


if __name__ == "__main__":  # python -m helixcosim.cosim.build OUT FMI host|cross MODEL... (used by build_fmus)
    import sys

    _out, _fmi, _cross = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "cross"
    _check_fmi(_fmi)
    for _model in sys.argv[4:]:
        _spec = FMUS[_model]
        if _spec.native:
            print(_build_native_here(_spec, _out, _fmi, _cross))
        else:
            print((_build_here if _fmi == 2 else _build_here3)(_spec, _out))
