"""Long file: one class (the unit's steps share its state) and the built-in units named in scenarios.

Controller units: a python-control system run as a co-simulation unit, and the built-in ones.  The
:class:`ControllerUnit` runtime is one class whose steps share their state (variables, signals, plan,
commands, schedule, estimator hooks); the built-in units beside it keep their scenario names
``python:helixcosim.control.controllers:*``.

:class:`ControllerUnit` and the built-in :class:`PidUnit`, :class:`LqrUnit`, :class:`MpcUnit`,
:class:`UserUnit` and :class:`OpenLoopUnit`; :class:`StepSettings`, the parameters a step reads,
taken once at initialize.  Beside it: the core system's stepping
(:mod:`helixcosim.control.coresystem`), the unit's tangents (:mod:`helixcosim.control.tangents`,
its base class) and the built-in units' designs (:mod:`helixcosim.control.factories`).  The rest of
closed-loop control is re-exported here, so ``helixcosim.control.controllers`` stays the one import
for it: the designs (:mod:`helixcosim.control.design`), the linearisation
(:mod:`helixcosim.control.linearise`), the reference path and :class:`ControllerError`
(:mod:`helixcosim.control.refpath`) and the path metrics (:mod:`helixcosim.control.pathmetrics`).

The loop (actuator mode 0, ``axis_from_field = true``, ``cmd_kind = 0``)::

    tracker (est_x/y/z, axis_*) --> controller --> actuator (vel_cmd_*, field_axis_*)
    actuator (magnet_x/y/z)     --> controller

* **Steering** is done with the *field rotation axis* at the robot: the controller's core system
  (any python-control system) outputs two angles, yaw ψ (about +z) and elevation θ (positive
  up) [rad], sent as ``field_axis = (cos θ cos ψ, cos θ sin ψ, sin θ)``; the actuator turns
  the magnet's spin axis to the Eq. 3 axis for it (first-order lag ``axis_tau``).  The robot
  swims along the field rotation axis, so the angles steer its heading (Fig.: cross-track error
  y and depth error z → yaw and elevation).  Moving the magnet sideways was checked and pulls
  the robot by less than 0.02 mm/s per cm of offset at p = 82 mm: too weak to steer with.
* **The path** (:mod:`helixcosim.control.refpath`: a line, a sine, an arc or a waypoint polyline): the
  errors are taken in the path frame at the point of the path nearest to the tracked position
  (searched near the previous one: progress is monotone), the cross-track error e_y along the
  horizontal normal (positive to the left of the tangent), the depth error e_z and the heading
  error against the path's tangent there.  The linear model about swimming along +x holds in
  this frame by symmetry about z, so the designs are those of the straight line.
* **Carrying the magnet**: outside the core system the unit keeps the magnet a distance ``p``
  above the tracked robot, ``vel_cmd = k_follow (est + p e_z - magnet) + v_ff t``, t the path's
  unit tangent at the nearest point: the arm-dynamics version of the paper's ideal radial control.
* **Open loop** (``closed_loop = false``): every output is held at its feed-forward value (the
  plan): the field axis along the path's tangent at the point nearest to the tracked position and
  the magnet travelling along that tangent at ``v_ff`` (the paper's open-loop radial travel,
  Fig. 7, steered along the path): the plan follows the path, it just does not correct.
* **Gain scheduling** (the built-in units, ``schedule = true``): once the tracked x passes the
  oil/gel interface ``interface_x`` [m] the unit steps the design made on the gel's linear model
  (:func:`linearise` with ``eta_gel``, ``E_gel``), keeping the core state (same size and
  meaning: integrators and the actuator replica).
* Every command is clipped (angles to ``max_angle``, velocities to ``arm_v_max``) and the
  clips are counted in the outputs ``sat_angle`` and ``sat_vel``.
* The unit steps at the camera rate (``every * h = 1 / fps``, checked against ``dt``) and
  holds its outputs between steps (zero-order hold).  Before the tracker's first valid frame
  it outputs the feed-forward (angles of the reference path, no magnet motion).

Controllers in a scenario (parameters must be numbers, booleans or strings, so a controller is
chosen by the unit class; the waypoints are a string ``"x0 y0, x1 y1, ..."`` [m]): ``python:helixcosim.control.controllers:PidUnit``, ``...:LqrUnit``, or
``...:UserUnit``, which imports the system named by its String parameter
``controller = "module:attr"`` (an ``InputOutputSystem`` or a callable ``attr(dt) -> system``).
``helixcosim closed-loop --controller module:attr`` sets that parameter in the scenario.

Every unit's Boolean ``kalman`` puts the steady-state Kalman filter of
:mod:`helixcosim.control.estimator` between the tracker's signals and the core system (hooked in
:meth:`ControllerUnit._estimate`, one place); ``...:MpcUnit`` (``--controller mpc``) is the
model-predictive controller of :mod:`helixcosim.control.mpc`.
"""
from __future__ import annotations

import dataclasses
import importlib
import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np

# the other control modules: used here, and re-exported (the one import for closed-loop control)
from helixcosim.control.coresystem import wrap_system
from helixcosim.control.design import lqr_controller, pid_controller
from helixcosim.control.factories import lqr_system, lqr_system_gel, pid_system, pid_system_gel
from helixcosim.control.linearise import ActuatorSettings, linearise, steady_state
from helixcosim.control.pathmetrics import path_metrics
from helixcosim.control.refpath import ControllerError, make_path, project, reference, wrap_angle
from helixcosim.cosim.contract import VarInfo
from helixcosim.control import tangents as _tan
from helixcosim.control import estimator as _est
from helixcosim.units.glue.variables import Var, numbered

__all__ = ["ControllerError", "ControllerUnit", "StepSettings", "PidUnit", "LqrUnit", "MpcUnit", "UserUnit", "OpenLoopUnit",
           "ActuatorSettings", "linearise", "steady_state", "pid_controller", "lqr_controller",
           "reference", "path_metrics", "SIGNALS", "COMMANDS", "import_controller", "user_controller"]

#: signals a core system may take as inputs (computed by the unit at every step)
SIGNALS = {
    "e_y": "cross-track error along the path's horizontal normal at the nearest point (positive to "
           "the left of the tangent; y - y_ref on a line along +x) [m]",
    "e_z": "depth error z - z_ref [m]",
    "beta": "measured pitch of the helix axis (read as a line, as for gamma_err), -asin(axis_z) [rad]",
    "gamma_err": "measured yaw of the helix axis (read as a line: the direction nearer the plan's "
                 "heading) minus the plan's heading, wrapped into [-pi, pi) [rad]",
    "est_x": "tracked x [m]", "est_y": "tracked y [m]", "est_z": "tracked z [m]",
}
#: commands a core system may output (added to the feed-forward, then clipped)
COMMANDS = {
    "yaw": "field-axis yaw psi about +z [rad] (feed-forward: the plan's heading, the path's tangent "
           "at the nearest point turned to at most max_turn_rate)",
    "pitch": "field-axis elevation theta, positive up [rad]",
    "vel_y": "extra magnet velocity y [m/s]", "vel_z": "extra magnet velocity z [m/s]",
}


# ------------------------------------------------------------------ the unit
def _check_io(sys, inputs: Sequence[str], outputs: Sequence[str], name: str) -> None:
    label = getattr(sys, "name", None) or type(sys).__name__
    bad = [s for s in inputs if s not in SIGNALS] + [c for c in outputs if c not in COMMANDS]
    if bad:
        raise ControllerError(f"controller {name!r}: unknown signal/command {bad[0]!r} (inputs from "
                              f"{sorted(SIGNALS)}, outputs from {sorted(COMMANDS)})")
    if sys.ninputs != len(inputs):
        raise ControllerError(f"controller {name!r}: system {label!r} has {sys.ninputs} inputs, expected "
                              f"{len(inputs)} ({', '.join(inputs)})")
    if sys.noutputs != len(outputs):
        raise ControllerError(f"controller {name!r}: system {label!r} has {sys.noutputs} outputs, expected "
                              f"{len(outputs)} ({', '.join(outputs)})")


def _param(name: str, default: Any, type: str, description: str) -> Var:
    """A parameter of a controller unit (its unit in the description, in brackets)."""
    return Var(name, "parameter", "", description, default, type)


def _declared(params: Mapping[str, tuple[Any, str, str]]) -> tuple[Var, ...]:
    """The parameters the estimator and the MPC declare as ``name -> (default, FMI type,
    description)`` (:data:`helixcosim.control.estimator.PARAMS`, :data:`helixcosim.control.mpc.PARAMS`)
    as :class:`Var` rows."""
    return tuple(_param(k, v, t, d) for k, (v, t, d) in params.items())


#: the parameters of every controller unit, then the state estimator's (kalman, kalman_*)
_PARAMS: tuple[Var, ...] = (
    _param("closed_loop", True, "Boolean", "false: hold the core system's outputs at zero (feed-forward only: open loop)"),
    _param("dt", 1 / 60, "Real", "controller sample time [s] (= 1/fps; must equal every * h)"),
    _param("p", 0.082, "Real", "magnet height above the robot kept by the arm [m]"),
    _param("k_follow", 2.0, "Real", "gain of the magnet-carrying loop [1/s]"),
    _param("v_ff", 0.00145, "Real", "feed-forward magnet speed along the path's tangent at the nearest point [m/s] "
                      "(open loop: the only motion)"),
    _param("max_angle", 0.5, "Real", "limit of |yaw - plan heading| and (max_pitch = 0) of |pitch| [rad]"),
    _param("max_pitch", 0.0, "Real", "limit of |pitch| [rad]; 0: max_angle"),
    _param("max_turn_rate", 0.2, "Real", "largest rate at which the plan's heading (feed-forward yaw, direction of the "
                           "magnet's feed-forward travel) turns towards the path's tangent [rad/s]; 0: "
                           "no limit (a 90 deg step makes the robot turn the other way, tail first)"),
    _param("arm_v_max", 0.25, "Real", "limit of each magnet velocity command [m/s] (the actuator's arm_v_max)"),
    _param("ref_kind", 0, "Integer", "reference path: 0 line, 1 sine, 2 arc (line, arc, line), 3 waypoint polyline"),
    _param("y_ref", 0.0, "Real", "reference y (line), sine centre, arc's start y, or the waypoints' shift in y [m]"),
    _param("z_ref", 0.0, "Real", "reference depth [m]"),
    _param("amplitude", 0.0, "Real", "sine amplitude [m]"),
    _param("wavelength", 0.05, "Real", "sine wavelength [m]"),
    _param("x_start", 0.0, "Real", "sine phase origin, or the x where the arc starts [m]"),
    _param("radius", 0.02, "Real", "arc radius, > 0 turning left (towards +y) [m] (ref_kind 2)"),
    _param("sweep", math.pi / 2, "Real", "arc angle [rad] (ref_kind 2), in (0, pi)"),
    _param("waypoints", "", "String", "waypoint polyline 'x0 y0, x1 y1, ...' [m] (ref_kind 3)"),
    _param("bias_yaw", 0.0, "Real", "misalignment of the produced field axis in yaw [rad] (an actuation-plan or "
                      "calibration error, present in closed and open loop alike)"),
    _param("bias_pitch", 0.0, "Real", "misalignment of the produced field axis in elevation [rad]"),
    _param("anti_windup", False, "Boolean", "hold the core system's state in a step whose angle command is clipped "
                           "(conditional integration: no integrator wind-up while saturated)"),
    _param("schedule", False, "Boolean", "gain scheduling: step the gel's design once the tracked x passes interface_x "
                        "(the built-in units; a user's unit steps its one system)"),
    _param("interface_x", 0.048, "Real", "x of the oil/gel interface plane the schedule switches at [m]"),
) + _declared(_est.PARAMS)
_INPUTS = {"est_x": "tracked x [m]", "est_y": "tracked y [m]", "est_z": "tracked z [m]",
           "est_valid": "tracker estimate valid", "axis_x": "tracked axis x", "axis_y": "tracked axis y",
           "axis_z": "tracked axis z", "magnet_x": "magnet x [m]", "magnet_y": "magnet y [m]",
           "magnet_z": "magnet z [m]"}
_OUTPUTS = {"vel_cmd_x": "magnet velocity command x [m/s]", "vel_cmd_y": "magnet velocity command y [m/s]",
            "vel_cmd_z": "magnet velocity command z [m/s]", "field_axis_x": "wanted field axis x",
            "field_axis_y": "wanted field axis y", "field_axis_z": "wanted field axis z",
            "u_yaw": "commanded field-axis yaw [rad]", "u_pitch": "commanded field-axis elevation [rad]",
            "err_y": "measured cross-track error [m]", "err_z": "measured depth error [m]",
            "ref_y": "y of the path's point nearest to the tracked position [m]",
            "ref_x": "x of the path's point nearest to the tracked position [m]",
            "ref_heading": "the path's tangent yaw at the nearest point [rad]",
            "plan_heading": "the plan's heading: the feed-forward yaw [rad]",
            "progress": "progress along the path (arc length; the sine's: x) of the nearest point [m]",
            "ref_piece": "index of the path's piece the nearest point is on",
            "gel_design": "1 while the gel's design is stepped (gain scheduling)", "active": "1 once the controller acts on a frame",
            "sat_angle": "number of clipped angle commands so far", "sat_vel": "number of clipped velocity commands so far",
            "n_steps": "controller steps so far"}
_OUTPUTS.update(_est.OUTPUTS)  # the signals fed to the core system (filtered or raw), the raw angles
#: the inputs and outputs of every controller unit (sampled: discrete)
_INPUT_VARS = tuple(Var(k, "input", "", d, *((False, "Boolean") if k == "est_valid" else (0.0, "Real")),
                        variability="discrete") for k, d in _INPUTS.items())
_OUTPUT_VARS = tuple(Var(k, "output", "", d, 0.0, variability="discrete") for k, d in _OUTPUTS.items())
#: the outputs that publish the signals fed to the core system, by signal
_SIG_OUTPUTS = {n: f"sig_{n}" for n in _est.FILTERED}


@dataclasses.dataclass(frozen=True)
class StepSettings:
    """The parameters a controller unit's step reads, as numbers, taken once at
    :meth:`ControllerUnit.initialize` (they are fixed parameters: nothing changes them during a run).

    Attributes
    ----------
    dt, p, k_follow, v_ff, max_angle, max_turn_rate, arm_v_max, bias_yaw, bias_pitch : float
        The parameters of the same names (SI units, see :data:`_PARAMS`).
    max_pitch : float
        The pitch limit in force [rad]: ``max_pitch``, or ``max_angle`` where it is 0.
    closed_loop, anti_windup : bool
    """

    dt: float
    p: float
    k_follow: float
    v_ff: float
    max_angle: float
    max_pitch: float
    max_turn_rate: float
    arm_v_max: float
    bias_yaw: float
    bias_pitch: float
    closed_loop: bool
    anti_windup: bool

    @classmethod
    def of(cls, values: Mapping[str, Any]) -> "StepSettings":
        """The settings of a unit's parameter ``values``."""
        amax = float(values["max_angle"])
        return cls(dt=float(values["dt"]), p=float(values["p"]), k_follow=float(values["k_follow"]),
                   v_ff=float(values["v_ff"]), max_angle=amax, max_pitch=float(values["max_pitch"]) or amax,
                   max_turn_rate=float(values["max_turn_rate"]), arm_v_max=float(values["arm_v_max"]),
                   bias_yaw=float(values["bias_yaw"]), bias_pitch=float(values["bias_pitch"]),
                   closed_loop=bool(values["closed_loop"]), anti_windup=bool(values["anti_windup"]))


class ControllerUnit(_tan.UnitTangents):
    """A python-control system as a co-simulation unit (the master's Unit interface).

    Parameters
    ----------
    name : str
        Instance name.
    system : InputOutputSystem or callable(dt, values) -> InputOutputSystem, optional
        The core system: LTI (StateSpace/TransferFunction; continuous ones are discretised with
        ZOH at ``dt``; discrete ones must have ``dt`` equal to the unit's step) or a
        ``NonlinearIOSystem`` (discrete: stepped with its update/output functions; continuous:
        RK4 over the step).  A callable is called at :meth:`initialize` with ``dt`` [s] and the
        unit's parameter values.  Default: the class attribute ``system``.
    inputs : sequence of str
        Names of :data:`SIGNALS` fed to the system (its input count must match).
    outputs : sequence of str
        Names of :data:`COMMANDS` it drives (its output count must match).

    Raises
    ------
    ControllerError
        Wrong number of inputs/outputs (expected vs got, naming the system), unknown signal
        names, a discrete ``dt`` different from the step.
    """

    system: Any = None
    inputs: tuple[str, ...] = ("e_y", "e_z")
    outputs_: tuple[str, ...] = ("yaw", "pitch")
    model = "ControllerUnit"
    defaults: Mapping[str, Any] = {}

    def __init__(self, name: str, system: Any = None, inputs: Sequence[str] | None = None,
                 outputs: Sequence[str] | None = None):
        self.name = name
        self.messages: list[tuple[int, str]] = []
        self._system = system if system is not None else type(self).system
        self._in = tuple(inputs if inputs is not None else type(self).inputs)
        self._out = tuple(outputs if outputs is not None else type(self).outputs_)
        self.variables: dict[str, VarInfo] = {}
        params = {var.name: var for var in _PARAMS + tuple(self._extra_params())}
        for k, v in self.defaults.items():
            params[k] = dataclasses.replace(params[k], start=v)
        # value references: the parameters from 0, then the inputs, the outputs and the tangents
        table = numbered(0, params.values())
        table += numbered(len(table), _INPUT_VARS)
        table += numbered(len(table), _OUTPUT_VARS)
        for var in table:
            self.variables[var.name] = VarInfo(var.name, var.vr, var.type, var.causality,
                                               var.fmi_variability, var.description, var.start)
        for var in _tan.tangent_variables(len(table), _INPUTS, _OUTPUTS):
            self.variables[var.name] = var
        self._defaults = {k: v.start for k, v in self.variables.items()}
        self._tangent_inputs_written = False  # no input tangent set yet (UnitTangents._note_inputs)
        self.reset()

    def _extra_params(self) -> tuple[Var, ...]:
        """The parameters of this kind of unit besides :data:`_PARAMS` (one of those by name: replaces it)."""
        return ()

    # -- Unit interface
    def outputs(self) -> list[str]:
        return list(_OUTPUTS) + [name for names in _tan.OUT_NAMES for name in names.values()]

    def reset(self) -> None:
        self.values: dict[str, Any] = dict(self._defaults)
        self.values["field_axis_x"] = 1.0
        self._step = None
        self._core_state: dict | None = None    # an LTI core's step state (x, x_before, u, matrices)
        self.settings: StepSettings | None = None   # the parameters a step reads (initialize)
        self._h: float | None = None
        self._started = False
        self._seeds: list[str] = [""] * _tan.N_TAN
        self._dM: list[tuple[np.ndarray, ...] | None] = [None] * _tan.N_TAN
        self._tx: np.ndarray | None = None      # (N_TAN, nstates) core state tangents
        self._clip = {"yaw": False, "pitch": False, "vel": [False] * 3}
        self._held = False       # the core's state held this step (anti_windup)
        self._kf: _est.SteadyKalman | None = None   # the state estimator (parameter kalman)
        self._prev = None        # the last step's Projection (monotone progress)
        self._hff = None         # the plan's heading [rad] (None until the first frame)
        self._slewed = False     # it was rate-limited in this step
        self._t_hff = np.zeros(_tan.N_TAN)
        self._proj = None        # this step's
        self._designs = None     # (oil, gel) matrices when scheduling
        self._in_gel = False

    def initialize(self, start_values: Mapping[str, Any], t0: float, stop: float | None = None) -> None:
        for k, v in start_values.items():
            if k not in self.variables:
                raise ControllerError(f"{self.name}: {self.model} has no variable {k!r}")
            self.values[k] = v
        self._note_inputs(start_values)
        v = self.values
        if not (isinstance(v["max_pitch"], (int, float)) and math.isfinite(v["max_pitch"]) and v["max_pitch"] >= 0):
            raise ControllerError(f"{self.name}: max_pitch = {v['max_pitch']!r} must be a finite number >= 0 [rad]")
        for k in ("dt", "p", "max_angle", "arm_v_max", "wavelength"):
            if not (isinstance(v[k], (int, float)) and math.isfinite(v[k]) and v[k] > 0):
                raise ControllerError(f"{self.name}: {k} = {v[k]!r} must be a finite number > 0")
        self.path = make_path(int(v["ref_kind"]), float(v["y_ref"]), float(v["z_ref"]), float(v["amplitude"]),
                              float(v["wavelength"]), float(v["x_start"]), float(v["radius"]),
                              float(v["sweep"]), v["waypoints"], name=self.name)
        sys = self._system
        if sys is None:
            raise ControllerError(f"{self.name}: {self.model} has no system")
        if callable(sys) and not hasattr(sys, "ninputs"):
            sys = sys(float(v["dt"]), dict(v))
        _check_io(sys, self._in, self._out, self.name)
        self.core = sys
        self._step, self._reset_core, nx = wrap_system(sys, float(v["dt"]), self.name)
        self._core_state = getattr(self._step, "state", None)
        self.settings = StepSettings.of(v)
        self._init_schedule()
        self._proj = project(self.path, float(v["est_x"]), float(v["est_y"]))  # not kept: the first
        self._set_commands(self._proj, 0.0, 0.0, [], hold=True)             # frame searches anew
        self._init_estimator()
        self._init_tangents(nx)
        self._init_estimator_tangents()
        self._step_tangents(hold=True)  # the held feed-forward's (biases)

    # -- gain scheduling
    def _scheduled(self) -> bool:
        return bool(self.values.get("schedule", False)) and getattr(type(self), "system_gel", None) is not None

    def _init_schedule(self) -> None:
        """Build the gel's design beside the oil's (same shapes: the core state is kept at the switch)."""
        self._designs = None
        if not self._scheduled():
            return
        v = self.values
        xi = v.get("interface_x")
        if not (isinstance(xi, (int, float)) and math.isfinite(xi)):
            raise ControllerError(f"{self.name}: interface_x = {xi!r} must be a finite number [m]")
        state = getattr(self._step, "state", None)
        if state is None:
            raise ControllerError(f"{self.name}: schedule = true needs an LTI core system, and "
                                  f"{type(self.core).__name__} is not one")
        gel = wrap_system(type(self).system_gel(float(v["dt"]), dict(v)), float(v["dt"]), self.name)[0]
        oil_m, gel_m = state["matrices"], gel.state["matrices"]
        if any(a.shape != b.shape for a, b in zip(oil_m, gel_m)):
            raise ControllerError(f"{self.name}: the gel's design has other shapes than the oil's "
                                  f"{[a.shape for a in oil_m]} vs {[b.shape for b in gel_m]}")
        self._designs = (oil_m, gel_m)
        self._interface_x = float(xi)

    def _choose_design(self) -> None:
        """The design of this step: the gel's once the tracked x has passed interface_x."""
        if self._designs is None:
            return
        self._in_gel = float(self.values["est_x"]) >= self._interface_x
        self._step.state["matrices"] = self._designs[1 if self._in_gel else 0]
        self.values["gel_design"] = 1.0 if self._in_gel else 0.0

    def setter(self, names: Sequence[str]) -> Callable:
        self._note_inputs(names)
        return lambda values, time=None: self.values.update(zip(names, values))

    def getter(self, names: Sequence[str]) -> Callable:
        return lambda time=None: [float(self.values[n]) for n in names]

    def set(self, names, values, time=None) -> None:
        self.setter(names)(values)

    def get(self, names, time=None):
        return self.getter(names)()

    def free(self) -> None:
        pass

    # -- stepping
    def _projection(self):
        """The nearest point of the path to the tracked position (searched near the last step's)."""
        v = self.values
        return project(self.path, float(v["est_x"]), float(v["est_y"]), self._prev)

    def _advance_plan(self, pr) -> None:
        """Turn the plan's heading towards the path's tangent at ``pr`` by at most max_turn_rate dt
        (at the first frame: onto it)."""
        st = self.settings
        rate = st.max_turn_rate
        d = 0.0 if self._hff is None else wrap_angle(pr.heading - self._hff)
        lim = rate * st.dt
        self._slewed = self._hff is not None and rate > 0 and abs(d) > lim
        self._hff = wrap_angle(self._hff + math.copysign(lim, d)) if self._slewed else pr.heading

    def _axis_sign(self, heading: float) -> float:
        """-1 when the tracked axis points against ``heading`` [rad] (the robot turned the other
        way and swims tail first: the axis is read as a line), else +1."""
        v = self.values
        return -1.0 if float(v["axis_x"]) * math.cos(heading) + float(v["axis_y"]) * math.sin(heading) < 0 else 1.0

    def _set_commands(self, pr, e_y: float, e_z: float, u: Sequence[float], hold: bool) -> None:
        """The outputs of this step: the plan's feed-forward plus the core system's outputs ``u``
        (one per command the unit drives; none when ``hold``), clipped and the clips counted, and
        the errors at the projection ``pr``."""
        v, st = self.values, self.settings
        head = pr.heading if hold or self._hff is None else self._hff
        cmd = dict(zip(self._out, u)) if not hold else {}
        amax = st.max_angle
        pmax = st.max_pitch
        sat_a = 0
        dyaw = float(cmd.get("yaw", 0.0))
        pitch = float(cmd.get("pitch", 0.0))
        clip = self._clip = {"yaw": abs(dyaw) > amax, "pitch": abs(pitch) > pmax, "vel": [False] * 3}
        if clip["yaw"]:
            dyaw, sat_a = math.copysign(amax, dyaw), sat_a + 1
        if clip["pitch"]:
            pitch, sat_a = math.copysign(pmax, pitch), sat_a + 1
        yaw = head + dyaw
        # the axis the actuator really produces carries the plan's misalignment
        ya, pa = yaw + st.bias_yaw, pitch + st.bias_pitch
        v.update(u_yaw=yaw, u_pitch=pitch, field_axis_x=math.cos(pa) * math.cos(ya),
                 field_axis_y=math.cos(pa) * math.sin(ya), field_axis_z=math.sin(pa),
                 err_y=e_y, err_z=e_z, ref_x=pr.foot[0], ref_y=pr.foot[1], ref_heading=pr.heading,
                 plan_heading=head,
                 progress=pr.s, ref_piece=float(pr.piece))
        vmax = st.arm_v_max
        sat_v = 0
        ff = [st.v_ff * math.cos(head), st.v_ff * math.sin(head)]
        if hold:
            vel = [0.0, 0.0, 0.0]
        elif not st.closed_loop:
            vel = [ff[0], ff[1], 0.0]  # open loop: travel along the path's tangent at v_ff
        else:
            k = st.k_follow
            vel = [ff[0] + k * (v["est_x"] - v["magnet_x"]),
                   ff[1] + k * (v["est_y"] - v["magnet_y"]) + float(cmd.get("vel_y", 0.0)),
                   k * (v["est_z"] + st.p - v["magnet_z"]) + float(cmd.get("vel_z", 0.0))]
        for i, name in enumerate(_tan.VEL_CMDS):
            if abs(vel[i]) > vmax:
                vel[i], sat_v = math.copysign(vmax, vel[i]), sat_v + 1
                clip["vel"][i] = True
            v[name] = vel[i]
        v["sat_angle"] = v["sat_angle"] + sat_a
        v["sat_vel"] = v["sat_vel"] + sat_v

    def signals(self, pr=None) -> dict[str, float]:
        """The :data:`SIGNALS` at the current inputs (``pr``: the path projection to use,
        default the nearest point searched near the last step's)."""
        v = self.values
        pr = self._projection() if pr is None else pr
        plan = pr.heading if self._hff is None else self._hff
        sg = self._axis_sign(plan)
        ax, ay, az = sg * float(v["axis_x"]), sg * float(v["axis_y"]), sg * float(v["axis_z"])
        return {"e_y": pr.e_n, "e_z": v["est_z"] - self.path.z_ref,
                "beta": -math.asin(max(-1.0, min(1.0, az))),
                "gamma_err": wrap_angle(math.atan2(ay, ax) - plan),
                "est_x": v["est_x"], "est_y": v["est_y"], "est_z": v["est_z"]}

    def do_step(self, t: float, h: float) -> None:
        if self._h is None:
            dt = float(self.values["dt"])
            if not math.isclose(h, dt, rel_tol=1e-6):
                raise ControllerError(f"{self.name}: stepped every {h!r} s but dt = {dt!r} s "
                                      "(set the component's every so that every * h = dt)")
            self._h = h
        v = self.values
        if bool(v["est_valid"]):
            self._started = True
        v["n_steps"] = v["n_steps"] + 1
        if not self._started:
            return  # hold the feed-forward until the first frame
        v["active"] = 1.0
        pr = self._proj = self._prev = self._projection()
        self._advance_plan(pr)
        s = self._estimate(self.signals(pr))  # the state estimator, if on, replaces the raw signals
        self._choose_design()
        y = self._core_outputs(s, t)
        st = self.settings
        self._set_commands(pr, self._raw["e_y"], self._raw["e_z"], y if st.closed_loop else [0.0] * len(y),
                           hold=False)
        # anti-windup (conditional integration): a clipped angle command holds the core's state
        core = self._core_state
        self._held = bool(st.anti_windup and core is not None and st.closed_loop
                          and (self._clip["yaw"] or self._clip["pitch"]))
        if self._held:
            core["x"] = core["x_before"]
        self._estimator_predict()
        self._step_tangents(hold=False)

    def _core_outputs(self, s: Mapping[str, float], t: float) -> list[float]:
        """One step of the core system fed the signals ``s``: its outputs, one per command it
        drives, checked finite (at time ``t`` [s], for the message)."""
        y = np.asarray(self._step(np.array([s[n] for n in self._in], float)), float).ravel()
        out = y.tolist()
        if not all(map(math.isfinite, out)):
            raise ControllerError(f"{self.name}: system output {y!r} is not finite at t = {t!r} s")
        return out

    # -- the state estimator (helixcosim.control.estimator; parameter kalman)
    def _init_estimator(self) -> None:
        v = self.values
        if not isinstance(v["kalman"], (bool, np.bool_)):
            raise ControllerError(f"{self.name}: kalman = {v['kalman']!r} must be a Boolean")
        self._kf = None
        if bool(v["kalman"]):
            try:
                self._kf = _est.SteadyKalman(_est.design_from_values(v))
            except ControllerError as exc:
                raise ControllerError(f"{self.name}: {exc}") from None
        self._kf_t: list = [None] * _tan.N_TAN      # per direction: tangent of the a-priori estimate
        self._kf_txf: list = [None] * _tan.N_TAN
        self._kf_dd: list = [None] * _tan.N_TAN     # design derivatives along a seeded parameter

    def _init_estimator_tangents(self) -> None:
        if self._kf is None:
            return
        for k, name in enumerate(self._seeds):
            if name in _est.NOT_SEEDS:
                raise ControllerError(f"{self.name}: tan{k}_param = {name!r} cannot seed a tangent "
                                      f"direction of the state estimator: {_est.NOT_SEEDS[name]}")
            if name:
                try:
                    self._kf_dd[k] = _est.design_derivatives(dict(self.values), name)
                except ControllerError as exc:
                    raise ControllerError(f"{self.name}: tan{k}_param: {exc}") from None

    def _estimate(self, s: dict[str, float]) -> dict[str, float]:
        """The signals the core system sees: ``s`` itself, or with ``kalman`` the filtered
        e_y, e_z, beta, gamma_err (the path-frame errors at the nearest point; est_x, est_y,
        est_z stay the tracker's fixes)."""
        v = self.values
        self._raw = s
        v["meas_beta"], v["meas_gamma_err"] = s["beta"], s["gamma_err"]
        if self._kf is not None:
            f = self._kf.update(np.array([s[n] for n in _est.FILTERED]))
            s = {**s, **dict(zip(_est.FILTERED, map(float, f)))}
        for n, name in _SIG_OUTPUTS.items():
            v[name] = s[n]
        return s

    def _estimator_predict(self) -> None:
        """Propagate the estimator with the angles really applied (after the clip) [rad]."""
        if self._kf is None:
            return
        v = self.values  # the model's input: the yaw about the plan's heading, after the clip
        self._kf.predict(np.array([float(v["u_yaw"]) - float(v["plan_heading"]), float(v["u_pitch"])]))

    def _estimator_update_tangent(self, k: int, tu_all: dict) -> dict:
        tx = self._kf_t[k]
        if tx is None and not self._kf.first:  # a direction that starts after the first frame
            tx = np.zeros(self._kf.d["A"].shape[0])
        txf, ts = self._kf.update_tangent(tx, np.array([tu_all[n] for n in _est.FILTERED]), self._kf_dd[k])
        self._kf_txf[k] = txf
        return {**tu_all, **dict(zip(_est.FILTERED, map(float, ts)))}

    def _estimator_predict_tangent(self, k: int, t_dyaw: float, t_pitch: float) -> None:
        self._kf_t[k] = self._kf.predict_tangent(self._kf_txf[k], np.array([t_dyaw, t_pitch]), self._kf_dd[k])


# ------------------------------------------------------------------ built-in units
def _schedule_params() -> tuple[Var, ...]:
    from helixcosim.units.plant.helixplant.model import E_GEL_CALIBRATED
    return (_param("design_eta_gel", 4.39, "Real", "gel viscosity the gel's design is made for [Pa s]"),
            _param("design_E_gel", float(E_GEL_CALIBRATED), "Real", "gel modulus the gel's design is made for [Pa]"))


class PidUnit(ControllerUnit):
    """Built-in PID cross-track/depth controller (:func:`pid_controller`): ``kp`` [rad/m],
    ``ki`` [rad/(m s)], ``kd`` [rad s/m], ``tf`` [s] are parameters."""

    model = "PidUnit"
    inputs = ("e_y", "e_z", "beta", "gamma_err")

    def _extra_params(self):
        return (_param("kp", 150.0, "Real", "outer proportional gain [rad/m]"), _param("ki", 5.0, "Real", "outer integral gain [rad/(m s)]"),
                _param("kd", 0.0, "Real", "outer derivative gain [rad s/m]"), _param("tf", 1.0, "Real", "derivative filter [s]"),
                _param("kh", 2.0, "Real", "inner heading gain [1]"),
                _param("decouple", True, "Boolean", "map the wanted headings through the linearised model's static "
                                   "inverse (heading_decoupler)"),
                _param("design_eta1", 5.0, "Real", "viscosity the decoupler is designed for [Pa s]"),
                _param("design_f", 2.0, "Real", "field frequency the decoupler is designed for [Hz]"),
                *_schedule_params())

    system = staticmethod(pid_system)
    system_gel = staticmethod(pid_system_gel)


class LqrUnit(ControllerUnit):
    """Built-in LQR servo (:func:`lqr_controller`) designed on :func:`linearise` at the unit's
    parameters ``design_eta1`` [Pa s], ``design_f`` [Hz] and ``p`` [m]."""

    model = "LqrUnit"
    inputs = ("e_y", "e_z", "beta", "gamma_err")

    def _extra_params(self):
        return (_param("design_eta1", 5.0, "Real", "viscosity the LQR is designed for [Pa s]"),
                _param("design_f", 2.0, "Real", "field frequency the LQR is designed for [Hz]"),
                *_schedule_params())

    system = staticmethod(lqr_system)
    system_gel = staticmethod(lqr_system_gel)


class MpcUnit(ControllerUnit):
    """Built-in model-predictive controller (:class:`helixcosim.control.mpc.MpcCore`: python-control's
    ``control.optimal`` on the linearised discrete model at ``dt``, the angle limit
    ``max_angle`` [rad] and the rate limit ``max_rate`` [rad/s] as constraints, horizon
    ``mpc_horizon`` [camera periods]), fed by the Kalman filter (``kalman`` defaults to true).
    Its commands stay inside ``max_angle``: ``sat_angle`` stays 0.  Extra outputs:
    ``mpc_solve_time`` (wall time of the last solve [s]) and ``mpc_failures`` (solves that did not
    converge; the shifted previous plan was applied).  Tangents: refused (the core is an
    optimiser, not an LTI system)."""

    model = "MpcUnit"
    inputs = ("e_y", "e_z", "beta", "gamma_err")
    defaults = {"kalman": True}

    def __init__(self, name: str):
        super().__init__(name, system=self._build)
        vr = max(v.vr for v in self.variables.values()) + 1
        for i, (k, d) in enumerate((("mpc_solve_time", "wall time of the last MPC solve [s]"),
                                    ("mpc_failures", "MPC solves that did not converge so far"))):
            self.variables[k] = VarInfo(k, vr + i, "Real", "output", "discrete", d, 0.0)
            self._defaults[k] = 0.0
        self.values.update(mpc_solve_time=0.0, mpc_failures=0.0)

    def _extra_params(self):
        from helixcosim.control.mpc import PARAMS
        return _declared(PARAMS)

    def outputs(self) -> list[str]:
        return super().outputs() + ["mpc_solve_time", "mpc_failures"]

    def _build(self, dt, values):
        from helixcosim.control.mpc import MpcCore
        try:
            self.mpc = MpcCore(dt, values)
        except ControllerError as exc:
            raise ControllerError(f"{self.name}: {exc}") from None
        return self.mpc.iosystem()

    def do_step(self, t: float, h: float) -> None:
        super().do_step(t, h)
        mpc = getattr(self, "mpc", None)
        if mpc is not None and mpc.solve_time is not None:
            self.values["mpc_solve_time"] = mpc.solve_time
            self.values["mpc_failures"] = float(mpc.failures)


def import_controller(spec: str):
    """The object ``spec = "module:attr"`` names (``attr`` may be dotted), imported, not called.

    Raises
    ------
    ControllerError
        ``spec`` is not ``module:attr`` or cannot be imported.
    """
    mod, _, attr = spec.partition(":")
    if not mod or not attr:
        raise ControllerError(f"controller {spec!r} must be 'module:attr'")
    try:
        obj = importlib.import_module(mod)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise ControllerError(f"controller {spec!r} cannot be imported: {exc}") from None
    return obj


def user_controller(spec: str) -> tuple[Any, list[str] | None, list[str] | None]:
    """The user's controller ``spec = "module:attr"`` imported: a python-control system, or a
    callable ``attr(dt)`` called with dt = 1/60 s, and the :data:`SIGNALS` / :data:`COMMANDS` its
    signal labels name (None where the labels are not all such names).

    Raises
    ------
    ControllerError
        ``spec`` is not ``module:attr`` or cannot be imported (what a factory raises passes through).
    """
    obj = import_controller(spec)
    if callable(obj) and not hasattr(obj, "ninputs"):
        obj = obj(1 / 60)
    ins = list(getattr(obj, "input_labels", []) or [])
    outs = list(getattr(obj, "output_labels", []) or [])
    inputs = ins if ins and all(s in SIGNALS for s in ins) else None
    outputs = outs if outs and all(s in COMMANDS for s in outs) else None
    return obj, inputs, outputs


class UserUnit(ControllerUnit):
    """A user's controller named by the String parameter ``controller = "module:attr"`` (its
    default: the class attribute ``spec``), imported at :meth:`initialize` by
    :func:`user_controller`: a python-control system, or a callable ``attr(dt)`` returning one.
    Its inputs/outputs are chosen by its signal labels when they are all names of
    :data:`SIGNALS` / :data:`COMMANDS`, else (e_y, e_z) -> (yaw, pitch)."""

    model = "UserUnit"
    spec: str = ""

    def _extra_params(self):
        return (_param("controller", type(self).spec, "String", "the user's controller 'module:attr': a "
                       "python-control system or a callable attr(dt) returning one"),)

    def initialize(self, start_values: Mapping[str, Any], t0: float, stop: float | None = None) -> None:
        spec = start_values.get("controller", self.values["controller"])
        if not isinstance(spec, str) or not spec:
            raise ControllerError(f"{self.name}: UserUnit needs its parameter controller = 'module:attr', "
                                  f"got {spec!r}")
        system, inputs, outputs = user_controller(spec)
        self._system = system
        self._in = tuple(inputs if inputs is not None else type(self).inputs)
        self._out = tuple(outputs if outputs is not None else type(self).outputs_)
        super().initialize(start_values, t0, stop)


class OpenLoopUnit(PidUnit):
    """The open-loop twin: the PID unit with ``closed_loop = false`` (feed-forward only): its plan
    steers the field axis along the path's tangent at the point nearest to the tracked position
    (rate-limited by ``max_turn_rate``) and carries the magnet along it at ``v_ff``, without
    correcting the robot's offset."""

    model = "OpenLoopUnit"
    defaults = {"closed_loop": False}
