"""Closed-loop control of the helical microrobot: controller units, linearisation, built-in
controllers and path-following metrics.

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
* **Carrying the magnet**: outside the core system the unit keeps the magnet a distance ``p``
  above the tracked robot, ``vel_cmd = k_follow (est + p e_z - magnet) (+ v_ff along x)``:
  the arm-dynamics version of the paper's ideal radial control.
* **Open loop** (``closed_loop = false``): every output is held at its feed-forward value, the
  field axis along the path's heading at the tracked x and the magnet travelling along +x at
  ``v_ff`` (the paper's open-loop radial travel, Fig. 7).
* Every command is clipped (angles to ``max_angle``, velocities to ``arm_v_max``) and the
  clips are counted in the outputs ``sat_angle`` and ``sat_vel``.
* The unit steps at the camera rate (``every * h = 1 / fps``, checked against ``dt``) and
  holds its outputs between steps (zero-order hold).  Before the tracker's first valid frame
  it outputs the feed-forward (angles of the reference path, no magnet motion).

Controllers in a scenario (parameters must be numbers or booleans, so a controller is chosen
by the unit class): ``python:helixcosim.control:PidUnit``, ``...:LqrUnit``, or
``...:UserUnit``, which imports the system named by the environment variable
``HELIXCOSIM_CONTROLLER = "module:attr"`` (an ``InputOutputSystem`` or a callable
``attr(dt) -> system``).  ``helixcosim closed-loop --controller module:attr`` sets it.
"""
from __future__ import annotations

import importlib
import math
import os
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .units import VarInfo

__all__ = ["ControllerError", "ControllerUnit", "PidUnit", "LqrUnit", "UserUnit", "OpenLoopUnit",
           "ActuatorSettings", "linearise", "steady_state", "pid_controller", "lqr_controller",
           "reference", "path_metrics", "SIGNALS", "COMMANDS", "ENV_CONTROLLER"]

ENV_CONTROLLER = "HELIXCOSIM_CONTROLLER"
#: signals a core system may take as inputs (computed by the unit at every step)
SIGNALS = {
    "e_y": "cross-track error y - y_ref(x) [m]",
    "e_z": "depth error z - z_ref [m]",
    "beta": "measured pitch of the helix axis, -asin(axis_z) [rad]",
    "gamma_err": "measured yaw of the helix axis minus the path's heading [rad]",
    "est_x": "tracked x [m]", "est_y": "tracked y [m]", "est_z": "tracked z [m]",
}
#: commands a core system may output (added to the feed-forward, then clipped)
COMMANDS = {
    "yaw": "field-axis yaw psi about +z [rad] (feed-forward: the path's heading)",
    "pitch": "field-axis elevation theta, positive up [rad]",
    "vel_y": "extra magnet velocity y [m/s]", "vel_z": "extra magnet velocity z [m/s]",
}


class ControllerError(ValueError):
    """A controller that cannot be used; the message names the controller and the value."""


# ------------------------------------------------------------------ reference path
def reference(x: np.ndarray | float, kind: int = 0, y0: float = 0.0, z_ref: float = 0.0,
              amplitude: float = 0.0, wavelength: float = 0.05, x_start: float = 0.0):
    """The reference path y_ref(x), z_ref and its heading.

    Parameters
    ----------
    x : float or ndarray, shape (n,)
        Position along the path [m].
    kind : int
        0 straight line y = y0; 1 sine y = y0 + A sin(2π (x - x_start) / Λ).
    y0, z_ref, amplitude, wavelength, x_start : float
        [m].

    Returns
    -------
    y_ref, z_ref, heading : float or ndarray, shape (n,)
        [m], [m], yaw of the path atan(dy_ref/dx) [rad].
    """
    x = np.asarray(x, float)
    if kind == 0:
        y = np.full_like(x, y0)
        slope = np.zeros_like(x)
    elif kind == 1:
        k = 2 * np.pi / wavelength
        y = y0 + amplitude * np.sin(k * (x - x_start))
        slope = amplitude * k * np.cos(k * (x - x_start))
    else:
        raise ControllerError(f"ref_kind = {kind!r} must be 0 (line) or 1 (sine)")
    out = (y, np.full_like(x, z_ref), np.arctan(slope))
    return tuple(float(v) for v in out) if out[0].ndim == 0 else out


# ------------------------------------------------------------------ the unit
def _wrap_system(sys, dt: float, name: str):
    """Return (step, reset, nstates) for a python-control system at sample time ``dt`` [s]."""
    import control as ct
    label = getattr(sys, "name", None) or type(sys).__name__
    if isinstance(sys, ct.TransferFunction):
        sys = ct.ss(sys)
    if isinstance(sys, ct.StateSpace):
        if sys.isctime(strict=True):
            sys = ct.sample_system(sys, dt, method="zoh")
        elif sys.dt is not True and not math.isclose(float(sys.dt), dt, rel_tol=1e-9, abs_tol=1e-12):
            raise ControllerError(f"controller {name!r}: system {label!r} is discrete with dt = {sys.dt!r} s, "
                                  f"but the unit steps every {dt!r} s (set the component's every so that "
                                  "every * h = dt, or give a continuous system)")
        A, B, C, D = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
        state = {"x": np.zeros(A.shape[0])}

        def step(u: np.ndarray) -> np.ndarray:
            x = state["x"]
            y = C @ x + D @ u
            state["x"] = A @ x + B @ u
            return y

        return step, lambda: state.update(x=np.zeros(A.shape[0])), A.shape[0]
    if isinstance(sys, ct.NonlinearIOSystem):
        n = sys.nstates
        x0 = np.zeros(n)
        state = {"x": x0.copy(), "t": 0.0}
        if sys.isctime(strict=True):
            def step(u):
                x, t = state["x"], state["t"]
                y = np.atleast_1d(np.asarray(sys._out(t, x, u), float))
                f = lambda tt, xx: np.asarray(sys._rhs(tt, xx, u), float)  # noqa: E731
                if n:
                    k1 = f(t, x); k2 = f(t + dt / 2, x + dt / 2 * k1)  # noqa: E702
                    k3 = f(t + dt / 2, x + dt / 2 * k2); k4 = f(t + dt, x + dt * k3)  # noqa: E702
                    state["x"] = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                state["t"] = t + dt
                return y
        else:
            if sys.dt is not True and not math.isclose(float(sys.dt), dt, rel_tol=1e-9, abs_tol=1e-12):
                raise ControllerError(f"controller {name!r}: system {label!r} is discrete with dt = {sys.dt!r} s, "
                                      f"but the unit steps every {dt!r} s")

            def step(u):
                x, t = state["x"], state["t"]
                y = np.atleast_1d(np.asarray(sys._out(t, x, u), float))
                if n:
                    state["x"] = np.asarray(sys._rhs(t, x, u), float)
                state["t"] = t + dt
                return y
        return step, lambda: state.update(x=x0.copy(), t=0.0), n
    raise ControllerError(f"controller {name!r}: {label!r} of type {type(sys).__name__} is not a python-control "
                          "StateSpace, TransferFunction or NonlinearIOSystem")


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


_PARAMS: dict[str, tuple[float, str]] = {
    "closed_loop": (True, "false: hold the core system's outputs at zero (feed-forward only: open loop)"),
    "dt": (1 / 60, "controller sample time [s] (= 1/fps; must equal every * h)"),
    "p": (0.082, "magnet height above the robot kept by the arm [m]"),
    "k_follow": (2.0, "gain of the magnet-carrying loop [1/s]"),
    "v_ff": (0.00145, "feed-forward magnet speed along x [m/s] (open loop: the only motion)"),
    "max_angle": (0.5, "limit of |yaw - heading_ref| and |pitch| [rad]"),
    "arm_v_max": (0.25, "limit of each magnet velocity command [m/s] (the actuator's arm_v_max)"),
    "ref_kind": (0, "reference path: 0 line, 1 sine"),
    "y_ref": (0.0, "reference y (line) or sine centre [m]"),
    "z_ref": (0.0, "reference depth [m]"),
    "amplitude": (0.0, "sine amplitude [m]"),
    "wavelength": (0.05, "sine wavelength [m]"),
    "x_start": (0.0, "sine phase origin [m]"),
    "bias_yaw": (0.0, "misalignment of the produced field axis in yaw [rad] (an actuation-plan or "
                      "calibration error, present in closed and open loop alike)"),
    "bias_pitch": (0.0, "misalignment of the produced field axis in elevation [rad]"),
}
_INPUTS = {"est_x": "tracked x [m]", "est_y": "tracked y [m]", "est_z": "tracked z [m]",
           "est_valid": "tracker estimate valid", "axis_x": "tracked axis x", "axis_y": "tracked axis y",
           "axis_z": "tracked axis z", "magnet_x": "magnet x [m]", "magnet_y": "magnet y [m]",
           "magnet_z": "magnet z [m]"}
_OUTPUTS = {"vel_cmd_x": "magnet velocity command x [m/s]", "vel_cmd_y": "magnet velocity command y [m/s]",
            "vel_cmd_z": "magnet velocity command z [m/s]", "field_axis_x": "wanted field axis x",
            "field_axis_y": "wanted field axis y", "field_axis_z": "wanted field axis z",
            "u_yaw": "commanded field-axis yaw [rad]", "u_pitch": "commanded field-axis elevation [rad]",
            "err_y": "measured cross-track error [m]", "err_z": "measured depth error [m]",
            "ref_y": "reference y at the tracked x [m]", "active": "1 once the controller acts on a frame",
            "sat_angle": "number of clipped angle commands so far", "sat_vel": "number of clipped velocity commands so far",
            "n_steps": "controller steps so far"}


class ControllerUnit:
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
        vr = 0
        self.variables: dict[str, VarInfo] = {}
        params = {**_PARAMS, **{k: (v, d) for k, (v, d) in self._extra_params().items()}}
        for k, v in self.defaults.items():
            params[k] = (v, params[k][1])
        for k, (v, d) in params.items():
            t = "Boolean" if isinstance(v, bool) else "Integer" if isinstance(v, int) else "Real"
            self.variables[k] = VarInfo(k, vr, t, "parameter", "fixed", d, v)
            vr += 1
        for k, d in _INPUTS.items():
            self.variables[k] = VarInfo(k, vr, "Boolean" if k == "est_valid" else "Real", "input",
                                        "discrete", d, False if k == "est_valid" else 0.0)
            vr += 1
        for k, d in _OUTPUTS.items():
            self.variables[k] = VarInfo(k, vr, "Real", "output", "discrete", d, 0.0)
            vr += 1
        self._defaults = {k: v.start for k, v in self.variables.items()}
        self.reset()

    def _extra_params(self) -> dict[str, tuple[Any, str]]:
        return {}

    # -- Unit interface
    def outputs(self) -> list[str]:
        return list(_OUTPUTS)

    def reset(self) -> None:
        self.values: dict[str, Any] = dict(self._defaults)
        self.values["field_axis_x"] = 1.0
        self._step = None
        self._h: float | None = None
        self._started = False

    def initialize(self, start_values: Mapping[str, Any], t0: float, stop: float | None = None) -> None:
        for k, v in start_values.items():
            if k not in self.variables:
                raise ControllerError(f"{self.name}: {self.model} has no variable {k!r}")
            self.values[k] = v
        v = self.values
        for k in ("dt", "p", "max_angle", "arm_v_max", "wavelength"):
            if not (isinstance(v[k], (int, float)) and math.isfinite(v[k]) and v[k] > 0):
                raise ControllerError(f"{self.name}: {k} = {v[k]!r} must be a finite number > 0")
        sys = self._system
        if sys is None:
            raise ControllerError(f"{self.name}: {self.model} has no system")
        if callable(sys) and not hasattr(sys, "ninputs"):
            sys = sys(float(v["dt"]), dict(v))
        _check_io(sys, self._in, self._out, self.name)
        self.core = sys
        self._step, self._reset_core, _ = _wrap_system(sys, float(v["dt"]), self.name)
        self._set_commands(float(v["est_x"]), 0.0, 0.0, np.zeros(0), hold=True)

    def setter(self, names: Sequence[str]) -> Callable:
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
    def _ref(self, x: float):
        v = self.values
        return reference(x, int(v["ref_kind"]), v["y_ref"], v["z_ref"], v["amplitude"], v["wavelength"],
                         v["x_start"])

    def _set_commands(self, x: float, e_y: float, e_z: float, u: np.ndarray, hold: bool) -> None:
        v = self.values
        yr, zr, head = self._ref(x)
        cmd = dict(zip(self._out, u)) if not hold else {}
        amax = float(v["max_angle"])
        sat_a = 0
        dyaw = float(cmd.get("yaw", 0.0))
        pitch = float(cmd.get("pitch", 0.0))
        if abs(dyaw) > amax:
            dyaw, sat_a = math.copysign(amax, dyaw), sat_a + 1
        if abs(pitch) > amax:
            pitch, sat_a = math.copysign(amax, pitch), sat_a + 1
        yaw = head + dyaw
        # the axis the actuator really produces carries the plan's misalignment
        ya, pa = yaw + float(v["bias_yaw"]), pitch + float(v["bias_pitch"])
        v.update(u_yaw=yaw, u_pitch=pitch, field_axis_x=math.cos(pa) * math.cos(ya),
                 field_axis_y=math.cos(pa) * math.sin(ya), field_axis_z=math.sin(pa),
                 err_y=e_y, err_z=e_z, ref_y=yr)
        vmax = float(v["arm_v_max"])
        sat_v = 0
        if hold:
            vel = [0.0, 0.0, 0.0]
        elif not bool(v["closed_loop"]):
            vel = [float(v["v_ff"]), 0.0, 0.0]  # open loop: travel along x at the feed-forward speed
        else:
            k = float(v["k_follow"])
            vel = [float(v["v_ff"]) + k * (v["est_x"] - v["magnet_x"]),
                   k * (v["est_y"] - v["magnet_y"]) + float(cmd.get("vel_y", 0.0)),
                   k * (v["est_z"] + v["p"] - v["magnet_z"]) + float(cmd.get("vel_z", 0.0))]
        for i, c in enumerate("xyz"):
            if abs(vel[i]) > vmax:
                vel[i], sat_v = math.copysign(vmax, vel[i]), sat_v + 1
            v[f"vel_cmd_{c}"] = vel[i]
        v["sat_angle"] = v["sat_angle"] + sat_a
        v["sat_vel"] = v["sat_vel"] + sat_v

    def signals(self) -> dict[str, float]:
        """The :data:`SIGNALS` at the current inputs."""
        v = self.values
        yr, zr, head = self._ref(float(v["est_x"]))
        ax, ay, az = float(v["axis_x"]), float(v["axis_y"]), float(v["axis_z"])
        return {"e_y": v["est_y"] - yr, "e_z": v["est_z"] - zr,
                "beta": -math.asin(max(-1.0, min(1.0, az))),
                "gamma_err": math.atan2(ay, ax) - head,
                "est_x": v["est_x"], "est_y": v["est_y"], "est_z": v["est_z"]}

    def do_step(self, t: float, h: float) -> None:
        dt = float(self.values["dt"])
        if self._h is None:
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
        s = self.signals()
        u = np.array([s[n] for n in self._in], float)
        y = np.asarray(self._step(u), float).ravel()
        if not np.all(np.isfinite(y)):
            raise ControllerError(f"{self.name}: system output {y!r} is not finite at t = {t!r} s")
        self._set_commands(float(v["est_x"]), s["e_y"], s["e_z"],
                           y if bool(v["closed_loop"]) else np.zeros_like(y), hold=False)


# ------------------------------------------------------------------ built-ins
def pid_controller(kp: float = 60.0, ki: float = 2.0, kd: float = 0.0, tf: float = 1.0,
                   kh: float = 2.0, decoupler: np.ndarray | None = None):
    """Cascaded PID: cross-track and depth (outer) over heading (inner), to the field-axis angles.

    Outer loop, per channel: the wanted headings γ* = −C(s) e_y (a robot off the path to +y
    turns towards −y) and β* = +C(s) e_z (a robot above the path pitches nose down), with
    C(s) = kp + ki/s + kd s/(tf s + 1) [rad/m] (derivative filtered by ``tf`` [s] against the
    tracker's 0.2 mm noise).  Inner loop: the heading command h = h* + kh (h* − h_meas) [rad]
    with h_meas = (β, γ_err) from the tracked axis.  The headings become field-axis commands
    through ``decoupler`` (2 x 2; default yaw = γ, pitch = −β), the inverse of the static map
    from (yaw, pitch) to the steady heading of the linearised model (:func:`heading_decoupler`).

    Returns
    -------
    control.StateSpace
        4 inputs (e_y, e_z, beta, gamma_err), 2 outputs (yaw, pitch).
    """
    import control as ct
    s = ct.tf("s")
    c = kp + ki / s + (kd * s / (tf * s + 1) if kd else 0)
    pi = ct.append(ct.ss(c), ct.ss(c))  # (C e_y, C e_z)
    to_heading = np.array([[0.0, 1.0], [-1.0, 0.0]])  # (beta*, gamma*) = (C e_z, -C e_y)
    D = np.array([[0.0, 1.0], [-1.0, 0.0]]) if decoupler is None else np.asarray(decoupler, float)
    Tout = (1.0 + kh) * D @ to_heading
    A, B = np.asarray(pi.A), np.hstack([np.asarray(pi.B), np.zeros((pi.nstates, 2))])
    C = Tout @ np.asarray(pi.C)
    Dm = np.hstack([Tout @ np.asarray(pi.D), -kh * D])
    return ct.ss(A, B, C, Dm, inputs=["e_y", "e_z", "beta", "gamma_err"], outputs=["yaw", "pitch"],
                 name="pid")


def heading_decoupler(plant=None, **lin) -> np.ndarray:
    """M with (yaw, pitch) = M (β*, γ*): the inverse of the static gain from the field-axis angles
    to the steady heading (β, γ) of the linearised model (its heading rows and actuator-lag
    columns, :func:`linearise`)."""
    G = plant if plant is not None else linearise(**lin)
    A = np.asarray(G.A)
    Ahh, Ahu = A[2:4, 2:4], A[2:4, 4:6]
    gain = -np.linalg.solve(Ahh, Ahu)  # steady (beta, gamma) per (psi_a, theta_a)
    return np.linalg.inv(gain)


@lru_cache(maxsize=8)
def _cached_decoupler(eta1: float, f: float, p: float) -> np.ndarray:
    return heading_decoupler(eta1=eta1, actuator=ActuatorSettings(f=f, p=p))


class PidUnit(ControllerUnit):
    """Built-in PID cross-track/depth controller (:func:`pid_controller`): ``kp`` [rad/m],
    ``ki`` [rad/(m s)], ``kd`` [rad s/m], ``tf`` [s] are parameters."""

    model = "PidUnit"
    inputs = ("e_y", "e_z", "beta", "gamma_err")

    def _extra_params(self):
        return {"kp": (150.0, "outer proportional gain [rad/m]"), "ki": (5.0, "outer integral gain [rad/(m s)]"),
                "kd": (0.0, "outer derivative gain [rad s/m]"), "tf": (1.0, "derivative filter [s]"),
                "kh": (2.0, "inner heading gain [1]"),
                "decouple": (True, "map the wanted headings through the linearised model's static "
                                   "inverse (heading_decoupler)"),
                "design_eta1": (5.0, "viscosity the decoupler is designed for [Pa s]"),
                "design_f": (2.0, "field frequency the decoupler is designed for [Hz]")}

    @staticmethod
    def system(dt, values):
        D = (_cached_decoupler(float(values["design_eta1"]), float(values["design_f"]), float(values["p"]))
             if bool(values["decouple"]) else None)
        return pid_controller(values["kp"], values["ki"], values["kd"], values["tf"], values["kh"],
                              decoupler=D)


@dataclass(frozen=True)
class ActuatorSettings:
    """Actuator settings for the linearisation: f [Hz], p [m], moment [A m^2], axis_tau [s]."""

    f: float = 2.0
    p: float = 0.082
    moment: float = 18.89
    axis_tau: float = 0.1


def _plant_model(eta1: float):
    from helixcosim.helixplant import PlantModel, PlantParams
    return PlantModel(PlantParams(eta1=eta1, position_mode=1))


@lru_cache(maxsize=8)
def steady_state(eta1: float = 5.0, f: float = 2.0, p: float = 0.082, moment: float = 18.89,
                 t_settle: float = 15.0, h: float = 0.01) -> tuple[np.ndarray, float]:
    """Steady swimming under ideal radial control (offset p above, field turning about +x).

    Returns
    -------
    x : ndarray, shape (6,)
        Plant state after ``t_settle`` [s] from rest at the origin.
    phase_time : float
        Time [s] of that state (the magnet's phase is 2π f t).
    """
    from helixcosim.helixplant import radial_magnet
    from helixcosim.helixplant import PlantIntegrator
    model = _plant_model(eta1)
    mag0 = radial_magnet(f, p, moment, sense=-1.0, offset_mode=True)
    integ = PlantIntegrator(model, np.zeros(6))
    n = int(round(t_settle / h))
    for k in range(n):
        integ.advance(h, mag0.advanced(k * h, derivatives=False))
    return integ.x.copy(), n * h


def _field_axis(yaw: float, pitch: float) -> np.ndarray:
    return np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])


def _spin_axis(yaw: float, pitch: float, p: float) -> np.ndarray:
    """Eq. 3: the magnet's spin axis for a wanted field axis, magnet at +p z above the robot."""
    r = np.array([0.0, 0.0, -1.0])  # from the magnet to the robot
    H = 3 * np.outer(r, r) - np.eye(3)
    a = H @ _field_axis(yaw, pitch)
    return a / np.linalg.norm(a)


def linearise(eta1: float = 5.0, actuator: ActuatorSettings = ActuatorSettings(), n_samples: int = 48,
              t_settle: float = 15.0, include_actuator: bool = True):
    """Period-averaged linear model of plant + actuator about steady swimming along +x.

    The plant's exact Jacobian J = ∂g/∂z (``PlantModel.rhs(jac=True)``, position_mode 1, the
    magnet ``p`` above the robot) is sampled at ``n_samples`` instants over one field rotation
    (1/f) along the steady trajectory (:func:`steady_state`) and averaged.  The inputs are the
    field-axis angles: a change (δψ, δθ) turns the magnet's spin axis â (Eq. 3) rigidly with
    its moment, so the chain rule uses dΩ = δe × Ω and dM = δe × M with δe = â × dâ.
    The actuator's axis lag is added as ψ̇_a = (ψ_cmd - ψ_a)/τ (same for θ).

    Parameters
    ----------
    eta1 : float
        Viscosity [Pa s].
    actuator : ActuatorSettings
    n_samples : int
        Samples over the period.
    t_settle : float
        Time of steady swimming before the averaging period [s].
    include_actuator : bool
        Append the two actuator lag states.

    Returns
    -------
    control.StateSpace
        Continuous.  States (y [m], z [m], beta [rad], gamma [rad][, psi_a, theta_a [rad]]),
        inputs (yaw, pitch) [rad] of the commanded field axis, outputs (y, z, beta, gamma): what
        the tracker measures (positions y, z and the axis's pitch and yaw).
    """
    import control as ct
    a0 = actuator
    x_ss, t0 = steady_state(eta1, a0.f, a0.p, a0.moment, t_settle)
    from helixcosim.helixplant import radial_magnet
    model = _plant_model(eta1)
    mag0 = radial_magnet(a0.f, a0.p, a0.moment, sense=-1.0, offset_mode=True)
    T = 1.0 / abs(a0.f)
    # d(spin axis)/d(yaw, pitch) at (0, 0) from Eq. 3 (a closed-form map: central differences)
    eps = 1e-6
    da = np.column_stack([(_spin_axis(eps, 0, a0.p) - _spin_axis(-eps, 0, a0.p)) / (2 * eps),
                          (_spin_axis(0, eps, a0.p) - _spin_axis(0, -eps, a0.p)) / (2 * eps)])
    ahat = _spin_axis(0.0, 0.0, a0.p)
    de = np.cross(ahat[:, None].T, da.T).T  # rotation vector per unit input, shape (3, 2)
    idx = [1, 2, 4, 5]
    A = np.zeros((4, 4))
    B = np.zeros((4, 2))
    from helixcosim.helixplant import PlantIntegrator
    integ = PlantIntegrator(model, x_ss)
    h = T / n_samples
    for k in range(n_samples):
        mag = mag0.advanced(t0 + k * h, derivatives=False)
        _, J, _ = model.rhs(integ.x, mag.pos, mag.moment, mag.spin, jac=True)
        dM = np.cross(de.T, mag.moment).T
        dW = np.cross(de.T, mag.spin).T
        Bk = J[:, 9:12] @ dM + J[:, 12:15] @ dW
        A += J[np.ix_(idx, idx)] / n_samples
        B += Bk[idx] / n_samples
        integ.advance(h, mag)
    names = ["y", "z", "beta", "gamma"]
    if include_actuator:
        tau = a0.axis_tau
        Af = np.block([[A, B], [np.zeros((2, 4)), -np.eye(2) / tau]])
        Bf = np.vstack([np.zeros((4, 2)), np.eye(2) / tau])
        Cf = np.hstack([np.eye(4), np.zeros((4, 2))])
        return ct.ss(Af, Bf, Cf, np.zeros((4, 2)), inputs=["yaw", "pitch"], outputs=names,
                     states=names + ["psi_a", "theta_a"], name="helix_linear")
    return ct.ss(A, B, np.eye(4), np.zeros((4, 2)), inputs=["yaw", "pitch"], outputs=names,
                 states=names, name="helix_linear")


def lqr_controller(plant=None, q_pos: float = 1.0 / 0.0005 ** 2, q_int: float = 0.02 / 0.0005 ** 2,
                   q_ang: float = 1.0 / 0.2 ** 2, r: float = 1.0 / 0.1 ** 2, **lin):
    """LQR servo on the linearised model, with integral action on the position errors.

    Augmented state (y, z, beta, gamma, psi_a, theta_a, ∫e_y, ∫e_z); ``control.lqr`` with
    Q = diag(q_pos, q_pos, q_ang, q_ang, 0, 0, q_int, q_int) [1/m², 1/rad², 1/(m² s²)] and
    R = r I [1/rad²].  The controller uses the measurements (e_y, e_z, beta, gamma_err) for the
    first four states, its own replica of the actuator lag for psi_a, theta_a, and integrators:

    Returns
    -------
    control.StateSpace
        Continuous, 4 states (∫e_y, ∫e_z, psi_a, theta_a), inputs (e_y, e_z, beta, gamma_err),
        outputs (yaw, pitch) [rad]; the unit discretises it (ZOH) at the camera rate.
    """
    import control as ct
    G = plant if plant is not None else linearise(**lin)
    A, B = np.asarray(G.A), np.asarray(G.B)
    n = A.shape[0]
    Cp = np.zeros((2, n))
    Cp[0, 0] = Cp[1, 1] = 1.0
    Aa = np.block([[A, np.zeros((n, 2))], [Cp, np.zeros((2, 2))]])
    Ba = np.vstack([B, np.zeros((2, 2))])
    Q = np.diag([q_pos, q_pos, q_ang, q_ang] + [0.0] * (n - 4) + [q_int, q_int])
    K, _, _ = ct.lqr(Aa, Ba, Q, r * np.eye(2))
    Km, Ka, Ki = K[:, :4], K[:, 4:n], K[:, n:]
    tau = ActuatorSettings().axis_tau if "actuator" not in lin else lin["actuator"].axis_tau
    # controller states c = (xi (2), a (2)); u = -Km m - Ka a - Ki xi
    Ac = np.block([[np.zeros((2, 2)), np.zeros((2, 2))], [-Ki / tau, -(np.eye(2) + Ka) / tau]])
    Bc = np.vstack([np.hstack([np.eye(2), np.zeros((2, 2))]), -Km / tau])
    Cc = np.hstack([-Ki, -Ka])
    Dc = -Km
    return ct.ss(Ac, Bc, Cc, Dc, inputs=["e_y", "e_z", "beta", "gamma_err"], outputs=["yaw", "pitch"],
                 name="lqr")


class LqrUnit(ControllerUnit):
    """Built-in LQR servo (:func:`lqr_controller`) designed on :func:`linearise` at the unit's
    parameters ``design_eta1`` [Pa s], ``design_f`` [Hz] and ``p`` [m]."""

    model = "LqrUnit"
    inputs = ("e_y", "e_z", "beta", "gamma_err")

    def _extra_params(self):
        return {"design_eta1": (5.0, "viscosity the LQR is designed for [Pa s]"),
                "design_f": (2.0, "field frequency the LQR is designed for [Hz]")}

    @staticmethod
    def system(dt, values):
        return _cached_lqr(float(values["design_eta1"]), float(values["design_f"]), float(values["p"]))


@lru_cache(maxsize=8)
def _cached_lqr(eta1: float, f: float, p: float):
    return lqr_controller(eta1=eta1, actuator=ActuatorSettings(f=f, p=p))


def _import_attr(spec: str):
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


class UserUnit(ControllerUnit):
    """A user's controller named by ``HELIXCOSIM_CONTROLLER = "module:attr"`` (or the class
    attribute ``spec``): a python-control system, or a callable ``attr(dt)`` returning one.
    Its inputs/outputs are chosen by its signal labels when they are all names of
    :data:`SIGNALS` / :data:`COMMANDS`, else (e_y, e_z) -> (yaw, pitch)."""

    model = "UserUnit"
    spec: str | None = None

    def __init__(self, name: str):
        spec = os.environ.get(ENV_CONTROLLER) or type(self).spec
        if not spec:
            raise ControllerError(f"{name}: UserUnit needs {ENV_CONTROLLER} = 'module:attr'")
        obj = _import_attr(spec)
        if callable(obj) and not hasattr(obj, "ninputs"):
            obj = obj(1 / 60)
        ins = list(getattr(obj, "input_labels", []) or [])
        outs = list(getattr(obj, "output_labels", []) or [])
        inputs = ins if ins and all(s in SIGNALS for s in ins) else None
        outputs = outs if outs and all(s in COMMANDS for s in outs) else None
        super().__init__(name, obj, inputs, outputs)


class OpenLoopUnit(PidUnit):
    """The open-loop twin: the PID unit with ``closed_loop = false`` (feed-forward only)."""

    model = "OpenLoopUnit"
    defaults = {"closed_loop": False}


# ------------------------------------------------------------------ metrics
def path_metrics(columns: Mapping[str, np.ndarray], ref: Mapping[str, float] | None = None,
                 band: float = 1e-3, t_from: float = 0.0, unit: str = "controller",
                 arm_v_max: float = 0.25, max_angle: float = 0.5) -> dict[str, Any]:
    """Path-following metrics of a run.

    Parameters
    ----------
    columns : mapping
        Run columns with ``time``, ``plant.x/y/z`` and ``<unit>.u_yaw/u_pitch/vel_cmd_*``,
        ``<unit>.sat_angle``, ``<unit>.sat_vel``, ``<unit>.n_steps``.
    ref : mapping
        Reference path keywords of :func:`reference` (kind, y0, z_ref, amplitude, wavelength,
        x_start).
    band : float
        Settling band on the cross-track distance [m].
    t_from : float
        Errors before this time [s] are left out of the RMS/max.

    Returns
    -------
    dict
        ``rms_error``, ``max_error`` [m] (distance to the path in y-z, true positions),
        ``rms_error_y``, ``rms_error_z`` [m], ``settling_time`` [s] (after which the error
        stays within ``band``; None if never), ``wobble_box`` [m] (y, z extent), effort
        (``rms_yaw``, ``max_yaw``, ``rms_pitch``, ``max_pitch`` [rad] about the path heading;
        ``rms_vel``, ``max_vel`` [m/s]), ``saturation_fraction`` (clipped commands / steps).
    """
    ref = dict(ref or {})
    t = np.asarray(columns["time"], float)
    x, y, z = (np.asarray(columns[f"plant.{c}"], float) for c in "xyz")
    yr, zr, head = reference(x, **ref)
    ey, ez = y - yr, z - zr
    d = np.hypot(ey * np.cos(head), ez)
    sel = t >= t_from
    out: dict[str, Any] = {
        "rms_error": float(np.sqrt(np.mean(d[sel] ** 2))), "max_error": float(np.max(d[sel])),
        "rms_error_y": float(np.sqrt(np.mean((ey * np.cos(head))[sel] ** 2))),
        "rms_error_z": float(np.sqrt(np.mean(ez[sel] ** 2))),
        "final_error": float(d[-1]), "band": band,
        "wobble_box": [float(np.ptp(y)), float(np.ptp(z))],
        "distance_x": float(x[-1] - x[0]),
    }
    outside = np.nonzero(d > band)[0]
    out["settling_time"] = (float(t[0]) if outside.size == 0 else
                            None if outside[-1] == len(t) - 1 else float(t[outside[-1] + 1]))
    u = f"{unit}."
    if f"{u}u_yaw" in columns:
        dyaw = np.asarray(columns[f"{u}u_yaw"], float) - head
        pitch = np.asarray(columns[f"{u}u_pitch"], float)
        vel = np.column_stack([np.asarray(columns[f"{u}vel_cmd_{c}"], float) for c in "xyz"])
        out.update(rms_yaw=float(np.sqrt(np.mean(dyaw ** 2))), max_yaw=float(np.max(np.abs(dyaw))),
                   rms_pitch=float(np.sqrt(np.mean(pitch ** 2))), max_pitch=float(np.max(np.abs(pitch))),
                   rms_vel=float(np.sqrt(np.mean(vel ** 2))), max_vel=float(np.max(np.abs(vel))))
        n = float(np.asarray(columns[f"{u}n_steps"])[-1])
        sat = float(np.asarray(columns[f"{u}sat_angle"])[-1] + np.asarray(columns[f"{u}sat_vel"])[-1])
        out["saturations"] = int(sat)
        out["saturation_fraction"] = sat / max(1.0, 5.0 * n)  # of the 5 clipped command channels
    return out
