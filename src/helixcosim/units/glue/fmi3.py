"""FMI 3.0 co-simulation variant of a :class:`~helixcosim.units.glue.TableSlave`, with pythonfmu3.

:class:`Fmi3TableSlave` is a ``pythonfmu3.Fmi3Slave`` that *contains* an instance of the FMI 2
slave class (its :attr:`~Fmi3TableSlave.FMI2_CLASS`) and forwards every FMI call to it, the way
:class:`helixcosim.cosim.units.InProcessUnit` drives a slave without the FMI layer.  Nothing of the
model is repeated: the variables come from the FMI 2 class's ``VARIABLES`` table (same names,
same value references, same start values, descriptions and units), the physics, the parameter
checks, the lifecycle refusals and the saved state are the FMI 2 slave's own.

What the adapter adds:

* the FMI 3 model description: ``Float64`` / ``Int32`` / ``Boolean`` variables, the SI
  ``UnitDefinitions``, outputs ``initial="calculated"``, a ``ModelStructure`` whose outputs list
  their direct feedthrough (value references; ``""`` = none) and whose initial unknowns list
  what the variable table declares (the attribute left out where it declares nothing), and start
  values written with ``repr`` (round-trip exact; pythonfmu3 writes 16 digits);
* the FMI 2 slave's log messages forwarded to the FMI 3 logger after every call (status kept;
  the FMI 2 function names in them are translated, ``fmi2SetReal`` -> ``fmi3SetFloat64``);
* the step status: a refused or failed step returns ``fmi3Discard`` exactly where the FMI 2
  FMU returns ``fmi2Discard``;
* no exception ever reaches pythonfmu3, whose C++ layer turns one into ``fmi3Fatal``.

Statuses (pythonfmu3 0.3.4): every call except ``fmi3DoStep`` returns ``fmi3OK`` when the Python
method returns (its return value is ignored) and ``fmi3Fatal`` when it raises.  So, as in the
FMI 2 FMU, a refused parameter or call is reported as a logged ``fmi3Error`` message, marks the
instance failed, and every later ``fmi3DoStep`` returns ``fmi3Discard`` with the reason, until
``fmi3Reset`` (a new instance) or ``fmi3SetFMUState`` with a state saved before the failure.

pythonfmu3's ``fmi3EnterInitializationMode`` does not pass ``startTime`` / ``stopTime`` /
``tolerance`` to Python: the FMI 2 slave's check that the first communication point is the
start time is therefore not made (later steps are checked to continue from the previous one).

The serialised state is the FMI 2 slave's (same bytes, same header), so a state serialised by
the FMI 2 FMU can be de-serialised by the FMI 3 FMU of the same build, and back.
"""
from __future__ import annotations

import importlib
import importlib.util
import re
import sys
import traceback
from pathlib import Path
from typing import Any, ClassVar
from xml.etree.ElementTree import Element, SubElement

from pythonfmu3 import (Boolean, DefaultExperiment, Fmi3Causality, Fmi3Initial, Fmi3Slave,
                        Fmi3Status, Fmi3StepResult, Fmi3Variability, Float64, Int32, String,
                        Unit)

from . import BAD_VALUE, PY_TYPES, SI_UNITS, TableSlave, Var
from .fmustate import INVALID_STATE
from .pythonfmu_fixes import register_at

__all__ = ["Fmi3TableSlave", "fmi2_slave_class", "FMI3_TYPES", "fmi3_message", "TIME"]

#: name of the independent variable every FMI 3 variant adds after the table's variables
TIME = "time"
TIME_DESCRIPTION = ("independent variable: simulation time, the end of the last completed step "
                    "(read-only) [s]")

#: FMI 2 variable type (the ``Var`` table) -> FMI 3 variable type
FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
_CLASSES = {"Real": Float64, "Integer": Int32, "Boolean": Boolean, "String": String}

# FMI 2 function names in the FMI 2 slave's messages -> the FMI 3 function the host called
_CALLS = {"GetReal": "GetFloat64", "SetReal": "SetFloat64", "GetInteger": "GetInt32",
          "SetInteger": "SetInt32", "SetupExperiment": "EnterInitializationMode",
          "Instantiate": "InstantiateCoSimulation", "GetFMUstate": "GetFMUState",
          "SetFMUstate": "SetFMUState", "FreeFMUstate": "FreeFMUState",
          "SerializeFMUstate": "SerializeFMUState", "DeSerializeFMUstate": "DeserializeFMUState"}
_CALL_RE = re.compile(r"\bfmi2([A-Za-z]+)")
_TYPE_RE = re.compile(r"\b(an? (?:Real|Integer) variable|, not (?:Real|Integer)\b)")
_TYPE_WORDS = {"a Real variable": "a Float64 variable", "an Integer variable": "an Int32 variable",
               ", not Real": ", not Float64", ", not Integer": ", not Int32"}


def fmi3_message(msg: str) -> str:
    """An FMI 2 slave's message in FMI 3 terms (function and type names); text that can be
    encoded as UTF-8 (the C++ logger's encoding) in every case."""
    msg = _CALL_RE.sub(lambda m: "fmi3" + _CALLS.get(m.group(1), m.group(1)), str(msg))
    msg = _TYPE_RE.sub(lambda m: _TYPE_WORDS.get(m.group(1), m.group(1)), msg)
    return msg.encode("utf-8", "backslashreplace").decode("utf-8")


class MissingDependency:
    """What :func:`fmi2_slave_class` returns when the FMI 2 script cannot be imported in this
    Python (a package the FMU needs is missing): the FMI 3 slave then refuses to be created,
    naming the reason, so ``fmi3InstantiateCoSimulation`` returns NULL with the reason logged.
    (pythonfmu3 0.3.4 dereferences an uninitialised class pointer, SIGSEGV, when the script's
    own import fails, so the script must import and only its instantiation may fail.)"""

    def __init__(self, model: str, exc: BaseException):
        self.model = model
        self.reason = f"{type(exc).__name__}: {exc}"

    def message(self) -> str:
        return (f"{self.model}3 cannot start in the Python at {sys.prefix}: {self.reason}. The "
                "FMU needs numpy and scipy importable there; pythonfmu3 ignores the "
                "venv on PATH, so set PYTHONPATH to that venv's site-packages (python -m "
                "helixcosim.hostcheck prints the line)")


def fmi2_slave_class(model: str, here: str | Path) -> type | MissingDependency:
    """The FMI 2 slave class ``model`` for an FMI 3 script at ``here`` (or, when it cannot be
    imported here, a :class:`MissingDependency` naming why).

    In the FMI 3 FMU the FMI 2 script ``<model>.py`` is bundled in the resources (on ``sys.path``)
    and imported under its own name, the name the FMI 2 FMU gives it too: in one process both
    resolve to one module, which is right as long as both FMUs come from the same sources (the
    rule for every module a pythonfmu FMU bundles).  In the source tree the script next to
    ``here`` is loaded under a private module name."""
    try:
        return _fmi2_slave_class(model, here)
    except ImportError as exc:
        return MissingDependency(model, exc)


def _fmi2_slave_class(model: str, here: str | Path) -> type:
    try:
        module = importlib.import_module(model)
    except ModuleNotFoundError as exc:
        if exc.name != model:
            raise
        name = f"_helixcosim_fmi2_slave_{model}"
        module = sys.modules.get(name)
        if module is None:
            spec = importlib.util.spec_from_file_location(name, Path(here).resolve().parent / f"{model}.py")
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                sys.modules.pop(name, None)
                raise
    cls = getattr(module, model)
    if not (isinstance(cls, type) and hasattr(cls, "VARIABLES")):  # duck-typed: the copy of the
        raise TypeError(f"{model}.{model} is not a TableSlave class")  # glue may be another FMU's
    return cls


def _vr_list(vrs) -> list:
    return [int(vr) for vr in vrs]


class Fmi3TableSlave(Fmi3Slave):
    """pythonfmu3 slave driving an in-process instance of a :class:`TableSlave` class.

    A concrete FMU script sets :attr:`FMI2_CLASS`; its class statement must name ``Fmi3Slave``
    among the bases, because pythonfmu3 finds the slave class with a regular expression on the
    script's text (``class X(... Fmi3Slave ...):``)::

        class HelixPlant3(fmi3.Fmi3TableSlave, Fmi3Slave):
            FMI2_CLASS = fmi3.fmi2_slave_class("HelixPlant", __file__)

    The model name and identifier are the class name.  The FMI 2 instance is :attr:`fmi2`.
    """

    FMI2_CLASS: ClassVar[type | MissingDependency]

    def __init__(self, **kwargs: Any) -> None:
        cls = type(self).FMI2_CLASS
        if isinstance(cls, MissingDependency):
            raise ImportError(cls.message())
        super().__init__(**kwargs)
        inner = cls(instance_name=self.instance_name, resources=self.resources,
                    visible=self.visible)
        self.fmi2: TableSlave = inner
        self.author, self.license, self.version = inner.author, inner.license, inner.version
        self.copyright = getattr(inner, "copyright", None)
        self.description = cls.description
        de = getattr(cls, "default_experiment", None)
        if de is not None:
            self.default_experiment = DefaultExperiment(start_time=de.start_time, stop_time=de.stop_time,
                                                        step_size=de.step_size, tolerance=de.tolerance)
        by_name = {var.name: var for var in cls.VARIABLES}
        if TIME in by_name:
            raise ValueError(f"{cls.__name__} has a variable named {TIME!r}, the name of the FMI 3 "
                             "independent variable the adapter adds")
        #: vr -> Var, in the FMI 2 slave's registration order, at its value references
        self.table: dict[int, Var] = {}
        for vr, v2 in inner.vars.items():
            var = by_name[v2.name]
            self.table[vr] = var
            kw: dict[str, Any] = dict(
                causality=getattr(Fmi3Causality, var.causality),
                variability=getattr(Fmi3Variability, var.fmi_variability),
                description=v2.description,
                getter=(lambda n=var.name: inner.v[n]),
                setter=(lambda value, vr=vr, t=var.type: self._set(t, [vr], [value])),
            )
            if var.causality == "output":
                kw["initial"] = Fmi3Initial.calculated
            elif var.causality in ("parameter", "input"):
                kw["start"] = PY_TYPES[var.type](var.start)
            if var.type == "Real" and var.unit:
                kw["unit"] = var.unit
            register_at(self, _CLASSES[var.type](var.name, **kw), vr)
        # FMI 3 requires exactly one independent variable; it takes the value reference after the
        # table's largest, so that the table's value references stay those of the FMI 2 FMU
        self._t_end: float | None = None
        self.time_vr = max(self.vars, default=-1) + 1
        register_at(self, Float64(TIME, causality=Fmi3Causality.independent,
                                  variability=Fmi3Variability.continuous, unit="s",
                                  description=TIME_DESCRIPTION, getter=self._time), self.time_vr)
        units = sorted({var.unit for var in cls.VARIABLES if var.type == "Real" and var.unit}
                       | {"s"})
        self.register_units([Unit(u, **SI_UNITS[u]) for u in units])
        self._drain()

    def _time(self) -> float:
        """The independent variable: the end of the last completed step (the FMI 2 slave's,
        restored with its state), 0 before the first step (pythonfmu3 does not pass startTime)."""
        t = getattr(self.fmi2, "_t_next", None)
        if t is None:
            t = self._t_end
        return 0.0 if t is None else float(t)

    # ------------------------------------------------------------ reporting
    def _drain(self) -> None:
        """Forward the FMI 2 slave's queued messages to the FMI 3 log queue (the C++ layer reads
        ``self.log_queue`` after every call, so the list object itself must stay the same)."""
        queue = self.fmi2.log_queue
        if queue:
            for m in list(queue):
                try:
                    status = Fmi3Status(int(m.status))
                except ValueError:
                    status = Fmi3Status.error
                self.log(fmi3_message(m.msg), status)
            queue.clear()

    def _internal_error(self, call: str, exc: BaseException) -> None:
        """An exception in the adapter itself: logged as fmi3Error, never raised into pythonfmu3."""
        try:
            self._drain()
        except Exception:  # noqa: BLE001
            pass
        reason = f"{type(exc).__name__}: {exc}"
        self.log(fmi3_message(f"{self.instance_name}: {call} failed: {reason}\n{traceback.format_exc()}"),
                 Fmi3Status.error)
        inner = getattr(self, "fmi2", None)
        if inner is not None and getattr(inner, "failed", "") is None:
            inner.failed = f"{call} failed: {reason}"  # the next step reports it (fmi3Discard)

    def _forward(self, call: str, fn, *args, on_error: Any = None):
        try:
            return fn(*args)
        except Exception as exc:  # noqa: BLE001 - pythonfmu3 would turn it into fmi3Fatal
            self._internal_error(call, exc)
            return on_error(*args) if callable(on_error) else on_error
        finally:
            try:
                self._drain()
            except Exception:  # noqa: BLE001
                pass

    # ------------------------------------------------------------ lifecycle
    def setup_experiment(self, start_time: float) -> None:
        """Not called by pythonfmu3 0.3.4 (its fmi3EnterInitializationMode drops startTime)."""
        self._forward("fmi3EnterInitializationMode", self.fmi2.setup_experiment, start_time, None, None)

    def enter_initialization_mode(self) -> None:
        self._forward("fmi3EnterInitializationMode", self.fmi2.enter_initialization_mode)

    def exit_initialization_mode(self) -> None:
        """The FMI 2 slave checks the parameters and builds the physics; a refusal is a logged
        fmi3Error and fails every later step (the return value is ignored by pythonfmu3)."""
        self._forward("fmi3ExitInitializationMode", self.fmi2.exit_initialization_mode)

    def do_step(self, current_time: float, step_size: float) -> Fmi3StepResult:
        ok = self._forward("fmi3DoStep", self.fmi2.do_step, current_time, step_size, on_error=False)
        if ok:
            self._t_end = current_time + step_size
            return Fmi3StepResult()
        return Fmi3StepResult(status=Fmi3Status.discard)

    def terminate(self) -> None:
        self._forward("fmi3Terminate", self.fmi2.terminate)

    # fmi3Reset: pythonfmu3 builds a new instance of this class (and so a new FMI 2 slave).

    # --------------------------------------------------------------- values
    def _set(self, typ: str, vrs, values) -> None:
        call = f"fmi3Set{FMI3_TYPES[typ]}"
        try:
            vrs, values = _vr_list(vrs), list(values)
            if self.time_vr in vrs:
                i = vrs.index(self.time_vr)
                self.log(f"{self.instance_name}: {call} refused: {TIME} (value reference "
                         f"{self.time_vr}) is the independent variable and cannot be set "
                         f"(attempted {values[i]!r}); the host sets the time with fmi3DoStep",
                         Fmi3Status.error)
                if self.fmi2.failed is None:
                    self.fmi2.failed = f"{call} refused: {TIME} cannot be set"
                del vrs[i], values[i]
        except Exception as exc:  # noqa: BLE001 - never raised into pythonfmu3
            self._internal_error(call, exc)
            return
        fn = {"Real": self.fmi2.set_real, "Integer": self.fmi2.set_integer,
              "Boolean": self.fmi2.set_boolean, "String": self.fmi2.set_string}[typ]
        self._forward(call, fn, vrs, values)

    def _get(self, typ: str, vrs) -> list:
        call = f"fmi3Get{FMI3_TYPES[typ]}"
        vrs = _vr_list(vrs)
        time_at = [i for i, vr in enumerate(vrs) if vr == self.time_vr] if typ == "Real" else []
        inner_vrs = [vr for vr in vrs if vr != self.time_vr] if time_at else vrs
        fn = {"Real": self.fmi2.get_real, "Integer": self.fmi2.get_integer,
              "Boolean": self.fmi2.get_boolean, "String": self.fmi2.get_string}[typ]
        out = self._forward(call, fn, inner_vrs, on_error=lambda v: [BAD_VALUE[typ]] * len(v))
        conv = PY_TYPES[typ]
        try:
            out = [conv(x) for x in out]
            for i in time_at:
                out.insert(i, self._time())
            return out
        except Exception as exc:  # noqa: BLE001 - never raised into pythonfmu3
            self._internal_error(call, exc)
            return [BAD_VALUE[typ]] * len(vrs)

    def get_float64(self, vrs):
        return self._get("Real", vrs)

    def get_int32(self, vrs):
        return self._get("Integer", vrs)

    def get_boolean(self, vrs):
        return self._get("Boolean", vrs)

    def set_float64(self, vrs, values):
        self._set("Real", vrs, values)

    def set_int32(self, vrs, values):
        self._set("Integer", vrs, values)

    def set_boolean(self, vrs, values):
        self._set("Boolean", vrs, values)

    def _refuse_type(self, call: str, vrs) -> None:
        self.log(f"{self.instance_name}: {call} refused: {type(self).__name__} has no variable of "
                 f"this type (value references {list(vrs)!r})", Fmi3Status.error)
        if self.fmi2.failed is None:
            self.fmi2.failed = f"{call} refused: no variable of this type"

    def get_int64(self, vrs):
        self._refuse_type("fmi3GetInt64", vrs)
        return [0] * len(vrs)

    def get_uint64(self, vrs):
        self._refuse_type("fmi3GetUInt64", vrs)
        return [0] * len(vrs)

    def get_string(self, vrs):
        return self._get("String", vrs)

    def set_int64(self, vrs, values):
        self._refuse_type("fmi3SetInt64", vrs)

    def set_uint64(self, vrs, values):
        self._refuse_type("fmi3SetUInt64", vrs)

    def set_string(self, vrs, values):
        self._set("String", vrs, values)

    # ---------------------------------------------------------------- state
    def _get_fmu_state(self):
        """The FMI 2 slave's state (a dict its _set_fmu_state checks)."""
        return self._forward("fmi3GetFMUState", self.fmi2._get_fmu_state,
                             on_error={INVALID_STATE: "fmi3GetFMUState failed"})

    def _set_fmu_state(self, state) -> None:
        self._forward("fmi3SetFMUState", self.fmi2._set_fmu_state, state)

    # pythonfmu3 calls these two on the class (it cannot log there): the FMI 2 class's own
    # serialisation, which never raises (bytes that are not its state become a marker that
    # fmi3SetFMUState refuses with the reason).
    @classmethod
    def _fmu_state_to_bytes(cls, state) -> bytes:
        return cls.FMI2_CLASS._fmu_state_to_bytes(state)

    @classmethod
    def _fmu_state_from_bytes(cls, state: bytes):
        return cls.FMI2_CLASS._fmu_state_from_bytes(state)

    # ------------------------------------------------------------------ XML
    def to_xml(self, model_options: dict[str, str] = {}) -> Element:  # noqa: B006 (pythonfmu3 API)
        root = super().to_xml(model_options)
        by_vr = self.table
        vr_of = {var.name: vr for vr, var in by_vr.items()}
        for node in root.find("ModelVariables"):
            var = by_vr.get(int(node.get("valueReference")))
            if var is None:  # the independent variable
                continue
            if var.type == "String":  # its start is a <Start value=.../> child (pythonfmu3's)
                node.attrib.pop("start", None)
            elif var.causality in ("parameter", "input"):
                start = PY_TYPES[var.type](var.start)
                node.set("start", repr(start) if var.type == "Real" else
                         str(start).lower() if var.type == "Boolean" else str(start))
            else:
                node.attrib.pop("start", None)
        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = [var for vr, var in sorted(by_vr.items()) if var.causality == "output"]
        for tag in ("Output", "InitialUnknown"):
            for var in outputs:
                # outputs: the direct feedthrough; initial unknowns: what the table declares
                # (nothing declared: the attribute is left out, i.e. every known may matter)
                deps = var.depends if tag == "Output" else var.init_depends
                attrib = {"valueReference": str(vr_of[var.name])}
                if deps is not None:
                    attrib["dependencies"] = " ".join(str(vr_of[d]) for d in deps)
                    if deps:
                        attrib["dependenciesKind"] = " ".join("dependent" for _ in deps)
                SubElement(structure, tag, attrib)
        return root
