"""``ModelStructure/InitialUnknowns`` tells the truth (issue 13, item 4).

For every FMU, every initial unknown (the outputs) and every start value a host may set in
initialisation mode (parameters and inputs): a fresh instance, the start value perturbed in
initialisation mode, the outputs read there (the glue computes them from the values set so
far), compared with the unperturbed ones.  An output that declares its dependencies must be
moved by exactly the declared ones (by a small and by a large change of each).  An output that
leaves the attribute out may depend on every known, which is always true (a local probe cannot
prove more: an output flat at the default point, such as the tail's fraction past a distant
interface, still depends on the interface).
"""
from __future__ import annotations

import shutil
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from helixcosim.cosim.units import forget_path

MODELS = ("HelixPlant", "RpmActuator", "Tracker")


def declared(fmu: Path) -> dict[str, tuple[str, ...] | None]:
    """Each initial unknown's declared dependencies by name (None: the attribute is absent)."""
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    names = [sv.get("name") for sv in root.find("ModelVariables")]
    out = {}
    for u in root.find("ModelStructure").find("InitialUnknowns"):
        deps = u.get("dependencies")
        out[names[int(u.get("index")) - 1]] = (None if deps is None else
                                               tuple(names[int(i) - 1] for i in deps.split()))
    return out


#: per FMU, two valid values of its String parameters tan{k}_param (units/TANGENTS.md): own Real
#: parameters it accepts as a tangent direction's seed
STRING_VALUES = {"Tracker": ("cam1_sigma", "cam2_fov"), "RpmActuator": ("p", "f"),
                 "HelixPlant": ("eta1", "eta2")}


def perturbed(v, large: bool, model: str = "Tracker") -> object:
    if v.type == "Boolean":
        return not (str(v.start).lower() in ("true", "1"))
    if v.type == "Integer":
        return int(v.start) + 1
    if v.type == "String":  # tan{k}_param: a valid direction (units/TANGENTS.md)
        return STRING_VALUES[model][0 if large else 1]
    x = float(v.start)
    if large:
        return -0.5 * x if x != 0.0 else 1e-2
    return x * (1 + 1e-3) if x != 0.0 else 1e-3


class Probe:
    """Fresh instances of one FMU extracted once; :meth:`outputs` reads the outputs in
    initialisation mode after setting ``values``."""

    def __init__(self, fmu: Path):
        self.md = read_model_description(str(fmu))
        self.dir = tempfile.mkdtemp(prefix="initial_unknowns_")
        extract(str(fmu), self.dir)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.outputs = [v for v in self.md.modelVariables if v.causality == "output"]

    def read(self, values: dict) -> np.ndarray:
        s = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                      modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="probe")
        s.instantiate()
        try:
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
            for name, val in values.items():
                v = self.vars[name]
                {"Real": s.setReal, "Integer": s.setInteger, "Boolean": s.setBoolean,
                 "String": s.setString}[v.type](
                    [v.valueReference], [val])
            got = []
            for o in self.outputs:
                get = {"Real": s.getReal, "Integer": s.getInteger, "Boolean": s.getBoolean}[o.type]
                got.append(float(get([o.valueReference])[0]))
            return np.array(got)
        finally:
            s.freeInstance()
            forget_path(str(Path(self.dir) / "resources"))

    def close(self):
        shutil.rmtree(self.dir, ignore_errors=True)


def moved_by(fmu: Path) -> tuple[dict[str, set[str]], list[str]]:
    """For each output, the start values whose perturbation changes it."""
    p = Probe(fmu)
    try:
        base = p.read({})
        knowns = [v for v in p.md.modelVariables if v.causality in ("parameter", "input")
                  and v.variability != "constant"]
        moved = {o.name: set() for o in p.outputs}
        for k in knowns:
            for large in (False, True):
                got = p.read({k.name: perturbed(k, large, fmu.stem)})
                for o, a, b in zip(p.outputs, base, got):
                    if not (a == b or (np.isnan(a) and np.isnan(b))):
                        moved[o.name].add(k.name)
        return moved, [k.name for k in knowns]
    finally:
        p.close()


@pytest.mark.parametrize("model", MODELS)
def test_initial_unknowns_declare_what_moves_them(model, fmu_path):
    fmu = fmu_path(model)
    decl = declared(fmu)
    moved, knowns = moved_by(fmu)
    assert set(decl) == set(moved)  # every output is an initial unknown
    wrong = [f"{name}: declares {sorted(deps)}, moved by {sorted(moved[name])}"
             for name, deps in decl.items() if deps is not None and set(deps) != moved[name]]
    assert not wrong, "\n".join(wrong)
    # the declarations are not vacuous: the plant's velocity depends on the magnet and the oil
    if model == "HelixPlant":
        assert {"magnet_z", "eta1"} <= moved["vx"] and decl["vx"] is None
        assert decl["x"] == ("x0",) and decl["tan0_x"] == () and decl["n_rhs"] == ()
    if model == "RpmActuator":
        assert "p" in moved["magnet_z"]
