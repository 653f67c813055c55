"""The co-simulation units' code: one sub-package per FMU (``plant``, ``actuator``, ``tracker``), each
with its slave scripts (``<Model>.py``, ``<Model>3.py``), README and pure physics package
(:mod:`helixcosim.units.plant.helixplant`, ...), and the slave glue they share
(:mod:`helixcosim.units.glue`); ``helixcosim build`` bundles them into FMUs.  TANGENTS.md and
OUTCOMES.md beside this file are the units' contracts."""
from __future__ import annotations

import importlib.util
import sys
from importlib import resources
from pathlib import Path

__all__ = ["SLAVE_FOLDERS", "source_folder", "slave_class"]

#: the pythonfmu models and the folder (sub-package) of each
SLAVE_FOLDERS = {"HelixPlant": "plant", "RpmActuator": "actuator", "Tracker": "tracker"}
_SLAVES: dict[str, type] = {}


def source_folder(name: str) -> Path:
    """The folder of one FMU's sources (``plant``, ``actuator``, ``tracker``)."""
    folder = Path(str(resources.files(__name__) / name))
    if not folder.is_dir():
        raise FileNotFoundError(f"the FMU sources {name!r} are not installed with helixcosim "
                                f"(looked in {folder})")
    return folder


def slave_class(model: str) -> type:
    """The pythonfmu slave class ``model`` (a key of :data:`SLAVE_FOLDERS`), imported from its
    script once per process (under the module name ``_helixcosim_slave_<model>``, as the FMU's
    script is run, not as a module of this package)."""
    if model not in _SLAVES:
        if model not in SLAVE_FOLDERS:
            raise KeyError(f"{model!r} is not a pythonfmu model of helixcosim ({', '.join(SLAVE_FOLDERS)})")
        script = source_folder(SLAVE_FOLDERS[model]) / f"{model}.py"
        mod_name = f"_helixcosim_slave_{model}"
        spec = importlib.util.spec_from_file_location(mod_name, script)
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module
        spec.loader.exec_module(module)
        _SLAVES[model] = getattr(module, model)
    return _SLAVES[model]
