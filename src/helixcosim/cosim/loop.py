"""The parts of the master's run loop: links, events, recording and the stepping itself.

:func:`helixcosim.cosim.master.run_scenario` loads and initialises the units and then composes these:

* :class:`LinkTable` -- the value and tangent connections into each unit, grouped by source into
  :class:`Link` objects resolved once (by name, never by hard-coded value references); between two
  FMUs a link moves its values in one ctypes array (one fmi2GetReal, one fmi2SetReal per step);
* :class:`OutputGuard` -- where each unit's outputs come from (initialisation or the step index its
  last step ended at) and the refusal of a non-finite value where the run reads it;
* :class:`EventSchedule` -- the scenario's events (set or ramp an input from a step on);
* :class:`Recorder` -- the recorded columns, every ``outputs.decimate`` steps, into one
  preallocated array;
* :class:`SteppingLoop` -- the macro steps ``t_k = start + k h``: Gauss-Seidel in ``order`` or
  Jacobi, each unit every ``every`` steps, its outcome outputs read after its step, then the row,
  the progress, a pending signal and the wall-clock timeout.

Every call on a unit is announced first in ``where`` (the monitor's mutable [unit index, call code of
:data:`CALLS`, step index]), so a failure, a timeout or a parent process can name it.
"""
from __future__ import annotations

import math
import re
import signal
import time as _time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from helixcosim.cosim import interrupts
from helixcosim.cosim.clock import RunClock
from helixcosim.cosim.units import CosimError

__all__ = ["CALLS", "call_name", "C_LOAD", "C_INIT", "C_SET", "C_GET", "C_STEP", "C_EVENT", "C_RECORD",
           "C_FREE", "OutputGuard", "Link", "LinkTable", "EventState", "EventSchedule", "Recorder",
           "SteppingLoop", "recorded_by_default", "TANGENT", "PREALLOCATED_BYTES"]

#: the calls the master makes on a unit, by code (see ``monitor`` of
#: :func:`helixcosim.cosim.master.run_scenario`)
CALLS = ("load", "initialize", "set", "get", "do_step", "event", "record", "free")
_FMI_CALLS = {"load": "fmi2Instantiate", "initialize": "initialisation", "set": "fmi2SetReal",
              "get": "fmi2GetReal", "do_step": "fmi2DoStep", "event": "fmi2SetReal (event)",
              "record": "fmi2GetReal (recording)", "free": "fmi2FreeInstance"}
C_LOAD, C_INIT, C_SET, C_GET, C_STEP, C_EVENT, C_RECORD, C_FREE = range(len(CALLS))

#: the most a recorder allocates before its first row [bytes] (a run of millions of rows grows to them)
PREALLOCATED_BYTES = 64 * 2**20
#: an output of a tangent direction, ``tan<k>_<variable>`` (units/TANGENTS.md)
TANGENT = re.compile(r"tan\d+_")


def call_name(code: int, fmu: bool) -> str:
    """The name of call ``code`` (:data:`CALLS`) as the error messages give it."""
    name = CALLS[code] if 0 <= code < len(CALLS) else f"call {code}"
    return _FMI_CALLS.get(name, name) if fmu else name


def recorded_by_default(outputs: list[str]) -> list[str]:
    """The outputs a run records when the scenario names none: every output but the tangent
    directions (units/TANGENTS.md), which a study records by naming them in outputs.variables."""
    return [v for v in outputs if not TANGENT.match(v)]


def _nonfinite(names: Sequence[str], values) -> tuple[str, Any] | None:
    """The first (name, value) of ``values`` that is not a finite number, or None."""
    try:
        if math.isfinite(sum(values)):  # the usual case, in one pass (an overflow falls through)
            return None
    except TypeError:  # a string among them
        pass
    for n, v in zip(names, values):
        if isinstance(v, (float, np.floating)) and not math.isfinite(v):
            return n, v
    return None


class OutputGuard:
    """Where each unit's outputs come from, and the refusal of a non-finite one.

    ``stepped_to[name]`` is None (the outputs of initialisation) or the step index the unit's last
    step ended at; :meth:`checked` blames a non-finite value on the call that produced it."""

    def __init__(self, unames: Sequence[str], every: Mapping[str, int], is_fmu: Sequence[bool],
                 start: float, h: float):
        self.uindex = {n: i for i, n in enumerate(unames)}
        self.every, self.is_fmu, self.start, self.h = every, is_fmu, start, h
        self.stepped_to: dict[str, int | None] = {n: None for n in unames}

    def checked(self, n: str, names: Sequence[str], vals: list) -> list:
        """``vals`` read from unit ``n``, or the CosimError of the call that produced a non-finite one."""
        bad = _nonfinite(names, vals)
        if bad is None:
            return vals
        kt, start, h = self.stepped_to[n], self.start, self.h
        code, t_call = (C_INIT, start) if kt is None else (C_STEP, start + (kt - self.every[n]) * h)
        after = (f"initialisation at t = {start:.9g} s" if kt is None
                 else f"step to t = {start + kt * h:.9g} s")
        raise CosimError(n, call_name(code, self.is_fmu[self.uindex[n]]), t_call,
                         f"output {bad[0]} = {bad[1]!r} is not finite after the {after}")


def _bulk(unit: Any, names: Sequence[str]):
    """``unit.real_reader(names)`` (an FMU's bulk read into a ctypes buffer), or None when the unit
    has none or cannot (a variable that is not Real)."""
    reader = getattr(unit, "real_reader", None)
    return None if reader is None else reader(names)


class Link:
    """The connections from one source unit into one destination unit, moved as one group.

    :meth:`pull` reads the source's variables (checked by the guard) and :meth:`push` sets them
    on the destination; with Jacobi every link is pulled first, then each pushed as its unit steps.
    Between two FMUs whose variables are all Real the values stay in one ctypes array made here:
    one fmi2GetReal into it, one fmi2SetReal from it, no Python list per step.  Otherwise through
    the units' getter and setter (a list)."""

    def __init__(self, src: int, src_name: str, src_unit: Any, svars: list[str], dst_unit: Any,
                 dvars: list[str], guard: OutputGuard):
        self.src, self.src_name, self.svars, self.guard = src, src_name, svars, guard
        bulk = _bulk(src_unit, svars)
        writer = getattr(dst_unit, "real_writer", None)
        write = None if bulk is None or writer is None else writer(dvars, bulk[1])
        if write is not None:
            self._read, self.values = bulk
            self._write = write
            self._get = self._set = None
        else:
            self._get, self._set = src_unit.getter(svars), dst_unit.setter(dvars)
            self.values: Any = [0.0] * len(svars)

    @property
    def bulk(self) -> bool:
        """The values move in a ctypes array, FMU to FMU."""
        return self._get is None

    def pull(self, t: float) -> None:
        """Read the source's variables at ``t`` [s] (a non-finite one raises the guard's CosimError)."""
        if self._get is None:
            self._read(t)
            # checked on a copy: summing a list is 3x faster than iterating the ctypes array
            self.guard.checked(self.src_name, self.svars, self.values[:])
        else:
            self.values = self.guard.checked(self.src_name, self.svars, self._get(t))

    def zero(self) -> None:
        """Zeros in place of the values pulled (Jacobi's first step with ``initial_inputs = "zero"``)."""
        if self._get is None:
            self.values[:] = [0.0] * len(self.svars)  # once per run
        else:
            self.values = [0.0] * len(self.svars)

    def push(self, t: float) -> None:
        """Set the destination's variables to the values pulled last."""
        if self._set is None:
            self._write(t)
        else:
            self._set(self.values, t)


class LinkTable:
    """The connections into each unit, grouped by source unit and resolved once.

    ``into[dst]`` is a list of :class:`Link`, one per (source, destination) pair, in the order of
    the connections."""

    def __init__(self, units: Mapping[str, Any], connections: Sequence[Any], guard: OutputGuard):
        names = list(units)
        uindex = {n: i for i, n in enumerate(names)}
        self.into: dict[str, list[Link]] = {n: [] for n in units}
        for dst in units:
            by_src: dict[str, tuple[list[str], list[str]]] = {}
            for c in connections:
                if c.dst_unit == dst:
                    g = by_src.setdefault(c.src_unit, ([], []))
                    g[0].append(c.src_var)
                    g[1].append(c.dst_var)
            for src, (svars, dvars) in by_src.items():
                self.into[dst].append(Link(uindex[src], src, units[src], svars, units[dst], dvars, guard))


class EventState:
    """An event while a run goes: applied from step ``k0``; a ramp interpolates linearly from
    the value the target had when the event began."""

    def __init__(self, event, var: str, k0: int):
        self.event, self.var, self.k0 = event, var, k0
        self.v0: float | None = None
        self.done = False

    def value_at(self, t: float, current: Callable[[], float]) -> float:
        """The target's value at ``t`` [s]; ``current()`` reads it when the event begins."""
        e = self.event
        if self.v0 is None:
            self.v0 = float(current())
        frac = 1.0 if e.ramp == 0.0 else min(1.0, max(0.0, (t - e.time) / e.ramp))
        if frac >= 1.0:
            self.done = True
            return e.value  # exactly (v0 + (value - v0) * 1.0 need not be)
        return self.v0 + (e.value - self.v0) * frac


class EventSchedule:
    """The scenario's events by target unit, each from the first step at or after its time."""

    def __init__(self, events: Sequence[Any], unames: Sequence[str], start: float, h: float):
        self.by_unit: dict[str, list[EventState]] = {n: [] for n in unames}
        for e in events:
            unit, var = e.target.split(".", 1)
            self.by_unit[unit].append(EventState(e, var, int(math.ceil((e.time - start) / h - 1e-9))))

    def apply(self, u: Any, k: int, t: float) -> None:
        """Set the inputs of unit ``u`` that its events drive at step ``k`` (time ``t`` [s])."""
        for ev in self.by_unit[u.name]:
            if k >= ev.k0 and not ev.done:
                u.set([ev.var], [ev.value_at(t, lambda: u.get([ev.var], t)[0])], t)


class _Segment:
    """One unit's recorded variables: their columns ``a:b`` of a row, read in bulk from an FMU
    (a ctypes array seen as a numpy array, copied into the row) or through its getter."""

    def __init__(self, i: int, name: str, unit: Any, names: list[str], a: int):
        self.i, self.name, self.names, self.a, self.b = i, name, names, a, a + len(names)
        bulk = _bulk(unit, names)
        if bulk is not None:
            self.read, self.buf = bulk
            self.view = np.frombuffer(self.buf, dtype=np.float64)
            self.get = None
        else:
            self.get = unit.getter(names)


class Recorder:
    """The recorded columns: ``outputs.variables`` (default: every output but the tangents) and the
    tangents of the directions the scenario asks for, one row every ``outputs.decimate`` steps.

    The rows go into one preallocated float64 array (room for ``capacity`` rows, at most
    :data:`PREALLOCATED_BYTES`, doubled when full); ``sink(names, row)``, if given, gets every row as it is recorded (a study's monitor; the
    row is a view of that array, not changed afterwards)."""

    def __init__(self, scenario: Any, units: Mapping[str, Any], guard: OutputGuard, where: list,
                 sink: Callable | None = None, capacity: int = 64):
        if scenario.outputs.variables is None:
            rec = {n: recorded_by_default(u.outputs()) for n, u in units.items()}
        else:
            rec = {}
            for ref in scenario.outputs.variables:
                unit, var = ref.split(".", 1)
                rec.setdefault(unit, []).append(var)
        for n, u in units.items():  # and the tangents of the directions the scenario asks for
            more = [v for v in u.outputs() if TANGENT.match(v)
                    and int(v[3:v.index("_")]) < len(scenario.tangents) and v not in rec.get(n, ())]
            if more:
                rec.setdefault(n, []).extend(more)
        uindex = {n: i for i, n in enumerate(units)}
        self.rec = rec
        self.segments: list[_Segment] = []
        col = 1
        for n, vs in rec.items():
            self.segments.append(_Segment(uindex[n], n, units[n], vs, col))
            col += len(vs)
        self.names = ["time"] + [f"{n}.{v}" for n, vs in rec.items() for v in vs]
        self.start = scenario.experiment.start
        self.guard, self.where, self.sink = guard, where, sink
        # preallocated up to PREALLOCATED_BYTES; a longer run's rows double it as they come
        rows = min(capacity, PREALLOCATED_BYTES // (8 * len(self.names)))
        self.data = np.empty((max(1, rows), len(self.names)), dtype=np.float64)
        self.n_rows = 0

    def record(self, k: int) -> None:
        """Write the row of step index ``k`` (time ``start + k h``)."""
        cur, checked = self.where, self.guard.checked
        if self.n_rows == len(self.data):
            self.data = np.concatenate([self.data, np.empty_like(self.data)])
        row = self.data[self.n_rows]
        t = self.start + k * self.guard.h
        row[0] = t
        cur[1], cur[2] = C_GET, k
        for s in self.segments:
            cur[0] = s.i
            if s.get is None:
                s.read(t)
                if not math.isfinite(s.view.sum()):  # one numpy pass; the guard names the value
                    checked(s.name, s.names, s.buf[:])
                row[s.a:s.b] = s.view
            else:
                row[s.a:s.b] = checked(s.name, s.names, s.get(t))
        self.n_rows += 1
        if self.sink is not None:
            self.sink(self.names, row)

    def columns(self) -> dict[str, np.ndarray]:
        """The rows so far as one array per column (empty if none was recorded)."""
        if not self.n_rows:
            return {}
        arr = self.data[:self.n_rows]
        return {n: arr[:, i] for i, n in enumerate(self.names)}


class SteppingLoop:
    """The macro steps of one run, from the first row to the last (or the step a unit ended it).

    Parameters
    ----------
    units : mapping of str to unit
        In the scenario's component order (the index ``where`` names).
    order : sequence of str
        The order the units step in (Gauss-Seidel; with Jacobi every input is read first).
    every : mapping of str to int
        Each unit steps every ``every`` base steps, over ``every h``.
    links, guard, events, recorder : LinkTable, OutputGuard, EventSchedule, Recorder
        The run's parts.
    watch : OutcomeWatch
        The outcome outputs, read after each step of a unit that declares them.
    clock : RunClock
        The run's wall-clock timeout (started before :meth:`run`).
    where : list of 3 ints
        The call in progress (the monitor's ``where``).
    experiment : Experiment
        Its ``start`` [s], ``algorithm`` and ``initial_inputs`` (the step may be overridden: ``h``).
    h : float
        The base communication step [s].
    n_steps : int
        The number of base steps.
    decimate : int
        A row every ``decimate`` steps (and at the last step, and at the step a unit terminated).
    progress : callable(k, n), optional
        Called after each macro step.
    """

    def __init__(self, units: Mapping[str, Any], order: Sequence[str], every: Mapping[str, int],
                 links: LinkTable, guard: OutputGuard, events: EventSchedule, recorder: Recorder,
                 watch: Any, clock: RunClock, where: list, experiment: Any, h: float, n_steps: int,
                 decimate: int, progress: Callable[[int, int], None] | None = None):
        self.unames = list(units)
        self.uindex = {n: i for i, n in enumerate(units)}
        self.every, self.links, self.guard, self.events = every, links.into, guard, events
        #: per unit in stepping order, what its step needs, looked up once: (unit, index, every,
        #: its links, whether events drive it, whether it declares the outcome outputs)
        self.plan = [(units[n], self.uindex[n], every[n], links.into[n], bool(events.by_unit[n]),
                      watch.getters[self.uindex[n]] is not None) for n in order]
        self.recorder, self.watch, self.clock, self.where = recorder, watch, clock, where
        self.start, self.h, self.n_steps, self.decimate = experiment.start, h, n_steps, decimate
        self.jacobi = experiment.algorithm == "jacobi"
        self.zero_start = experiment.initial_inputs == "zero"
        self.progress = progress
        self.ended = False  # a unit terminated: the run ends after this step's row (units/OUTCOMES.md)
        self._slow = (0.0, -1)  # the slowest step call of the macro step: (seconds, unit index)

    def run(self) -> None:
        """Record the first row, read the outcome outputs after initialisation, take the steps."""
        self.recorder.record(0)
        self._check_start()
        for k in range(0 if self.ended else self.n_steps):
            self._macro_step(k)
            if self._after_step(k):
                break

    def _check_start(self) -> None:
        """Read the outcome outputs after initialisation (a unit may start ended)."""
        cur, og = self.where, self.watch.getters
        cur[1] = C_GET
        for i in range(len(self.unames)):  # a unit may start outside its model (or ended)
            if og[i] is not None:
                cur[0] = i
                self.ended = self.watch.check(i, self.start) or self.ended

    def _pull_all(self, k: int, t: float) -> None:
        """Jacobi: every connected output read at the start of the macro step (zeros at the first
        step with ``initial_inputs = "zero"``)."""
        cur = self.where
        cur[1] = C_GET
        for ls in self.links.values():
            for link in ls:
                cur[0] = link.src
                link.pull(t)
        if k == 0 and self.zero_start:
            for ls in self.links.values():
                for link in ls:
                    link.zero()

    def _macro_step(self, k: int) -> None:
        t = self.start + k * self.h
        self.where[2] = k
        if self.jacobi:
            self._pull_all(k, t)
        self._slow = (0.0, -1)
        for entry in self.plan:
            if k % entry[2]:
                continue
            self._step_unit(entry, k, t)

    def _step_unit(self, entry: tuple, k: int, t: float) -> None:
        """Set a unit's connected inputs and its events, step it, read its outcome outputs
        (``entry``: its line of ``plan``)."""
        u, ui, every, links, has_events, watched = entry
        cur, jacobi = self.where, self.jacobi
        for link in links:
            if not jacobi:
                cur[0], cur[1] = link.src, C_GET
                link.pull(t)
            cur[0], cur[1] = ui, C_SET
            link.push(t)
        cur[0], cur[1] = ui, C_EVENT
        if has_events:
            self.events.apply(u, k, t)
        cur[1] = C_STEP
        t0 = _time.perf_counter()
        u.do_step(t, every * self.h)
        took = _time.perf_counter() - t0
        if took > self._slow[0]:
            self._slow = (took, ui)
        self.clock.check_alarm()
        self.guard.stepped_to[u.name] = k + every
        if watched:
            cur[1] = C_GET
            self.ended = self.watch.check(ui, self.start + (k + every) * self.h) or self.ended

    def _after_step(self, k: int) -> bool:
        """The row, the progress, a pending signal, the timeout after step ``k``; True: the run ends."""
        cur, n = self.where, self.n_steps
        if self.ended or (k + 1) % self.decimate == 0 or k + 1 == n:
            self.recorder.record(k + 1)
        if self.progress is not None:
            cur[0], cur[1] = -1, C_RECORD
            self.progress(k + 1, n)
        sig = interrupts.pending()
        if sig is not None:  # a signal: end here, the rows so far kept
            raise CosimError("master", "run", self.start + (k + 1) * self.h,
                             f"interrupted by {signal.Signals(sig).name}")
        if self.ended:
            return True
        took, ui = self._slow
        if self.clock.overran():
            if ui < 0:
                raise CosimError("master", "run", self.start + (k + 1) * self.h,
                                 f"wall-clock timeout of {self.clock.timeout} s exceeded")
            raise CosimError(self.unames[ui], call_name(C_STEP, self.guard.is_fmu[ui]), self.start + k * self.h,
                             f"wall-clock timeout of {self.clock.timeout} s exceeded: this call took "
                             f"{took:.3g} s, the run {self.clock.run_seconds():.3g} s "
                             "(the call could not be interrupted)")
        return False
