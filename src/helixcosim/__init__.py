"""helixcosim: FMI co-simulation of magnetically driven helical microrobots.

Its sub-packages are its layers: :mod:`helixcosim.units` (the FMUs' code: slave scripts, the
pure physics packages and the shared slave glue), :mod:`helixcosim.cosim` (one run: scenario,
build, units, master), :mod:`helixcosim.studies` (many runs), :mod:`helixcosim.control` (closed
loop), :mod:`helixcosim.analysis` (a run's figures) and :mod:`helixcosim.paper` (the paper's
reproduction); :mod:`helixcosim.cli` is the ``helixcosim`` command.
"""
__version__ = "0.1.0"
