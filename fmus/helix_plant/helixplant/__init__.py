"""helixplant: 6-DOF resistive-force-theory model of a magnetic helical microrobot.

Pure physics (numpy only, never pythonfmu): geometry, drag, the actuator
magnet's dipole field, the right-hand side g(x, u, λ) with exact Jacobians,
and a fixed-step integrator of the state and its sensitivities
(Venezian & Khalil; see fmus/helix_plant/README.md).
"""
from .geometry import HelixGeometry, discretise
from .drag import local_coefficients, purcell_abd
from .model import (ACTUATOR_PARAMS, PLANT_PARAMS, SENS_PARAMS, STATE_NAMES, EulerSingularityError,
                    PlantModel, PlantParams)
from .simulate import (MAGNET_INPUTS, N_TAN, TANGENT_SEEDS, MagnetState, PlantIntegrator, axial_magnet,
                       radial_magnet, simulate, tangent_magnet, tangent_problems)
from . import gel

__all__ = [
    "HelixGeometry", "discretise", "local_coefficients", "purcell_abd", "ACTUATOR_PARAMS",
    "PLANT_PARAMS", "SENS_PARAMS", "STATE_NAMES", "EulerSingularityError", "PlantModel",
    "PlantParams", "MagnetState", "PlantIntegrator", "axial_magnet", "radial_magnet", "simulate",
    "gel", "N_TAN", "TANGENT_SEEDS", "MAGNET_INPUTS", "tangent_magnet", "tangent_problems",
]
