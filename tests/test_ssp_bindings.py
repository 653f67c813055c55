"""SSP parameter values that other tools apply.

libcosim's SSP loader applies the ParameterBindings inside each ``<ssd:Component>`` (names without
the component's name) and ignores system-level dotted names; ``export_ssp`` writes the values
there.  An edit of a value in the SSD then changes a libcosim run (loaded with
``CosimExecution.from_ssp_file``) exactly as exporting the edited scenario does, and
``helixcosim run``'s loader reads the same edit.
"""
from __future__ import annotations

import dataclasses
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

libcosimpy = pytest.importorskip("libcosimpy")
from libcosimpy.CosimEnums import CosimVariableType  # noqa: E402
from libcosimpy.CosimExecution import CosimExecution  # noqa: E402
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402

from helixcosim.cosim.export import SSD_NAMESPACES, export_ssp, fmpy_parameter_set, load_ssp  # noqa: E402
from helixcosim.cosim.scenario import load_scenario  # noqa: E402

log_output_level(CosimLogLevel.WARNING)
H_NS, STEPS = 10_000_000, 30
STATES = ["x", "y", "z", "alpha", "beta", "gamma"]


def _short(**plant):
    sc = load_scenario("fig2")
    comps = dict(sc.components)
    if plant:
        comps["plant"] = dataclasses.replace(comps["plant"], parameters={**comps["plant"].parameters, **plant})
    return dataclasses.replace(sc, components=comps,
                               experiment=dataclasses.replace(sc.experiment, stop=STEPS * H_NS / 1e9))


@pytest.fixture(scope="module")
def exported(fmu_path, tmp_path_factory) -> Path:
    for m in ("HelixPlant", "RpmActuator", "Tracker"):
        fmu_path(m)
    return export_ssp(_short(), tmp_path_factory.mktemp("ssp") / "fig2.ssp",
                      fmu_dir=fmu_path("HelixPlant").parent)


def _ssd(path: Path) -> str:
    with zipfile.ZipFile(path) as z:
        return z.read("SystemStructure.ssd").decode()


def _edit(src: Path, dst: Path, component: str, name: str, value: str) -> Path:
    """A copy of the package ``src`` whose SSD binds ``component``'s parameter ``name`` to ``value``
    (the FMUs inside, and their start values, untouched)."""
    from lxml import etree
    ns = SSD_NAMESPACES
    root = etree.fromstring(_ssd(src).encode())
    [param] = root.xpath(f"ssd:System/ssd:Elements/ssd:Component[@name='{component}']/ssd:ParameterBindings/"
                         f"ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet/ssv:Parameters/"
                         f"ssv:Parameter[@name='{name}']", namespaces=ns)
    next(iter(param)).set("value", value)
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                data = etree.tostring(root, xml_declaration=True, encoding="UTF-8")
            zout.writestr(item, data)
    return dst


def _libcosim(ssp: Path, plant_fmu: Path) -> np.ndarray:
    """The plant's states after each of STEPS steps of libcosim's own SSP run of ``ssp``."""
    ex = CosimExecution.from_ssp_file(str(ssp), step_size=H_NS)
    obs = CosimObserver.create_time_series()
    assert ex.add_observer(obs)
    idx = ex.slave_index_from_instance_name("plant")
    md = {v.name: v.valueReference for v in read_model_description(str(plant_fmu)).modelVariables}
    for s in STATES:
        obs.start_time_series(idx, md[s], CosimVariableType.REAL)
    assert ex.step(STEPS), f"libcosim step failed: {ex.status()}"
    cols = []
    for s in STATES:
        _t, steps, values = obs.time_series_real_samples(idx, md[s], 1, STEPS)
        assert list(steps) == list(range(1, STEPS + 1))
        cols.append(values)
    return np.array(cols, dtype=float).T


def test_each_component_carries_its_values_and_the_system_none(exported):
    text = _ssd(exported)
    from lxml import etree
    root = etree.fromstring(text.encode())
    ns = SSD_NAMESPACES
    assert root.xpath("ssd:System/ssd:ParameterBindings", namespaces=ns) == []
    sc = _short()
    for comp in root.xpath("ssd:System/ssd:Elements/ssd:Component", namespaces=ns):
        names = comp.xpath("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet/"
                           "ssv:Parameters/ssv:Parameter/@name", namespaces=ns)
        assert not [n for n in names if "." in n]
        assert set(sc.components[comp.get("name")].parameters) <= set(names)
        # the schema's order inside a Component: Connectors, then ParameterBindings
        tags = [etree.QName(e).localname for e in comp]
        assert tags.index("Connectors") < tags.index("ParameterBindings")
    assert re.search(r'<ssv:Parameter name="eta2">\s*<ssv:Real value="10.0"', text)
    # fmpy's parameter_set= from the component bindings, with dotted names
    params = {p.name: p.value for p in fmpy_parameter_set(exported).parameters}
    assert float(params["plant.eta2"]) == 10.0 and float(params["actuator.p"]) == 0.075


def test_an_edit_in_the_ssd_changes_a_libcosim_run_as_exporting_it_does(exported, fmu_path, tmp_path):
    plant = fmu_path("HelixPlant")
    eta1 = float(_short().components["plant"].parameters.get("eta1", 5.0))
    edited = _edit(exported, tmp_path / "edited.ssp", "plant", "eta1", repr(2 * eta1))
    as_exported = _libcosim(exported, plant)
    after_edit = _libcosim(edited, plant)
    # the same edit made in the scenario and exported (start values and binding both carry it)
    direct = export_ssp(_short(eta1=2 * eta1), tmp_path / "direct.ssp", fmu_dir=plant.parent)
    reference = _libcosim(direct, plant)
    assert np.all(np.isfinite(after_edit)) and np.abs(as_exported[:, 0]).max() > 0
    scale = np.abs(reference).max(axis=0)
    assert float((np.abs(after_edit - reference).max(axis=0) / scale).max()) <= 1e-12
    # and the edit matters: twice the viscosity, a robot that moves differently
    assert float((np.abs(after_edit - as_exported).max(axis=0) / scale).max()) > 1e-3
    # helixcosim run's loader reads the edit too
    sc = load_ssp(edited, tmp_path / "load")
    assert sc.components["plant"].parameters["eta1"] == 2 * eta1
