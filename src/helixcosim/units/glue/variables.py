"""The variable table: :class:`Var`, one FMU variable declared once, with its units and types.

Every FMU script declares its interface as a tuple of :class:`Var`; :data:`SI_UNITS` lists the
units a variable may carry (with their SI base-unit exponents, for the model descriptions),
``_PY_TYPES`` / ``_BAD_VALUE`` the Python type of each FMI type and the value returned for a
refused read, and :class:`FmuInputError` is what a model raises for a value it refuses.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Var", "FmuInputError", "SI_UNITS"]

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

    def __post_init__(self) -> None:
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
        if self.variability is not None:
            return self.variability
        if self.causality == "parameter":
            return "fixed"
        return "continuous" if self.type == "Real" else "discrete"


_PY_TYPES = {"Real": float, "Integer": int, "Boolean": bool, "String": str}
_BAD_VALUE = {"Real": math.nan, "Integer": 0, "Boolean": False, "String": ""}
