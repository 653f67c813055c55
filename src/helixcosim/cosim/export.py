"""Long file: the two export forms (container FMU, SSP package) share one plan of the parts and wiring.

The open-loop system in standard forms: one FMU (an fmpy container) or an SSP package.

Both carry a scenario's components, its wiring (the connections the master would use) and its
parameter values, so another FMI tool runs the same system without this orchestrator.

* :func:`export_fmu` writes an FMI 2.0 co-simulation FMU made with ``fmpy.container_fmu``
  (fmpy's Rust container; it steps its parts with the scenario's step and exchanges the
  connection values after each step: a Jacobi scheme).  fmpy 0.3.32 has three traps, each
  repaired here: the container's first variable must be an independent ``time`` with value
  reference 0; connections between FMI 2 parts are written with type ``Real``, which its
  runtime rejects (it expects ``Float64``); and it writes an empty ``ModelStructure``.
* :func:`export_ssp` writes a System Structure and Parameterization package (SSP 1.0):
  ``SystemStructure.ssd`` with the components, connectors, connections, the parameter values
  as a parameter binding and the scenario's experiment, and the FMUs under ``resources/``.
  :func:`load_ssp` reads one back as a :class:`~helixcosim.cosim.scenario.Scenario`, so
  ``helixcosim run X.ssp`` runs it with this master.

Both refuse what their targets cannot express (multi-rate components, events, sweeps,
Python units) with a :class:`~helixcosim.cosim.scenario.ScenarioError` naming the key.
"""
from __future__ import annotations

import math

import functools
import json
import re
import shutil
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from helixcosim.cosim.fileio import write_atomic
from helixcosim.cosim.fmufiles import fmu_file
from helixcosim.cosim.scenario import Connection, Scenario, ScenarioError, start_values
from helixcosim.cosim.units import PYTHON_PREFIX
from helixcosim.cosim.wiring import check_names, tangent_wiring

__all__ = ["export_fmu", "export_ssp", "load_ssp", "fmpy_parameter_set", "fmu_with_starts", "SSD_NAMESPACES",
           "max_extract_bytes", "MAX_EXTRACT_ENV"]

SSD_NAMESPACES = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}

_CONTAINER_TYPE = {"Real": "Float64", "Integer": "Int32", "Enumeration": "Int32", "Boolean": "Boolean"}


@dataclass
class _Part:
    name: str
    fmu: Path
    md: Any            # fmpy ModelDescription
    starts: dict[str, Any]

    @property
    def model(self) -> str:
        return self.md.modelName

    @functools.cached_property
    def variables(self) -> dict[str, Any]:
        """Its model variables by name (what :func:`helixcosim.cosim.wiring.check_names` reads)."""
        return {v.name: v for v in self.md.modelVariables}


def _plan(scenario: Scenario, fmu_dir: Path | None, target: str) -> tuple[list[_Part], tuple[Connection, ...]]:
    """The parts and connections of an exportable scenario, or a ScenarioError saying why not."""
    from fmpy import read_model_description

    if scenario.sweep:
        raise ScenarioError(f"sweep: {target} holds one system; this scenario sweeps "
                            f"{', '.join(scenario.sweep)} (export one point)")
    if scenario.events:
        raise ScenarioError(f"events: {target} cannot schedule the scenario's {len(scenario.events)} "
                            "event(s); drive those inputs from the importing tool")
    starts = start_values(scenario)
    parts = {}
    for n, c in scenario.components.items():
        if c.every != 1:
            raise ScenarioError(f"components.{n}.every: {c.every!r}: {target} steps every part "
                                "with one step size (single rate)")
        if c.fmu.startswith(PYTHON_PREFIX):
            raise ScenarioError(f"components.{n}.fmu: {c.fmu!r} is a Python unit, which {target} "
                                "cannot hold")
        try:
            path = fmu_file(c.fmu, fmu_dir)
        except ScenarioError as exc:
            raise ScenarioError(f"components.{n}.{exc}") from None
        parts[n] = _Part(n, path, read_model_description(str(path)), starts[n])
    check_names(scenario, parts)  # the master's checks of names and causalities
    # the scenario's tangent directions travel as plain connections of tan<k>_* variables
    links, _ = tangent_wiring(scenario, parts, starts)
    return list(parts.values()), scenario.connections + links


def _literal(v: Any, vtype: str) -> str:
    if vtype == "Boolean":
        return "true" if bool(v) and str(v).lower() not in ("false", "0") else "false"
    if vtype in ("Integer", "Enumeration"):
        return str(int(v))
    if vtype == "String":  # e.g. the tangent directions' tan{k}_param (units/TANGENTS.md)
        return str(v)
    return repr(float(v))


# ------------------------------------------------------------------------- container FMU
def _check_step(step: float | None, ex) -> float:
    """The container's internal step: the scenario's, or ``step`` if it is a positive finite
    number that divides the scenario's step (so the container can take its steps)."""
    from helixcosim.cosim.scenario import ScenarioError
    if step is None:
        return float(ex.step)
    h = step
    if isinstance(h, bool) or not isinstance(h, (int, float)) or not (math.isfinite(h) and h > 0):
        raise ScenarioError(f"--step: {h!r} must be a positive finite number [s]")
    k = ex.step / h
    if abs(k - round(k)) > 1e-9 * max(1.0, k) or round(k) < 1:
        raise ScenarioError(f"--step: {h!r} s must divide the scenario's step experiment.step = "
                            f"{ex.step!r} s into whole steps")
    return float(h)


def export_fmu(scenario: Scenario, out: str | Path, *, fmu_dir: Path | None = None,
               step: float | None = None) -> Path:
    """Write the scenario's system as one FMI 2.0 co-simulation FMU (an fmpy container).

    The container's variables are named ``<unit>.<variable>``: every parameter of every part
    (start = the scenario's value, else the part's default), every part input that no
    connection feeds, and every part output.  The internal step is the scenario's step
    (or ``step``); the container accepts communication steps that are multiples of it.
    """
    from fmpy.container_fmu.config import Component as CComponent
    from fmpy.container_fmu.config import Configuration
    from fmpy.container_fmu.config import Connection as CConnection
    from fmpy.container_fmu.cli import create_container_fmu
    from fmpy.model_description import (CoSimulation, DefaultExperiment, ModelDescription,
                                        ModelVariable, Unknown)

    out = Path(out)
    ex = scenario.experiment
    h = _check_step(step, ex)  # before anything is built or written
    parts, conns = _plan(scenario, fmu_dir, "a container FMU")
    fed = {c.dst for c in conns}

    md = ModelDescription()
    md.fmiVersion = "2.0"
    md.modelName = f"HelixSystem_{scenario.name}"
    md.description = (f"helixcosim scenario {scenario.name!r} as one FMU: "
                      + ", ".join(f"{p.name} ({p.md.modelName})" for p in parts)
                      + f"; parts stepped every {h!r} s, connections exchanged after each step")
    md.guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"helixcosim:{scenario.name}:{json.dumps(_fingerprint(parts, conns, h))}")) + "}"
    md.instantiationToken = md.guid
    md.generationTool = "helixcosim export-fmu (fmpy.container_fmu)"
    md.coSimulation = CoSimulation(modelIdentifier="container_fmu", fixedInternalStepSize=h,
                                   canHandleVariableCommunicationStepSize=True)
    md.defaultExperiment = DefaultExperiment(startTime=repr(float(ex.start)), stopTime=repr(float(ex.stop)),
                                             stepSize=repr(h))
    # trap 1: the first variable is the independent time, value reference 0
    time_var = ModelVariable(name="time", type="Real", causality="independent", variability="continuous",
                             description="simulated time [s]")
    time_var.unit = "s"
    md.modelVariables.append(time_var)
    mappings: dict = {}  # time is not mapped: the runtime serves value reference 0 itself
    components = [CComponent(name=p.name, filename=p.fmu, modelDescription=p.md) for p in parts]
    units_used: dict[str, Any] = {}
    outputs = []
    for p, comp in zip(parts, components):
        for u in p.md.unitDefinitions:
            units_used.setdefault(u.name, u)
        for v in p.md.modelVariables:
            ref = f"{p.name}.{v.name}"
            if not (v.causality in ("parameter", "output") or (v.causality == "input" and ref not in fed)):
                continue
            cv = ModelVariable(name=ref, type=v.type, causality=v.causality, variability=v.variability,
                               description=v.description)
            cv.unit = v.unit
            if v.causality in ("parameter", "input"):
                start = p.starts.get(v.name, v.start)
                cv.start = None if start is None else _literal(start, v.type)
            if v.causality == "output":
                cv.initial = "calculated" if v.initial in (None, "calculated") else v.initial
                outputs.append(cv)
            md.modelVariables.append(cv)
            mappings[cv] = [(comp, v)]
    md.unitDefinitions = list(units_used.values())  # value references: create_container_fmu numbers them
    # trap 3: a complete ModelStructure (no output depends on an input within one instant:
    # every part's outputs are those at the end of its last step)
    md.outputs = [Unknown(variable=v, dependencies=[]) for v in outputs]
    md.initialUnknowns = [Unknown(variable=v, dependencies=[]) for v in outputs
                          if v.initial in ("calculated", "approx")]
    cconns = []
    index = {p.name: (comp, p.variables) for p, comp in zip(parts, components)}
    for c in conns:
        (sc, svars), (dc, dvars) = index[c.src_unit], index[c.dst_unit]
        cconns.append(CConnection(startElement=sc, startConnectors=[svars[c.src_var]],
                                  endElement=dc, endConnectors=[dvars[c.dst_var]]))
    config = Configuration(parallelDoStep=False, modelDescription=md, components=components,
                           connections=cconns, variableMappings=mappings)

    with tempfile.TemporaryDirectory(prefix="helixcosim_export_") as tmp:
        work = Path(tmp) / "container"
        work.mkdir()
        raw = Path(tmp) / "raw.fmu"
        create_container_fmu(config, work, raw)
        _repair_container(work)
        _container_platforms(work, parts)

        def write(tmp_path: Path) -> None:
            _zip_dir(work, tmp_path)
        write_atomic(out, write)
    return out


def _repair_container(work: Path) -> None:
    """Trap 2: connection and variable types as the container runtime spells them."""
    cfg_path = work / "resources" / "container.json"
    cfg = json.loads(cfg_path.read_text(encoding="utf-8"))
    for c in cfg["connections"]:
        c["variableType"] = _CONTAINER_TYPE.get(c["variableType"], c["variableType"])
    for v in cfg["variables"]:
        v["variableType"] = _CONTAINER_TYPE.get(v["variableType"], v["variableType"])
    cfg_path.write_text(json.dumps(cfg, indent=1), encoding="utf-8")


def _fmu_platforms(fmu: Path) -> set[str]:
    with zipfile.ZipFile(fmu) as z:
        return {n.split("/")[1] for n in z.namelist() if n.startswith("binaries/") and n.count("/") >= 2
                and n.split("/")[2]}


def _container_platforms(work: Path, parts: list[_Part]) -> None:
    """fmpy copies its container runtime for darwin64, linux64 and win64 whatever the parts
    support, and declares ``needsExecutionTool="false"``: keep only the platforms every part
    has binaries for, and say that a tool is needed when any part needs one (ours need a Python
    installation with numpy, scipy and pythonfmu)."""
    keep = set.intersection(*(_fmu_platforms(p.fmu) for p in parts)) if parts else set()
    for d in (work / "binaries").iterdir() if (work / "binaries").is_dir() else []:
        if d.name not in keep:
            shutil.rmtree(d)
    needs = any(p.md.coSimulation.needsExecutionTool for p in parts)
    md = work / "modelDescription.xml"
    text = md.read_text(encoding="utf-8")
    flag = f'needsExecutionTool="{str(needs).lower()}"'
    if "needsExecutionTool=" in text:
        text = re.sub(r'needsExecutionTool="[^"]*"', flag, text, count=1)
    else:  # absent means false
        text = text.replace("<CoSimulation ", f"<CoSimulation {flag} ", 1)
    md.write_text(text, encoding="utf-8")


def _zip_dir(folder: Path, dest: Path) -> None:
    with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(folder.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(folder).as_posix())


def _fingerprint(parts: list[_Part], conns, h: float) -> list:
    return [[p.name, p.md.guid, sorted((k, repr(v)) for k, v in p.starts.items())] for p in parts] + \
        [[c.src, c.dst] for c in conns] + [h]


# ------------------------------------------------------------------------------ SSP
_HELIX_ANNOTATION = "org.helixcosim.experiment"


def export_ssp(scenario: Scenario, out: str | Path, *, fmu_dir: Path | None = None,
               for_fmpy: bool = True) -> Path:
    """Write the scenario's system as an SSP 1.0 package.

    ``SystemStructure.ssd`` has one ``Component`` per unit (source ``resources/<Model>.fmu``)
    with its connected connectors and a parameter binding of the scenario's values for that unit
    (names without the unit's name: what libcosim applies; :func:`fmpy_parameter_set` turns them
    into fmpy's ``parameter_set=``), and the connections; the experiment's start and stop are the
    ``DefaultExperiment``, and its step, algorithm and order an annotation.  With ``for_fmpy``
    the plant gets ``zero_moment_no_magnet = true``: fmpy's SSP simulator passes 0.0 on every
    connection at the first step (see :mod:`helixplant`'s README).
    """
    from lxml import etree

    out = Path(out)
    parts, conns = _plan(scenario, fmu_dir, "an SSP package")
    ex = scenario.experiment
    ns = SSD_NAMESPACES
    q = lambda p, tag: f"{{{ns[p]}}}{tag}"  # noqa: E731
    root = etree.Element(q("ssd", "SystemStructureDescription"), nsmap=ns, version="1.0", name=scenario.name,
                         generationTool="helixcosim export-ssp")
    system = etree.SubElement(root, q("ssd", "System"), name=scenario.name,
                              description=" ".join(scenario.description.split()) or scenario.name)
    used = {}
    for c in conns:
        used.setdefault(c.src_unit, {})[c.src_var] = "output"
        used.setdefault(c.dst_unit, {})[c.dst_var] = "input"
    elements = etree.SubElement(system, q("ssd", "Elements"))
    units: dict[str, Any] = {}
    sources, comps = {}, {}
    for p in parts:
        src = f"resources/{p.fmu.name}"
        if src in sources.values():
            src = f"resources/{p.name}_{p.fmu.name}"
        sources[p.name] = src
        comp = comps[p.name] = etree.SubElement(elements, q("ssd", "Component"), name=p.name,
                                                type="application/x-fmu-sharedlibrary", source=src)
        mvars = p.variables
        for u in p.md.unitDefinitions:
            units.setdefault(u.name, u)
        if used.get(p.name):
            cons = etree.SubElement(comp, q("ssd", "Connectors"))
            for vname, kind in used[p.name].items():
                v = mvars[vname]
                c = etree.SubElement(cons, q("ssd", "Connector"), name=vname, kind=kind)
                if v.description:
                    c.set("description", v.description)
                t = etree.SubElement(c, q("ssc", v.type if v.type in ("Real", "Integer", "Boolean", "String") else "Real"))
                if v.type == "Real" and v.unit:
                    t.set("unit", v.unit)
    conn_el = etree.SubElement(system, q("ssd", "Connections"))
    for c in conns:
        etree.SubElement(conn_el, q("ssd", "Connection"), startElement=c.src_unit, startConnector=c.src_var,
                         endElement=c.dst_unit, endConnector=c.dst_var)
    # parameter values of every unit, as a binding inside its Component (names without the
    # component's name: libcosim's SSP loader applies these, and ignores system-level dotted names)
    packaged = {}
    for p in parts:
        mvars = p.variables
        values = dict(p.starts)
        if for_fmpy and "zero_moment_no_magnet" in mvars:
            values["zero_moment_no_magnet"] = True
        packaged[p.name] = values
        if values:
            _component_binding(comps[p.name], values, mvars, f"{p.name}_parameters", q)
    # the experiment: start/stop standard, step and master settings as an annotation
    ann = etree.SubElement(etree.SubElement(system, q("ssd", "Annotations")), q("ssc", "Annotation"),
                           type=_HELIX_ANNOTATION)
    xel = etree.SubElement(ann, "Experiment", step=repr(float(ex.step)), algorithm=ex.algorithm,
                           order=" ".join(ex.order))
    outs = scenario.outputs  # what is recorded, and how often (no SSP standard element for it)
    xel.set("decimate", str(int(outs.decimate)))
    if outs.variables is not None:
        xel.set("outputs", " ".join(outs.variables))
    if units:
        ulist = etree.SubElement(root, q("ssd", "Units"))
        for u in units.values():
            uel = etree.SubElement(ulist, q("ssc", "Unit"), name=u.name)
            bu = etree.SubElement(uel, q("ssc", "BaseUnit"))
            if u.baseUnit is not None:
                for dim in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"):
                    val = getattr(u.baseUnit, dim, 0)
                    if val:
                        bu.set(dim, str(val))
                if getattr(u.baseUnit, "factor", 1.0) not in (None, 1.0):
                    bu.set("factor", repr(float(u.baseUnit.factor)))
    etree.SubElement(root, q("ssd", "DefaultExperiment"), startTime=repr(float(ex.start)),
                     stopTime=repr(float(ex.stop)))
    _order_ssd(root, q)
    xml = etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)

    def write(tmp_path: Path) -> None:
        with zipfile.ZipFile(tmp_path, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", xml)
            for p in parts:
                z.writestr(sources[p.name], fmu_with_starts(p.fmu, packaged[p.name]))
    write_atomic(out, write)
    return out


def _component_binding(comp, values: dict[str, Any], mvars, name: str, q) -> None:
    """``values`` {parameter: value} as an inline ParameterBinding of the Component element
    ``comp`` (after its Connectors, as the schema orders them)."""
    from lxml import etree
    binding = etree.Element(q("ssd", "ParameterBindings"))
    pset = etree.SubElement(etree.SubElement(etree.SubElement(binding, q("ssd", "ParameterBinding")),
                                             q("ssd", "ParameterValues")),
                            q("ssv", "ParameterSet"), version="1.0", name=name)
    params = etree.SubElement(pset, q("ssv", "Parameters"))
    for k, val in values.items():
        v = mvars[k]
        el = etree.SubElement(etree.SubElement(params, q("ssv", "Parameter"), name=k),
                              q("ssv", v.type if v.type in ("Real", "Integer", "Boolean", "String") else "Real"),
                              value=_literal(val, v.type))
        if v.type == "Real" and v.unit:
            el.set("unit", v.unit)
    cons = comp.find(q("ssd", "Connectors"))
    comp.insert(0 if cons is None else list(comp).index(cons) + 1, binding)


def fmpy_parameter_set(path: str | Path):
    """The parameter values an SSP package binds at its components, as the one fmpy
    ``ParameterSet`` with ``<component>.<parameter>`` names that fmpy's ``simulate_ssp`` takes as
    ``parameter_set=`` (it applies no binding by itself; without one it runs the packaged FMUs'
    start values, which :func:`export_ssp` sets to the same values)."""
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd
    ssd = read_ssd(str(path))
    params = []
    for comp in ssd.system.elements:
        for binding in getattr(comp, "parameterBindings", None) or ():
            for pset in binding.parameterValues or ():
                params += [Parameter(name=f"{comp.name}.{p.name}", type=p.type, value=p.value, unit=p.unit)
                           for p in pset.parameters]
    return ParameterSet(name=f"{ssd.name}_parameters", parameters=params)


def fmu_with_starts(fmu: Path, values: dict[str, Any]) -> bytes:
    """A copy of ``fmu`` whose parameters start at ``values``: in its model description's
    ``start`` attributes and in ``resources/helixcosim_starts.json``, which the glue applies at
    instantiation.  A host that applies no SSP parameter bindings (fmpy's ``simulate_ssp``
    without ``parameter_set=``) then runs the package with its parameter values as exported;
    one that applies them sets the same values again."""
    import io
    import xml.etree.ElementTree as ET
    from helixcosim.units.glue import STARTS_FILE

    buf = io.BytesIO()
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as dst:
        md = ET.fromstring(src.read("modelDescription.xml"))
        for sv in md.find("ModelVariables"):
            if sv.get("name") in values:
                child = next(iter(sv))
                val = values[sv.get("name")]
                child.set("start", _literal(val, child.tag))
        for item in src.infolist():
            if item.filename == "modelDescription.xml":
                dst.writestr(item, ET.tostring(md, encoding="UTF-8", xml_declaration=True))
            elif item.filename != f"resources/{STARTS_FILE}":
                dst.writestr(item, src.read(item.filename))
        dst.writestr(f"resources/{STARTS_FILE}", json.dumps(values, indent=1))
    return buf.getvalue()


def _order_ssd(root, q) -> None:
    """The schema's element orders: SystemStructureDescription (System, Enumerations, Units,
    DefaultExperiment, Annotations) and System (Connectors, ParameterBindings, Elements,
    Connections, Annotations)."""
    def reorder(el, tags):
        order = [q("ssd", t) for t in tags]
        for e in sorted(el, key=lambda e: order.index(e.tag) if e.tag in order else len(order)):
            el.append(e)
    reorder(root, ("System", "Enumerations", "Units", "DefaultExperiment", "Annotations"))
    reorder(root.find(q("ssd", "System")), ("Connectors", "ElementGeometry", "ParameterBindings", "Elements",
                                            "Connections", "SignalDictionaries", "SystemGeometry",
                                            "GraphicalElements", "Annotations"))


#: the environment variable that raises the bound on what an SSP package may extract [bytes]
MAX_EXTRACT_ENV = "HELIXCOSIM_MAX_EXTRACT"


def max_extract_bytes() -> int:
    """The most bytes an SSP package may extract: ``$HELIXCOSIM_MAX_EXTRACT``, default 2 GiB
    (the project's own packages are about 10 MB; a zip bomb stops here)."""
    import os
    raw = os.environ.get(MAX_EXTRACT_ENV, "")
    if not raw:
        return 2 << 30
    try:
        value = int(raw)
    except ValueError:
        value = -1
    if value <= 0:
        raise ScenarioError(f"{MAX_EXTRACT_ENV}: {raw!r} must be a positive whole number of bytes")
    return value


def load_ssp(path: str | Path, workdir: str | Path) -> Scenario:
    """Read an SSP package as a scenario whose FMUs are extracted into ``workdir``.

    Reads what :func:`export_ssp` writes and what such a flat system needs: the components
    (FMI 2.0 co-simulation FMUs inside the package), their connections, the parameter values
    bound at the system or at a component (inline ``ParameterValues``), the
    ``DefaultExperiment`` and this tool's experiment annotation (step, algorithm, order;
    without it the step is 1/100 of the experiment).  The SSD is validated against the SSP
    schema that fmpy ships.  Anything else (sub-systems, parameter mappings, external .ssv
    files, signal dictionaries) is refused with a ScenarioError.
    """
    path, workdir = Path(path), Path(workdir)
    src = str(path)
    root = _extract_ssp(path, workdir)
    ns = SSD_NAMESPACES
    system = root.find("ssd:System", ns)
    if system.find("ssd:Elements/ssd:System", ns) is not None:
        raise ScenarioError(f"{src}: sub-systems are not supported (a flat system of FMUs only)")
    comps = _ssp_components(system, workdir, src)
    conns = []
    for c in system.findall("ssd:Connections/ssd:Connection", ns):
        if not c.get("startElement") or not c.get("endElement"):
            raise ScenarioError(f"{src}: connection {c.get('startConnector')!r} -> {c.get('endConnector')!r}: "
                                "connections to the system's own connectors are not supported")
        conns.append({"from": f"{c.get('startElement')}.{c.get('startConnector')}",
                      "to": f"{c.get('endElement')}.{c.get('endConnector')}"})
    from helixcosim.cosim.scenario import parse_scenario
    data = {"name": root.get("name") or path.stem, "description": system.get("description", ""),
            "components": comps, "default_wiring": False, "connections": conns,
            **_ssp_experiment(root, system, src)}
    return parse_scenario(data, source=src)


def _extract_ssp(path: Path, workdir: Path):
    """The SSD's root element of the package ``path``, every entry extracted into ``workdir`` (none
    outside it, at most :func:`max_extract_bytes`), validated against the SSP schema."""
    from lxml import etree

    src = str(path)
    if not path.is_file():
        raise ScenarioError(f"{src}: no such SSP file")
    if not zipfile.is_zipfile(path):
        raise ScenarioError(f"{src}: is not an SSP package (a zip with SystemStructure.ssd)")
    with zipfile.ZipFile(path) as z:
        if "SystemStructure.ssd" not in z.namelist():
            raise ScenarioError(f"{src}: has no SystemStructure.ssd")
        try:
            root = etree.fromstring(z.read("SystemStructure.ssd"))
        except etree.XMLSyntaxError as exc:
            raise ScenarioError(f"{src}: SystemStructure.ssd is not well-formed XML ({exc})") from None
        for member in z.namelist():  # zip entries with .. or absolute names stay out
            target = (workdir / member).resolve()
            try:
                target.relative_to(workdir.resolve())
            except ValueError:
                raise ScenarioError(f"{src}: entry {member!r} would be extracted outside the "
                                    "package's folder") from None
        size = sum(i.file_size for i in z.infolist())
        limit = max_extract_bytes()
        if size > limit:
            raise ScenarioError(f"{src}: would extract {size} bytes, more than the {limit} allowed "
                                f"(set {MAX_EXTRACT_ENV} to a larger number of bytes to allow it)")
        z.extractall(workdir)
    from fmpy.ssp.ssd import validate_tree
    try:
        validate_tree(root, "SystemStructureDescription.xsd")
    except Exception as exc:  # noqa: BLE001 - fmpy raises a bare Exception with the schema errors
        raise ScenarioError(f"{src}: SystemStructure.ssd: {exc}") from None
    return root


def _ssp_parameters(el, src: str) -> list[tuple[str, Any]]:
    """The (name, value) pairs of the inline parameter bindings of the SSD element ``el``."""
    from lxml import etree

    ns = SSD_NAMESPACES
    out = []
    for b in el.findall("ssd:ParameterBindings/ssd:ParameterBinding", ns):
        if b.get("source") or b.find("ssd:ParameterMapping", ns) is not None:
            raise ScenarioError(f"{src}: ParameterBinding of {el.get('name')!r}: external parameter "
                                "files and parameter mappings are not supported")
        prefix = b.get("prefix", "")
        for pp in b.findall("ssd:ParameterValues/ssv:ParameterSet/ssv:Parameters/ssv:Parameter", ns):
            val = next(iter(pp), None)
            if val is None:
                raise ScenarioError(f"{src}: parameter {pp.get('name')!r} has no value")
            kind = etree.QName(val).localname
            raw = val.get("value")
            try:
                value: Any = {"Real": float, "Integer": int,
                              "Boolean": lambda s: s.strip().lower() in ("true", "1")}[kind](raw)
            except (KeyError, ValueError):
                raise ScenarioError(f"{src}: parameter {pp.get('name')!r}: {kind} value {raw!r} "
                                    "is not supported") from None
            out.append((prefix + pp.get("name"), value))
    return out


def _ssp_components(system, workdir: Path, src: str) -> dict[str, dict]:
    """The scenario's ``components`` table of an SSD system: each one's FMU (inside the package)
    and its parameters, those bound at the component and then those bound at the system."""
    ns = SSD_NAMESPACES
    comps: dict[str, dict] = {}
    for c in system.findall("ssd:Elements/ssd:Component", ns):
        name, source = c.get("name"), c.get("source")
        if not source:
            raise ScenarioError(f"{src}: component {name!r}: has no source")
        fmu = (workdir / source).resolve()
        try:  # an absolute source or one with .. must not load an FMU from outside the package
            fmu.relative_to(workdir.resolve())
        except ValueError:
            raise ScenarioError(f"{src}: component {name!r}: source {source!r} points outside the "
                                "package; an SSP package's FMUs must be inside it") from None
        if not fmu.is_file():
            raise ScenarioError(f"{src}: component {name!r}: source {source!r} is not in the package")
        params = {}
        for k, v in _ssp_parameters(c, src):
            params[k] = v
        comps[name] = {"fmu": str(fmu), "parameters": params}
    for k, v in _ssp_parameters(system, src):
        unit, _, var = k.partition(".")
        if unit not in comps or not var:
            raise ScenarioError(f"{src}: system parameter {k!r} does not name a component's parameter "
                                f"(<component>.<parameter>, components: {', '.join(comps)})")
        comps[unit]["parameters"][var] = v
    return comps


def _ssp_experiment(root, system, src: str) -> dict[str, Any]:
    """The scenario's ``experiment`` (and ``outputs``) tables: the ``DefaultExperiment`` and this
    tool's annotation (step, algorithm, order, decimate, recorded variables)."""
    ns = SSD_NAMESPACES
    de = root.find("ssd:DefaultExperiment", ns)
    start = float(de.get("startTime", 0.0)) if de is not None else 0.0
    stop = float(de.get("stopTime", 1.0)) if de is not None else 1.0
    exp = {"start": start, "stop": stop, "step": (stop - start) / 100}
    ann = system.find(f"ssd:Annotations/ssc:Annotation[@type='{_HELIX_ANNOTATION}']/Experiment", ns)
    if ann is not None:
        exp["step"] = float(ann.get("step"))
        exp["algorithm"] = ann.get("algorithm", "gauss-seidel")
        if ann.get("order"):
            exp["order"] = ann.get("order").split()
    data: dict[str, Any] = {"experiment": exp}
    if ann is not None and (ann.get("decimate") is not None or ann.get("outputs") is not None):
        try:
            outputs: dict = {"decimate": int(ann.get("decimate", "1"))}
        except ValueError:
            raise ScenarioError(f"{src}: Experiment decimate {ann.get('decimate')!r} is not an "
                                "integer") from None
        if ann.get("outputs") is not None:
            outputs["variables"] = ann.get("outputs").split()
        data["outputs"] = outputs
    return data
