"""The FMUs' source folders as package data: each holds its slave scripts (``<Model>.py``,
``<Model>3.py``) and README, which ``helixcosim build`` bundles with the physics package
(:mod:`helixcosim.helixplant`, ...) and the glue (:mod:`helixcosim.fmuglue`)."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["source_folder"]


def source_folder(name: str) -> Path:
    """The folder of one FMU's sources (``helix_plant``, ``rpm_actuator``, ``tracker``)."""
    folder = Path(str(resources.files(__name__) / name))
    if not folder.is_dir():
        raise FileNotFoundError(f"the FMU sources {name!r} are not installed with helixcosim "
                                f"(looked in {folder})")
    return folder
