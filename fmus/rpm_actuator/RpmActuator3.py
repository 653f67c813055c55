"""RpmActuator3: the FMI 3.0 co-simulation variant of the RpmActuator FMU (pythonfmu3).

The FMI 2 slave :class:`RpmActuator` (the script ``RpmActuator.py``, bundled next to this one)
driven through :class:`helixcosim.fmuglue.fmi3.Fmi3TableSlave`: the same variables, value
references, physics and results; only the FMI layer differs.  Built by
``helixcosim build --fmi 3`` (see ``orchestrator/build.py``).
"""
from __future__ import annotations

import sys
from pathlib import Path

from pythonfmu3 import Fmi3Slave

try:  # the glue this FMU bundles; the installed one in process
    from rpmactuator_fmuglue import fmi3
except ImportError:
    _glue = sys.modules.get("rpmactuator_fmuglue")
    _mine = Path(__file__).resolve().parent / "rpmactuator_fmuglue"
    if _glue is not None and _mine.is_dir():  # the glue of an earlier extraction whose folder is
        _glue.__path__.append(str(_mine))      # gone (FMI 2 and 3 share it): this FMU's copy too
        from rpmactuator_fmuglue import fmi3
    else:
        from helixcosim.fmuglue import fmi3


class RpmActuator3(fmi3.Fmi3TableSlave, Fmi3Slave):  # Fmi3Slave named for pythonfmu3's class finder
    """Rotating permanent magnet on a manipulator (FMI 3.0)."""

    FMI2_CLASS = fmi3.fmi2_slave_class("RpmActuator", __file__)
