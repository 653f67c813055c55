"""Shared libraries for every FMU platform from one Linux machine (issue 25, helixcosim.cosim.crossbuild).

The plant's C kernel (``helixplant_kernels.c``) is compiled for every target: the host's with the
system compiler, run for real through ctypes against the installed kernels (bit for bit); the
others with zig cc (ziglang, the ``cross`` extra), each checked by its format, machine and exported
functions (every ``hp_*`` function its header declares), read with lief and, where installed,
llvm-lipo as a second reader of the universal Mach-O.
"""
from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from helixcosim.cosim import crossbuild as xb
from helixcosim.units.plant.helixplant import kernels

CSRC = Path(kernels.__file__).resolve().parent / "csrc"
SOURCE, HEADER = CSRC / "helixplant_kernels.c", CSRC / "helixplant_kernels.h"
HP_FUNCTIONS = set(re.findall(r"\b(hp_\w+)\s*\(", HEADER.read_text()))
HOST = xb.host_target()
needs_zig = pytest.mark.skipif(not xb.zig_available(), reason="ziglang not installed (pip install .[cross])")
FMI3_PLATFORMS = {"x86_64-linux", "aarch64-linux", "x86_64-windows", "x86_64-darwin", "aarch64-darwin"}


def test_the_target_table():
    assert set(xb.TARGETS) == FMI3_PLATFORMS
    assert {t.fmi3 for t in xb.TARGETS.values()} == FMI3_PLATFORMS
    fmi2 = {t.name: t.fmi2 for t in xb.TARGETS.values()}
    assert fmi2 == {"x86_64-linux": "linux64", "aarch64-linux": None, "x86_64-windows": "win64",
                    "x86_64-darwin": "darwin64", "aarch64-darwin": "darwin64"}
    for t in xb.TARGETS.values():
        assert t.suffix == {"ELF": ".so", "PE": ".dll", "MachO": ".dylib"}[t.fmt]
        assert t.zig.startswith(t.name.split("-")[0])
    assert len(HP_FUNCTIONS) >= 9 and "hp_advance" in HP_FUNCTIONS


@pytest.fixture(scope="module")
def host_lib(tmp_path_factory) -> Path:
    if HOST is None or shutil.which("cc") is None:
        pytest.skip("this machine is none of the targets, or has no cc")
    out = tmp_path_factory.mktemp("host")
    built = xb.build_all([SOURCE], [CSRC], out, name="libhelixplant", targets=[HOST.name])
    assert list(built) == [HOST.name]
    return built[HOST.name]


def test_the_host_library_runs_and_equals_the_installed_kernels(host_lib):
    assert host_lib.name == f"libhelixplant{HOST.suffix}" and host_lib.parent.name == HOST.fmi3
    assert xb.binary_format(host_lib) == HOST.fmt
    assert HP_FUNCTIONS <= xb.exported_symbols(host_lib)
    lib = ctypes.CDLL(str(host_lib))
    lib.hp_abi_version.restype = ctypes.c_int
    assert lib.hp_abi_version() == kernels.ABI_VERSION
    vp = ctypes.c_void_p
    lib.hp_dipole_force.restype = None
    lib.hp_dipole_force.argtypes = [vp, vp, vp, ctypes.c_int, vp, vp, vp, vp]
    d, M, m = np.array([0.01, -0.02, 0.05]), np.array([0.0, 18.89, 0.0]), np.array([6.23e-4, 0.0, 1e-5])
    outs = [np.zeros(3), np.zeros(9), np.zeros(9), np.zeros(9)]
    lib.hp_dipole_force(d.ctypes.data, M.ctypes.data, m.ctypes.data, 1, *[o.ctypes.data for o in outs])
    ref = kernels.dipole_force(d, M, m, True)  # the installed library (setuptools' build, same flags)
    for got, want in zip(outs, ref):
        assert got.tolist() == np.ravel(want).tolist()
    # and F = grad(m.B) against central differences of the field
    h = 1e-7
    grad = [(m @ kernels.dipole_field(d + h * e, M, False)[0] - m @ kernels.dipole_field(d - h * e, M, False)[0])
            / (2 * h) for e in np.eye(3)]
    assert np.allclose(outs[0], grad, rtol=1e-6, atol=0)


def test_hidden_visibility_exports_only_what_the_sources_mark(tmp_path):
    if HOST is None or shutil.which("cc") is None:
        pytest.skip("no host compiler")
    src = tmp_path / "two.c"
    src.write_text('__attribute__((visibility("default"))) int shown(void) { return 1; }\n'
                   'int kept_inside(void) { return 2; }\n')
    hidden = xb.compile_library(HOST, [src], tmp_path / f"h{HOST.suffix}", visibility="hidden")
    default = xb.compile_library(HOST, [src], tmp_path / f"d{HOST.suffix}")
    assert {"shown", "kept_inside"} <= xb.exported_symbols(default)
    assert "shown" in xb.exported_symbols(hidden) and "kept_inside" not in xb.exported_symbols(hidden)
    defined = xb.compile_library(HOST, [src], tmp_path / f"x{HOST.suffix}", defines={"kept_inside": "renamed"})
    assert "renamed" in xb.exported_symbols(defined) and "kept_inside" not in xb.exported_symbols(defined)


@pytest.fixture(scope="module")
def cross(tmp_path_factory) -> dict[str, Path]:
    if not xb.zig_available():
        pytest.skip("ziglang not installed (pip install .[cross])")
    return xb.build_all([SOURCE], [CSRC], tmp_path_factory.mktemp("cross"), name="libhelixplant")


# ELF e_machine, PE machine, Mach-O CPU type of each target (the numbers of the formats' specs)
MACHINE = {"x86_64-linux": 62, "aarch64-linux": 183, "x86_64-windows": 0x8664,
           "x86_64-darwin": 0x01000007, "aarch64-darwin": 0x0100000C}


def _machine(path: Path, fmt: str) -> int:
    import struct
    data = path.read_bytes()
    if fmt == "ELF":
        return struct.unpack_from("<H", data, 18)[0]
    if fmt == "PE":
        pe = struct.unpack_from("<I", data, 0x3C)[0]
        assert data[pe:pe + 4] == b"PE\0\0"
        return struct.unpack_from("<H", data, pe + 4)[0]
    return struct.unpack_from("<i", data, 4)[0]


@needs_zig
def test_every_target_exports_the_kernels(cross):
    assert set(cross) == set(xb.TARGETS)
    for name, path in cross.items():
        t = xb.TARGETS[name]
        assert path == path.parent / f"libhelixplant{t.suffix}" and path.parent.name == t.fmi3
        assert xb.binary_format(path) == t.fmt, name
        assert _machine(path, t.fmt) == MACHINE[name], name
        missing = HP_FUNCTIONS - xb.exported_symbols(path)
        assert not missing, f"{name}: {sorted(missing)} not exported"


@needs_zig
def test_the_fmi2_folders_and_the_universal_darwin_binary(cross, tmp_path):
    done = xb.fmi2_binaries(cross, tmp_path, "HelixPlant")
    assert set(done) == {"linux64", "win64", "darwin64"}
    assert done["win64"].read_bytes() == cross["x86_64-windows"].read_bytes()
    fat = done["darwin64"]
    assert fat.name == "HelixPlant.dylib" and xb.binary_format(fat) == "MachO-fat"
    assert HP_FUNCTIONS <= xb.exported_symbols(fat)
    # each slice is the thin library, byte for byte, at an offset aligned to its page size
    import struct
    data = fat.read_bytes()
    magic, n = struct.unpack_from(">II", data, 0)
    assert (magic, n) == (0xCAFEBABE, 2)
    for k in range(n):
        cpu, _, offset, size, align = struct.unpack_from(">iiIII", data, 8 + 20 * k)
        thin = cross["x86_64-darwin" if cpu == 0x01000007 else "aarch64-darwin"].read_bytes()
        assert offset % (1 << align) == 0 and data[offset:offset + size] == thin
    lipo = shutil.which("llvm-lipo") or shutil.which("llvm-lipo-14") or shutil.which("lipo")
    if lipo:  # a second reader of the fat header
        info = subprocess.run([lipo, "-info", str(fat)], capture_output=True, text=True, check=True).stdout
        assert "x86_64" in info and "arm64" in info


def test_universal_macho_refuses_what_is_not_a_thin_macho(tmp_path, host_lib):
    with pytest.raises(ValueError, match="not a 64-bit little-endian Mach-O"):
        xb.universal_macho([host_lib], tmp_path / "x.dylib")
    with pytest.raises(ValueError, match="no slices"):
        xb.universal_macho([], tmp_path / "x.dylib")


def test_without_ziglang_only_the_host_is_built_and_it_says_so(monkeypatch, tmp_path):
    if HOST is None or shutil.which("cc") is None:
        pytest.skip("no host compiler")
    monkeypatch.setattr(xb, "zig_available", lambda: False)
    said: list[str] = []
    built = xb.build_all([SOURCE], [CSRC], tmp_path, name="k", say=said.append)
    assert list(built) == [HOST.name]
    assert len(said) == 1 and "ziglang is not installed" in said[0] and "x86_64-windows" in said[0]
    with pytest.raises(xb.CrossBuildError, match="x86_64-windows needs zig cc"):
        xb.build_all([SOURCE], [CSRC], tmp_path, name="k", targets=["x86_64-windows"])


def test_bad_input_is_named(tmp_path):
    with pytest.raises(ValueError, match="target 'sparc-solaris' unknown"):
        xb.build_all([SOURCE], [], tmp_path, targets=["sparc-solaris"])
    with pytest.raises(FileNotFoundError, match="nothere.c"):
        xb.compile_library("x86_64-linux", [tmp_path / "nothere.c"], tmp_path / "x.so")
    with pytest.raises(ValueError, match="visibility = 'public'"):
        xb.compile_library("x86_64-linux", [SOURCE], tmp_path / "x.so", visibility="public")
    (tmp_path / "text.so").write_text("hello")
    with pytest.raises(ValueError, match="not an ELF, PE or Mach-O"):
        xb.exported_symbols(tmp_path / "text.so")
    bad = tmp_path / "bad.c"
    bad.write_text("int f(void) { return }\n")
    if HOST is not None and shutil.which("cc"):
        with pytest.raises(xb.CrossBuildError, match="bad.c"):
            xb.compile_library(HOST, [bad], tmp_path / "bad.so")
