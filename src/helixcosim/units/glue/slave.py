"""The slave: TableSlave, a pythonfmu slave run from a variable table, and its state machine.

It registers the table's variables with pythonfmu, checks the parameters when initialisation
ends, refuses calls out of the FMI 2.0 call order (the lifecycle state machine, phases in
:mod:`.lifecycle`), turns exceptions into logged FMI statuses, and saves/restores the whole
instance state (:mod:`.fmustate`); its model description is completed by
:mod:`.model_description`.
"""
from __future__ import annotations

import copy
import math
import traceback
from typing import Any, Callable, ClassVar, Sequence
from xml.etree.ElementTree import Element

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from .fmustate import INVALID_STATE, STATE_TAG, state_from_bytes, state_problem, state_to_bytes
from .lifecycle import EXPECTED, INITIALISATION_MODE, INITIALISED, INSTANTIATED, TERMINATED, TIME_RTOL
from .model_description import complete_model_description
from .pythonfmu_fixes import OnceSlaveMeta, guard_library_exit, register_at
from .reporting import article, fmi_entry, safe_text
from .variables import BAD_VALUE, PY_TYPES, FmuInputError, Var, table_problems, value_picker

__all__ = ["TableSlave", "STARTS_FILE"]

_FMI_CLASSES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}


#: the file in an FMU's resources with packaged parameter start values (name -> value)
STARTS_FILE = "helixcosim_starts.json"


class TableSlave(Fmi2Slave, metaclass=OnceSlaveMeta):
    """A pythonfmu slave whose interface is a table of :class:`Var`.

    Subclasses set ``VARIABLES`` and implement :meth:`setup` (called when
    initialisation ends, after the parameter checks) and :meth:`step`
    (``(t, h) -> None``; raise :class:`FmuInputError` for bad input).
    Variable values live in ``self.v`` (a dict name -> value).  Each variable is registered at
    the value reference of its :class:`Var` (``vr``), in the order of the value references
    (the model description's order); a table with a problem (:func:`~.variables.table_problems`)
    is refused when the class is created.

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

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        problems = table_problems(cls.VARIABLES)
        if problems:
            raise ValueError(f"{cls.__name__}.VARIABLES: " + "; ".join(problems))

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
        for var in sorted(self.VARIABLES, key=lambda var: var.vr):
            self.v[var.name] = PY_TYPES[var.type](var.start)
            cls = _FMI_CLASSES[var.type]
            kw = dict(
                causality=getattr(Fmi2Causality, var.causality),
                variability=getattr(Fmi2Variability, var.fmi_variability),
                description=var.full_description,
                getter=(lambda n=var.name: self.v[n]),
            )
            if var.causality in ("parameter", "input"):
                kw["setter"] = self._make_setter(var)
            register_at(self, cls(var.name, **kw), var.vr)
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
                self.v[name] = PY_TYPES[var.type](value)
        except Exception as exc:  # noqa: BLE001 - refused, never raised
            self._refuse("fmi2Instantiate", f"cannot apply the packaged start values {path}: "
                         f"{type(exc).__name__}: {exc}")

    # --------------------------------------------------------------- reporting
    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None,
            debug: Any = None) -> None:
        super().log(safe_text(msg), status, category, debug)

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
        self._refuse(call, f"expected {EXPECTED[call]}" + (f"; {hint}" if hint else ""))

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
                      f"(its value references are {min(self._spec)}..{max(self._spec)})")
        else:
            reason = (f"value reference {vr} is {var.name}, {article(var.type)} {var.type} "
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
        spec, v, conv = self._spec, self.v, PY_TYPES[typ]
        out = []
        for vr in vrs:
            var = spec.get(vr)
            if var is None or var.type != typ:
                self._bad_reference(call, vr, typ)
                out.append(BAD_VALUE[typ])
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
                self._assign(call, var, value)  # its first branch: a healthy instance's inputs

    def _assign(self, call: str, var: Var, value: Any) -> None:
        """Set one variable, or refuse (logged) when its causality or the phase forbids it."""
        if var.causality == "input" and self.phase == INITIALISED and self.failed is None:
            self.v[var.name] = PY_TYPES[var.type](value)  # the usual case (every step's inputs)
        elif var.causality not in ("parameter", "input"):
            self._refuse(call, f"{var.name} is {article(var.causality)} {var.causality} and cannot "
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
            self.v[var.name] = PY_TYPES[var.type](value)
            if self.phase == INITIALISATION_MODE:
                self._preview = None

    # Faster than pythonfmu's per-variable getters (the host calls these with lists of value
    # references at every communication step); never raise (see _fmi_entry).
    @fmi_entry("fmi2GetReal", lambda vrs: [math.nan] * len(vrs))
    def get_real(self, vrs):
        if self._preview is None and self.phase == INITIALISATION_MODE:
            self._preview_outputs()
        v, names, reals = self.v, self._names, self._real_vrs
        for vr in vrs:
            if vr not in reals:
                return self._get("fmi2GetReal", "Real", vrs)
        return [float(v[names[vr]]) for vr in vrs]

    @fmi_entry("fmi2GetInteger", lambda vrs: [0] * len(vrs))
    def get_integer(self, vrs):
        return self._get("fmi2GetInteger", "Integer", vrs)

    @fmi_entry("fmi2GetBoolean", lambda vrs: [False] * len(vrs))
    def get_boolean(self, vrs):
        return self._get("fmi2GetBoolean", "Boolean", vrs)

    @fmi_entry("fmi2GetString", lambda vrs: [""] * len(vrs))
    def get_string(self, vrs):
        return self._get("fmi2GetString", "String", vrs)

    @fmi_entry("fmi2SetReal", None)
    def set_real(self, vrs, values):
        self._set("fmi2SetReal", "Real", vrs, values)

    @fmi_entry("fmi2SetInteger", None)
    def set_integer(self, vrs, values):
        self._set("fmi2SetInteger", "Integer", vrs, values)

    @fmi_entry("fmi2SetBoolean", None)
    def set_boolean(self, vrs, values):
        self._set("fmi2SetBoolean", "Boolean", vrs, values)

    @fmi_entry("fmi2SetString", None)
    def set_string(self, vrs, values):
        self._set("fmi2SetString", "String", vrs, values)

    def _make_setter(self, var: Var) -> Callable[[Any], None]:
        call = f"fmi2Set{var.type}"

        def setter(value: Any) -> None:  # also what InProcessUnit calls
            self._assign(call, var, value)

        return setter

    def values(self, names: Sequence[str]) -> list[Any]:  # the values of ``names``, in order
        return list(value_picker(tuple(names))(self.v))

    # ---------------------------------------------------------------- checks
    def check_finite(self, names: Sequence[str]) -> None:
        """Raise :class:`FmuInputError` naming the first non-finite variable."""
        values = value_picker(tuple(names))(self.v)
        if math.isfinite(sum(values)):  # the usual case in one pass (a NaN or inf propagates;
            return                      # an overflowing sum of finite values falls through)
        for n, x in zip(names, values):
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

    @fmi_entry("fmi2SetupExperiment", None)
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

    @fmi_entry("fmi2EnterInitializationMode", None)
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

    @fmi_entry("fmi2ExitInitializationMode", False)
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
        tol = TIME_RTOL * max(abs(t_next), abs(t), h, self._h_last or 0.0)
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
                                       f"{EXPECTED['fmi2DoStep']}; {hint}", mark_failed=False)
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

    @fmi_entry("fmi2Terminate", None)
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
    @fmi_entry("fmi2GetFMUstate", lambda: {INVALID_STATE: "fmi2GetFMUstate failed"})
    def _get_fmu_state(self) -> dict[str, Any]:
        return {"tag": STATE_TAG, "model": type(self).__name__, "v": dict(self.v),
                "failed": self.failed, "initialized": self.initialized, "phase": self.phase,
                "t_next": self._t_next, "h_last": self._h_last,
                "attributes": {name: copy.deepcopy(getattr(self, name))
                               for name in self.STATE_ATTRIBUTES}}

    def _state_problem(self, state: Any) -> str | None:
        """Why ``state`` is not a state of this FMU (or None)."""
        return state_problem(state, type(self).__name__, self.v, self.STATE_ATTRIBUTES)

    @fmi_entry("fmi2SetFMUstate", None)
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
    # fmi2SetFMUstate refuses with the reason (see :mod:`.fmustate`).
    @classmethod
    def _fmu_state_to_bytes(cls, state: dict[str, Any]) -> bytes:
        return state_to_bytes(cls.__name__, state)

    @classmethod
    def _fmu_state_from_bytes(cls, state: bytes) -> dict[str, Any]:
        return state_from_bytes(cls.__name__, state)

    # -------------------------------------------------------------------- XML
    def to_xml(self, model_options: dict[str, str] = {}) -> Element:  # noqa: B006 (pythonfmu API)
        return complete_model_description(super().to_xml(model_options), self.VARIABLES)
