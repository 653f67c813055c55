"""The units' variable tables: explicit value references, the model descriptions and the READMEs.

Every unit declares its variables once, as a tuple of the glue's ``Var`` whose value references
are written in the table (``glue.numbered`` blocks).  Checked here: the value references are
unique per unit (the plant's also without a gap: the native C plant indexes by them), the FMUs'
model descriptions carry exactly them, get and set through fmpy by them reach the right
variables, a variable added to a table leaves the others' value references alone, every
variable of ``tests/data/unit_interfaces.json`` (the interfaces before the tables had explicit
value references) is still there unchanged, and each unit's README shows its table as
``glue.markdown`` renders it.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from xml.etree.ElementTree import Element, fromstring, tostring

import pytest
from fmpy import read_model_description

from fmuinstance import FmuInstance, unzip_fixture
from helixcosim.units import SLAVE_FOLDERS, glue, slave_class, source_folder
from helixcosim.units.glue import markdown

MODELS = tuple(SLAVE_FOLDERS)
BASE = json.loads((Path(__file__).parent / "data" / "unit_interfaces.json").read_text(encoding="utf-8"))

plant_unzip = unzip_fixture("HelixPlant")
actuator_unzip = unzip_fixture("RpmActuator")
tracker_unzip = unzip_fixture("Tracker")


@pytest.fixture
def unzip(request):
    return request.getfixturevalue({"HelixPlant": "plant_unzip", "RpmActuator": "actuator_unzip",
                                    "Tracker": "tracker_unzip"}[request.param])


def _slave(cls):
    return cls(instance_name="tables", resources=None)


def _xml_vrs(root: Element) -> dict[str, int]:
    return {sv.get("name"): int(sv.get("valueReference")) for sv in root.find("ModelVariables")}


# ------------------------------------------------------------------ the tables
@pytest.mark.parametrize("model", MODELS)
def test_value_references_unique_and_registered(model):
    cls = slave_class(model)
    assert glue.table_problems(cls.VARIABLES) == []
    vrs = [var.vr for var in cls.VARIABLES]
    assert len(set(vrs)) == len(vrs)
    slave = _slave(cls)
    assert {vr: sv.name for vr, sv in slave.vars.items()} == {v.vr: v.name for v in cls.VARIABLES}
    assert all(sv.value_reference == vr for vr, sv in slave.vars.items())


def test_plant_value_references_have_no_gap():
    """The native C plant's arrays are indexed by value reference (cosim.native_build)."""
    assert sorted(var.vr for var in slave_class("HelixPlant").VARIABLES) == list(
        range(len(slave_class("HelixPlant").VARIABLES)))


@pytest.mark.parametrize("model", MODELS)
def test_model_description_in_process_carries_the_table(model):
    cls = slave_class(model)
    assert _xml_vrs(_slave(cls).to_xml({})) == {var.name: var.vr for var in cls.VARIABLES}


def test_table_problems_name_each_fault():
    a = glue.Var("a", "parameter", "m", "a length", 1.0, vr=0)
    assert glue.table_problems((a, dataclasses.replace(a, name="b"))) == [
        "b and a have the value reference 0"]
    assert glue.table_problems((a, dataclasses.replace(a, vr=1))) == ["two variables are named 'a'"]
    assert glue.table_problems((dataclasses.replace(a, vr=None),)) == ["a has no value reference"]
    out = glue.Var("y", "output", "m", "a length", depends=("u",), vr=1)
    assert glue.table_problems((a, out)) == ["y depends on u, not in the table"]
    with pytest.raises(ValueError, match="not an integer >= 0"):
        glue.Var("c", "input", "m", "c", vr=-1)


def test_numbered_and_from_rows():
    rows = (("p", "m", "a length", 0.5), ("n", "1", "a count", 3, "Integer"))
    block = glue.numbered(7, glue.from_rows("parameter", rows))
    assert [(v.name, v.vr, v.type, v.start, v.causality) for v in block] == [
        ("p", 7, "Real", 0.5, "parameter"), ("n", 8, "Integer", 3, "parameter")]


def test_slave_refuses_a_table_with_a_clash():
    base = slave_class("RpmActuator")
    clash = glue.Var("extra", "parameter", "m", "an extra length", 0.0, vr=base.VARIABLES[5].vr)
    with pytest.raises(ValueError, match=f"extra and {base.VARIABLES[5].name} have the value reference"):
        type("Clashing", (base,), {"VARIABLES": base.VARIABLES + (clash,)})


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("where", ["end", "middle"])
def test_adding_a_variable_keeps_the_value_references(model, where):
    """A variable added with the next free value reference, at the end of the table or (its
    declaration) in the middle: every other variable keeps its value reference, in the slave and
    in the model description; the new one is at its own."""
    base = slave_class(model)
    vr = max(var.vr for var in base.VARIABLES) + 1
    extra = glue.Var("extra_length", "parameter", "m", "a new parameter", 0.25, vr=vr)
    table = list(base.VARIABLES)
    table.insert(len(table) if where == "end" else len(table) // 2, extra)
    grown = type(f"Grown{model}", (base,), {"VARIABLES": tuple(table)})
    before = _xml_vrs(_slave(base).to_xml({}))
    after = _xml_vrs(_slave(grown).to_xml({}))
    assert after == {**before, "extra_length": vr}
    assert _slave(grown).get_real([vr]) == [0.25]


# ------------------------------------------------------- the interfaces kept
@pytest.mark.parametrize("model", MODELS)
def test_every_base_variable_unchanged(model):
    root = _slave(slave_class(model)).to_xml({})
    now = {}
    for sv in root.find("ModelVariables"):
        (child,) = list(sv)
        now[sv.get("name")] = [sv.get("name"), int(sv.get("valueReference")), child.tag,
                               sv.get("causality"), sv.get("variability"), sv.get("initial"),
                               child.get("unit"), child.get("start"), sv.get("description")]
    changed = [row for row in BASE[model] if now.get(row[0]) != row]
    assert changed == []


@pytest.mark.parametrize("unit", ["PidUnit", "LqrUnit", "MpcUnit", "OpenLoopUnit"])
def test_controller_variables_unchanged(unit):
    from helixcosim.control import controllers
    variables = getattr(controllers, unit)("ctl").variables
    now = {v.name: [v.name, v.vr, v.type, v.causality, v.variability, v.description, repr(v.start)]
           for v in variables.values()}
    assert [row for row in BASE[f"control.{unit}"] if now.get(row[0]) != row] == []
    assert len({v.vr for v in variables.values()}) == len(variables)


# ------------------------------------------------------------- through fmpy
@pytest.mark.parametrize("unzip", MODELS, indirect=True)
def test_built_model_description_carries_the_table(unzip):
    md = read_model_description(str(unzip))
    cls = slave_class(md.coSimulation.modelIdentifier)
    assert {v.name: v.valueReference for v in md.modelVariables} == {
        var.name: var.vr for var in cls.VARIABLES}


def _distinct(var, i: int):
    return {"Real": 0.5 + i, "Integer": 1000 + i, "Boolean": i % 2 == 0, "String": f"s{i}"}[var.type]


@pytest.mark.parametrize("unzip", MODELS, indirect=True)
def test_get_and_set_by_the_tables_value_references(unzip):
    """Every parameter and input set through fmpy by its table's value reference, to a value of
    its own, reads back as that value by the same value reference."""
    md = read_model_description(str(unzip))
    cls = slave_class(md.coSimulation.modelIdentifier)
    inst = FmuInstance(unzip, {}, initialise=False)
    try:
        fmu = inst.fmu
        settable = [v for v in cls.VARIABLES if v.causality in ("parameter", "input")]
        want = {v.vr: _distinct(v, i) for i, v in enumerate(settable)}
        for typ, setter, getter in (("Real", fmu.setReal, fmu.getReal),
                                    ("Integer", fmu.setInteger, fmu.getInteger),
                                    ("Boolean", fmu.setBoolean, fmu.getBoolean),
                                    ("String", fmu.setString, fmu.getString)):
            vrs = [v.vr for v in settable if v.type == typ]
            if not vrs:
                continue
            values = [want[vr] for vr in vrs]
            setter(vrs, values)
            got = getter(vrs)
            if typ == "String":
                got = [g.decode() for g in got]
            assert got == values, typ
    finally:
        inst.fmu.freeInstance()


def test_plant_output_read_by_its_value_reference(plant_unzip):
    by_name = {v.name: v for v in slave_class("HelixPlant").VARIABLES}
    inst = FmuInstance(plant_unzip, {"z0": 0.00125, "x0": -0.0025})
    try:
        assert inst.fmu.getReal([by_name["z"].vr, by_name["x"].vr]) == [0.00125, -0.0025]
    finally:
        inst.close()


# ---------------------------------------------------------------- the READMEs
@pytest.mark.parametrize("model", MODELS)
def test_readme_shows_the_table(model):
    path = source_folder(SLAVE_FOLDERS[model]) / "README.md"
    text = path.read_text(encoding="utf-8")
    assert text == markdown.with_variable_table(text, slave_class(model).VARIABLES), (
        f"{path} differs from its table: python -m helixcosim.units.glue.markdown rewrites it")


def test_markdown_table_rows():
    table = (glue.Var("u", "input", "m", "a |x| distance", 0.5, vr=3),
             glue.Var("on", "parameter", "1", "a switch", True, "Boolean", vr=0),
             glue.Var("y", "output", "", "an output", 2.0, vr=9))
    text = markdown.variable_table(table)
    assert text.splitlines() == [
        "### Parameters", "", "| vr | name | type | unit | start | description |",
        "|---|---|---|---|---|---|", "| 0 | `on` | Boolean | 1 | true | a switch |", "",
        "### Inputs", "", "| vr | name | type | unit | start | description |",
        "|---|---|---|---|---|---|", "| 3 | `u` | Real | m | 0.5 | a \\|x\\| distance |", "",
        "### Outputs", "", "| vr | name | type | unit | start | description |",
        "|---|---|---|---|---|---|", "| 9 | `y` | Real |  |  | an output |"]
    with pytest.raises(ValueError, match="needs one line"):
        markdown.with_variable_table("no markers", table)


def test_fmi3_keeps_the_value_references():
    """The FMI 3 variant registers the table at the same value references, ``time`` after them."""
    import importlib.util
    import sys
    script = source_folder("actuator") / "RpmActuator3.py"
    spec = importlib.util.spec_from_file_location("_tables_RpmActuator3", script)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    slave = module.RpmActuator3(instance_name="tables", resources=None, visible=False)
    table = {var.name: var.vr for var in slave_class("RpmActuator").VARIABLES}
    root = fromstring(tostring(slave.to_xml({})))
    got = {node.get("name"): int(node.get("valueReference")) for node in root.find("ModelVariables")}
    assert got == {**table, "time": max(table.values()) + 1}


@pytest.mark.parametrize("names", [(), ("eta1",), ("eta1", "magnet_x", "eta1"), ["rho1", "eta2"]])
def test_values_and_check_finite_read_the_names_in_order(names):
    slave = slave_class("HelixPlant")(instance_name="p", resources=None)
    slave.v.update(eta1=3.0, magnet_x=-1.5, rho1=900.0, eta2=7.0)
    assert slave.values(names) == [slave.v[n] for n in names]
    slave.check_finite(names)  # all finite: no error
    if names:
        slave.v[names[-1]] = float("nan")
        # (the FMU's own copy of the glue: its FmuInputError, a ValueError)
        with pytest.raises(ValueError, match=f"^{names[-1]} = nan is not finite") as err:
            slave.check_finite(names)
        assert type(err.value).__name__ == "FmuInputError"


def test_set_real_of_inputs_stops_assigning_after_a_refusal():
    """fmi2SetReal assigns a healthy initialised instance's inputs at once; a refused reference
    in the same call marks the instance failed, and the inputs after it are refused, not set."""
    slave = slave_class("HelixPlant")(instance_name="p", resources=None)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    assert slave.exit_initialization_mode()
    vr = {v.name: v.vr for v in slave.VARIABLES}
    slave.set_real([vr["magnet_x"], vr["magnet_y"]], [0.01, 0.02])
    assert (slave.v["magnet_x"], slave.v["magnet_y"], slave.failed) == (0.01, 0.02, None)
    slave.set_real([vr["magnet_x"], vr["vx"], vr["magnet_y"]], [0.03, 1.0, 0.04])  # vx: an output
    assert slave.v["magnet_x"] == 0.03 and slave.v["magnet_y"] == 0.02 and slave.v["vx"] != 1.0
    assert slave.failed is not None and "vx is an output" in slave.failed
