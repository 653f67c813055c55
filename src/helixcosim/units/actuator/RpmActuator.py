"""RpmActuator: FMI 2.0 co-simulation slave of the rotating-permanent-magnet actuator.

A thin wrapper: the variables come from :mod:`rpmactuator.interface`'s rows (the tangents' from
the glue's tangent protocol), made the table ``VARIABLES`` here, block by block from each block's
first value reference; the physics from :class:`rpmactuator.model.RpmActuatorModel`.  All outputs are
computed in ``do_step`` (no direct feedthrough), the tangent outputs
``tan{k}_magnet_*`` too (``units/TANGENTS.md``).  See the README for the
equations and the modes.
"""
from __future__ import annotations

import math

import pythonfmu
from pythonfmu.enums import Fmi2Status

try:  # inside the FMU: the copies it bundles, under its own names
    import rpmactuator_fmuglue as glue
    import rpmactuator as physics
except ModuleNotFoundError as _exc:  # in process (helixcosim's InProcessUnit): the installed package
    if _exc.name not in ("rpmactuator_fmuglue", "rpmactuator"):
        raise  # a bundled module failed to import (numpy missing, the kernels' library, ...): say why
    from helixcosim.units import glue
    from helixcosim.units.actuator import rpmactuator as physics

_ifc = physics.interface
tangents = glue.tangents
INPUTS, OUTPUTS, PARAMETERS = _ifc.INPUTS, _ifc.OUTPUTS, _ifc.PARAMETERS
N_TAN = tangents.N_TAN
(OUTPUT_NAMES, TANGENT_STATE_NAMES, ActuatorInputError, ActuatorInputs, ActuatorParameterError,
 ActuatorParams, RpmActuatorModel, mode_seed_problems) = (
    physics.model.OUTPUT_NAMES, physics.model.TANGENT_STATE_NAMES,
    physics.params.ActuatorInputError, physics.params.ActuatorInputs,
    physics.params.ActuatorParameterError, physics.params.ActuatorParams,
    physics.model.RpmActuatorModel, physics.params.mode_seed_problems)

_INPUT_NAMES = tuple(name for name, *_ in INPUTS)
#: per input, its tangent variables of the directions 0 .. N_TAN-1
_TANGENT_INPUTS = tuple((u, tuple(tangents.tangent_name(k, u) for k in range(N_TAN)))
                        for u in _INPUT_NAMES)
_TANGENT_INPUT_NAMES = tangents.tangent_names(_INPUT_NAMES)
#: every input, checked finite at each step
_CHECKED_INPUTS = _INPUT_NAMES + _TANGENT_INPUT_NAMES
#: the tangent outputs tan{k}_magnet_*, direction by direction
TANGENT_OUTPUT_NAMES = tangents.tangent_names(TANGENT_STATE_NAMES)
_UNITS = {name: unit for name, unit, *_ in INPUTS + OUTPUTS}
_PARAMETER_TYPES = {name: typ for name, _, _, _, typ in PARAMETERS}


def _tangent_description(k: int, name: str) -> str:
    return (f"d({name})/dλ_{k}, in [{_UNITS[name]}] per unit of the parameter named by "
            f"{tangents.seed_name(k)}")


def _tangent_variables() -> tuple[tuple[glue.Var, ...], ...]:
    """The tangent variables (units/TANGENTS.md): the seeds, the input and the output tangents."""
    seeds = tuple(glue.Var(
        tangents.seed_name(k), "parameter", "", f"tangent direction {k}: the name of this unit's "
        f"own Real parameter that λ_{k} is, or empty when λ_{k} belongs to another unit (it then "
        "reaches this unit only through its input tangents); one of " + ", ".join(_ifc.TANGENT_SEEDS),
        "", "String") for k in range(N_TAN))
    ins = tuple(glue.Var(tangents.tangent_name(k, u), "input", "", _tangent_description(k, u), 0.0)
                for k in range(N_TAN) for u in _INPUT_NAMES)
    # computed in do_step like the values (no direct feedthrough)
    outs = tuple(glue.Var(tangents.tangent_name(k, y), "output", "", _tangent_description(k, y),
                          0.0, depends=()) for k in range(N_TAN) for y in TANGENT_STATE_NAMES)
    return seeds, ins, outs


def _variables() -> tuple[glue.Var, ...]:
    """The table, block by block from each block's first value reference (the next: 193)."""
    seeds, tangent_inputs, tangent_outputs = _tangent_variables()
    return (glue.numbered(0, glue.from_rows("parameter", PARAMETERS))
            + glue.numbered(38, glue.from_rows("input", INPUTS))
            + glue.numbered(54, glue.from_rows("output", OUTPUTS, depends=()))
            + glue.numbered(77, seeds) + glue.numbered(81, tangent_inputs)
            + glue.numbered(145, tangent_outputs))


class RpmActuator(glue.TableSlave):
    """Rotating permanent magnet on a manipulator: dipole moment, spin and pose, with derivatives."""

    description = ("Rotating permanent magnet (N45 35x20 mm, 18.89 A.m2) on a geared, "
                   "position-controlled motor and a Cartesian manipulator; outputs the magnet "
                   "pose, moment and spin, and their exact derivatives (tangents) along 4 "
                   "directions, each seeded by one of its parameters or by its input tangents "
                   "(units/TANGENTS.md)")
    default_experiment = pythonfmu.DefaultExperiment(start_time=0.0, stop_time=10.0,
                                                     step_size=0.01)
    VARIABLES = _variables()
    # the state's followers carry the tangent columns; the held input tangents are in self.v
    STATE_ATTRIBUTES = ("model", "state", "n_steps", "time")

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.model: RpmActuatorModel | None = None  # rebuilt from the parameters in setup()
        self.state = None
        self.n_steps = 0
        self.time = 0.0

    def _tangent_params(self) -> tuple[str, ...]:
        return tuple(self.v[n] for n in tangents.SEED_NAMES)

    def check_parameters(self) -> list[str]:
        try:
            problems = ActuatorParams.from_mapping(self.v).problems()
        except (TypeError, ValueError) as exc:
            problems = [str(exc)]
        seeds = self._tangent_params()
        return (problems + tangents.seed_problems(seeds, "RpmActuator", _ifc.TANGENT_SEEDS, _PARAMETER_TYPES)
                + mode_seed_problems(seeds, self.v["mode"]))

    def setup(self) -> None:
        try:
            self.model = RpmActuatorModel(ActuatorParams.from_mapping(self.v),
                                          self._tangent_params())
        except ActuatorParameterError as exc:
            raise glue.FmuInputError(str(exc)) from None
        preset = self.v["preset"]
        if preset:
            eff = self.model.eff
            self.log(f"{self.instance_name}: preset {preset} in use: p = {eff['p']!r} m, "
                     f"f = {eff['f']!r} Hz, travel_speed = {eff['travel_speed']!r} m/s "
                     "(the parameters p, f, travel_speed are overridden)", Fmi2Status.ok)
        self.state = self.model.initial_state()
        self.n_steps = 0
        self.time = 0.0
        self._publish()

    def _input_tangents(self) -> dict[str, list[float]] | None:
        """The held input tangents, input -> [d u/dλ_k for k], or None when all are 0."""
        v = self.v
        if not any(self.values(_TANGENT_INPUT_NAMES)):
            return None
        return {u: [v[n] for n in names] for u, names in _TANGENT_INPUTS}

    def step(self, t: float, h: float) -> None:
        self.check_finite(_CHECKED_INPUTS)
        try:
            # the table holds every input as a float, checked finite just above
            state, warnings = self.model.step(self.state, ActuatorInputs(self.v), h,
                                              self._input_tangents())
        except ActuatorInputError as exc:
            raise glue.FmuInputError(str(exc)) from None
        for msg in warnings:
            self.log(f"{self.instance_name}: t = {t!r} s: {msg}", Fmi2Status.warning)
        self.state = state
        self.n_steps += 1
        self.time = t + h  # the master's time, never accumulated
        self._publish()

    def _publish(self) -> None:
        values, tan = self.model.all_output_values(self.state)
        tan += [0.0] * (len(TANGENT_OUTPUT_NAMES) - len(tan))  # the directions not seeded: 0
        for names, vals in ((OUTPUT_NAMES, values), (TANGENT_OUTPUT_NAMES, tan)):
            if not math.isfinite(sum(vals)):  # a sum of finite values is finite unless it overflows
                for i, (name, value) in enumerate(zip(names, vals)):
                    if not math.isfinite(value):  # publish those before it, as one by one would
                        self.v.update(zip(names[:i], vals[:i]))
                        raise FloatingPointError(f"output {name} = {value!r} is not finite")
            self.v.update(zip(names, vals))
