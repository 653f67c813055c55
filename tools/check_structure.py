"""Structure check of the package and the tests (an ``ast`` scan): prints one line per finding,
nothing when the tree is clean.

* a function or method longer than 100 lines;
* a file longer than 500 lines whose first line of text (its docstring's, or a ``#`` comment
  before it) does not give a reason: a line starting ``Long file:``;
* an import of a private name (``_x``) from another module of the project (in ``src/`` or
  ``tests/``): ``from m import _x`` or ``import m._x``, ``m`` a module of ``helixcosim`` or of the
  tests (a module importing its own package's relative names counts too).

Usage: ``python tools/check_structure.py [ROOT]`` (default: the repository this file is in);
exit status 1 when it printed anything.
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

MAX_FUNCTION = 100
MAX_FILE = 500
REASON = "Long file:"


def _first_text_line(tree: ast.Module, text: str) -> str:
    doc = ast.get_docstring(tree, clean=True)
    if doc:
        return doc.splitlines()[0]
    for line in text.splitlines():
        if line.strip().startswith("#"):
            return line.strip().lstrip("#").strip()
        if line.strip():
            break
    return ""


def _own_modules(root: Path) -> set[str]:
    """Top-level names of the project's own modules (the package and the tests' helpers)."""
    names = {"helixcosim"}
    names.update(p.stem for p in (root / "tests").glob("*.py"))
    names.update(p.name for p in (root / "tests").iterdir() if p.is_dir())
    # the physics packages and the glue as bundled into an FMU, imported by their short names
    names.update({"helixplant", "rpmactuator", "camtracker"})
    return names


def check_file(path: Path, root: Path, own: set[str]) -> list[str]:
    text = path.read_text(encoding="utf-8")
    tree = ast.parse(text, filename=str(path))
    rel = path.relative_to(root)
    out = []
    n_lines = len(text.splitlines())
    if n_lines > MAX_FILE and not _first_text_line(tree, text).startswith(REASON):
        out.append(f"{rel}: {n_lines} lines (over {MAX_FILE}) without a '{REASON}' reason at its top")
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            if length > MAX_FUNCTION:
                out.append(f"{rel}:{node.lineno}: function {node.name} has {length} lines (over {MAX_FUNCTION})")
        elif isinstance(node, ast.ImportFrom):
            base = (node.module or "").split(".")[0]
            if node.level == 0 and base not in own:
                continue
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__"):
                    where = "." * node.level + (node.module or "")
                    out.append(f"{rel}:{node.lineno}: imports the private name {a.name} from {where}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] in own and any(p.startswith("_") and not p.startswith("__") for p in parts[1:]):
                    out.append(f"{rel}:{node.lineno}: imports the private module {a.name}")
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(argv[0]).resolve() if argv else Path(__file__).resolve().parent.parent
    own = _own_modules(root)
    findings = []
    for folder in ("src", "tests", "tools", "benchmarks"):
        for path in sorted((root / folder).rglob("*.py")):
            if "__pycache__" in path.parts or ".venv" in path.parts:
                continue
            findings += check_file(path, root, own)
    for line in findings:
        print(line)
    return 1 if findings else 0


if __name__ == "__main__":
    sys.exit(main())
