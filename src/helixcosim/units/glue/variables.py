"""The variable table: :class:`Var`, one variable of a unit declared once, with its value reference.

Every unit declares its interface as a tuple of :class:`Var`, the FMUs (their slave scripts) and
the Python units (the controller units) alike; each :class:`Var` carries its value reference,
written once: :func:`numbered` gives a block of variables consecutive value references from a
first one, and :func:`table_problems` checks a table (unique names, unique value references).
A physics package, which imports nothing of the glue, keeps its variables as plain rows
``(name, unit, description, start, type)``; :func:`from_rows` makes them :class:`Var`.

:data:`SI_UNITS` lists the units a variable may carry (with their SI base-unit exponents, for
the model descriptions), :data:`PY_TYPES` / :data:`BAD_VALUE` the Python type of each FMI type
and the value returned for a refused read, and :class:`FmuInputError` is what a model raises
for a value it refuses.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import operator
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

__all__ = ["value_picker", "Var", "FmuInputError", "SI_UNITS", "PY_TYPES", "BAD_VALUE", "numbered", "from_rows",
           "table_problems"]

# SI base-unit exponents of every unit the project uses (FMI 2.0 BaseUnit attributes).
SI_UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "Hz": {"s": -1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "T": {"kg": 1, "s": -2, "A": -1},
    "A.m2": {"A": 1, "m": 2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "Pa.s": {"kg": 1, "m": -1, "s": -1},
    "kg/m3": {"kg": 1, "m": -3},
    "kg": {"kg": 1},
    "px": {},
}


class FmuInputError(ValueError):
    """A parameter or input value the model refuses; the message names it and its value."""


@dataclass(frozen=True)
class Var:
    """One FMU variable, declared once.

    Parameters
    ----------
    name : str
        FMI variable name.
    causality : {"parameter", "input", "output", "local"}
    unit : str
        SI unit, one of :data:`SI_UNITS` keys ("1" for dimensionless), or ``""``: no unit
        (left out of the model description, nothing appended to the description), for a
        String, or for a tangent whose unit depends on a parameter the FMU cannot know
        (``units/TANGENTS.md``).
    description : str
        Human description; the unit is appended as ``[unit]``.
    start : float, int or bool
        Start value (parameters, inputs) or initial value (outputs).
    type : {"Real", "Integer", "Boolean", "String"}
    variability : str, optional
        FMI variability; default "fixed" for parameters, "continuous" for Real
        inputs/outputs, "discrete" otherwise.
    depends : tuple of str
        For outputs: the inputs with direct feedthrough (an output computed only
        in ``do_step`` has none).
    init_depends : tuple of str or None
        For outputs, as initial unknowns: the parameters and inputs whose start values
        determine the output's value in initialisation mode.  None (default): not declared
        (the ``dependencies`` attribute is left out, meaning it may depend on every known);
        ``()`` declares that it depends on none of them.
    vr : int or None
        The value reference, fixed once in the table (:func:`numbered`); None only while a
        table is being put together (a slave refuses a table with one left).  A new variable
        takes a value reference no other variable of its unit has (the first after the
        largest), so that the existing ones never change.
    """

    name: str
    causality: str
    unit: str
    description: str
    start: float | int | bool = 0.0
    type: str = "Real"
    variability: str | None = None
    depends: tuple[str, ...] = ()
    init_depends: tuple[str, ...] | None = None
    vr: int | None = None

    def __post_init__(self) -> None:
        if self.vr is not None and (isinstance(self.vr, bool) or not isinstance(self.vr, int)
                                    or self.vr < 0):
            raise ValueError(f"Var {self.name!r}: value reference {self.vr!r} is not an integer >= 0")
        if self.causality not in ("parameter", "input", "output", "local"):
            raise ValueError(f"Var {self.name!r}: unknown causality {self.causality!r}")
        if self.type not in ("Real", "Integer", "Boolean", "String"):
            raise ValueError(f"Var {self.name!r}: unknown type {self.type!r}")
        if self.unit != "" and self.unit not in SI_UNITS:
            raise ValueError(f"Var {self.name!r}: unit {self.unit!r} is not in SI_UNITS")

    @property
    def full_description(self) -> str:
        """The description with the unit appended as ``[unit]`` (nothing without a unit)."""
        return f"{self.description} [{self.unit}]" if self.unit else self.description

    @property
    def fmi_variability(self) -> str:
        """The FMI variability: the declared one, else the default for the causality and type."""
        if self.variability is not None:
            return self.variability
        if self.causality == "parameter":
            return "fixed"
        return "continuous" if self.type == "Real" else "discrete"


#: the Python type of each FMI type (a value set or read is converted with it)
PY_TYPES = {"Real": float, "Integer": int, "Boolean": bool, "String": str}
#: what a refused read returns, per FMI type
BAD_VALUE = {"Real": math.nan, "Integer": 0, "Boolean": False, "String": ""}


def numbered(first_vr: int, variables: Iterable[Var]) -> tuple[Var, ...]:
    """``variables`` with the value references ``first_vr``, ``first_vr + 1``, ... in order.

    A unit's table is a sequence of such blocks, each with its first value reference written
    out; :func:`table_problems` reports blocks that overlap."""
    return tuple(dataclasses.replace(var, vr=first_vr + i) for i, var in enumerate(variables))


def from_rows(causality: str, rows: Iterable[Sequence[Any]], **common: Any) -> tuple[Var, ...]:
    """The :class:`Var` of a physics package's plain rows ``(name, unit, description, start,
    type)`` (``type`` may be left out: Real), all of ``causality`` and with the other fields
    in ``common`` (``variability``, ``depends``, ...); no value references yet (:func:`numbered`)."""
    out = []
    for row in rows:
        name, unit, description, start, *typ = row
        out.append(Var(name, causality, unit, description, start, *typ, **common))
    return tuple(out)


def table_problems(variables: Sequence[Var]) -> list[str]:
    """What is wrong with a unit's table (empty when nothing): a variable without a value
    reference, two variables with one name or with one value reference, a dependency on a
    variable the table does not have."""
    problems = []
    names: dict[str, int] = {}
    vrs: dict[int, str] = {}
    for var in variables:
        if var.name in names:
            problems.append(f"two variables are named {var.name!r}")
        names[var.name] = 1
        if var.vr is None:
            problems.append(f"{var.name} has no value reference")
        elif var.vr in vrs:
            problems.append(f"{var.name} and {vrs[var.vr]} have the value reference {var.vr}")
        else:
            vrs[var.vr] = var.name
    for var in variables:
        missing = [d for d in var.depends + (var.init_depends or ()) if d not in names]
        if missing:
            problems.append(f"{var.name} depends on {', '.join(missing)}, not in the table")
    return problems


@functools.lru_cache(maxsize=256)
def value_picker(names: tuple[str, ...]) -> Callable[[dict], tuple]:
    """A function taking the values of ``names`` from a dict as a tuple (an ``itemgetter``, made
    once per tuple of names: the slaves read the same inputs at every step)."""
    if len(names) == 1:  # itemgetter of one name gives the value, not a tuple
        name = names[0]
        return lambda v: (v[name],)
    if not names:
        return lambda v: ()
    return operator.itemgetter(*names)
