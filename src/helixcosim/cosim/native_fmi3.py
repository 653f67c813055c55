"""The FMI 3.0 model description of the native plant (HelixPlantNative3): the pythonfmu3
HelixPlant3's (the same variable table, value references, units, ModelStructure and its
independent variable ``time``, value reference :data:`TIME_VR`), with the native model's name,
instantiation token and capabilities (``needsExecutionTool="false"``)."""
from __future__ import annotations

from xml.etree.ElementTree import tostring

__all__ = ["model_description_xml3", "time_value_reference", "as_native"]


def _helixplant3_xml():
    from pythonfmu3.builder import get_model_description
    from helixcosim.units import source_folder
    _, root = get_model_description(source_folder("plant") / "HelixPlant3.py",
                                    "_helixcosim_native_md_HelixPlant3")
    return root


def time_value_reference(root=None) -> int:
    """The value reference of the independent variable ``time`` in the FMI 3 description."""
    root = _helixplant3_xml() if root is None else root
    for node in root.find("ModelVariables"):
        if node.get("causality") == "independent":
            return int(node.get("valueReference"))
    raise ValueError("the FMI 3 model description has no independent variable")


def as_native(root, model: str, token_attribute: str, token: str):
    """Make the pythonfmu plant's model description ``root`` (FMI 2 or 3) the native plant's: its
    model name and identifier, its GUID / instantiation token (``token_attribute``), the generation
    tool, ``needsExecutionTool="false"``; returns the ``CoSimulation`` element."""
    from helixcosim import __version__
    root.set("modelName", model)
    root.set(token_attribute, token)
    root.set("generationTool", f"helixcosim {__version__} (native C plant)")
    cs = root.find("CoSimulation")
    cs.set("modelIdentifier", model)
    cs.set("needsExecutionTool", "false")
    return cs


def model_description_xml3(guid: str, model: str) -> bytes:
    root = _helixplant3_xml()
    cs = as_native(root, model, "instantiationToken", guid)
    cs.set("canGetAndSetFMUState", "true")
    cs.set("canSerializeFMUState", "true")
    cs.set("canHandleVariableCommunicationStepSize", "true")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="utf-8")
