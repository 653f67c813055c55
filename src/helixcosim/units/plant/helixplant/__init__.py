"""helixplant: 6-DOF resistive-force-theory model of a magnetic helical microrobot.

Pure physics (numpy only, never pythonfmu): geometry, drag, the actuator
magnet's dipole field, the right-hand side g(x, u, λ) with exact Jacobians,
and an integrator of the state and its tangents
(Venezian & Khalil; see units/plant/README.md).
"""
from .geometry import HelixGeometry, discretise
from .drag import local_coefficients, purcell_abd
from .model import (ACTUATOR_PARAMS, PLANT_PARAMS, SENS_PARAMS, STATE_NAMES, EulerSingularityError,
                    PlantModel, PlantParams)
from .simulate import (MAGNET_INPUTS, TANGENT_SEEDS, MagnetState, PlantIntegrator, axial_magnet,
                       radial_magnet, seeded_magnet, simulate, tangent_magnet, ToleranceError)
from . import gel

__all__ = [
    "HelixGeometry", "discretise", "local_coefficients", "purcell_abd", "ACTUATOR_PARAMS",
    "PLANT_PARAMS", "SENS_PARAMS", "STATE_NAMES", "EulerSingularityError", "PlantModel",
    "PlantParams", "MagnetState", "PlantIntegrator", "axial_magnet", "radial_magnet", "simulate",
    "gel", "TANGENT_SEEDS", "MAGNET_INPUTS", "seeded_magnet", "tangent_magnet", "ToleranceError",
]
