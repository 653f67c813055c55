"""Tracker3: the FMI 3.0 co-simulation variant of the Tracker FMU (pythonfmu3).

The FMI 2 slave :class:`Tracker` (the script ``Tracker.py``, bundled next to this one) driven
through :class:`helixcosim.units.glue.fmi3.Fmi3TableSlave`: the same variables, value references,
camera models and results; only the FMI layer differs.  Built by ``helixcosim build --fmi 3``
(see :mod:`helixcosim.cosim.build`).
"""
from __future__ import annotations

from pythonfmu3 import Fmi3Slave

try:  # inside the FMU: the glue it bundles
    import camtracker_fmuglue as _glue
except ModuleNotFoundError as _exc:  # in process: the installed package
    if _exc.name != "camtracker_fmuglue":
        raise  # the bundled glue failed to import: say why
    from helixcosim.units import glue as _glue
fmi3 = _glue.load_fmi3(__file__)


class Tracker3(fmi3.Fmi3TableSlave, Fmi3Slave):  # Fmi3Slave named for pythonfmu3's class finder
    """Two-camera tracker of the helical robot's position and axis (FMI 3.0)."""

    FMI2_CLASS = fmi3.fmi2_slave_class("Tracker", __file__)
