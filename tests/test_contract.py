"""The unit contract (helixcosim.cosim.contract.Unit): every kind of unit keeps it, and a Python unit
that lacks a member is refused with the member named."""
from __future__ import annotations

from pathlib import Path

import pytest

from helixcosim.cosim.contract import UNIT_MEMBERS, Unit, VarInfo, missing_members
from helixcosim.cosim.units import FmuUnit, InProcessUnit, load_python_unit

EXTENDING = Path(__file__).parent / "data" / "extending"


class Complete:
    """A Python unit with every member of the contract (y = 1 after each step)."""

    model = "Complete"

    def __init__(self, name):
        self.name, self.messages = name, []
        self.variables = {"y": VarInfo("y", 0, "Real", "output", "continuous", "one [1]", 0.0)}
        self.values = {"y": 0.0}

    def outputs(self):
        return ["y"]

    def initialize(self, start_values, t0, stop=None):
        self.values.update(start_values)

    def setter(self, names):
        return lambda values, time=None: self.values.update(zip(names, values))

    def getter(self, names):
        return lambda time=None: [self.values[n] for n in names]

    def set(self, names, values, time=None):
        self.setter(names)(values)

    def get(self, names, time=None):
        return self.getter(names)()

    def do_step(self, t, h):
        self.values["y"] = 1.0

    def reset(self):
        self.values = {"y": 0.0}

    def free(self):
        pass


class NoStep(Complete):
    """The same unit without ``do_step`` (and with ``reset`` not callable)."""

    do_step = property(lambda self: (_ for _ in ()).throw(AttributeError("do_step")))
    reset = None


def test_the_members_are_what_the_master_calls():
    assert UNIT_MEMBERS == ("name", "model", "variables", "messages", "outputs", "initialize", "setter",
                            "getter", "set", "get", "do_step", "reset", "free")


def test_a_complete_python_unit_is_loaded():
    unit = load_python_unit("python:test_contract:Complete", "c")
    assert isinstance(unit, Unit) and missing_members(unit) == []
    assert unit.name == "c"


def test_a_unit_missing_members_is_refused_with_their_names():
    assert missing_members(NoStep("n")) == ["do_step", "reset"]
    assert not isinstance(object(), Unit)
    with pytest.raises(ValueError, match=r"lacks do_step, reset of the unit contract"):
        load_python_unit("python:test_contract:NoStep", "n")


def test_the_example_user_unit_keeps_the_contract(monkeypatch):
    monkeypatch.syspath_prepend(str(EXTENDING))
    unit = load_python_unit("python:spin_unit:SpinRamp", "ramp")
    assert isinstance(unit, Unit) and missing_members(unit) == []


def test_the_controller_units_keep_the_contract(monkeypatch):
    from helixcosim.control import controllers
    monkeypatch.syspath_prepend(str(EXTENDING))
    classes = [controllers.ControllerUnit, controllers.PidUnit, controllers.LqrUnit, controllers.MpcUnit,
               load_python_unit("python:my_controller:ProportionalUnit", "p").__class__]
    for cls in classes:
        unit = cls("controller")
        assert isinstance(unit, Unit), cls
        assert missing_members(unit) == [], cls


def test_the_in_process_units_keep_the_contract():
    for model in ("HelixPlant", "RpmActuator", "Tracker"):
        unit = InProcessUnit(model, "u")
        try:
            assert isinstance(unit, Unit) and missing_members(unit) == [], model
        finally:
            unit.free()


def test_an_fmu_unit_keeps_the_contract(fmu_path, private_tmp):
    unit = FmuUnit(fmu_path("Tracker"), "tracker")
    try:
        assert isinstance(unit, Unit) and missing_members(unit) == []
    finally:
        unit.free()


def test_python_unit_base_keeps_the_contract():
    """cosim.contract.PythonUnit: a subclass with VARIABLES and do_step is a Unit; its values
    start at the declared starts and go back to them on reset; a table with a repeated value
    reference is refused; a subclass without do_step says so when stepped."""
    from helixcosim.cosim.contract import PythonUnit

    class Ramp(PythonUnit):
        model = "Ramp"
        VARIABLES = (VarInfo("k", 0, "Real", "parameter", "fixed", "slope [1/s]", 2.0),
                     VarInfo("u", 1, "Real", "input", "continuous", "offset [1]", 0.0),
                     VarInfo("y", 2, "Real", "output", "discrete", "k t + u [1]", 0.0))

        def do_step(self, t, h):
            self.values["y"] = self.values["k"] * (t + h) + self.values["u"]

    r = Ramp("r")
    assert isinstance(r, Unit) and missing_members(r) == []
    assert r.outputs() == ["y"]
    r.initialize({"k": 3.0}, 0.0, 1.0)
    r.setter(["u"])([0.5])
    r.do_step(0.0, 0.25)
    assert r.getter(["y", "k"])() == [3.0 * 0.25 + 0.5, 3.0]
    r.messages.append((1, "a warning"))
    r.reset()
    assert r.get(["k", "u", "y"]) == [2.0, 0.0, 0.0] and r.messages == []

    class Twice(PythonUnit):
        VARIABLES = (VarInfo("a", 0, "Real", "output", "discrete", "a [1]", 0.0),
                     VarInfo("b", 0, "Real", "output", "discrete", "b [1]", 0.0))
    with pytest.raises(ValueError, match="Twice.VARIABLES"):
        Twice("t")

    class NoStep(PythonUnit):
        VARIABLES = Ramp.VARIABLES
    with pytest.raises(NotImplementedError, match="NoStep does not define do_step"):
        NoStep("n").do_step(0.0, 0.1)
