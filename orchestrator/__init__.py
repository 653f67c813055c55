"""helixcosim: FMI co-simulation of magnetically driven helical microrobots.

The orchestrator's modules (build, master, scenario, study, sensitivity, gsa, closed loop, ...)
are this package's modules; the physics packages are its sub-packages :mod:`helixcosim.helixplant`,
:mod:`helixcosim.rpmactuator` and :mod:`helixcosim.camtracker`, the FMUs' shared slave glue is
:mod:`helixcosim.fmuglue`, and the FMUs' slave scripts are package data of :mod:`helixcosim.fmus`.
"""
__version__ = "0.1.0"
