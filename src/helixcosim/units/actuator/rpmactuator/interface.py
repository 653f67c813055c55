"""The actuator's variables, declared once, as plain rows ``(name, unit, description, start, type)``.

The FMU slave (``RpmActuator.py``) makes them its variable table (the glue's ``Var``, with
their value references), the README's variables are generated from that table, and the
model reads the names, defaults and types here; nothing else lists the variables.  Units are
FMI unit names (keys of the glue's ``SI_UNITS``).  The tangent variables ``tan{k}_*`` (``units/TANGENTS.md``) are the
slave's, from the glue's tangent protocol; :data:`TANGENT_SEEDS` are the parameters that may
seed a direction.
"""
from __future__ import annotations

import math

__all__ = ["PARAMETERS", "INPUTS", "OUTPUTS", "STATE_OUTPUTS", "TANGENT_SEEDS"]


def _row(name: str, unit: str, description: str, start: float | int | bool = 0.0,
         type: str = "Real") -> tuple:
    """One variable of the actuator as a plain row ``(name, unit, description, start, type)``.

    ``unit`` is an FMI unit name ("1" when dimensionless or not representable); ``start`` the
    default (parameters, inputs) or initial value (outputs); ``type`` one of "Real",
    "Integer", "Boolean", "String".  The slave script makes the rows the glue's ``Var``
    (``from_rows``); this package imports nothing of the glue (see ARCHITECTURE.md)."""
    return (name, unit, description, start, type)


_XYZ = ("x", "y", "z")

PARAMETERS: tuple[tuple, ...] = (
    _row("mode", "1", "0 = direct commands (inputs), 1 = open-loop radial travel along +x, "
           "2 = ideal radial control (positions are the offset from the robot), "
           "3 = ideal axial control (offset from the robot, spin axis towards the robot)",
           2, "Integer"),
    _row("preset", "1", "0 = none; 1 = paper experiment p = 7.5 cm, f = 3 Hz, "
           "travel 2.71 mm/s; 2 = p = 8.2 cm, f = 2 Hz, travel 2.5 mm/s (overrides p, f, "
           "travel_speed)", 0, "Integer"),
    _row("moment", "A.m2", "dipole moment magnitude of the magnet (N45 disk 35 x 20 mm), "
           "perpendicular to its spin axis", 18.89),
    _row("f", "Hz", "nominal rotation frequency of the magnet (after the gearbox); signed", 3.0),
    _row("p", "m", "distance magnet - robot line (mode 1) or robot centre (modes 2, 3)", 0.075),
    *(_row(f"offset_{c}", "1", f"{c} component of the direction from the robot to the magnet "
             "(normalised; modes 1-3)", s) for c, s in zip(_XYZ, (0.0, 0.0, 1.0))),
    _row("spin_sign", "1", "+1 or -1, modes 1-3: the field at the robot turns about "
           "spin_sign*x (modes 1, 2: the magnet spins about -spin_sign*x, radial) or about "
           "spin_sign*(-offset) (mode 3: so does the magnet, axial)", 1, "Integer"),
    _row("phase0", "rad", "initial magnet phase (0: moment along the reference direction)", 0.0),
    _row("gear_ratio", "1", "planetary gearbox ratio, motor turns per magnet turn", 3.7),
    _row("motor_wn", "rad/s", "natural frequency of the critically damped position loop "
           "(magnet phase follows its profile as wn^2/(s+wn)^2)", 2.0 * math.pi * 20.0),
    _row("motor_speed_max", "rad/s", "motor-side speed limit (5000 rpm)",
           5000.0 * 2.0 * math.pi / 60.0),
    _row("motor_acc_max", "rad/s2", "motor-side acceleration limit (10000 rpm/s)",
           10000.0 * 2.0 * math.pi / 60.0),
    _row("use_f_cmd", "1", "false: the magnet turns at f; true: it follows the input f_cmd "
           "(starting from f)", False, "Boolean"),
    _row("start_at_rest", "1", "false: at t = 0 the magnet already spins at f (and, in mode 1, "
           "travels) in steady state; true: both start at rest and accelerate within the limits",
           False, "Boolean"),
    _row("travel_speed", "m/s", "mode 1: commanded speed of the magnet along +x", 2.71e-3),
    _row("arm_wn", "rad/s", "natural frequency of the critically damped Cartesian "
           "tracking loop of the manipulator (per axis)", 2.0 * math.pi * 2.0),
    _row("arm_v_max", "m/s", "manipulator speed limit per Cartesian axis", 0.25),
    _row("arm_a_max", "m/s2", "manipulator acceleration limit per Cartesian axis", 1.0),
    _row("axis_tau", "s", "mode 0: time constant of the spin-axis reorientation "
           "(first-order geodesic lag)", 0.1),
    _row("cmd_kind", "1", "mode 0: 0 = velocity commands vel_cmd_*, 1 = position commands "
           "pos_cmd_*", 0, "Integer"),
    _row("axis_from_field", "1", "mode 0: false: spin axis from axis_cmd_*; true: from the "
           "wanted field axis field_axis_* at the robot (Eq. 3)", False, "Boolean"),
    *(_row(f"magnet0_{c}", "m", f"mode 0: initial magnet position, {c}", s)
      for c, s in zip(_XYZ, (0.0, 0.0, 0.075))),
    *(_row(f"axis0_{c}", "1", f"mode 0: initial spin axis (normalised), {c}", s)
      for c, s in zip(_XYZ, (1.0, 0.0, 0.0))),
    *(_row(f"robot0_{c}", "m", f"mode 1: a point of the robot's line (its start), {c}", 0.0)
      for c in _XYZ),
    *(_row(f"ws_{c}{b}", "m", f"workspace box of the magnet centre, {b} {c}", s)
      for c in _XYZ for b, s in (("min", -0.5), ("max", 0.5))),
)

INPUTS: tuple[tuple, ...] = (
    _row("f_cmd", "Hz", "commanded magnet rotation frequency (used when use_f_cmd)", 3.0),
    *(_row(f"pos_cmd_{c}", "m", f"mode 0, cmd_kind 1: commanded magnet position, {c}", s)
      for c, s in zip(_XYZ, (0.0, 0.0, 0.075))),
    *(_row(f"vel_cmd_{c}", "m/s", f"mode 0, cmd_kind 0: commanded magnet velocity, {c}", 0.0)
      for c in _XYZ),
    *(_row(f"axis_cmd_{c}", "1", f"mode 0: commanded spin axis (normalised), {c}", s)
      for c, s in zip(_XYZ, (1.0, 0.0, 0.0))),
    *(_row(f"field_axis_{c}", "1", f"mode 0, axis_from_field: wanted field rotation axis at "
             f"the robot, {c}", s) for c, s in zip(_XYZ, (1.0, 0.0, 0.0))),
    *(_row(f"robot_{c}", "m", f"robot position (mode 0 field-axis target; modes 2, 3 "
             f"workspace check), {c}", 0.0) for c in _XYZ),
)

#: the 12 outputs the plant consumes (fixed contract)
STATE_OUTPUTS: tuple[tuple, ...] = (
    *(_row(f"magnet_{c}", "m", f"magnet position {c} (modes 2, 3: offset from the robot "
             "centre of mass)", 0.0) for c in _XYZ),
    *(_row(f"magnet_v{c}", "m/s", f"magnet velocity {c} (rate of magnet_{c})", 0.0)
      for c in _XYZ),
    *(_row(f"magnet_m{c}", "A.m2", f"dipole moment of the magnet, lab frame, {c}", 0.0)
      for c in _XYZ),
    *(_row(f"magnet_w{c}", "rad/s", f"angular velocity of the magnet, lab frame, {c}", 0.0)
      for c in _XYZ),
)

OUTPUTS: tuple[tuple, ...] = (
    *STATE_OUTPUTS,
    *(_row(f"magnet_a{c}", "m/s2", f"magnet acceleration {c}", 0.0) for c in _XYZ),
    *(_row(f"spin_axis_{c}", "1", f"unit spin axis of the magnet, lab frame, {c}", 0.0)
      for c in _XYZ),
    _row("magnet_phase", "rad", "magnet rotation angle about its spin axis", 0.0),
    _row("magnet_rate", "rad/s", "magnet rotation rate about its spin axis", 0.0),
    _row("motor_rate", "rad/s", "motor-side rotation rate (gear_ratio * magnet_rate)", 0.0),
    _row("motor_acc", "rad/s2", "motor-side angular acceleration", 0.0),
    _row("b_ref", "T", "1x dipole field mu0*moment/(4*pi*p^3) at the distance p", 0.0),
)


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
