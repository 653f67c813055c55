"""C sources compiled into shared libraries for every platform an FMU can carry.

The host's library is built with the system C compiler (``cc``); the others with ``zig cc`` from
the ``ziglang`` package (``pip install helixcosim[cross]``), which carries the libc headers and
linkers of every target, so one Linux machine builds the Windows and macOS binaries.  Without
ziglang a build makes the host's library only and says so.

The targets (:data:`TARGETS`) and their FMI binary folders:

============== ===================== ========== ================ =========
target         zig target            FMI 2      FMI 3            file
============== ===================== ========== ================ =========
x86_64-linux   x86_64-linux-gnu      linux64    x86_64-linux     .so
aarch64-linux  aarch64-linux-gnu     (none)     aarch64-linux    .so
x86_64-windows x86_64-windows-gnu    win64      x86_64-windows   .dll
x86_64-darwin  x86_64-macos          darwin64   x86_64-darwin    .dylib
aarch64-darwin aarch64-macos         darwin64   aarch64-darwin   .dylib
============== ===================== ========== ================ =========

FMI 2.0 names no aarch64 platform.  On macOS the tools look in ``darwin64`` whatever the machine
(fmpy on Apple silicon does, and so do the Reference FMUs, which ship a universal binary there):
:func:`fmi2_binaries` makes ``darwin64`` a universal Mach-O of the x86_64 and arm64 libraries
(:func:`universal_macho`).  Linux has no such convention (``linux64`` is x86_64 to every tool),
so aarch64 Linux gets its binary in FMI 3 FMUs only.

Every library is compiled as C99 with ``-O2 -ffp-contract=off`` (no fused multiply-adds, so every
platform rounds alike).  ``visibility="default"`` exports every external function;
``visibility="hidden"`` only those the sources mark for export (the FMI headers' FMI2_Export /
FMI3_Export).  :func:`exported_symbols` lists what a built ELF, PE or Mach-O library exports
(with ``lief``), so a test can check each foreign binary without running it.
"""
from __future__ import annotations

import os
import platform
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Mapping

__all__ = ["Target", "TARGETS", "CrossBuildError", "host_target", "zig_available", "compile_library",
           "build_all", "exported_symbols", "binary_format", "universal_macho", "fmi2_binaries",
           "C_FLAGS"]

#: the flags of every build (the kernels' rounding must not depend on the platform)
C_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off")


@dataclass(frozen=True)
class Target:
    """One platform a library is built for.

    Attributes
    ----------
    name : str
        Its name here, the FMI 3 platform tuple (``x86_64-windows``).
    zig : str
        The ``zig cc -target`` triple (``x86_64-windows-gnu``).
    fmi2 : str | None
        Its FMI 2.0 binary folder (``win64``), None where FMI 2 names none (aarch64 Linux); both
        darwin targets map to ``darwin64`` (a universal binary, see :func:`fmi2_binaries`).
    suffix : str
        The shared library's file suffix (``.dll``).
    fmt : str
        The binary format: ``ELF``, ``PE`` or ``MachO``.
    """

    name: str
    zig: str
    fmi2: str | None
    suffix: str
    fmt: str

    @property
    def fmi3(self) -> str:
        """Its FMI 3.0 binary folder (the platform tuple, ``x86_64-windows``)."""
        return self.name


TARGETS: dict[str, Target] = {t.name: t for t in (
    Target("x86_64-linux", "x86_64-linux-gnu", "linux64", ".so", "ELF"),
    Target("aarch64-linux", "aarch64-linux-gnu", None, ".so", "ELF"),
    Target("x86_64-windows", "x86_64-windows-gnu", "win64", ".dll", "PE"),
    Target("x86_64-darwin", "x86_64-macos", "darwin64", ".dylib", "MachO"),
    Target("aarch64-darwin", "aarch64-macos", "darwin64", ".dylib", "MachO"),
)}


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


class CrossBuildError(RuntimeError):
    """A library could not be built; the message carries the compiler's command and output."""


def host_target() -> Target | None:
    """The target this machine is (None when it is none of :data:`TARGETS`)."""
    machine = platform.machine().lower()
    arch = {"amd64": "x86_64", "x86_64": "x86_64", "arm64": "aarch64", "aarch64": "aarch64"}.get(machine)
    system = {"linux": "linux", "darwin": "darwin", "win32": "windows"}.get(
        "linux" if sys.platform.startswith("linux") else sys.platform)
    return TARGETS.get(f"{arch}-{system}") if arch and system else None


def zig_available() -> bool:
    """Whether the ``ziglang`` package (``zig cc``) is installed in this Python."""
    import importlib.util
    return importlib.util.find_spec("ziglang") is not None


def _compiler(target: Target, use_zig: bool) -> list[str]:
    if use_zig:
        return [sys.executable, "-m", "ziglang", "cc", "-target", target.zig]
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise CrossBuildError(f"no C compiler for the host target {target.name}: install cc (or set CC), "
                              "or ziglang (pip install helixcosim[cross])")
    return [cc]


def compile_library(target: Target | str, sources: Iterable[Path], out: Path,
                    include_dirs: Iterable[Path] = (), defines: Mapping[str, str | None] | None = None,
                    visibility: str = "default", use_zig: bool | None = None) -> Path:
    """Compile the C ``sources`` into the shared library ``out`` for ``target`` and return ``out``.

    ``defines`` {NAME: value or None}; ``visibility`` "default" (every external function is
    exported) or "hidden" (only those the sources mark).  The host target is built with the system
    compiler unless ``use_zig``; every other target needs ziglang.  Only the library is written to
    ``out`` (zig's by-products, import library and debug database, stay in a temporary folder)."""
    target = TARGETS[target] if isinstance(target, str) else target
    if visibility not in ("default", "hidden"):
        raise ValueError(f"visibility = {visibility!r}: 'default' or 'hidden'")
    sources = [Path(s).resolve() for s in sources]
    include_dirs = [Path(d).resolve() for d in include_dirs]
    if not sources:
        raise ValueError("compile_library: no C sources given")
    for s in sources:
        if not s.is_file():
            raise FileNotFoundError(f"C source {s} not found")
    is_host = target == host_target()
    zig = (not is_host) if use_zig is None else use_zig
    if zig and not zig_available():
        raise CrossBuildError(f"building for {target.name} needs zig cc: pip install ziglang "
                              "(or helixcosim[cross])")
    flags = [*C_FLAGS, "-shared", f"-fvisibility={visibility}"]
    if target.fmt == "ELF":
        flags.append("-fPIC")
    flags += [f"-I{d}" for d in include_dirs]
    flags += [f"-D{k}" if v is None else f"-D{k}={v}" for k, v in (defines or {}).items()]
    libs = ["-lm"] if target.fmt == "ELF" else []
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"xbuild_{target.name}_") as tmp:
        built = Path(tmp) / f"lib{target.suffix}"
        cmd = [*_compiler(target, zig), *flags, "-o", str(built), *map(str, sources), *libs]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)
        if proc.returncode != 0 or not built.is_file():
            raise CrossBuildError(f"building {out.name} for {target.name} failed (exit {proc.returncode}):\n"
                                  f"{' '.join(cmd)}\n{(proc.stderr or proc.stdout).strip()[-4000:]}")
        tmp_out = out.with_name(f".{out.name}.{os.getpid()}.tmp")
        shutil.copyfile(built, tmp_out)
        os.replace(tmp_out, out)
    return out


def build_all(sources: Iterable[Path], include_dirs: Iterable[Path], out_dir: Path,
              defines: Mapping[str, str | None] | None = None, visibility: str = "default",
              name: str = "lib", targets: Iterable[str] | None = None,
              say: Callable[[str], None] | None = None) -> dict[str, Path]:
    """Build ``name`` from ``sources`` for every target (or those in ``targets``) into
    ``out_dir/<FMI 3 platform>/<name><suffix>`` and return {target name: path}.

    The host target is built with the system compiler, the others with zig cc; without ziglang
    only the host's library is built, and ``say`` (default: print to stderr) says which targets
    were left out and how to get them.  Asking for a foreign target explicitly without ziglang is
    an error."""
    say = say or (lambda msg: print(msg, file=sys.stderr))
    sources, include_dirs = [Path(s) for s in sources], [Path(d) for d in include_dirs]
    host = host_target()
    wanted = list(TARGETS) if targets is None else list(targets)
    for t in wanted:
        if t not in TARGETS:
            raise ValueError(f"target {t!r} unknown: one of {', '.join(TARGETS)}")
    if not zig_available():
        foreign = [t for t in wanted if host is None or t != host.name]
        if targets is not None and foreign:
            raise CrossBuildError(f"building for {', '.join(foreign)} needs zig cc: pip install ziglang "
                                  "(or helixcosim[cross])")
        if foreign:
            say(f"ziglang is not installed: building {name} for the host ({host.name if host else 'none'}) "
                f"only, not for {', '.join(foreign)} (pip install helixcosim[cross] to build them)")
        wanted = [t for t in wanted if host is not None and t == host.name]
    done: dict[str, Path] = {}
    for t in wanted:
        target = TARGETS[t]
        done[t] = compile_library(target, sources, Path(out_dir) / target.fmi3 / f"{name}{target.suffix}",
                                  include_dirs, defines, visibility)
    return done


# ----------------------------------------------------------------------------- binaries
_MAGIC = {b"\x7fELF": "ELF", b"MZ": "PE", b"\xcf\xfa\xed\xfe": "MachO", b"\xce\xfa\xed\xfe": "MachO",
          b"\xca\xfe\xba\xbe": "MachO-fat"}


def binary_format(path: Path) -> str:
    """``ELF``, ``PE``, ``MachO`` or ``MachO-fat`` (a universal binary), from the file's magic."""
    head = Path(path).read_bytes()[:4]
    for magic, fmt in _MAGIC.items():
        if head.startswith(magic):
            return fmt
    raise ValueError(f"{path}: not an ELF, PE or Mach-O file (starts with {head!r})")


def _lief():
    try:
        import lief
    except ImportError as exc:
        raise ImportError("listing a binary's exported symbols needs lief: pip install lief "
                          "(or helixcosim[cross])") from exc
    lief.logging.disable()
    return lief


def _macho_exports(binary) -> set[str]:
    # Mach-O C symbols carry a leading underscore; the linker's own (__mh_dylib_header, ...) are
    # not the library's
    names = {s.name[1:] if s.name.startswith("_") else s.name for s in binary.exported_symbols}
    return {n for n in names if n and n not in ("_mh_dylib_header", "__dso_handle")}


def exported_symbols(path: Path) -> set[str]:
    """The names a shared library exports (ELF dynamic symbols, PE export table, Mach-O export
    trie, without the leading underscore of C names); for a universal Mach-O, the names every
    slice exports."""
    path = Path(path)
    fmt = binary_format(path)
    lief = _lief()
    if fmt == "MachO-fat" or fmt == "MachO":
        fat = lief.MachO.parse(str(path))
        if fat is None:
            raise ValueError(f"{path}: lief cannot read this Mach-O file")
        sets = [_macho_exports(fat.at(i)) for i in range(fat.size)]
        return set.intersection(*sets) if sets else set()
    binary = lief.parse(str(path))
    if binary is None:
        raise ValueError(f"{path}: lief cannot read this {fmt} file")
    if fmt == "ELF":
        return {s.name for s in binary.dynamic_symbols if s.exported and s.name}
    if not binary.has_exports:
        return set()
    return {e.name for e in binary.get_export().entries if e.name}


#: Mach-O CPU types of the slices a universal binary takes (cputype, cpusubtype, alignment log2)
_CPU = {"x86_64": (0x01000007, 3, 12), "arm64": (0x0100000C, 0, 14)}


def _macho_cpu(data: bytes, path: Path) -> tuple[int, int, int]:
    if data[:4] != b"\xcf\xfa\xed\xfe":
        raise ValueError(f"{path}: not a 64-bit little-endian Mach-O file")
    cputype, subtype = struct.unpack_from("<iI", data, 4)
    for cpu in _CPU.values():
        if cpu[0] == cputype:
            return cputype, subtype & 0x00FFFFFF, cpu[2]
    raise ValueError(f"{path}: Mach-O CPU type {cputype:#x} is neither x86_64 nor arm64")


def universal_macho(slices: Iterable[Path], out: Path) -> Path:
    """Join thin 64-bit Mach-O files (x86_64, arm64) into one universal binary at ``out`` (what
    ``lipo -create`` writes: a big-endian fat header, then each slice at an offset aligned to its
    page size)."""
    datas = [(Path(p), Path(p).read_bytes()) for p in slices]
    if not datas:
        raise ValueError("universal_macho: no slices given")
    heads, body, offset = [], [], 8 + 20 * len(datas)
    cpus = set()
    for p, data in datas:
        cputype, subtype, align = _macho_cpu(data, p)
        if cputype in cpus:
            raise ValueError(f"universal_macho: two slices for CPU type {cputype:#x} ({p})")
        cpus.add(cputype)
        start = -(-offset // (1 << align)) * (1 << align)
        body.append(b"\0" * (start - offset) + data)
        heads.append(struct.pack(">iiIII", cputype, subtype, start, len(data), align))
        offset = start + len(data)
    Path(out).write_bytes(struct.pack(">II", 0xCAFEBABE, len(datas)) + b"".join(heads) + b"".join(body))
    return Path(out)


def fmi2_binaries(built: Mapping[str, Path], out_dir: Path, name: str) -> dict[str, Path]:
    """The FMI 2.0 binary folders for the libraries ``built`` ({target: path}, from
    :func:`build_all`): ``out_dir/<linux64|win64|darwin64>/<name><suffix>``; ``darwin64`` is a
    universal binary of the darwin targets built; targets FMI 2 has no folder for are left out.
    Returns {FMI 2 folder: path}."""
    done: dict[str, Path] = {}
    darwin = [p for t, p in built.items() if TARGETS[t].fmt == "MachO"]
    for t, p in built.items():
        target = TARGETS[t]
        if target.fmi2 is None or target.fmt == "MachO":
            continue
        dest = Path(out_dir) / target.fmi2 / f"{name}{target.suffix}"
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(p, dest)
        done[target.fmi2] = dest
    if darwin:
        dest = Path(out_dir) / "darwin64" / f"{name}.dylib"
        dest.parent.mkdir(parents=True, exist_ok=True)
        done["darwin64"] = universal_macho(sorted(darwin), dest)
    return done


if __name__ == "__main__":  # python -m helixcosim.cosim.crossbuild OUT_DIR SOURCE.c...: build and time it
    _out, _srcs = Path(sys.argv[1]), [Path(s) for s in sys.argv[2:]]
    _t0 = time.perf_counter()
    _built = build_all(_srcs, {s.parent for s in _srcs}, _out, name=_srcs[0].stem)
    for _t, _p in _built.items():
        print(f"{_t:<16}{_p}  ({len(exported_symbols(_p))} exported symbols)")
    print(f"{len(_built)} targets in {time.perf_counter() - _t0:.1f} s")
