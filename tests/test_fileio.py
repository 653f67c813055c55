"""The file-writing helpers (helixcosim.cosim.fileio) and the package's import graph: fileio imports
nothing of the package, and no two modules import each other, directly or in a circle."""
from __future__ import annotations

import ast
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import helixcosim
from helixcosim.cosim.fileio import finite_or_none, jsonable, write_atomic, write_atomic_set, write_json

PACKAGE = Path(helixcosim.__file__).resolve().parent


# ----------------------------------------------------------------------------- JSON
def test_jsonable_makes_numpy_plain_and_non_finite_null():
    obj = {"a": np.float64(1.5), "b": np.int64(2), "c": np.array([1.0, np.nan]), "d": (np.bool_(True),),
           3: [math.inf, -math.inf, None, "s", False]}
    out = jsonable(obj)
    assert out == {"a": 1.5, "b": 2, "c": [1.0, None], "d": [True], "3": [None, None, None, "s", False]}
    assert type(out["a"]) is float and type(out["b"]) is int and type(out["d"][0]) is bool
    json.dumps(out, allow_nan=False)


def test_jsonable_default_strict_and_max_array():
    with pytest.raises(TypeError, match="cannot make object JSON-serialisable"):
        jsonable({"x": object()})
    assert jsonable({"p": Path("a")}, str) == {"p": "a"}
    with pytest.raises(ValueError, match="not a finite number"):
        jsonable({"x": [1.0, math.nan]}, strict=True)
    assert jsonable({"x": 1.0}, strict=True) == {"x": 1.0}
    doc = {"long": np.zeros(17), "short": np.zeros(16), "inner": {"long": np.ones(100), "k": 1},
           "listed": [np.zeros(17)]}
    assert jsonable(doc, max_array=16) == {"short": [0.0] * 16, "inner": {"k": 1}, "listed": [[0.0] * 17]}


@pytest.mark.parametrize("x, want", [(1, 1.0), (np.float32(0.5), 0.5), (-2.5, -2.5), (None, None),
                                     (True, None), (np.bool_(False), None), (math.nan, None),
                                     (-math.inf, None), (np.float64(math.inf), None)])
def test_finite_or_none(x, want):
    got = finite_or_none(x)
    assert got == want and (want is None or type(got) is float)


# ----------------------------------------------------------------------------- files
def test_write_json_is_atomic_and_plain(tmp_path):
    path = write_json(tmp_path / "doc.json", {"v": np.float64(math.nan), "n": np.arange(2)})
    assert json.loads(path.read_text()) == {"v": None, "n": [0, 1]}
    assert [p.name for p in tmp_path.iterdir()] == ["doc.json"]


def test_a_failed_set_renames_nothing_and_leaves_no_partial_file(tmp_path):
    write_atomic(tmp_path / "a.txt", lambda p: p.write_text("old a"))

    def broken(p: Path) -> None:
        p.write_text("half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space left"):
        write_atomic_set([(tmp_path / "a.txt", lambda p: p.write_text("new a")), (tmp_path / "b.txt", broken)])
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {"a.txt": "old a"}
    assert write_atomic_set([(tmp_path / "a.txt", lambda p: p.write_text("new a")),
                             (tmp_path / "b.txt", lambda p: p.write_text("b"))]) == [tmp_path / "a.txt",
                                                                                     tmp_path / "b.txt"]
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {"a.txt": "new a", "b.txt": "b"}


# ----------------------------------------------------------------------------- imports
def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


#: every module of the package by its dotted name (a package by its own name)
MODULES = {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def _package_imports(module: str) -> set[str]:
    """The package's modules that ``module`` imports, at the top or inside functions (``from P
    import N`` counts ``P.N`` where that is a module, else ``P``; a package's ``__init__`` is
    the package)."""
    path = MODULES[module]
    here = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in MODULES)
            continue
        if not isinstance(node, ast.ImportFrom):
            continue
        base = node.module or ""
        if node.level:
            pkg = here.rsplit(".", node.level - 1)[0] if node.level > 1 else here
            base = f"{pkg}.{base}" if base else pkg
        if base not in MODULES:
            continue
        for a in node.names:
            found.add(f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base)
    found.discard(module)
    return found


def test_the_package_modules_import_each_other_without_a_circle():
    graph = {m: _package_imports(m) for m in MODULES}
    assert graph["helixcosim.cosim.fileio"] == set()
    assert len(graph) > 70 and graph["helixcosim.cosim.master"]  # the scan sees the tree
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                chain = path + [m]
                pytest.fail("import circle: " + " -> ".join(chain[chain.index(t):] + [t]))
            if t not in state:
                visit(t, path + [m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


@pytest.mark.parametrize("module", ["cosim.fileio", "cosim.build", "cosim.units", "cosim.master"])
def test_each_module_imports_alone(module):
    proc = subprocess.run([sys.executable, "-c", f"import helixcosim.{module}"], capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr
