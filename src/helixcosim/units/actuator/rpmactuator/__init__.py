"""Physics of the rotating-permanent-magnet (RPM) actuator, without pythonfmu.

* :mod:`rpmactuator.dipole` — point-dipole field, ``H = 3 r̂r̂ᵀ − I`` and the
  rotation-axis map of Eq. 3;
* :mod:`rpmactuator.follower` — the profiled, critically damped follower used by
  the motor and the manipulator, solved in closed form with its sensitivities;
* :mod:`rpmactuator.profiles` — the follower's reference profiles (velocity and position
  commands);
* :mod:`rpmactuator.params` — its parameters (presets) and inputs, and their checks;
* :mod:`rpmactuator.model` — the actuator (magnet, motor, manipulator, modes
  0–3) and its outputs with exact derivatives;
* :mod:`rpmactuator.interface` — the variables (plain rows) the FMU's table is made of.
"""
from __future__ import annotations

from .dipole import (MU0, DipoleGeometryError, dipole_field, field_axis_for_spin_axis, h_inverse,
                     h_matrix, rodrigues, spin_axis_for_field_axis)
from .follower import FollowerState, parabola_response, ramp_response
from .limits import FollowerLimits
from .interface import INPUTS, OUTPUTS, PARAMETERS, STATE_OUTPUTS
from .model import ActuatorState, RpmActuatorModel
from .params import (PRESETS, ActuatorInputError, ActuatorInputs, ActuatorParameterError, ActuatorParams,
                     WorkspaceError)

__all__ = [
    "MU0", "DipoleGeometryError", "dipole_field", "field_axis_for_spin_axis", "h_inverse",
    "h_matrix", "rodrigues", "spin_axis_for_field_axis",
    "FollowerLimits", "FollowerState", "parabola_response", "ramp_response",
    "INPUTS", "OUTPUTS", "PARAMETERS", "STATE_OUTPUTS",
    "PRESETS", "ActuatorInputError", "ActuatorInputs", "ActuatorParameterError", "ActuatorParams",
    "ActuatorState", "RpmActuatorModel", "WorkspaceError",
]
