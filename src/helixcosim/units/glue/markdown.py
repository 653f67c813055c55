"""A unit's variable table as Markdown: the variables of its README, generated, never copied.

:func:`variable_table` renders a table of :class:`~.variables.Var` (one Markdown table per
causality, rows in value-reference order); a README holds it between :data:`BEGIN` and
:data:`END`, and :func:`with_variable_table` puts the current rendering there.  The README of
each FMU (``units/<unit>/README.md``) is rewritten from its slave's ``VARIABLES`` with::

    python -m helixcosim.units.glue.markdown

and ``tests/test_unit_tables.py`` checks that each README equals its rendering.
"""
from __future__ import annotations

from typing import Sequence

from .variables import PY_TYPES, Var

__all__ = ["BEGIN", "END", "variable_table", "with_variable_table"]

#: the line before a README's generated variables
BEGIN = ("<!-- variables: generated from the unit's table (python -m helixcosim.units.glue.markdown); "
         "do not edit by hand -->")
#: the line after them
END = "<!-- end of the generated variables -->"

#: the causalities in the order of the README's tables, with their headings
SECTIONS = (("parameter", "Parameters"), ("input", "Inputs"), ("output", "Outputs"),
            ("local", "Locals (not connectable)"))


def _cell(text: str) -> str:
    """``text`` as one Markdown table cell (a ``|`` of the text escaped)."""
    return str(text).replace("|", "\\|")


def _start(var: Var) -> str:
    """The start value as the README shows it: none for an output (calculated), ``true`` /
    ``false`` for a Boolean, a String quoted, a number as Python writes it."""
    if var.causality == "output":
        return ""
    value = PY_TYPES[var.type](var.start)
    if var.type == "Boolean":
        return str(value).lower()
    if var.type == "String":
        return f'"{value}"'
    return repr(value)


def variable_table(variables: Sequence[Var], heading: str = "###") -> str:
    """The Markdown of ``variables``: per causality present, a ``heading`` line and a table of
    value reference, name, type, unit, start and description, rows by value reference."""
    parts = []
    for causality, title in SECTIONS:
        rows = sorted((v for v in variables if v.causality == causality), key=lambda v: v.vr)
        if not rows:
            continue
        lines = [f"{heading} {title}", "", "| vr | name | type | unit | start | description |",
                 "|---|---|---|---|---|---|"]
        lines += [f"| {v.vr} | `{v.name}` | {v.type} | {v.unit} | {_cell(_start(v))} | "
                  f"{_cell(v.description)} |" for v in rows]
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


def with_variable_table(text: str, variables: Sequence[Var], heading: str = "###") -> str:
    """``text`` (a README) with what stands between its :data:`BEGIN` and :data:`END` lines
    replaced by :func:`variable_table` of ``variables``; ValueError without both lines."""
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f"the README needs one line {BEGIN!r} and, after it, one line {END!r}")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n\n{variable_table(variables, heading)}\n\n{END}{tail}"


def main() -> None:  # pragma: no cover - exercised by hand; the test checks its result
    """Rewrite the variables of every FMU's README from its slave's table (source tree only)."""
    from helixcosim.units import SLAVE_FOLDERS, slave_class, source_folder
    for model, folder in SLAVE_FOLDERS.items():
        path = source_folder(folder) / "README.md"
        text = path.read_text(encoding="utf-8")
        new = with_variable_table(text, slave_class(model).VARIABLES)
        if new != text:
            path.write_text(new, encoding="utf-8")
            print(f"rewrote the variables of {path}")


if __name__ == "__main__":  # pragma: no cover
    main()
