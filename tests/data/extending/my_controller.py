"""A controller: a python-control system from the tracked errors to the field-axis angles."""
import control as ct

from helixcosim.control.controllers import ControllerUnit


def proportional(dt, values=None):
    """``--controller my_controller:proportional``: called with the unit's step dt [s] (and, in a unit, its parameter values).
    Signal labels name the inputs (SIGNALS: e_y [m], e_z [m]) and outputs (COMMANDS: yaw, pitch [rad])."""
    return ct.ss([], [], [], [[-2.0, 0.0], [0.0, 2.0]], inputs=["e_y", "e_z"], outputs=["yaw", "pitch"])


class ProportionalUnit(ControllerUnit):
    """The same system as a unit class: ``fmu = "python:my_controller:ProportionalUnit"``."""

    model = "ProportionalUnit"
    system = staticmethod(proportional)   # or a system itself; a callable gets (dt, values)
    inputs = ("e_y", "e_z")
    outputs_ = ("yaw", "pitch")
