"""The modelDescription.xml writer: completes what pythonfmu writes from the variable table.

:func:`complete_model_description` adds to the XML pythonfmu writes the ``UnitDefinitions`` (SI
base units), each Real variable's unit, the outputs' ``initial="calculated"`` (without start) and
a complete ``ModelStructure`` (outputs with their direct feedthrough, initial unknowns with what
the table declares).
"""
from __future__ import annotations

from typing import Sequence
from xml.etree.ElementTree import Element, SubElement

from .variables import SI_UNITS, Var

__all__ = ["complete_model_description"]


def complete_model_description(root: Element, variables: Sequence[Var]) -> Element:
    """Complete ``root``, the model description pythonfmu wrote for a slave whose variable table
    is ``variables``, in place; returns it."""
    by_name = {var.name: var for var in variables}
    index = {}  # name -> 1-based index in ModelVariables
    # Unit definitions go before TypeDefinitions / LogCategories (FMI 2.0 schema order).
    units = sorted({var.unit for var in variables if var.type == "Real" and var.unit})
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
        if real is not None and var.unit:
            real.set("unit", var.unit)
        if var.causality == "output":
            sv.set("initial", "calculated")
            child = sv.find(var.type)
            child.attrib.pop("start", None)

    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs = [var for var in variables if var.causality == "output"]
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
