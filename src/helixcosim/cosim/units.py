"""Long file: the three kinds of unit and the pool that reuses them, one concern (loading a component).

Co-simulation units: an FMU loaded with fmpy's low-level API, or the same slave class run
in-process (no FMI layer), or a user's Python class, each keeping the unit contract the master steps
(:class:`helixcosim.cosim.contract.Unit`).

Variables are always found by name from the model description (or the slave's own table),
never by hard-coded value references.
"""
from __future__ import annotations

import importlib.util
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any, Sequence

from helixcosim.cosim.build import FMUS
from helixcosim.cosim.contract import Unit, VarInfo, missing_members
from helixcosim.units import slave_class

__all__ = ["CosimError", "UnitBase", "FmuUnit", "InProcessUnit", "UnitPool", "load_slave_class",
           "PYTHON_PREFIX", "load_python_unit", "OUTCOME_OUTPUTS", "outcome_outputs", "newest_message",
           "forget_path"]


class CosimError(RuntimeError):
    """A failed call on a unit; the message names the unit, the call, the time and the reason."""

    def __init__(self, unit: str, call: str, time: float | None, reason: str):
        self.unit, self.call, self.time, self.reason = unit, call, time, reason
        at = "" if time is None else f" at t = {time:.9g} s"
        super().__init__(f"{unit}: {call} failed{at}: {reason}")


class UnitBase:
    """Helpers shared by :class:`FmuUnit` and :class:`InProcessUnit` (both keep the contract
    :class:`helixcosim.cosim.contract.Unit` with them); a user's unit need not use it."""

    name: str
    variables: dict[str, VarInfo]
    model: str

    def outputs(self) -> list[str]:
        """The names of the unit's outputs, in declaration order."""
        return [v.name for v in self.variables.values() if v.causality == "output"]

    def info(self, name: str) -> VarInfo:
        """The variable ``name``; a KeyError naming the unit and its model if it has none."""
        try:
            return self.variables[name]
        except KeyError:
            raise KeyError(f"{self.name} ({self.model}) has no variable {name!r}") from None

    def last_errors(self) -> str:
        """The newest logged errors (else the newest messages), joined: a failed call's reason."""
        msgs = [m for s, m in self.messages if s >= 2] or [m for _, m in self.messages[-3:]]
        return " | ".join(msgs[-3:]) if msgs else "no reason logged"

    def newest_message(self) -> str | None:
        """The unit's newest logged warning (or worse), else its newest message, else None."""
        return newest_message(self)


#: the outputs of a unit that says when its run ended or left its model (units/OUTCOMES.md)
OUTCOME_OUTPUTS = ("valid", "terminated", "outcome", "outcome_time")


def outcome_outputs(unit) -> bool:
    """Whether ``unit`` declares the outcome outputs of units/OUTCOMES.md (all four, as outputs).

    A unit declaring only some of them is refused with a ValueError naming the missing ones:
    half a contract would let a run that left its model pass as valid."""
    have = [n for n in OUTCOME_OUTPUTS
            if n in unit.variables and unit.variables[n].causality == "output"]
    if not have:
        return False
    if len(have) < len(OUTCOME_OUTPUTS):
        missing = [n for n in OUTCOME_OUTPUTS if n not in have]
        raise ValueError(f"{unit.name} ({unit.model}) declares the outcome outputs {', '.join(have)} "
                         f"but not {', '.join(missing)} (units/OUTCOMES.md: all four or none)")
    return True


def newest_message(unit) -> str | None:
    """The newest logged warning (status >= 1) of any unit (``unit.messages``, a list of
    (status, text)), else its newest message, else None; an in-process unit's queue is drained first."""
    drain = getattr(unit, "_drain", None)
    if drain is not None:
        drain()
    msgs = list(getattr(unit, "messages", None) or ())
    prefix = f"{getattr(unit, 'name', '')}: "

    def bare(m: str) -> str:  # the record names the unit already: no "plant: plant: ..."
        return m[len(prefix):] if prefix != ": " and m.startswith(prefix) else m

    for s, m in reversed(msgs):
        if s >= 1:
            return bare(m)
    return bare(msgs[-1][1]) if msgs else None


# --------------------------------------------------------------------------- FMU
def forget_path(folder: str) -> None:
    """Drop ``folder`` from ``sys.path`` and the import system's cache of it.

    pythonfmu's fmi2Instantiate inserts the FMU's ``resources`` folder at the front of
    ``sys.path`` and never removes it: without this, every unit freed would leave an entry
    (to a deleted folder) that every later import scans first."""
    norm = os.path.normpath(folder)
    sys.path[:] = [p for p in sys.path if not (isinstance(p, str) and os.path.normpath(p) == norm)]
    for key in [k for k in sys.path_importer_cache if isinstance(k, str) and os.path.normpath(k) == norm]:
        sys.path_importer_cache.pop(key, None)


class FmuUnit(UnitBase):
    """An FMI 2.0 co-simulation FMU instance driven through fmpy's FMU2Slave.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file; extracted once to a private temporary folder (removed by :meth:`free`).
    name : str
        Instance name (used in every message).
    """

    def __init__(self, path: str | Path, name: str):
        from fmpy import extract, read_model_description

        self.name = name
        self.path = Path(path)
        if not self.path.is_file():
            raise CosimError(name, "load", None, f"FMU file {str(self.path)!r} does not exist")
        self.md = read_model_description(str(self.path))
        self.model = self.md.modelName
        if self.md.coSimulation is None:
            raise CosimError(name, "load", None, f"{self.path.name} has no co-simulation interface")
        self.variables = {v.name: VarInfo(v.name, v.valueReference, v.type, v.causality,
                                          v.variability, v.description or "", v.start)
                          for v in self.md.modelVariables}
        # pythonfmu's C++ wrapper takes the instance name and the resources path as narrow
        # strings and crashes the process in fmi2Instantiate on non-ASCII ones: refused here
        if not name.isascii():
            raise CosimError(name, "load", None, f"instance name {name!r} is not ASCII (pythonfmu's "
                             "fmi2Instantiate crashes on it); use letters, digits and _")
        tmp_root = tempfile.gettempdir()
        if not tmp_root.isascii():
            raise CosimError(name, "load", None, f"the temporary folder {tmp_root!r} the FMU would be "
                             "extracted into is not an ASCII path (pythonfmu's fmi2Instantiate crashes "
                             "on it): set TMPDIR to an ASCII folder")
        self._tmp = tempfile.mkdtemp(prefix=f"helixcosim_{name}_")
        self.messages: list[tuple[int, str]] = []
        self._fatal = False
        self._freed = False
        self._callbacks = self._make_callbacks()
        from fmpy.fmi2 import FMU2Slave
        try:
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=extract(str(self.path), self._tmp),
                                 modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except BaseException:  # a refused FMU (no binary for this platform, a failed
            shutil.rmtree(self._tmp, ignore_errors=True)  # instantiation) leaves no folder
            self._freed = True
            raise

    def _make_callbacks(self):
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

        def log(_env, _inst, status, _cat, msg):
            self.messages.append((int(status), msg.decode("utf-8", "replace")))

        cb = fmi2CallbackFunctions()
        self._log_fn = fmi2CallbackLoggerTYPE(log)  # keep every ctypes object alive
        self._alloc = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._free = fmi2CallbackFreeMemoryTYPE(free)
        cb.logger, cb.allocateMemory, cb.freeMemory = self._log_fn, self._alloc, self._free
        return cb

    def _call(self, call: str, time: float | None, fn, *args):
        from fmpy.fmi1 import FMICallException
        try:
            return fn(*args)
        except FMICallException as exc:
            if getattr(exc, "status", None) == 4:
                self._fatal = True
            raise CosimError(self.name, call, time, self.last_errors()) from None

    def initialize(self, start_values: dict[str, Any], t0: float, stop: float | None = None) -> None:
        self._call("fmi2SetupExperiment", t0, self.fmu.setupExperiment, None, t0, stop)
        self._call("fmi2EnterInitializationMode", t0, self.fmu.enterInitializationMode)
        for name, value in start_values.items():
            self.set([name], [value], t0)
        n_before = len(self.messages)
        self._call("fmi2ExitInitializationMode", t0, self.fmu.exitInitializationMode)
        errors = [m for s, m in self.messages[n_before:] if s >= 3]
        if errors:  # pythonfmu refuses parameters by logging an error (see the glue)
            raise CosimError(self.name, "fmi2ExitInitializationMode", t0, " | ".join(errors))

    def set(self, names: Sequence[str], values: Sequence[Any], time: float | None = None) -> None:
        groups: dict[str, tuple[list[int], list[Any]]] = {}
        for n, v in zip(names, values):
            info = self.info(n)
            g = groups.setdefault(info.type, ([], []))
            g[0].append(info.vr)
            g[1].append(v)
        for typ, (vrs, vals) in groups.items():
            fn = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                  "Boolean": self.fmu.setBoolean, "String": self.fmu.setString}[typ]
            conv = {"Real": float, "Integer": int, "Boolean": bool, "String": str}[typ]
            self._call(f"fmi2Set{typ}", time, fn, vrs, [conv(v) for v in vals])

    def _raw(self, fname: str):
        """The bare ctypes function (fmpy's per-call wrapper costs more than the call itself
        for small FMUs); None when this fmpy does not expose it."""
        return getattr(self.fmu, "_functions", {}).get(fname)

    def _raw_status(self, fname: str, status: int, time: float | None) -> None:
        if status > 1:  # fmi2Discard, fmi2Error, fmi2Fatal
            if status == 4:
                self._fatal = True
            raise CosimError(self.name, fname, time, self.last_errors())

    def real_reader(self, names: Sequence[str]):
        """A bulk reader of the Real variables ``names``: ``(read, buf)``, where ``read(time=None)``
        fills the ctypes array ``buf`` with one fmi2GetReal (value references and buffer made once,
        nothing allocated per call); None when one of them is not Real or this fmpy does not
        expose the bare call."""
        fn = self._raw("fmi2GetReal")
        if fn is None or any(self.info(x).type != "Real" for x in names):
            return None
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference
        n = len(names)
        vrs = (fmi2ValueReference * n)(*[self.info(x).vr for x in names])
        buf = (fmi2Real * n)()
        comp, status = self.fmu.component, self._raw_status

        def read(time=None) -> None:
            status("fmi2GetReal", fn(comp, vrs, n, buf), time)
        return read, buf

    def real_writer(self, names: Sequence[str], buf):
        """A bulk writer of the Real variables ``names``: ``write(time=None)`` sets them from the
        ctypes array ``buf`` with one fmi2SetReal (``buf`` may be a reader's: a link then moves
        values from unit to unit without a Python list); None as :meth:`real_reader`."""
        fn = self._raw("fmi2SetReal")
        if fn is None or any(self.info(x).type != "Real" for x in names):
            return None
        from fmpy.fmi2 import fmi2ValueReference
        n = len(names)
        vrs = (fmi2ValueReference * n)(*[self.info(x).vr for x in names])
        comp, status = self.fmu.component, self._raw_status

        def write(time=None) -> None:
            status("fmi2SetReal", fn(comp, vrs, n, buf), time)
        return write

    def setter(self, names: Sequence[str]):
        """A fast setter for a fixed list of variables: ``f(values, time=None)``."""
        from fmpy.fmi2 import fmi2Real
        buf = (fmi2Real * len(names))()
        write = self.real_writer(names, buf)
        if write is None:
            return lambda values, time=None: self.set(names, values, time)

        def set_(values, time=None):
            buf[:] = values  # ctypes converts each value to a double, as float() would
            write(time)
        return set_

    def getter(self, names: Sequence[str]):
        """A fast getter for a fixed list of variables: ``f(time=None) -> list``."""
        bulk = self.real_reader(names)
        if bulk is not None:
            read, buf = bulk

            def get_real(time=None):
                read(time)
                return buf[:]
            return get_real
        by_type: dict[str, list[int]] = {}
        order = []
        for n in names:
            info = self.info(n)
            by_type.setdefault(info.type, []).append(info.vr)
            order.append((info.type, len(by_type[info.type]) - 1))
        if "String" not in by_type and all(self._raw(f"fmi2Get{t}") is not None for t in by_type):
            return self._raw_getter(names, by_type, order)
        fns = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
               "Boolean": self.fmu.getBoolean, "String": self.fmu.getString}

        def get(time=None):
            vals = {t: self._call(f"fmi2Get{t}", time, fns[t], v) for t, v in by_type.items()}
            return [vals[t][i] for t, i in order]
        return get

    def _raw_getter(self, names, by_type: dict[str, list[int]], order: list[tuple[str, int]]):
        """A getter of Real, Integer and Boolean variables through the bare ctypes calls (one per
        type; a Boolean comes back as a bool, an Integer as an int)."""
        from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference
        ctype = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}
        conv = {"Real": float, "Integer": int, "Boolean": bool}
        comp, status = self.fmu.component, self._raw_status
        calls, bufs = [], {}
        for t, vrs in by_type.items():
            m = len(vrs)
            bufs[t] = (ctype[t] * m)()
            calls.append((f"fmi2Get{t}", self._raw(f"fmi2Get{t}"), (fmi2ValueReference * m)(*vrs), m, bufs[t]))
        picks = [(bufs[t], i, conv[t]) for t, i in order]  # per name: its buffer, index, conversion

        def get(time=None):
            for fname, fn, vrs, m, buf in calls:
                status(fname, fn(comp, vrs, m, buf), time)
            return [cv(buf[i]) for buf, i, cv in picks]
        return get

    def get(self, names: Sequence[str], time: float | None = None) -> list[Any]:
        return self.getter(names)(time)

    def do_step(self, t: float, h: float) -> None:
        fn = self._raw("fmi2DoStep")
        if fn is None:
            self._call("fmi2DoStep", t, self.fmu.doStep, t, h)
        else:
            self._raw_status("fmi2DoStep", fn(self.fmu.component, t, h, 1), t)

    def reset(self) -> None:
        """fmi2Reset: back to the instantiated state, ready for :meth:`initialize` again."""
        self.messages.clear()
        self._call("fmi2Reset", None, self.fmu.reset)

    def get_state(self):
        return self._call("fmi2GetFMUstate", None, self.fmu.getFMUstate)

    def set_state(self, state) -> None:
        self._call("fmi2SetFMUstate", None, self.fmu.setFMUstate, state)

    def free(self) -> None:
        """Terminate and free the instance (not after fmi2Fatal: no call is allowed then) and
        remove the extracted files.  Safe to call twice."""
        if self._freed:
            return
        self._freed = True
        try:
            if not self._fatal:
                try:
                    self.fmu.terminate()
                except Exception:  # noqa: BLE001 - terminate after an error may be refused
                    pass
                # The bare fmi2FreeInstance: fmpy's FMU2Slave.freeInstance() also unloads the
                # library, and the freeLibrary below would then dlclose a handle that is
                # already closed (the loader reads its freed link map: "shared object not open"
                # with a garbled name, undefined behaviour).  The library is unloaded once, below.
                self.fmu.fmi2FreeInstance(self.fmu.component)
        finally:
            try:
                self.fmu.freeLibrary()
            except Exception:  # noqa: BLE001
                pass
            forget_path(os.path.join(self._tmp, "resources"))
            shutil.rmtree(self._tmp, ignore_errors=True)


# ------------------------------------------------------------------- python units
PYTHON_PREFIX = "python:"


def load_python_unit(spec: str, name: str) -> Unit:
    """A unit implemented in Python, named ``python:package.module:Class`` in a scenario.

    The class is called with the instance name and must keep the unit contract
    :class:`helixcosim.cosim.contract.Unit` (``name``, ``model``, ``variables``, ``messages``,
    ``outputs``, ``initialize``, ``setter``, ``getter``, ``set``, ``get``, ``do_step``, ``reset``,
    ``free``); controllers in the loop are units of this kind.  An instance that lacks members is
    refused with a ValueError naming them.  A unit that can leave its model's assumptions declares
    the outputs of :data:`OUTCOME_OUTPUTS` (units/OUTCOMES.md) and logs the reason of an event in
    ``messages`` ((status, text), a warning has status 1).
    """
    target = spec[len(PYTHON_PREFIX):] if spec.startswith(PYTHON_PREFIX) else spec
    mod_name, _, attr = target.partition(":")
    if not mod_name or not attr:
        raise ValueError(f"python unit {spec!r} must be 'python:package.module:Class'")
    try:
        cls = getattr(importlib.import_module(mod_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"python unit {spec!r} cannot be loaded: {exc}") from None
    unit = cls(name)
    missing = missing_members(unit)
    if missing:
        raise ValueError(f"python unit {spec!r} lacks {', '.join(missing)} of the unit contract "
                         "(helixcosim.cosim.contract.Unit)")
    return unit


# ------------------------------------------------------------------- in-process


def load_slave_class(model: str) -> type:
    """The pythonfmu slave class of a built-in FMU (a native FMU's: the pythonfmu model whose
    table and physics it shares), imported from its script once per process."""
    if model not in FMUS:
        raise KeyError(f"{model!r} is not a built-in FMU ({', '.join(FMUS)})")
    return slave_class(FMUS[model].table_model or model)


class InProcessUnit(UnitBase):
    """The same slave class as the FMU, called directly in this process (no FMI layer)."""

    def __init__(self, model: str, name: str):
        self.name, self.model = name, model
        self.slave = load_slave_class(model)(instance_name=name, resources=None)
        self.variables = {}
        for vr, var in self.slave.vars.items():
            spec = {v.name: v for v in self.slave.VARIABLES}[var.name]
            self.variables[var.name] = VarInfo(var.name, vr, spec.type, spec.causality,
                                               spec.fmi_variability, var.description or "",
                                               spec.start)
        self.messages: list[tuple[int, str]] = []

    def _drain(self) -> None:
        for msg in self.slave.log_queue:
            self.messages.append((int(msg.status), msg.msg))
        self.slave.log_queue.clear()

    def initialize(self, start_values: dict[str, Any], t0: float, stop: float | None = None) -> None:
        self.slave.setup_experiment(t0, stop, None)
        self.slave.enter_initialization_mode()
        self.set(list(start_values), list(start_values.values()))
        ok = self.slave.exit_initialization_mode()
        self._drain()
        if ok is False or self.slave.failed:
            raise CosimError(self.name, "exit_initialization_mode", t0, self.last_errors())

    def set(self, names, values, time=None) -> None:
        for n, v in zip(names, values):
            info = self.info(n)
            self.slave.vars[info.vr].setter(v)

    def setter(self, names):
        setters = [self.slave.vars[self.info(n).vr].setter for n in names]

        def f(values, time=None):
            for s, v in zip(setters, values):
                s(v)
        return f

    def getter(self, names):
        getters = [self.slave.vars[self.info(n).vr].getter for n in names]
        return lambda time=None: [g() for g in getters]

    def get(self, names, time=None):
        return self.getter(names)(time)

    def do_step(self, t: float, h: float) -> None:
        ok = self.slave.do_step(t, h)
        if not ok:
            self._drain()
            raise CosimError(self.name, "do_step", t, self.last_errors())

    def reset(self) -> None:
        self.messages.clear()
        self.slave = load_slave_class(self.model)(instance_name=self.name, resources=None)

    def get_state(self):
        return self.slave._get_fmu_state()

    def set_state(self, state) -> None:
        self.slave._set_fmu_state(state)

    def free(self) -> None:
        self.slave.terminate()


class UnitPool:
    """Units kept alive across runs in one process (a study's worker): each FMU is extracted
    and instantiated once, and reset between runs instead of freed.  A unit whose run ended
    in error is freed and replaced the next time.

    Parameters
    ----------
    fmu_file : callable(model_or_path) -> Path
        Resolves a component's ``fmu`` entry to a file (:func:`helixcosim.cosim.fmufiles.fmu_file`).
    inprocess : bool
        Pool in-process slave instances instead of FMUs.
    """

    def __init__(self, fmu_file, inprocess: bool = False):
        self._fmu_file, self.inprocess = fmu_file, inprocess
        self._units: dict[tuple[str, str], Unit] = {}
        self._fresh: set[tuple[str, str]] = set()

    def get(self, name: str, fmu: str) -> Unit:
        key = (name, fmu)
        unit = self._units.get(key)
        if unit is None:
            if fmu.startswith(PYTHON_PREFIX):
                unit = load_python_unit(fmu, name)
            elif self.inprocess:
                unit = InProcessUnit(fmu, name)
            else:
                unit = FmuUnit(self._fmu_file(fmu), name)
            self._units[key] = unit
        elif key not in self._fresh:
            unit.reset()
        self._fresh.discard(key)
        return unit

    def release(self, unit: Unit, healthy: bool) -> None:
        """Return a unit after a run; an unhealthy one is freed and forgotten."""
        key = next((k for k, u in self._units.items() if u is unit), None)
        if key is None:
            unit.free()
            return
        if not healthy:
            del self._units[key]
            unit.free()

    def close(self) -> None:
        for u in self._units.values():
            try:
                u.free()
            except Exception:  # noqa: BLE001
                pass
        self._units.clear()
