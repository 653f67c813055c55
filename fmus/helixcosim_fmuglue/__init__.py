"""Table-driven glue between the project's physics packages and pythonfmu.

Every FMU of the project declares its variables once, as a tuple of :class:`Var`
(name, causality, unit, description, start, type, variability, direct-feedthrough
inputs).  :class:`TableSlave` registers them with pythonfmu, writes what
pythonfmu 0.7 leaves out of ``modelDescription.xml`` (units, a complete
``ModelStructure`` with output dependencies and initial unknowns), checks the
parameters when initialisation ends, refuses calls out of the FMI 2.0 call order
(a lifecycle state machine, see :class:`TableSlave`), turns exceptions into logged
FMI statuses, and saves/restores the whole instance state (including numpy arrays)
with pickle.

The package is vendored into every FMU under a name unique to that FMU
(``<package>_fmuglue``) by :mod:`helixcosim.build`, so that FMUs built at
different times never collide in one interpreter's ``sys.modules``.
"""
from __future__ import annotations

import copy
import functools
import math
import pickle
import sys
import traceback
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Sequence
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

__all__ = ["Var", "TableSlave", "FmuInputError", "SI_UNITS", "INSTANTIATED", "INITIALISATION_MODE",
           "INITIALISED", "TERMINATED"]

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


_PY_TYPES = {"Real": float, "Integer": int, "Boolean": bool, "String": str}
_FMI_CLASSES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}
_BAD_VALUE = {"Real": math.nan, "Integer": 0, "Boolean": False, "String": ""}

# Lifecycle phases (FMI 2.0 co-simulation).  A refused call or a failed step also sets the
# instance's error flag (``TableSlave.failed``), orthogonal to the phase.
INSTANTIATED = "instantiated"
INITIALISATION_MODE = "initialisation mode"
INITIALISED = "initialised"
TERMINATED = "terminated"

#: what each lifecycle call expects, for the refusal messages
_EXPECTED = {
    "fmi2SetupExperiment": f"state '{INSTANTIATED}' (after fmi2Instantiate or fmi2Reset, before "
                           "fmi2EnterInitializationMode)",
    "fmi2EnterInitializationMode": f"state '{INSTANTIATED}' (once, after fmi2Instantiate or fmi2Reset)",
    "fmi2ExitInitializationMode": f"state '{INITIALISATION_MODE}' (once, after "
                                  "fmi2EnterInitializationMode)",
    "fmi2DoStep": f"state '{INITIALISED}' (after fmi2ExitInitializationMode, before fmi2Terminate)",
    "fmi2Terminate": f"state '{INITIALISED}' (after fmi2ExitInitializationMode, once)",
}

_STATE_TAG = "helixcosim-fmu-state-1"
_STATE_MAGIC = b"HELIXCOSIM-FMU-STATE-1\x00"
_INVALID_STATE = "__helixcosim_invalid_state__"

# |currentCommunicationPoint - end of the previous step| allowed, relative to the times and steps
# involved: a host's t_k + h_k and its t_{k+1} differ by rounding only (a few 1e-16 relative).
_TIME_RTOL = 1e-9


def _article(word: str) -> str:
    return "an" if word[:1].lower() in "aeiou" else "a"


def _safe_text(msg: Any) -> str:
    """``msg`` as text the FMU's C++ logger can always encode (no lone surrogates)."""
    return str(msg).encode("utf-8", "backslashreplace").decode("utf-8")


def _fmi_entry(call: str, on_error: Any):
    """Decorate a method pythonfmu calls from C++: an exception never escapes (pythonfmu 0.7
    would turn it into fmi2Fatal); it is logged as an fmi2Error naming ``call``, the instance is
    marked failed, and ``on_error(*args)`` (or ``on_error``) is returned instead."""
    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(self, *args, **kwargs):
            try:
                return fn(self, *args, **kwargs)
            except Exception as exc:  # noqa: BLE001 - reported as a logged error, never raised
                self._internal_error(call, exc)
                return on_error(*args) if callable(on_error) else on_error
        return wrapper
    return decorate


def load_fmi3(script: str):
    """This glue's FMI 3 adapter (:mod:`.fmi3`) for the FMI 3 slave script at ``script``.

    A process can hold this package from an earlier extraction of the FMU (FMI 2 and FMI 3
    FMUs share its name) whose folder is gone, and then its submodule cannot be found there:
    the copy bundled next to ``script`` is added to the package's path first."""
    import importlib
    from pathlib import Path
    mine = Path(script).resolve().parent / __name__.rsplit(".", 1)[-1]
    if mine.is_dir() and all(Path(p).resolve() != mine for p in __path__):
        __path__.append(str(mine))
    try:
        return importlib.import_module(f"{__name__}.fmi3")
    except ModuleNotFoundError:  # a script of the source tree, run where such a stale copy is loaded
        return importlib.import_module("helixcosim.fmuglue.fmi3")


#: the file in an FMU's resources with packaged parameter start values (name -> value)
STARTS_FILE = "helixcosim_starts.json"

#: the FMU libraries whose exit handler is registered (see :func:`guard_library_exit`), process-wide
#: (a set kept on ``sys``, because every FMU has its own copy of this module)
_GUARDED: set = sys.__dict__.setdefault("_helixcosim_fmu_exit_guards", set())


def guard_library_exit(resources: str | None) -> list[str]:
    """Keep pythonfmu's wrapper from corrupting the heap when its library is unloaded or the
    process exits (in any host).

    pythonfmu's C++ wrapper (0.7; pythonfmu3 0.3 alike) keeps the interpreter's owner in a
    static ``std::shared_ptr<PyState>`` and also resets it from a library destructor
    (``__attribute__((destructor))`` -> ``finalizePythonInterpreter``).  When the library is
    unloaded (``dlclose`` in fmpy, or ``_dl_fini`` at process exit) the C++ static destructor
    runs first and frees the ``PyState``; then the library destructor assigns ``nullptr`` to
    the destroyed ``shared_ptr`` and so decrements a use count inside the freed block: a write
    into the heap's free lists, and a later ``free`` (numpy's bundled libgfortran closing its
    units in ``_dl_fini``) aborts with ``free(): corrupted unsorted chunks`` (exit 134).  The
    cure is to reset the pointer, through the library's own exported
    ``finalizePythonInterpreter``, while it is alive; the later resets then find it empty:

    * in a Python program (``sys.orig_argv`` not empty: the interpreter existed before the
      FMU), the wrapper's ``PyState`` owns nothing (its thread saw an initialised interpreter
      and ended), so it is reset at once, at every instantiation;
    * where the wrapper (or another embedder) started the interpreter (``sys.orig_argv``
      empty: a C host), resetting it finalises the interpreter, which must wait for the exit:
      the function is registered as a plain C exit handler (``__cxa_atexit``, no Python in
      it), which runs before the static destructor, and the library is pinned
      (``RTLD_NODELETE``) so that the handler cannot outlive it (one mapping per extraction
      stays until the exit).

    Returns the libraries handled (none outside an FMU)."""
    import _ctypes
    import ctypes
    import os
    from pathlib import Path

    if not resources or not sys.platform.startswith("linux"):
        return []
    embedded = not getattr(sys, "orig_argv", None)
    done = []
    root = Path(resources).resolve().parent / "binaries"
    for lib in sorted(root.glob("*/*.so")) if root.is_dir() else []:
        key = str(lib)
        if embedded and key in _GUARDED:
            continue
        mode = os.RTLD_NOLOAD | os.RTLD_LAZY | (os.RTLD_NODELETE if embedded else 0)
        try:  # only a library this process has loaded: RTLD_NOLOAD never loads one
            handle = ctypes.CDLL(key, mode=mode)
        except OSError:
            continue
        try:
            reset = handle.finalizePythonInterpreter
        except AttributeError:
            _ctypes.dlclose(handle._handle)
            continue
        if embedded:
            cxa_atexit = ctypes.CDLL(None).__cxa_atexit
            cxa_atexit.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
            cxa_atexit.restype = ctypes.c_int
            if cxa_atexit(ctypes.cast(reset, ctypes.c_void_p), None, None) == 0:
                _GUARDED.add(key)
                done.append(key)
        else:
            reset.restype = None
            reset()
            done.append(key)
        _ctypes.dlclose(handle._handle)  # this lookup's own reference (the pin stays)
    return done


#: one reference to a slave module's globals per re-execution (see :class:`_OnceSlaveMeta`)
_REEXECUTED_GLOBALS: list[dict] = []


class _OnceSlaveMeta(type(Fmi2Slave)):
    """Metaclass of :class:`TableSlave`: a slave class is created once per module.

    pythonfmu 0.7's fmi2Instantiate re-executes the whole slave script (``resources/<Model>.py``,
    in the module's globals with separate locals) to find the class deriving from Fmi2Slave,
    and leaks a list of each new class's MRO: every instantiation kept a new copy of the class
    and all it references alive (16-70 KiB per instance).  Here a class statement executed
    again that way, in a module that already has the class, returns the existing class.  The
    same C++ code also releases a reference to the module's globals that it does not own
    (``Py_DECREF`` of ``PyModule_GetDict``); the leaked copies' methods used to make up for it,
    so one reference is kept here per re-execution instead (8 bytes).  What pythonfmu still
    leaks per instance is about 1 KiB (the class's MRO list and names, a ``sys.path`` entry).
    """

    def __new__(mcls, name, bases, namespace, **kwargs):
        frame = sys._getframe(1)  # the code running the class statement
        module = sys.modules.get(namespace.get("__module__", ""))
        existing = getattr(module, name, None) if module is not None else None
        if (isinstance(existing, mcls) and frame.f_globals is vars(module)
                and frame.f_locals is not frame.f_globals
                and existing.__qualname__ == namespace.get("__qualname__")):
            _REEXECUTED_GLOBALS.append(frame.f_globals)
            # it also leaks repr strings and a list for every other class bound at the top level
            # of the script (imports): drop those from the re-execution's locals (the code that
            # follows finds the same objects in the module's globals)
            for key in [k for k, v in frame.f_locals.items() if isinstance(v, type)]:
                del frame.f_locals[key]
            cell = namespace.get("__classcell__")
            if cell is not None:  # zero-argument super() in the discarded class body
                cell.cell_contents = existing
            return existing
        return super().__new__(mcls, name, bases, namespace, **kwargs)


class TableSlave(Fmi2Slave, metaclass=_OnceSlaveMeta):
    """A pythonfmu slave whose interface is a table of :class:`Var`.

    Subclasses set ``VARIABLES`` and implement :meth:`setup` (called when
    initialisation ends, after the parameter checks) and :meth:`step`
    (``(t, h) -> None``; raise :class:`FmuInputError` for bad input).
    Variable values live in ``self.v`` (a dict name -> value).

    Lifecycle (FMI 2.0 co-simulation; :attr:`phase`)::

        instantiated --fmi2EnterInitializationMode--> initialisation mode
            --fmi2ExitInitializationMode--> initialised (fmi2DoStep) --fmi2Terminate--> terminated

    (fmi2Reset makes pythonfmu build a new instance: back to ``instantiated``.)  A call in the
    wrong phase, or with an argument the FMU cannot accept, is *refused*: it changes no value,
    and one message with status fmi2Error names the instance, the call, the phase, the reason
    and what was expected.  No exception ever reaches pythonfmu, because pythonfmu 0.7 turns
    one into fmi2Fatal (after which a host's fmi2FreeInstance can crash the process).

    pythonfmu 0.7 returns fmi2OK from every call whose Python method returns normally, except
    fmi2DoStep, where ``False`` becomes fmi2Discard.  So a refused fmi2DoStep returns
    fmi2Discard, and every other refused call returns fmi2OK with its logged fmi2Error and marks
    the instance failed (:attr:`failed`): the next fmi2DoStep returns fmi2Discard repeating the
    reason, as does every later one, until fmi2Reset or fmi2SetFMUstate with a state saved
    before the refusal (after fmi2Terminate, where no step is possible, refusals are only
    logged).  fmi2DoStep checks the step size (positive, finite) and that the communication
    point continues from the end of the previous step (or the start time), up to rounding;
    going back needs fmi2SetFMUstate, which restores the time too.  Reading values (fmi2Get*)
    and fmi2Get/SetFMUstate are allowed in every phase; fmi2Terminate is also allowed once the
    instance has failed (clean-up).
    """

    VARIABLES: ClassVar[tuple[Var, ...]] = ()
    description: ClassVar[str | None] = None
    #: attributes (besides ``self.v``) saved by get/set FMU state
    STATE_ATTRIBUTES: ClassVar[tuple[str, ...]] = ()

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        try:
            guard_library_exit(kwargs.get("resources"))
        except Exception:  # noqa: BLE001 - never fail an instantiation over the exit guard
            pass
        self.author = "helixcosim developers"
        self.license = "MIT"
        self.version = "0.1.0"
        self.v: dict[str, Any] = {}
        #: reason of the first failure or refused call (None while healthy)
        self.failed: str | None = None
        #: True once :meth:`setup` has built the physics
        self.initialized = False
        #: lifecycle phase: INSTANTIATED, INITIALISATION_MODE, INITIALISED or TERMINATED
        self.phase = INSTANTIATED
        #: the set-up with the current values in initialisation mode: None (not tried since the
        #: last set), True (done: the outputs are current), False (refused; exit reports it)
        self._preview: bool | None = None
        self._t_next: float | None = None  # where the next doStep must start (None: not known)
        self._h_last: float | None = None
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
        by_name = {var.name: var for var in self.VARIABLES}
        self._apply_packaged_starts(kwargs.get("resources"), by_name)
        self._spec = {vr: by_name[v.name] for vr, v in self.vars.items()}  # vr -> Var
        self._names = {vr: v.name for vr, v in self.vars.items()}
        self._real_vrs = frozenset(vr for vr, v in self._spec.items() if v.type == "Real")

    def _apply_packaged_starts(self, resources: str | None, by_name: dict) -> None:
        """Start values packaged with this copy of the FMU (``resources/`` :data:`STARTS_FILE`,
        written by ``helixcosim export-ssp`` beside the same values in the model description's
        ``start`` attributes), so that a package runs with its parameter values in a host that
        applies no parameter bindings (fmpy's ``simulate_ssp``)."""
        if not resources:
            return
        import json
        from pathlib import Path
        path = Path(resources) / STARTS_FILE
        if not path.is_file():
            return
        try:
            values = json.loads(path.read_text(encoding="utf-8"))
            for name, value in values.items():
                var = by_name[name]
                if var.causality != "parameter":
                    raise ValueError(f"{name} is a {var.causality}, not a parameter")
                self.v[name] = _PY_TYPES[var.type](value)
        except Exception as exc:  # noqa: BLE001 - refused, never raised
            self._refuse("fmi2Instantiate", f"cannot apply the packaged start values {path}: "
                         f"{type(exc).__name__}: {exc}")

    # --------------------------------------------------------------- reporting
    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None,
            debug: Any = None) -> None:
        super().log(_safe_text(msg), status, category, debug)

    def _refuse(self, call: str, reason: str, *, mark_failed: bool = True) -> None:
        """Log that ``call`` was refused (status fmi2Error) and, unless ``mark_failed`` is False,
        mark the instance failed so that the next fmi2DoStep reports it."""
        what = f"{call} refused in state '{self.phase}': {reason}"
        self.log(f"{self.instance_name}: {what}", Fmi2Status.error)
        if mark_failed and self.failed is None and self.phase != TERMINATED:
            self.failed = what  # (after fmi2Terminate no step is possible anyway)

    def _refuse_phase(self, call: str, hint: str = "") -> None:
        if not hint and self.phase == TERMINATED:
            hint = "fmi2Reset starts again"
        self._refuse(call, f"expected {_EXPECTED[call]}" + (f"; {hint}" if hint else ""))

    def _internal_error(self, call: str, exc: BaseException) -> None:
        reason = f"{type(exc).__name__}: {exc}"
        self.log(f"{self.instance_name}: {call} failed in state '{self.phase}': {reason}\n"
                 f"{traceback.format_exc()}", Fmi2Status.error)
        if self.failed is None:
            self.failed = f"{call} failed: {reason}"

    def _after_failure(self, call: str) -> None:
        self._refuse(call, f"not done after an earlier failure: {self.failed} (fmi2Reset starts "
                           "again)", mark_failed=False)

    # ------------------------------------------------------------------ values
    def _bad_reference(self, call: str, vr: Any, typ: str) -> None:
        var = self._spec.get(vr) if isinstance(vr, int) else None
        if var is None:
            reason = (f"value reference {vr!r} is not a variable of {type(self).__name__} "
                      f"(its value references are 0..{len(self._spec) - 1})")
        else:
            reason = (f"value reference {vr} is {var.name}, {_article(var.type)} {var.type} "
                      f"variable, not {typ} (use fmi2Get{var.type}/fmi2Set{var.type})")
        self._refuse(call, reason)

    def _preview_outputs(self) -> None:
        """Outputs read in initialisation mode: computed from the values set so far.

        The model description lists the outputs as initial unknowns, so a host may read them
        before fmi2ExitInitializationMode (libcosim and fmpy's container FMU pass them to
        connected units then).  With valid parameters :meth:`setup` runs here and publishes
        them (fmi2ExitInitializationMode does not repeat it unless a value is set meanwhile); a
        refusal is left to fmi2ExitInitializationMode, which reports it."""
        try:
            self._preview = not self.check_parameters()
            if self._preview:
                self.setup()
        except Exception:  # noqa: BLE001 - reported by fmi2ExitInitializationMode
            self._preview = False

    def _get(self, call: str, typ: str, vrs) -> list:
        if self._preview is None and self.phase == INITIALISATION_MODE:
            self._preview_outputs()
        spec, v, conv = self._spec, self.v, _PY_TYPES[typ]
        out = []
        for vr in vrs:
            var = spec.get(vr)
            if var is None or var.type != typ:
                self._bad_reference(call, vr, typ)
                out.append(_BAD_VALUE[typ])
            else:
                out.append(conv(v[var.name]))
        return out

    def _set(self, call: str, typ: str, vrs, values) -> None:
        spec = self._spec
        for vr, value in zip(vrs, values):
            var = spec.get(vr)
            if var is None or var.type != typ:
                self._bad_reference(call, vr, typ)
            else:
                self._assign(call, var, value)

    def _assign(self, call: str, var: Var, value: Any) -> None:
        """Set one variable, or refuse (logged) when its causality or the phase forbids it."""
        if var.causality not in ("parameter", "input"):
            self._refuse(call, f"{var.name} is {_article(var.causality)} {var.causality} and cannot "
                               f"be set (attempted {value!r})")
        elif self.phase == TERMINATED:
            self._refuse(call, f"{var.name} = {value!r} cannot be set after fmi2Terminate; expected "
                               "a state before fmi2Terminate (fmi2Reset starts again)")
        elif self.failed is not None:
            self._after_failure(f"{call} of {var.name} = {value!r}")
        elif (self.phase == INITIALISED and var.causality == "parameter"
              and var.fmi_variability == "fixed"):
            self._refuse(call, f"{var.name} is a fixed parameter, settable only before "
                               f"fmi2ExitInitializationMode (attempted {value!r}; it stays "
                               f"{self.v[var.name]!r})")
        else:
            self.v[var.name] = _PY_TYPES[var.type](value)
            if self.phase == INITIALISATION_MODE:
                self._preview = None

    # Faster than pythonfmu's per-variable getters (the host calls these with lists of value
    # references at every communication step); never raise (see _fmi_entry).
    @_fmi_entry("fmi2GetReal", lambda vrs: [math.nan] * len(vrs))
    def get_real(self, vrs):
        if self._preview is None and self.phase == INITIALISATION_MODE:
            self._preview_outputs()
        v, names, reals = self.v, self._names, self._real_vrs
        for vr in vrs:
            if vr not in reals:
                return self._get("fmi2GetReal", "Real", vrs)
        return [float(v[names[vr]]) for vr in vrs]

    @_fmi_entry("fmi2GetInteger", lambda vrs: [0] * len(vrs))
    def get_integer(self, vrs):
        return self._get("fmi2GetInteger", "Integer", vrs)

    @_fmi_entry("fmi2GetBoolean", lambda vrs: [False] * len(vrs))
    def get_boolean(self, vrs):
        return self._get("fmi2GetBoolean", "Boolean", vrs)

    @_fmi_entry("fmi2GetString", lambda vrs: [""] * len(vrs))
    def get_string(self, vrs):
        return self._get("fmi2GetString", "String", vrs)

    @_fmi_entry("fmi2SetReal", None)
    def set_real(self, vrs, values):
        self._set("fmi2SetReal", "Real", vrs, values)

    @_fmi_entry("fmi2SetInteger", None)
    def set_integer(self, vrs, values):
        self._set("fmi2SetInteger", "Integer", vrs, values)

    @_fmi_entry("fmi2SetBoolean", None)
    def set_boolean(self, vrs, values):
        self._set("fmi2SetBoolean", "Boolean", vrs, values)

    @_fmi_entry("fmi2SetString", None)
    def set_string(self, vrs, values):
        self._set("fmi2SetString", "String", vrs, values)

    def _make_setter(self, var: Var) -> Callable[[Any], None]:
        call = f"fmi2Set{var.type}"

        def setter(value: Any) -> None:  # also what InProcessUnit calls
            self._assign(call, var, value)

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

    @_fmi_entry("fmi2SetupExperiment", None)
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        call = "fmi2SetupExperiment"
        if self.failed is not None:
            self._after_failure(call)
        elif self.phase != INSTANTIATED:
            self._refuse_phase(call)
        elif not math.isfinite(start_time):
            self._refuse(call, f"startTime = {start_time!r} is not finite")
        elif stop_time is not None and not stop_time >= start_time:
            self._refuse(call, f"stopTime = {stop_time!r} is before startTime = {start_time!r}")
        else:
            self._t_next = float(start_time)

    @_fmi_entry("fmi2EnterInitializationMode", None)
    def enter_initialization_mode(self) -> None:
        call = "fmi2EnterInitializationMode"
        if self.failed is not None:
            self._after_failure(call)
        elif self.phase != INSTANTIATED:
            self._refuse_phase(call, {INITIALISATION_MODE: "it was already called",
                                      INITIALISED: "initialisation has already ended"}
                               .get(self.phase, ""))
        else:
            self.phase = INITIALISATION_MODE
            self._preview = None

    @_fmi_entry("fmi2ExitInitializationMode", False)
    def exit_initialization_mode(self) -> bool:
        """Check the parameters and build the physics.

        A refusal is logged with status fmi2Error and the instance is marked failed:
        every later ``doStep`` returns fmi2Discard with the same reason.  (pythonfmu 0.7
        turns an exception here into fmi2Fatal, after which a host's ``freeInstance``
        crashes the process; a logged error keeps the host alive and able to free.)
        """
        call = "fmi2ExitInitializationMode"
        if self.failed is not None:
            self._after_failure(call)
            return False
        if self.phase != INITIALISATION_MODE:
            self._refuse_phase(call, {INSTANTIATED: "call fmi2EnterInitializationMode first",
                                      INITIALISED: "it was already called"}.get(self.phase, ""))
            return False
        try:
            if self._preview is not True:  # else set up already, with these values
                problems = self.check_parameters()
                if problems:
                    raise FmuInputError("; ".join(problems))
                self.setup()
        except Exception as exc:  # reported to the host as a logged error status
            self.failed = f"{type(exc).__name__}: {exc}"
            self.log(f"{self.instance_name}: initialisation refused: {self.failed}", Fmi2Status.error)
            return False
        self.initialized = True
        self.phase = INITIALISED
        return True

    def _time_problem(self, t: float, h: float) -> str | None:
        """Why ``doStep(t, h)`` cannot continue from the end of the previous step (or None)."""
        if not (h > 0.0 and math.isfinite(h)):
            return f"communicationStepSize = {h!r} s is not a positive finite number"
        if not math.isfinite(t):
            return f"currentCommunicationPoint = {t!r} s is not finite"
        t_next = self._t_next
        if t_next is None:
            return None
        tol = _TIME_RTOL * max(abs(t_next), abs(t), h, self._h_last or 0.0)
        if abs(t - t_next) <= tol:
            return None
        where = "before" if t < t_next else "after"
        return (f"currentCommunicationPoint = {t!r} s is {where} the end of the previous step "
                f"({t_next!r} s; the start time if none): expected the communication point to "
                "continue from there (going back needs fmi2SetFMUstate)")

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            return self._do_step(current_time, step_size)
        except Exception as exc:  # noqa: BLE001 - never raised into pythonfmu (fmi2Fatal)
            self._internal_error("fmi2DoStep", exc)
            return False

    def _do_step(self, current_time: float, step_size: float) -> bool:
        if self.failed is not None:
            self.log(f"{self.instance_name}: fmi2DoStep at t={current_time} s refused after an "
                     f"earlier failure: {self.failed}", Fmi2Status.error)
            return False
        if self.phase != INITIALISED:
            hint = {TERMINATED: "no step after fmi2Terminate (fmi2Reset starts again)",
                    INSTANTIATED: "call fmi2EnterInitializationMode and fmi2ExitInitializationMode "
                                  "first",
                    INITIALISATION_MODE: "call fmi2ExitInitializationMode first"}[self.phase]
            self._refuse("fmi2DoStep", f"t={current_time!r} s, h={step_size!r} s: expected "
                                       f"{_EXPECTED['fmi2DoStep']}; {hint}", mark_failed=False)
            return False
        problem = self._time_problem(current_time, step_size)
        if problem is not None:
            self._refuse("fmi2DoStep", problem, mark_failed=False)
            return False
        try:
            self.step(current_time, step_size)
        except Exception as exc:  # a failed step is reported, never raised into the host
            self.failed = f"{type(exc).__name__}: {exc}"
            detail = "" if isinstance(exc, FmuInputError) else "\n" + traceback.format_exc()
            self.log(f"{self.instance_name}: step at t={current_time} s (h={step_size} s) failed: "
                     f"{self.failed}{detail}", Fmi2Status.error)
            return False
        self._t_next = current_time + step_size
        self._h_last = step_size
        return True

    @_fmi_entry("fmi2Terminate", None)
    def terminate(self) -> None:
        call = "fmi2Terminate"
        if self.phase == TERMINATED:
            self._refuse_phase(call, "it was already called")
        elif self.phase != INITIALISED and self.failed is None:
            self._refuse_phase(call, "before initialisation has ended there is nothing to "
                                     "terminate (fmi2FreeInstance or fmi2Reset)")
        else:  # a failed instance may always be terminated (clean-up)
            self.phase = TERMINATED

    # ------------------------------------------------------------------ state
    @_fmi_entry("fmi2GetFMUstate", lambda: {_INVALID_STATE: "fmi2GetFMUstate failed"})
    def _get_fmu_state(self) -> dict[str, Any]:
        return {"tag": _STATE_TAG, "model": type(self).__name__, "v": dict(self.v),
                "failed": self.failed, "initialized": self.initialized, "phase": self.phase,
                "t_next": self._t_next, "h_last": self._h_last,
                "attributes": {name: copy.deepcopy(getattr(self, name))
                               for name in self.STATE_ATTRIBUTES}}

    def _state_problem(self, state: Any) -> str | None:
        """Why ``state`` is not a state of this FMU (or None)."""
        model = type(self).__name__
        if not isinstance(state, dict):
            return f"the state is a {type(state).__name__}, not a state saved by {model}"
        if _INVALID_STATE in state:
            return str(state[_INVALID_STATE])
        if state.get("tag") != _STATE_TAG:
            return f"the state was not saved by an FMU of this kind (expected a {model} state)"
        if state.get("model") != model:
            return f"the state was saved by a {state.get('model')!r} FMU, not by {model}"
        missing = [k for k in ("v", "failed", "initialized", "phase", "t_next", "h_last",
                               "attributes") if k not in state]
        missing += [k for k in self.STATE_ATTRIBUTES if k not in state.get("attributes", {})]
        if missing:
            return f"the state lacks {', '.join(missing)}"
        if state["phase"] not in (INSTANTIATED, INITIALISATION_MODE, INITIALISED, TERMINATED):
            return f"the state's lifecycle phase {state['phase']!r} is not one of this FMU's"
        if not isinstance(state["v"], dict) or set(state["v"]) != set(self.v):
            return f"the state's variables are not those of this {model} build"
        return None

    @_fmi_entry("fmi2SetFMUstate", None)
    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        problem = self._state_problem(state)
        if problem is not None:
            self._refuse("fmi2SetFMUstate", f"{problem}; the instance's state is unchanged")
            return
        if state["initialized"] and not self.initialized:
            # a state saved after initialisation, restored into an instance that never built its
            # physics: build it from the saved parameters first (attributes not in the state, such
            # as caches, come from setup()), then restore the saved attributes over it
            saved_v = self.v
            self.v = dict(state["v"])
            try:
                self.setup()
            except Exception as exc:  # noqa: BLE001
                self.v = saved_v
                self._refuse("fmi2SetFMUstate", f"the saved parameters cannot be set up here: "
                                                 f"{type(exc).__name__}: {exc}")
                return
        self.v = dict(state["v"])
        self.failed = state["failed"]
        self.initialized = state["initialized"]
        self.phase = state["phase"]
        self._t_next = state["t_next"]
        self._h_last = state["h_last"]
        for name, value in state["attributes"].items():
            if name in self.STATE_ATTRIBUTES:
                setattr(self, name, copy.deepcopy(value))

    # pythonfmu calls these two on the class (fmi2SerializeFMUstate, fmi2DeSerializeFMUstate):
    # they cannot log, so bytes that are not a state of this model deserialise to a marker that
    # fmi2SetFMUstate refuses with the reason.  Only bytes that start with this model's header
    # are unpickled (pickle of untrusted bytes can run code: restore only states you saved).
    @classmethod
    def _fmu_state_to_bytes(cls, state: dict[str, Any]) -> bytes:
        head = _STATE_MAGIC + cls.__name__.encode() + b"\x00"
        try:
            return head + pickle.dumps(state, protocol=4)
        except Exception as exc:  # noqa: BLE001 - never raised into pythonfmu
            return head + pickle.dumps({_INVALID_STATE: f"the state could not be serialised: "
                                                        f"{type(exc).__name__}: {exc}"}, protocol=4)

    @classmethod
    def _fmu_state_from_bytes(cls, state: bytes) -> dict[str, Any]:
        head = _STATE_MAGIC + cls.__name__.encode() + b"\x00"
        data = bytes(state)
        if not data.startswith(head):
            other = b""
            if data.startswith(_STATE_MAGIC):
                other = data[len(_STATE_MAGIC):].split(b"\x00", 1)[0]
            what = (f"saved by a {other.decode(errors='replace')!r} FMU" if other
                    else f"not a serialised state of {cls.__name__} ({len(data)} bytes without "
                         "its header)")
            return {_INVALID_STATE: f"the deserialised bytes were {what}"}
        try:
            return pickle.loads(data[len(head):])
        except Exception as exc:  # noqa: BLE001 - never raised into pythonfmu
            return {_INVALID_STATE: f"the deserialised bytes are a damaged {cls.__name__} state: "
                                    f"{type(exc).__name__}: {exc}"}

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
                # as initial unknowns the outputs are computed from the parameters and inputs
                # set so far: declared only where the table says which (an empty list that is
                # not true would be worse than none)
                init = {"index": str(index[var.name])}
                if var.init_depends is not None:
                    init["dependencies"] = " ".join(str(index[d]) for d in var.init_depends)
                    if var.init_depends:
                        init["dependenciesKind"] = " ".join("dependent" for _ in var.init_depends)
                SubElement(init_node, "Unknown", init)
            structure.append(init_node)
        return root
