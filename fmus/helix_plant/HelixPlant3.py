"""HelixPlant3: the FMI 3.0 co-simulation variant of the HelixPlant FMU (pythonfmu3).

The FMI 2 slave :class:`HelixPlant` (the script ``HelixPlant.py``, bundled next to this one)
driven through :class:`helixcosim.fmuglue.fmi3.Fmi3TableSlave`: the same variables, value
references, physics and results; only the FMI layer differs.  Built by
``helixcosim build --fmi 3`` (see ``orchestrator/build.py``).
"""
from __future__ import annotations

import sys
from pathlib import Path

from pythonfmu3 import Fmi3Slave

try:  # the glue this FMU bundles; the installed one in process
    from helixplant_fmuglue import fmi3
except ImportError:
    _glue = sys.modules.get("helixplant_fmuglue")
    _mine = Path(__file__).resolve().parent / "helixplant_fmuglue"
    if _glue is not None and _mine.is_dir():  # the glue of an earlier extraction whose folder is
        _glue.__path__.append(str(_mine))      # gone (FMI 2 and 3 share it): this FMU's copy too
        from helixplant_fmuglue import fmi3
    else:
        from helixcosim.fmuglue import fmi3


class HelixPlant3(fmi3.Fmi3TableSlave, Fmi3Slave):  # Fmi3Slave named for pythonfmu3's class finder
    """Helical microrobot in two media driven by a rotating permanent magnet (FMI 3.0)."""

    FMI2_CLASS = fmi3.fmi2_slave_class("HelixPlant", __file__)
