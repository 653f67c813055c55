"""The run loop's parts (helixcosim.cosim.loop) on their own, with stand-in units."""
from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from helixcosim.cosim.loop import EventSchedule, LinkTable, OutputGuard, Recorder, recorded_by_default
from helixcosim.cosim.scenario import Connection, Event, parse_scenario
from helixcosim.cosim.units import CosimError


class Stub:
    """A unit that records the getters and setters made of it."""

    def __init__(self, name, outputs=()):
        self.name, self._outputs, self.values, self.made = name, list(outputs), {}, []

    def outputs(self):
        return list(self._outputs)

    def getter(self, names):
        self.made.append(("get", list(names)))
        return lambda time=None: [self.values.get(n, 0.0) for n in names]

    def setter(self, names):
        self.made.append(("set", list(names)))
        return lambda values, time=None: self.values.update(zip(names, values))

    def set(self, names, values, time=None):
        self.values.update(zip(names, values))

    def get(self, names, time=None):
        return [self.values.get(n, 0.0) for n in names]


class BulkStub(Stub):
    """A unit with an FMU's bulk calls (:meth:`FmuUnit.real_reader`, :meth:`FmuUnit.real_writer`),
    counting them."""

    def __init__(self, name, outputs=()):
        super().__init__(name, outputs)
        self.reads = self.writes = 0

    def real_reader(self, names):
        buf = (ctypes.c_double * len(names))()

        def read(time=None):
            self.reads += 1
            buf[:] = [self.values.get(n, 0.0) for n in names]
        return read, buf

    def real_writer(self, names, buf):
        def write(time=None):
            self.writes += 1
            self.values.update(zip(names, buf))
        return write


def _guard(names):
    return OutputGuard(names, {n: 1 for n in names}, [True] * len(names), 0.0, 0.01)


def test_the_link_table_groups_each_units_inputs_by_source_once():
    units = {n: Stub(n) for n in ("a", "b", "c")}
    conns = [Connection("a.x", "c.u"), Connection("b.y", "c.v"), Connection("a.z", "c.w"), Connection("c.o", "a.i")]
    table = LinkTable(units, conns, _guard(list(units)))
    assert [(link.src, link.svars) for link in table.into["c"]] == [(0, ["x", "z"]), (1, ["y"])]
    assert [(link.src, link.svars) for link in table.into["a"]] == [(2, ["o"])]
    assert table.into["b"] == []
    assert units["a"].made == [("set", ["i"]), ("get", ["x", "z"])]  # by destination; one getter per source
    units["a"].values.update(x=1.0, z=2.0)
    link = table.into["c"][0]
    assert not link.bulk
    link.pull(0.0)
    link.push(0.0)
    assert units["c"].values == {"u": 1.0, "w": 2.0}


def test_a_link_between_two_bulk_units_moves_its_values_in_one_read_and_one_write():
    units = {"a": BulkStub("a"), "c": BulkStub("c"), "p": Stub("p")}
    conns = [Connection("a.x", "c.u"), Connection("a.z", "c.w"), Connection("p.y", "c.v")]
    table = LinkTable(units, conns, _guard(list(units)))
    bulk, plain = table.into["c"]
    assert bulk.bulk and not plain.bulk  # a unit without the bulk calls goes through getter/setter
    assert units["a"].made == [] and units["c"].made == [("set", ["v"])]
    units["a"].values.update(x=1.5, z=-2.0)
    bulk.pull(0.0)
    units["a"].values.update(x=9.0)  # read already: the pulled values are pushed
    bulk.push(0.0)
    assert units["c"].values == {"u": 1.5, "w": -2.0} and (units["a"].reads, units["c"].writes) == (1, 1)
    bulk.zero()
    bulk.push(0.0)
    assert units["c"].values == {"u": 0.0, "w": 0.0}
    units["a"].values["z"] = math.nan
    with pytest.raises(CosimError, match=r"a: initialisation failed at t = 0 s: output z = nan"):
        bulk.pull(0.0)


def test_an_event_ramps_from_the_value_it_found_to_exactly_its_value():
    u = Stub("act")
    u.values["f_cmd"] = 1.0
    sched = EventSchedule([Event(0.1, "act.f_cmd", 0.3, ramp=0.2)], ["act"], 0.0, 0.1)
    ev = sched.by_unit["act"][0]
    assert ev.k0 == 1  # the first step at or after t = 0.1 s
    sched.apply(u, 0, 0.0)
    assert u.values["f_cmd"] == 1.0  # not yet
    seen = []
    for k in range(1, 6):
        sched.apply(u, k, k * 0.1)
        seen.append(u.values["f_cmd"])
    assert seen[0] == 1.0 and seen[1] == pytest.approx(0.65) and seen[2] == 0.3 and ev.done
    assert seen[3:] == [0.3, 0.3]  # a done event sets nothing more


def test_the_guard_blames_a_non_finite_output_on_the_step_that_made_it():
    guard = OutputGuard(["p", "q"], {"p": 2, "q": 1}, [True, False], 0.0, 0.01)
    assert guard.checked("p", ["x"], [1.0]) == [1.0]
    with pytest.raises(CosimError, match=r"p: initialisation failed at t = 0 s: output x = nan is not "
                                         r"finite after the initialisation"):
        guard.checked("p", ["x"], [math.nan])
    guard.stepped_to["p"] = 6  # its last step went from k = 4 to k = 6
    with pytest.raises(CosimError, match=r"p: fmi2DoStep failed at t = 0.04 s: output x = inf is not "
                                         r"finite after the step to t = 0.06 s"):
        guard.checked("p", ["y", "x"], [0.0, math.inf])


def test_the_recorder_adds_the_tangents_of_the_asked_directions_only():
    sc = parse_scenario({"experiment": {"stop": 0.1, "order": ["u"]},
                         "components": {"u": {"fmu": "python:m:C", "parameters": {"k": 1.0}}},
                         "tangents": ["u.k"]})
    u = Stub("u", outputs=["y", "tan0_y", "tan1_y"])
    u.values.update(y=2.0, tan0_y=3.0)
    guard = OutputGuard(["u"], {"u": 1}, [False], 0.0, 0.01)
    where = [0, 0, 0]
    rows = []
    rec = Recorder(sc, {"u": u}, guard, where, sink=lambda names, row: rows.append((names, list(row))))
    assert rec.names == ["time", "u.y", "u.tan0_y"] and recorded_by_default(u.outputs()) == ["y"]
    rec.record(3)
    assert rows == [(rec.names, [0.03, 2.0, 3.0])] and where[2] == 3
    cols = rec.columns()
    assert list(cols) == rec.names and [list(c) for c in cols.values()] == [[0.03], [2.0], [3.0]]


@pytest.mark.parametrize("cls", [Stub, BulkStub])
def test_the_recorder_fills_its_preallocated_rows_and_grows_past_them(cls, monkeypatch):
    from helixcosim.cosim import loop
    monkeypatch.setattr(loop, "PREALLOCATED_BYTES", 8 * 3 * 3)  # 3 rows of 3 columns at most
    sc = parse_scenario({"experiment": {"stop": 0.1, "order": ["u"]},
                         "components": {"u": {"fmu": "python:m:C"}}})
    u = cls("u", outputs=["y", "z"])
    rec = Recorder(sc, {"u": u}, OutputGuard(["u"], {"u": 1}, [False], 0.0, 0.01), [0, 0, 0], capacity=10**9)
    assert rec.data.shape == (3, 3)
    for k in range(5):
        u.values.update(y=float(k), z=-float(k))
        rec.record(k)
    cols = rec.columns()
    assert np.array_equal(cols["u.y"], [0.0, 1.0, 2.0, 3.0, 4.0]) and np.array_equal(cols["u.z"], -cols["u.y"])
    assert np.array_equal(cols["time"], [k * 0.01 for k in range(5)])
    assert getattr(u, "reads", 5) == 5
