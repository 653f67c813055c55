"""helixcosim orchestrator: builds the FMUs and runs co-simulation studies."""
__version__ = "0.1.0"
