"""The unit contract: what the master needs from a co-simulation unit, as one ``typing.Protocol``.

Every unit the master steps keeps it: :class:`~helixcosim.cosim.units.FmuUnit` (an FMU through fmpy),
:class:`~helixcosim.cosim.units.InProcessUnit` (the same slave class without FMI), the controller units
(:class:`helixcosim.control.controllers.ControllerUnit`) and any ``python:module:Class`` a scenario
names.  The protocol is structural: a class keeps it by having the members, it need not subclass it.
:func:`missing_members` names what a unit lacks; :func:`~helixcosim.cosim.units.load_python_unit`
refuses a user's class with those names.

The two contracts of the variables a unit declares (tangents, outcome outputs) are in
units/TANGENTS.md and units/OUTCOMES.md.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol, Sequence, runtime_checkable

__all__ = ["Unit", "VarInfo", "PythonUnit", "UNIT_MEMBERS", "missing_members"]


@dataclass(frozen=True)
class VarInfo:
    """One variable of a unit: name, value reference, type, causality, variability, description
    (with its SI unit in brackets) and start value (None: none declared)."""

    name: str
    vr: int
    type: str          # "Real" | "Integer" | "Boolean" | "String"
    causality: str     # "parameter" | "input" | "output" | "local" | ...
    variability: str
    description: str
    start: Any = None


@runtime_checkable
class Unit(Protocol):
    """What the master calls on a unit, and nothing more.

    Attributes
    ----------
    name : str
        The instance name (the scenario's component name; in every message).
    model : str
        The model's name (in the messages that refuse a variable).
    variables : dict of str to VarInfo
        Every variable by name: value reference, type, causality, variability, description with
        its SI unit, start value.
    messages : list of (int, str)
        The unit's log, (status, text); status 1 is a warning, 3 and above an error.  The newest
        warning is the reason of an outcome event (units/OUTCOMES.md).
    """

    name: str
    model: str
    variables: dict[str, VarInfo]
    messages: list[tuple[int, str]]

    def outputs(self) -> list[str]:
        """The names of the unit's outputs (what a run records by default)."""

    def initialize(self, start_values: Mapping[str, Any], t0: float, stop: float | None = None) -> None:
        """Set up the experiment from ``t0`` to ``stop`` [s], set ``start_values`` {name: value}
        (parameters and inputs) and leave initialisation mode."""

    def setter(self, names: Sequence[str]) -> Callable[..., None]:
        """A setter of the fixed list ``names``: ``f(values, time=None)``."""

    def getter(self, names: Sequence[str]) -> Callable[..., list]:
        """A getter of the fixed list ``names``: ``f(time=None) -> list`` in that order."""

    def set(self, names: Sequence[str], values: Sequence[Any], time: float | None = None) -> None:
        """Set ``names`` to ``values`` once (events)."""

    def get(self, names: Sequence[str], time: float | None = None) -> list:
        """The values of ``names`` once (events)."""

    def do_step(self, t: float, h: float) -> None:
        """Advance from ``t`` to ``t + h`` [s]; a failure raises (a CosimError names the call)."""

    def reset(self) -> None:
        """Back to the state before :meth:`initialize` (a study's pool reuses the unit)."""

    def free(self) -> None:
        """Terminate and release the unit (safe after a failure)."""


#: the members of :class:`Unit`, in declaration order (attributes first)
UNIT_MEMBERS: tuple[str, ...] = tuple(Unit.__annotations__) + tuple(
    k for k, v in vars(Unit).items() if callable(v) and not k.startswith("_"))


def missing_members(unit: Any) -> list[str]:
    """The members of :class:`Unit` that ``unit`` lacks (an attribute absent, or a method that is
    not callable), in declaration order; empty when it keeps the contract."""
    missing = []
    for m in UNIT_MEMBERS:
        if not hasattr(unit, m):
            missing.append(m)
        elif m not in Unit.__annotations__ and not callable(getattr(unit, m)):
            missing.append(m)
    return missing


class PythonUnit:
    """A base that keeps :class:`Unit` for a Python unit whose values live in a dict.

    A subclass declares ``model`` and ``VARIABLES`` (a tuple of :class:`VarInfo`, value
    references written out) and writes :meth:`do_step`; it may extend :meth:`initialize` (check
    its parameters, set its first outputs) and :meth:`reset` (call ``super()`` first).  The
    values are ``self.values`` {name: value}, the starts after :meth:`reset`; ``self.messages``
    is the log the master reads (status 1: a warning, the reason of an outcome event).
    """

    model: str = "PythonUnit"
    VARIABLES: tuple[VarInfo, ...] = ()

    def __init__(self, name: str):
        self.name = name
        self.messages: list[tuple[int, str]] = []
        self.variables: dict[str, VarInfo] = {v.name: v for v in self.VARIABLES}
        if len(self.variables) != len(self.VARIABLES) or len({v.vr for v in self.VARIABLES}) != len(self.VARIABLES):
            raise ValueError(f"{type(self).__name__}.VARIABLES: two variables share a name or a value reference")
        self.reset()

    def reset(self) -> None:
        self.messages.clear()
        self.values: dict[str, Any] = {k: v.start for k, v in self.variables.items()}

    def outputs(self) -> list[str]:
        return [k for k, v in self.variables.items() if v.causality == "output"]

    def initialize(self, start_values: Mapping[str, Any], t0: float, stop: float | None = None) -> None:
        self.values.update(start_values)

    def setter(self, names: Sequence[str]) -> Callable[..., None]:
        names = tuple(names)
        return lambda values, time=None: self.values.update(zip(names, values))

    def getter(self, names: Sequence[str]) -> Callable[..., list]:
        names = tuple(names)
        return lambda time=None: [self.values[n] for n in names]

    def set(self, names: Sequence[str], values: Sequence[Any], time: float | None = None) -> None:
        self.setter(names)(values)

    def get(self, names: Sequence[str], time: float | None = None) -> list:
        return self.getter(names)()

    def do_step(self, t: float, h: float) -> None:
        raise NotImplementedError(f"{type(self).__name__} does not define do_step")

    def free(self) -> None:
        pass
