"""The actuator's variables, declared once.

The FMU slave (``RpmActuator.py``), the README tables and the tests read these
tables; nothing else lists the variables.  Units are FMI unit names (keys of the
glue's ``SI_UNITS``).  The tangent variables ``tan{k}_*`` (``units/TANGENTS.md``) are the
slave's, from the glue's tangent protocol; :data:`TANGENT_SEEDS` are the parameters that may
seed a direction.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "Signal",
    "PARAMETERS",
    "INPUTS",
    "OUTPUTS",
    "STATE_OUTPUTS",
    "markdown_table",
    "TANGENT_SEEDS",
]


@dataclass(frozen=True)
class Signal:
    """One variable of the actuator.

    Attributes
    ----------
    name : str
    unit : str
        FMI unit name ("1" when dimensionless or not representable; "" for none: the
        tangents, whose unit depends on the parameter of their direction).
    description : str
    start : float, int or bool
        Default (parameters, inputs) or initial value (outputs).
    type : {"Real", "Integer", "Boolean", "String"}
    """

    name: str
    unit: str
    description: str
    start: float | int | bool = 0.0
    type: str = "Real"


_XYZ = ("x", "y", "z")

PARAMETERS: tuple[Signal, ...] = (
    Signal("mode", "1", "0 = direct commands (inputs), 1 = open-loop radial travel along +x, "
           "2 = ideal radial control (positions are the offset from the robot), "
           "3 = ideal axial control (offset from the robot, spin axis towards the robot)",
           2, "Integer"),
    Signal("preset", "1", "0 = none; 1 = paper experiment p = 7.5 cm, f = 3 Hz, "
           "travel 2.71 mm/s; 2 = p = 8.2 cm, f = 2 Hz, travel 2.5 mm/s (overrides p, f, "
           "travel_speed)", 0, "Integer"),
    Signal("moment", "A.m2", "dipole moment magnitude of the magnet (N45 disk 35 x 20 mm), "
           "perpendicular to its spin axis", 18.89),
    Signal("f", "Hz", "nominal rotation frequency of the magnet (after the gearbox); signed", 3.0),
    Signal("p", "m", "distance magnet - robot line (mode 1) or robot centre (modes 2, 3)", 0.075),
    *(Signal(f"offset_{c}", "1", f"{c} component of the direction from the robot to the magnet "
             "(normalised; modes 1-3)", s) for c, s in zip(_XYZ, (0.0, 0.0, 1.0))),
    Signal("spin_sign", "1", "+1 or -1, modes 1-3: the field at the robot turns about "
           "spin_sign*x (modes 1, 2: the magnet spins about -spin_sign*x, radial) or about "
           "spin_sign*(-offset) (mode 3: so does the magnet, axial)", 1, "Integer"),
    Signal("phase0", "rad", "initial magnet phase (0: moment along the reference direction)", 0.0),
    Signal("gear_ratio", "1", "planetary gearbox ratio, motor turns per magnet turn", 3.7),
    Signal("motor_wn", "rad/s", "natural frequency of the critically damped position loop "
           "(magnet phase follows its profile as wn^2/(s+wn)^2)", 2.0 * math.pi * 20.0),
    Signal("motor_speed_max", "rad/s", "motor-side speed limit (5000 rpm)",
           5000.0 * 2.0 * math.pi / 60.0),
    Signal("motor_acc_max", "rad/s2", "motor-side acceleration limit (10000 rpm/s)",
           10000.0 * 2.0 * math.pi / 60.0),
    Signal("use_f_cmd", "1", "false: the magnet turns at f; true: it follows the input f_cmd "
           "(starting from f)", False, "Boolean"),
    Signal("start_at_rest", "1", "false: at t = 0 the magnet already spins at f (and, in mode 1, "
           "travels) in steady state; true: both start at rest and accelerate within the limits",
           False, "Boolean"),
    Signal("travel_speed", "m/s", "mode 1: commanded speed of the magnet along +x", 2.71e-3),
    Signal("arm_wn", "rad/s", "natural frequency of the critically damped Cartesian "
           "tracking loop of the manipulator (per axis)", 2.0 * math.pi * 2.0),
    Signal("arm_v_max", "m/s", "manipulator speed limit per Cartesian axis", 0.25),
    Signal("arm_a_max", "m/s2", "manipulator acceleration limit per Cartesian axis", 1.0),
    Signal("axis_tau", "s", "mode 0: time constant of the spin-axis reorientation "
           "(first-order geodesic lag)", 0.1),
    Signal("cmd_kind", "1", "mode 0: 0 = velocity commands vel_cmd_*, 1 = position commands "
           "pos_cmd_*", 0, "Integer"),
    Signal("axis_from_field", "1", "mode 0: false: spin axis from axis_cmd_*; true: from the "
           "wanted field axis field_axis_* at the robot (Eq. 3)", False, "Boolean"),
    *(Signal(f"magnet0_{c}", "m", f"mode 0: initial magnet position, {c}", s)
      for c, s in zip(_XYZ, (0.0, 0.0, 0.075))),
    *(Signal(f"axis0_{c}", "1", f"mode 0: initial spin axis (normalised), {c}", s)
      for c, s in zip(_XYZ, (1.0, 0.0, 0.0))),
    *(Signal(f"robot0_{c}", "m", f"mode 1: a point of the robot's line (its start), {c}", 0.0)
      for c in _XYZ),
    *(Signal(f"ws_{c}{b}", "m", f"workspace box of the magnet centre, {b} {c}", s)
      for c in _XYZ for b, s in (("min", -0.5), ("max", 0.5))),
)

INPUTS: tuple[Signal, ...] = (
    Signal("f_cmd", "Hz", "commanded magnet rotation frequency (used when use_f_cmd)", 3.0),
    *(Signal(f"pos_cmd_{c}", "m", f"mode 0, cmd_kind 1: commanded magnet position, {c}", s)
      for c, s in zip(_XYZ, (0.0, 0.0, 0.075))),
    *(Signal(f"vel_cmd_{c}", "m/s", f"mode 0, cmd_kind 0: commanded magnet velocity, {c}", 0.0)
      for c in _XYZ),
    *(Signal(f"axis_cmd_{c}", "1", f"mode 0: commanded spin axis (normalised), {c}", s)
      for c, s in zip(_XYZ, (1.0, 0.0, 0.0))),
    *(Signal(f"field_axis_{c}", "1", f"mode 0, axis_from_field: wanted field rotation axis at "
             f"the robot, {c}", s) for c, s in zip(_XYZ, (1.0, 0.0, 0.0))),
    *(Signal(f"robot_{c}", "m", f"robot position (mode 0 field-axis target; modes 2, 3 "
             f"workspace check), {c}", 0.0) for c in _XYZ),
)

#: the 12 outputs the plant consumes (fixed contract)
STATE_OUTPUTS: tuple[Signal, ...] = (
    *(Signal(f"magnet_{c}", "m", f"magnet position {c} (modes 2, 3: offset from the robot "
             "centre of mass)", 0.0) for c in _XYZ),
    *(Signal(f"magnet_v{c}", "m/s", f"magnet velocity {c} (rate of magnet_{c})", 0.0)
      for c in _XYZ),
    *(Signal(f"magnet_m{c}", "A.m2", f"dipole moment of the magnet, lab frame, {c}", 0.0)
      for c in _XYZ),
    *(Signal(f"magnet_w{c}", "rad/s", f"angular velocity of the magnet, lab frame, {c}", 0.0)
      for c in _XYZ),
)

OUTPUTS: tuple[Signal, ...] = (
    *STATE_OUTPUTS,
    *(Signal(f"magnet_a{c}", "m/s2", f"magnet acceleration {c}", 0.0) for c in _XYZ),
    *(Signal(f"spin_axis_{c}", "1", f"unit spin axis of the magnet, lab frame, {c}", 0.0)
      for c in _XYZ),
    Signal("magnet_phase", "rad", "magnet rotation angle about its spin axis", 0.0),
    Signal("magnet_rate", "rad/s", "magnet rotation rate about its spin axis", 0.0),
    Signal("motor_rate", "rad/s", "motor-side rotation rate (gear_ratio * magnet_rate)", 0.0),
    Signal("motor_acc", "rad/s2", "motor-side angular acceleration", 0.0),
    Signal("b_ref", "T", "1x dipole field mu0*moment/(4*pi*p^3) at the distance p", 0.0),
)


def markdown_table(signals: tuple[Signal, ...], causality: str) -> str:
    """A Markdown table of ``signals`` (for the README)."""
    rows = ["| name | causality | type | unit | default | description |",
            "|---|---|---|---|---|---|"]
    for s in signals:
        start = "" if causality == "output" else (
            f"{s.start:.10g}" if isinstance(s.start, float) else str(s.start).lower())
        rows.append(f"| `{s.name}` | {causality} | {s.type} | {s.unit} | {start} | "
                    f"{s.description} |")
    return "\n".join(rows)


# ---------------------------------------------------------------- tangents (units/TANGENTS.md)
#: the Real parameters that may seed a direction (``tan{k}_param``; ``offset_x`` not in the
#: radial modes 1, 2, where the offset must stay perpendicular to x)
TANGENT_SEEDS: tuple[str, ...] = (
    "f", "p", "moment", "phase0", "gear_ratio", "motor_wn", "motor_speed_max", "motor_acc_max",
    "travel_speed", "arm_wn", "arm_v_max", "arm_a_max", "axis_tau",
    *(f"magnet0_{c}" for c in _XYZ), *(f"robot0_{c}" for c in _XYZ), *(f"axis0_{c}" for c in _XYZ),
    *(f"offset_{c}" for c in _XYZ),
    *(f"ws_{c}{b}" for c in _XYZ for b in ("min", "max")),
)
