"""What the actuator is given: its parameters and inputs, by their FMU names, and their checks.

:class:`ActuatorParams` (all parameters, with the :data:`PRESETS` of the paper's experiments and
:meth:`~ActuatorParams.problems`), :class:`ActuatorInputs` (the inputs, checked finite), the
errors the model raises for what it refuses, and :func:`mode_seed_problems` (the seeds a mode
cannot take).  The names, defaults and types are those of :mod:`rpmactuator.interface`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np
from numpy.typing import NDArray

from .dipole import unit
from .interface import INPUTS, PARAMETERS

__all__ = ["PRESETS", "ActuatorParameterError", "ActuatorInputError", "WorkspaceError", "ActuatorParams",
           "ActuatorInputs", "mode_seed_problems"]

_XYZ = ("x", "y", "z")

#: presets: the paper's experiments (§4.2, Figs. 7-8).  The end-effector speed was
#: "adjusted experimentally" and not published; the robot's measured maximum speed
#: in oil stands in for it.
PRESETS: dict[int, dict[str, float]] = {
    1: {"p": 0.075, "f": 3.0, "travel_speed": 2.71e-3},
    2: {"p": 0.082, "f": 2.0, "travel_speed": 2.5e-3},
}



class ActuatorParameterError(ValueError):
    """Parameters the actuator refuses; the message names every problem."""


class ActuatorInputError(ValueError):
    """An input the actuator refuses; the message names the input and its value."""


class WorkspaceError(ActuatorInputError):
    """The magnet would leave its workspace box."""


_PARAM_DEFAULTS = {name: start for name, _, _, start, _ in PARAMETERS}
_PARAM_TYPES = {name: typ for name, _, _, _, typ in PARAMETERS}
_CONV: dict[str, Callable[[Any], Any]] = {"Real": float, "Integer": int, "Boolean": bool}


@dataclass(frozen=True)
class ActuatorParams:
    """All parameters, by their FMU names (see :data:`rpmactuator.interface.PARAMETERS`).

    Build with :meth:`from_mapping`; :meth:`problems` lists what is wrong and
    :meth:`effective` applies the preset.
    """

    values: Mapping[str, Any] = field(default_factory=lambda: dict(_PARAM_DEFAULTS))

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any] | None = None,
                     **overrides: Any) -> "ActuatorParams":
        """Defaults updated with the parameters found in ``mapping`` and with ``overrides``.

        Names in ``mapping`` that are not parameters are ignored (it may be an
        FMU's whole variable table); unknown names in ``overrides`` are refused.

        Raises
        ------
        ActuatorParameterError
            For an unknown name in ``overrides``.
        """
        vals = dict(_PARAM_DEFAULTS)
        if mapping is not None:
            vals.update({k: x for k, x in mapping.items() if k in _PARAM_TYPES})
        for k, x in overrides.items():
            if k not in _PARAM_TYPES:
                raise ActuatorParameterError(f"unknown parameter {k!r}")
            vals[k] = x
        for k in vals:
            vals[k] = _CONV[_PARAM_TYPES[k]](vals[k])
        return cls(vals)

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def vec(self, prefix: str) -> NDArray[np.float64]:
        """The three parameters ``<prefix>x, <prefix>y, <prefix>z`` as an array, shape (3,)."""
        return np.array([self.values[prefix + c] for c in _XYZ], dtype=float)

    def effective(self) -> dict[str, Any]:
        """Parameter values with the preset applied."""
        vals = dict(self.values)
        vals.update(PRESETS.get(int(vals["preset"]), {}))
        return vals

    def problems(self) -> list[str]:
        """Everything wrong with these parameters, each naming the variable and value."""
        v = self.values
        out: list[str] = []
        for name, typ in _PARAM_TYPES.items():
            if typ == "Real" and not math.isfinite(v[name]):
                out.append(f"{name} = {v[name]!r} is not finite")
        if out:
            return out

        def choice(name: str, allowed: tuple[int, ...]) -> None:
            if v[name] not in allowed:
                out.append(f"{name} = {v[name]!r} is not one of {allowed}")

        choice("mode", (0, 1, 2, 3))
        choice("preset", (0, *PRESETS))
        choice("spin_sign", (-1, 1))
        choice("cmd_kind", (0, 1))
        eff = self.effective()
        for name in ("moment", "p", "gear_ratio", "motor_wn", "motor_speed_max", "motor_acc_max",
                     "arm_wn", "arm_v_max", "arm_a_max", "axis_tau"):
            x = eff[name]
            if not x > 0.0:
                src = f" (from preset {v['preset']})" if name in PRESETS.get(v["preset"], {}) else ""
                out.append(f"{name} = {x!r}{src} must be > 0")
        if out:
            return out
        motor_speed = abs(2.0 * math.pi * eff["f"]) * eff["gear_ratio"]
        if motor_speed > eff["motor_speed_max"]:
            out.append(f"f = {eff['f']!r} Hz needs a motor speed of {motor_speed:.6g} rad/s "
                       f"(gear_ratio {eff['gear_ratio']!r}) above motor_speed_max = "
                       f"{eff['motor_speed_max']!r} rad/s")
        mode = v["mode"]
        off = self.vec("offset_")
        if not np.linalg.norm(off) > 0.0:
            out.append(f"offset_x/y/z = {off.tolist()!r} has no direction")
        elif mode in (1, 2) and abs(unit(off)[0]) > 1e-9:
            out.append(f"offset_x/y/z = {off.tolist()!r} is not perpendicular to x, "
                       f"as the radial mode {mode} needs")
        for c in _XYZ:
            lo, hi = v[f"ws_{c}min"], v[f"ws_{c}max"]
            if not lo < hi:
                out.append(f"ws_{c}min = {lo!r} must be < ws_{c}max = {hi!r}")
        if mode == 1 and abs(eff["travel_speed"]) > eff["arm_v_max"]:
            out.append(f"travel_speed = {eff['travel_speed']!r} m/s exceeds arm_v_max = "
                       f"{eff['arm_v_max']!r} m/s")
        if mode == 0:
            if not np.linalg.norm(self.vec("axis0_")) > 0.0:
                out.append(f"axis0_x/y/z = {self.vec('axis0_').tolist()!r} has no direction")
        if out:
            return out
        lo = np.array([v[f"ws_{c}min"] for c in _XYZ])
        hi = np.array([v[f"ws_{c}max"] for c in _XYZ])
        if mode == 0:
            start, label = self.vec("magnet0_"), "magnet0"
        elif mode == 1:
            start, label = self.vec("robot0_") + eff["p"] * unit(off), "robot0 + p*offset"
        else:
            start, label = None, ""
        if start is not None:
            for i, c in enumerate(_XYZ):
                if not lo[i] <= start[i] <= hi[i]:
                    out.append(f"{label}: start {c} = {float(start[i])!r} m is outside the "
                               f"workspace [ws_{c}min, ws_{c}max] = [{float(lo[i])!r}, "
                               f"{float(hi[i])!r}]")
        return out


_INPUT_DEFAULTS = {name: float(start) for name, _, _, start, _ in INPUTS}


@dataclass(frozen=True)
class ActuatorInputs:
    """Input values by their FMU names (see :data:`rpmactuator.interface.INPUTS`).

    :meth:`from_mapping` checks and converts them; ``ActuatorInputs(table)`` wraps, without
    copying, a mapping already known to hold every input as a finite float (the FMU's
    variable table after its finiteness check).
    """

    values: Mapping[str, float] = field(default_factory=lambda: dict(_INPUT_DEFAULTS))

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, float] | None = None,
                     **overrides: float) -> "ActuatorInputs":
        """Defaults updated with the inputs found in ``mapping`` and with ``overrides``.

        Raises
        ------
        ActuatorInputError
            For an unknown name in ``overrides`` or a non-finite value.
        """
        vals = dict(_INPUT_DEFAULTS)
        for k in _INPUT_DEFAULTS:
            if mapping is not None and k in mapping:
                vals[k] = float(mapping[k])
        for k, x in overrides.items():
            if k not in vals:
                raise ActuatorInputError(f"unknown input {k!r}")
            vals[k] = float(x)
        for k, x in vals.items():
            if not math.isfinite(x):
                raise ActuatorInputError(f"{k} = {x!r} is not finite")
        return cls(vals)

    def vec(self, prefix: str) -> NDArray[np.float64]:
        """``<prefix>x, <prefix>y, <prefix>z`` as an array, shape (3,)."""
        return np.array([self.values[prefix + c] for c in _XYZ], dtype=float)


def mode_seed_problems(tangent_params: "tuple[str, ...] | list[str]", mode: int | None = None) -> list[str]:
    """What is wrong with the seeds ``tangent_params`` (one ``tan{k}_param`` per direction) in
    ``mode`` beyond what the tangent protocol checks (the glue's ``seed_problems``): ``offset_x``
    cannot seed a direction in the radial modes 1, 2, where the offset stays perpendicular to x."""
    return [f"tan{k}_param = 'offset_x' cannot seed a direction in the radial mode {mode}: the "
            "offset must stay perpendicular to x"
            for k, name in enumerate(tangent_params) if name == "offset_x" and mode in (1, 2)]
