"""README's "Environment variables" section against the source: it names exactly the
``HELIXCOSIM_*`` variables the package reads, and every variable it names is one the package reads.

A variable the source reads is a string constant of ``src/helixcosim`` that is the whole name
(``os.environ.get("HELIXCOSIM_FMU_DIR")``, or a constant such as ``MAX_EXTRACT_ENV =
"HELIXCOSIM_MAX_EXTRACT"`` passed to it); a name inside a longer text (a help string, a docstring)
does not count.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "src" / "helixcosim"
README = ROOT / "README.md"
NAME = re.compile(r"[A-Z][A-Z0-9_]*")


def names_in_source(prefix: str = "") -> dict[str, list[str]]:
    """Every string constant of the package's Python files that is a whole environment-variable-like
    name starting with ``prefix``, with the files it is in."""
    found: dict[str, list[str]] = {}
    for path in sorted(SRC.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                    and node.value.startswith(prefix) and NAME.fullmatch(node.value)):
                found.setdefault(node.value, []).append(str(path.relative_to(ROOT)))
    return found


def readme_section(title: str = "Environment variables") -> str:
    text = README.read_text(encoding="utf-8")
    m = re.search(rf"^### {re.escape(title)}\n(.*?)(?=^##)", text, re.M | re.S)
    assert m, f"README.md has no '### {title}' section"
    return m.group(1)


def names_in_readme_table() -> set[str]:
    """The variables named in the first column of the section's table."""
    names = set()
    for row in re.findall(r"^\|([^|\n]*)\|", readme_section(), re.M):
        names.update(re.findall(r"`([A-Z][A-Z0-9_]*)`", row))
    return names


def test_the_scan_finds_the_variables_it_must():
    """Not vacuous: a variable read directly and one read through a constant are both found."""
    found = names_in_source("HELIXCOSIM_")
    assert "HELIXCOSIM_FMU_DIR" in found and "HELIXCOSIM_TRACEBACK" in found
    assert "HELIXCOSIM_MAX_EXTRACT" in found  # export.MAX_EXTRACT_ENV
    assert found["HELIXCOSIM_FMU_DIR"] == ["src/helixcosim/cosim/build.py"]


def test_readme_lists_exactly_the_helixcosim_variables_the_source_reads():
    in_source = set(names_in_source("HELIXCOSIM_"))
    in_readme = {n for n in names_in_readme_table() if n.startswith("HELIXCOSIM_")}
    assert in_readme == in_source, (f"read but not in README.md: {sorted(in_source - in_readme)}; "
                                    f"in README.md but not read: {sorted(in_readme - in_source)}")


def test_every_variable_the_readme_lists_is_read_by_the_source():
    in_source = names_in_source()
    listed = names_in_readme_table()
    assert {"XDG_CACHE_HOME", "CC"} <= listed
    assert sorted(n for n in listed if n not in in_source) == []
