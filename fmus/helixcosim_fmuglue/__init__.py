"""Table-driven glue between the project's physics packages and pythonfmu.

Every FMU of the project declares its variables once, as a tuple of :class:`Var`
(name, causality, unit, description, start, type, variability, direct-feedthrough
inputs).  :class:`TableSlave` registers them with pythonfmu, writes what
pythonfmu 0.7 leaves out of ``modelDescription.xml`` (units, a complete
``ModelStructure`` with output dependencies and initial unknowns), checks the
parameters when initialisation ends, turns exceptions into logged FMI statuses,
and saves/restores the whole instance state (including numpy arrays) with
pickle.

The package is vendored into every FMU under a name unique to that FMU
(``<package>_fmuglue``) by :mod:`orchestrator.build`, so that FMUs built at
different times never collide in one interpreter's ``sys.modules``.
"""
from __future__ import annotations

import copy
import math
import pickle
import traceback
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Sequence
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

__all__ = ["Var", "TableSlave", "FmuInputError", "SI_UNITS"]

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
        SI unit, one of :data:`SI_UNITS` keys ("1" for dimensionless).
    description : str
        Human description; the unit is appended as ``[unit]``.
    start : float, int or bool
        Start value (parameters, inputs) or initial value (outputs).
    type : {"Real", "Integer", "Boolean"}
    variability : str, optional
        FMI variability; default "fixed" for parameters, "continuous" for Real
        inputs/outputs, "discrete" otherwise.
    depends : tuple of str
        For outputs: the inputs with direct feedthrough (an output computed only
        in ``do_step`` has none).
    """

    name: str
    causality: str
    unit: str
    description: str
    start: float | int | bool = 0.0
    type: str = "Real"
    variability: str | None = None
    depends: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.causality not in ("parameter", "input", "output", "local"):
            raise ValueError(f"Var {self.name!r}: unknown causality {self.causality!r}")
        if self.type not in ("Real", "Integer", "Boolean"):
            raise ValueError(f"Var {self.name!r}: unknown type {self.type!r}")
        if self.unit not in SI_UNITS:
            raise ValueError(f"Var {self.name!r}: unit {self.unit!r} is not in SI_UNITS")

    @property
    def fmi_variability(self) -> str:
        if self.variability is not None:
            return self.variability
        if self.causality == "parameter":
            return "fixed"
        return "continuous" if self.type == "Real" else "discrete"


_PY_TYPES = {"Real": float, "Integer": int, "Boolean": bool}
_FMI_CLASSES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}


class TableSlave(Fmi2Slave):
    """A pythonfmu slave whose interface is a table of :class:`Var`.

    Subclasses set ``VARIABLES`` and implement :meth:`setup` (called when
    initialisation ends, after the parameter checks) and :meth:`step`
    (``(t, h) -> None``; raise :class:`FmuInputError` for bad input).
    Variable values live in ``self.v`` (a dict name -> value).
    """

    VARIABLES: ClassVar[tuple[Var, ...]] = ()
    description: ClassVar[str | None] = None
    #: attributes (besides ``self.v``) saved by get/set FMU state
    STATE_ATTRIBUTES: ClassVar[tuple[str, ...]] = ()

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.author = "helixcosim developers"
        self.license = "MIT"
        self.version = "0.1.0"
        self.v: dict[str, Any] = {}
        self.failed: str | None = None
        self.initialized = False
        self.terminated = False
        for var in self.VARIABLES:
            self.v[var.name] = _PY_TYPES[var.type](var.start)
            cls = _FMI_CLASSES[var.type]
            kw = dict(
                causality=getattr(Fmi2Causality, var.causality),
                variability=getattr(Fmi2Variability, var.fmi_variability),
                description=f"{var.description} [{var.unit}]",
                getter=(lambda n=var.name: self.v[n]),
            )
            if var.causality in ("parameter", "input"):
                kw["setter"] = self._make_setter(var)
            self.register_variable(cls(var.name, **kw), nested=False)
        self._names = {vr: v.name for vr, v in self.vars.items()}
        self._real_vrs = frozenset(vr for vr, v in self.vars.items() if isinstance(v, Real))
        self._setters = {vr: v.setter for vr, v in self.vars.items()}

    # ------------------------------------------------------------------ values
    # Faster get/set than pythonfmu's per-variable getter calls (the host calls these with
    # lists of value references at every communication step).
    def _name_of(self, vr: int, typ: str) -> str:
        var = self.vars[vr]
        if _FMI_CLASSES[typ] is not type(var):
            raise TypeError(f"Variable with valueReference={vr} ({var.name}) is not of type {typ}")
        return var.name

    def get_real(self, vrs):
        v, names, reals = self.v, self._names, self._real_vrs
        out = []
        for vr in vrs:
            if vr not in reals:
                self._name_of(vr, "Real")  # raises a TypeError naming the variable
            out.append(float(v[names[vr]]))
        return out

    def get_integer(self, vrs):
        return [int(self.v[self._name_of(vr, "Integer")]) for vr in vrs]

    def get_boolean(self, vrs):
        return [bool(self.v[self._name_of(vr, "Boolean")]) for vr in vrs]

    def set_real(self, vrs, values):
        setters = self._setters
        for vr, value in zip(vrs, values):
            if vr not in self._real_vrs:
                self._name_of(vr, "Real")  # raises a TypeError naming the variable
            setter = setters[vr]
            if setter is None:
                raise TypeError(f"{self._names[vr]} is an output and cannot be set")
            setter(value)

    def _make_setter(self, var: Var) -> Callable[[Any], None]:
        conv = _PY_TYPES[var.type]

        def setter(value: Any) -> None:
            if self.terminated:
                self.log(f"set {var.name} = {value!r} after terminate ignored", Fmi2Status.error)
                return
            if var.causality == "parameter" and var.fmi_variability == "fixed" and self.initialized:
                self.log(f"fixed parameter {var.name} cannot change after initialisation "
                         f"(attempted {value!r})", Fmi2Status.warning)
                return
            self.v[var.name] = conv(value)

        return setter

    def values(self, names: Sequence[str]) -> list[Any]:
        return [self.v[n] for n in names]

    # ---------------------------------------------------------------- checks
    def check_finite(self, names: Sequence[str]) -> None:
        """Raise :class:`FmuInputError` naming the first non-finite variable."""
        for n in names:
            x = self.v[n]
            if not math.isfinite(x):
                raise FmuInputError(f"{n} = {x!r} is not finite")

    def check_parameters(self) -> list[str]:
        """Return a list of problems with the current parameters (empty when fine)."""
        return []

    # -------------------------------------------------------------- lifecycle
    def setup(self) -> None:  # pragma: no cover - overridden
        """Build the physics from the parameters (called when initialisation ends)."""

    def step(self, t: float, h: float) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def exit_initialization_mode(self) -> bool:
        """Check the parameters and build the physics.

        A refusal is logged with status fmi2Error and the instance is marked failed:
        every later ``doStep`` returns fmi2Discard with the same reason.  (pythonfmu 0.7
        turns an exception here into fmi2Fatal, after which a host's ``freeInstance``
        crashes the process; a logged error keeps the host alive and able to free.)
        """
        try:
            problems = self.check_parameters()
            if problems:
                raise FmuInputError("; ".join(problems))
            self.setup()
        except Exception as exc:  # reported to the host as a logged error status
            self.failed = f"{type(exc).__name__}: {exc}"
            self.log(f"{self.instance_name}: initialisation refused: {self.failed}", Fmi2Status.error)
            return False
        self.initialized = True
        return True

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.failed is not None:
            self.log(f"{self.instance_name}: doStep at t={current_time} s refused after an earlier "
                     f"failure: {self.failed}", Fmi2Status.error)
            return False
        if not self.initialized:
            self.log(f"{self.instance_name}: doStep at t={current_time} s before initialisation "
                     "ended", Fmi2Status.error)
            return False
        if not (step_size > 0.0 and math.isfinite(step_size)):
            self.log(f"{self.instance_name}: communication step {step_size!r} at t={current_time} "
                     "is not a positive finite number", Fmi2Status.error)
            return False
        try:
            self.step(current_time, step_size)
        except Exception as exc:  # a failed step is reported, never raised into the host
            self.failed = f"{type(exc).__name__}: {exc}"
            detail = "" if isinstance(exc, FmuInputError) else "\n" + traceback.format_exc()
            self.log(f"{self.instance_name}: step at t={current_time} s (h={step_size} s) failed: "
                     f"{self.failed}{detail}", Fmi2Status.error)
            return False
        return True

    def terminate(self) -> None:
        self.terminated = True

    # ------------------------------------------------------------------ state
    def _get_fmu_state(self) -> dict[str, Any]:
        state = {"v": dict(self.v), "failed": self.failed, "initialized": self.initialized}
        for name in self.STATE_ATTRIBUTES:
            state[name] = copy.deepcopy(getattr(self, name))
        return state

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        self.v = dict(state["v"])
        self.failed = state["failed"]
        self.initialized = state["initialized"]
        for name in self.STATE_ATTRIBUTES:
            setattr(self, name, copy.deepcopy(state[name]))

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        return pickle.dumps(state, protocol=4)

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> dict[str, Any]:
        return pickle.loads(state)

    # -------------------------------------------------------------------- XML
    def to_xml(self, model_options: dict[str, str] = {}) -> Element:  # noqa: B006 (pythonfmu API)
        root = super().to_xml(model_options)
        by_name = {var.name: var for var in self.VARIABLES}
        index = {}  # name -> 1-based index in ModelVariables
        # Unit definitions go before TypeDefinitions / LogCategories (FMI 2.0 schema order).
        units = sorted({var.unit for var in self.VARIABLES if var.type == "Real"})
        unit_defs = Element("UnitDefinitions")
        for u in units:
            node = SubElement(unit_defs, "Unit", name=u)
            SubElement(node, "BaseUnit", {k: str(e) for k, e in SI_UNITS[u].items()})
        cosim_pos = list(root).index(root.find("CoSimulation"))
        root.insert(cosim_pos + 1, unit_defs)

        mvars = root.find("ModelVariables")
        for i, sv in enumerate(mvars.findall("ScalarVariable"), start=1):
            name = sv.get("name")
            index[name] = i
            var = by_name[name]
            real = sv.find("Real")
            if real is not None:
                real.set("unit", var.unit)
            if var.causality == "output":
                sv.set("initial", "calculated")
                child = sv.find(var.type)
                child.attrib.pop("start", None)

        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = [var for var in self.VARIABLES if var.causality == "output"]
        if outputs:
            out_node = SubElement(structure, "Outputs")
            init_node = Element("InitialUnknowns")
            for var in outputs:
                deps = " ".join(str(index[d]) for d in var.depends)
                attrib = {"index": str(index[var.name]), "dependencies": deps}
                if deps:
                    attrib["dependenciesKind"] = " ".join("dependent" for _ in var.depends)
                SubElement(out_node, "Unknown", attrib)
                SubElement(init_node, "Unknown", {"index": str(index[var.name]), "dependencies": deps,
                                                  **({"dependenciesKind": attrib["dependenciesKind"]}
                                                     if deps else {})})
            structure.append(init_node)
        return root
