"""Long file: one class, the actuator model, whose step and exact tangents (motor, arm, spin axis) share its state.

The rotating-permanent-magnet actuator: motor, manipulator, modes, sensitivities.

Lab frame: the robot swims along +x, gravity is along −z, the magnet sits above
the robot (offset direction ``ê = (0, 0, 1)`` by default, distance ``p``).

The magnet's dipole moment is perpendicular to its spin axis ``â`` (the N45
disk is magnetised along its own axis and spun about a diameter)::

    M(t) = ‖M‖ (cos φ û + sin φ (â × û))

with ``φ`` the magnet phase (motor dynamics, :mod:`rpmactuator.follower`) and
``û ⊥ â`` a reference direction carried with the magnet.  Its angular velocity
is ``w = φ̇ â + w_axis`` (``w_axis``: reorientation of the spin axis, mode 0).

Modes (parameter ``mode``):

0. direct commands: the manipulator follows ``vel_cmd`` (``cmd_kind`` 0) or
   ``pos_cmd`` (``cmd_kind`` 1) from ``magnet0``; the spin axis follows
   ``axis_cmd`` or, with ``axis_from_field``, ``Ω̂ = H ω̂_h / ‖H ω̂_h‖`` for the
   wanted field axis ``field_axis`` at the robot (Eq. 3), with a first-order
   geodesic lag ``axis_tau``;
1. open-loop radial travel: the magnet starts at ``robot0 + p ê`` and the
   manipulator follows a velocity command ``travel_speed`` along +x; spin axis
   ``−spin_sign · x``, so that on the robot's line the field turns about
   ``+spin_sign · x`` (radial position: ``H⁻¹ Ω̂ = −Ω̂``: the field turns opposite to the magnet);
2. ideal radial control (the paper's simulations): the magnet stays at the
   constant offset ``p ê`` from the robot's centre of mass; the position
   outputs ARE that offset (plant parameter ``position_mode = 1``) and the
   velocity outputs are zero; spin axis ``−spin_sign · x`` as in mode 1;
3. ideal axial control: as 2, with the spin axis ``spin_sign · (−ê)`` along
   the line from the magnet to the robot (the field turns with the magnet).

The published derivatives with respect to ``q = (f, p, moment)`` are exact:
the motor and manipulator states carry forward sensitivities propagated by the
same closed-form solution as the state (:func:`rpmactuator.follower.advance`).
Inputs are treated as independent of ``q`` (partial derivatives of this FMU
alone; the coupled loop is the orchestrator's business).
"""
from __future__ import annotations

import math
from typing import Any, Callable, Mapping, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .dipole import (MU0, DipoleGeometryError, cross3, norm3, perpendicular_unit, rodrigues,
                     spin_axis_for_field_axis, unit)
from .follower import FollowerState, advance
from .limits import FollowerLimits, LimitSensitivities
from .interface import OUTPUTS, TANGENT_SEEDS
from .params import (ActuatorInputError, ActuatorInputs, ActuatorParameterError, ActuatorParams,
                     WorkspaceError, mode_seed_problems)
from .profiles import position_profile, velocity_profile

__all__ = ["ActuatorState", "RpmActuatorModel", "OUTPUT_NAMES", "TANGENT_STATE_NAMES"]

_XYZ = ("x", "y", "z")


def _cross(a, b) -> NDArray[np.float64]:
    """``numpy.cross`` of 3-vectors or rows of 3-vectors (broadcast), the same products and
    differences, without its axis handling (about ten times faster on these small arrays)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)

#: the 12 magnet-state output names, in the order pos, vel, moment, spin
_STATE_NAMES = tuple(f"magnet_{tag}{c}" for tag in ("", "v", "m", "w") for c in ("x", "y", "z"))
#: every output, in the order of :meth:`RpmActuatorModel.output_values` (that of ``OUTPUTS``)
OUTPUT_NAMES: tuple[str, ...] = (
    *_STATE_NAMES,
    *(f"magnet_a{c}" for c in _XYZ), *(f"spin_axis_{c}" for c in _XYZ),
    "magnet_phase", "magnet_rate", "motor_rate", "motor_acc", "b_ref")
assert OUTPUT_NAMES == tuple(name for name, *_ in OUTPUTS)
#: the 12 magnet-state outputs that have tangents, in the order of one direction's block of
#: :meth:`RpmActuatorModel.tangent_values`
TANGENT_STATE_NAMES: tuple[str, ...] = _STATE_NAMES
_ROBOT_NAMES = tuple(f"robot_{c}" for c in _XYZ)
_VEL_CMD_NAMES = tuple(f"vel_cmd_{c}" for c in _XYZ)
_POS_CMD_NAMES = tuple(f"pos_cmd_{c}" for c in _XYZ)


class ActuatorState(NamedTuple):
    """Complete internal state (an immutable named tuple; picklable, compared bit for bit by
    the tests).

    Attributes
    ----------
    motor : FollowerState
        Magnet phase [rad] and its reference (magnet side).
    arm : tuple of FollowerState or None
        Manipulator axes x, y, z [m] (modes 0, 1); ``None`` in the ideal modes.
    axis : ndarray, shape (3,)
        Unit spin axis ``â``.
    ref : ndarray, shape (3,)
        Unit reference direction ``û ⊥ â`` (phase 0).
    axis_rate : ndarray, shape (3,)
        Angular velocity of the spin-axis reorientation [rad/s].
    n_steps : int
        Steps taken.
    warned : frozenset of str
        Warnings already issued (each is issued once).
    """

    motor: FollowerState
    arm: tuple[FollowerState, FollowerState, FollowerState] | None
    axis: NDArray[np.float64]
    ref: NDArray[np.float64]
    axis_rate: NDArray[np.float64]
    n_steps: int = 0
    warned: frozenset[str] = frozenset()
    #: sensitivities of ``axis``, ``ref`` and ``axis_rate``, one 3-vector per column
    #: (mode 0; ``None``: all zero)
    s_axis: tuple | None = None
    s_ref: tuple | None = None
    s_axis_rate: tuple | None = None


class RpmActuatorModel:
    """The actuator for one set of parameters.

    Parameters
    ----------
    params : ActuatorParams
        Checked here; :class:`ActuatorParameterError` lists every problem.
    tangent_params : sequence of str, optional
        One entry per tangent direction k: the name of the own Real parameter (one of
        :data:`TANGENT_SEEDS`) that seeds direction k, or ``""`` (it then reaches the actuator only
        through the input tangents given to :meth:`step`).  The state carries one
        sensitivity column per direction.
    """

    def __init__(self, params: ActuatorParams, tangent_params: "tuple[str, ...] | list[str]" = ()
                 ) -> None:
        problems = params.problems() + mode_seed_problems(tangent_params, params["mode"])
        problems += [f"tangent direction {k}: {name!r} is not one of the actuator's seeds "
                     f"(TANGENT_SEEDS) nor empty" for k, name in enumerate(tangent_params)
                     if name != "" and name not in TANGENT_SEEDS]
        if problems:
            raise ActuatorParameterError("; ".join(problems))
        self.tangent_params = tuple(tangent_params)
        #: the parameter seeding each sensitivity column ("" for none)
        self.seeds: tuple[str, ...] = self.tangent_params
        self.nd = nd = len(self.seeds)
        self.params = params
        eff = params.effective()
        self.eff = eff
        self.mode: int = int(eff["mode"])
        self.moment: float = float(eff["moment"])
        self.f: float = float(eff["f"])
        self.p: float = float(eff["p"])
        self.gear: float = float(eff["gear_ratio"])
        self.offset_dir = unit(params.vec("offset_"), "offset")
        self.motor_lim = FollowerLimits(float(eff["motor_wn"]),
                                        float(eff["motor_speed_max"]) / self.gear,
                                        float(eff["motor_acc_max"]) / self.gear)
        self.arm_lim = FollowerLimits(float(eff["arm_wn"]), float(eff["arm_v_max"]),
                                      float(eff["arm_a_max"]))
        self.ws_lo = np.array([eff[f"ws_{c}min"] for c in _XYZ], dtype=float)
        self.ws_hi = np.array([eff[f"ws_{c}max"] for c in _XYZ], dtype=float)
        self.spin_sign = int(eff["spin_sign"])
        self.use_f_cmd = bool(eff["use_f_cmd"])
        self.start_at_rest = bool(eff["start_at_rest"])
        self.cmd_kind = int(eff["cmd_kind"])
        self.axis_from_field = bool(eff["axis_from_field"])
        self.axis_tau = float(eff["axis_tau"])
        self.travel_speed = float(eff["travel_speed"])
        # per-step constants (plain floats: cheaper than numpy for 3-vectors, same numbers)
        self._ws = tuple(zip(self.ws_lo.tolist(), self.ws_hi.tolist()))  # (lo, hi) per axis
        self._zero = (0.0,) * nd
        # sensitivity of the motor's velocity target (without use_f_cmd: 2π ∂f/∂q)
        self._motor_s_target = (tuple(2.0 * math.pi * x for x in self.dseed("f"))
                                if not self.use_f_cmd else self._zero)
        self._offset_pos = (self.p * self.offset_dir).tolist()  # p ê: the ideal modes' position
        # ê = unit(offset): ê_λ = (e − ê ê_e)/‖offset‖ per column seeded by offset_e
        noff = norm3(params.vec("offset_"))
        self._d_offset = tuple(
            tuple(((np.eye(3)[_XYZ.index(q[-1])] - self.offset_dir * self.offset_dir[_XYZ.index(q[-1])])
                   / noff).tolist()) if q.startswith("offset_") else (0.0, 0.0, 0.0)
            for q in self.seeds)
        # modes 2, 3: position p ê, zero velocity; the rows (x, y, z) of their sensitivities
        # (∂p ê + p ê_λ)
        dp = self.dseed("p")
        self._ideal_s_pos = tuple(tuple((e * x if x else 0.0) + (self.p * d[i] if d[i] else 0.0)
                                        for x, d in zip(dp, self._d_offset))
                                  for i, e in enumerate(self.offset_dir.tolist()))
        self._zero_rows = (self._zero,) * 3
        # limits as functions of the parameters (motor limits are motor-side / gear ratio)
        g, dg = self.gear, self.dseed("gear_ratio")
        sm, am = float(eff["motor_speed_max"]), float(eff["motor_acc_max"])
        self._motor_s_lim = self._lim_or_none(LimitSensitivities(
            self.dseed("motor_wn"),
            tuple(x / g - sm * y / (g * g) for x, y in zip(self.dseed("motor_speed_max"), dg)),
            tuple(x / g - am * y / (g * g) for x, y in zip(self.dseed("motor_acc_max"), dg))))
        self._arm_s_lim = self._lim_or_none(LimitSensitivities(
            self.dseed("arm_wn"), self.dseed("arm_v_max"), self.dseed("arm_a_max")))
        self._s_travel = self.dseed("travel_speed")
        self._s_tau = self.dseed("axis_tau")
        self._b_ref = MU0 * self.moment / (4.0 * math.pi * self.p**3)

    def dseed(self, name: str) -> tuple[float, ...]:
        """∂(parameter ``name``)/∂(column seed), one entry per sensitivity column."""
        return tuple(1.0 if s == name else 0.0 for s in self.seeds)

    @staticmethod
    def _lim_or_none(s_lim: LimitSensitivities) -> LimitSensitivities | None:
        return s_lim if s_lim.any() else None

    def input_columns(self, tangents: Mapping[str, Any] | None, name: str) -> tuple[float, ...]:
        """Sensitivity columns of the input ``name``: ``tangents[name][k]`` per direction
        (zero where not given)."""
        nt = self.nd
        if not tangents or not nt or name not in tangents:
            return self._zero
        x = tuple(float(v) for v in tangents[name][:nt])
        return x + (0.0,) * (nt - len(x))

    # ------------------------------------------------------------ initial state
    def initial_state(self) -> ActuatorState:
        """State at the start time (depends on the parameters only)."""
        nq = self.nd
        wn = self.motor_lim.wn
        omega = 2.0 * math.pi * self.f
        phase0 = float(self.eff["phase0"])
        s_phase0 = self.dseed("phase0")
        if self.start_at_rest:
            motor = FollowerState.at_rest(phase0, nq, s_y=s_phase0)
        else:
            s_w = tuple(2.0 * math.pi * x for x in self.dseed("f"))
            motor = FollowerState.steady_ramp(phase0, omega, wn, nq, s_y=s_phase0, s_v=s_w,
                                              s_wn=self.dseed("motor_wn"))

        arm = None
        s_axis = None
        if self.mode == 0:
            start = self.params.vec("magnet0_")
            arm = tuple(FollowerState.at_rest(start[i], nq, s_y=self.dseed(f"magnet0_{c}"))
                        for i, c in enumerate(_XYZ))
            w0 = self.params.vec("axis0_")
            axis = unit(w0, "axis0")
            ref = perpendicular_unit(axis, ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)))
            nw = norm3(w0)
            da = tuple(tuple(((np.eye(3)[_XYZ.index(q[-1])] - axis * axis[_XYZ.index(q[-1])]) / nw)
                             .tolist()) if q.startswith("axis0_") else (0.0, 0.0, 0.0)
                       for q in self.seeds)                   # (e − â â_e)/‖axis0‖
            s_axis = self._frame_tangents(axis, ref, ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)), da, ())
        else:
            if self.mode in (1, 2):  # radial: the field turns opposite to the magnet
                axis = -self.spin_sign * np.array([1.0, 0.0, 0.0])
                da = ((0.0, 0.0, 0.0),) * self.nd
            else:
                axis = -self.spin_sign * self.offset_dir
                da = tuple(tuple(-self.spin_sign * x for x in d) for d in self._d_offset)
            preferred = (self.offset_dir, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0))
            ref = perpendicular_unit(axis, preferred)
            s_axis = self._frame_tangents(axis, ref, preferred, da, (self._d_offset,))
            if self.mode == 1:
                start = self.params.vec("robot0_") + self.p * self.offset_dir
                axes = []
                dp = self.dseed("p")
                for i in range(3):
                    e_i = float(self.offset_dir[i])
                    s_y = tuple(e_i * x + y + self.p * d[i]
                                for x, y, d in zip(dp, self.dseed(f"robot0_{_XYZ[i]}"), self._d_offset))
                    v = self.travel_speed if i == 0 else 0.0
                    if self.start_at_rest or v == 0.0:
                        axes.append(FollowerState.at_rest(start[i], nq, s_y=s_y))
                    else:
                        axes.append(FollowerState.steady_ramp(start[i], v, self.arm_lim.wn, nq,
                                                              s_y=s_y, s_v=self._s_travel,
                                                              s_wn=self.dseed("arm_wn")))
                arm = tuple(axes)
        state = ActuatorState(motor=motor, arm=arm, axis=axis, ref=ref, axis_rate=np.zeros(3))
        if s_axis is not None:
            state = state._replace(s_axis=s_axis[0], s_ref=s_axis[1], s_axis_rate=((0.0,) * 3,) * self.nd)
        return state

    def _frame_tangents(self, axis, ref, preferred, da, dcands):
        """Sensitivity columns of the initial spin axis ``â`` (``da``, one 3-vector per column)
        and of its reference ``û = unit(c − â (â·c))``, ``c`` the candidate of ``preferred``
        that :func:`perpendicular_unit` takes (``dcands[i]``: the columns of candidate i, or
        None when it is a constant): ``û_λ = P⊥û p_λ/‖p‖``, ``p_λ = c_λ − â_λ (â·c) − â (â_λ·c
        + â·c_λ)``; None when every column is zero."""
        if not (any(map(any, da)) or any(d is not None and any(map(any, d)) for d in dcands)):
            return None
        for i, c in enumerate((*preferred, (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))):
            cc = np.asarray(c, dtype=float)
            cc = cc / norm3(cc)
            perp = cc - axis * float(axis @ cc)
            if norm3(perp) > 1e-6:
                break
        npp = norm3(perp)
        dc = dcands[i] if i < len(dcands) and dcands[i] is not None else ((0.0,) * 3,) * self.nd
        u_l = []
        for a_j, c_j in zip(da, dc):
            a_j, c_j = np.asarray(a_j, float), np.asarray(c_j, float)
            dp = c_j - a_j * float(axis @ cc) - axis * (float(a_j @ cc) + float(axis @ c_j))
            u_l.append(tuple(((dp - ref * float(ref @ dp)) / npp).tolist()))
        return tuple(tuple(float(x) for x in a) for a in da), tuple(u_l)

    # --------------------------------------------------------------------- step
    def step(self, state: ActuatorState, inputs: ActuatorInputs, h: float,
             tangents: Mapping[str, Any] | None = None) -> tuple[ActuatorState, list[str]]:
        """Advance by one communication step; the inputs are held over it.

        The state's sensitivity columns are advanced by the exact derivative of the same
        update (see the README, "Tangents").

        Parameters
        ----------
        state : ActuatorState
        inputs : ActuatorInputs
        h : float
            Step length [s], > 0.
        tangents : mapping, optional
            Input name -> sequence of its tangents ``d(input)/dλ_k``, one per direction
            (missing names and ``None``: zero).

        Returns
        -------
        state : ActuatorState
            State at the end of the step (the input state is not modified).
        warnings : list of str
            New warnings (each kind is reported once per run).

        Raises
        ------
        ActuatorInputError
            For an input the actuator refuses (the state is left unchanged).
        WorkspaceError
            If the magnet would leave its workspace box.
        """
        if not (h > 0.0 and math.isfinite(h)):
            raise ActuatorInputError(f"step size h = {h!r} must be a positive finite number")
        u = inputs.values
        warned = state.warned
        warnings: list[str] = []

        def warn_once(key: str, msg: str) -> None:
            nonlocal warned
            if key not in warned:
                warned = warned | {key}
                warnings.append(msg)

        # motor ------------------------------------------------------------
        mlim = self.motor_lim
        f_target = u["f_cmd"] if self.use_f_cmd else self.f
        w_target = 2.0 * math.pi * f_target
        if abs(w_target) > mlim.v_max:
            warn_once("f_cmd", f"f_cmd = {f_target!r} Hz exceeds the motor speed limit "
                      f"({mlim.v_max / (2 * math.pi):.6g} Hz at the magnet); clipped")
        s_target = (tuple(2.0 * math.pi * x for x in self.input_columns(tangents, "f_cmd"))
                    if self.use_f_cmd and tangents else self._motor_s_target)
        s_lim = self._motor_s_lim
        motor, _, _ = advance(state.motor, velocity_profile(state.motor.v, w_target, mlim,
                                                            s_target, s_lim), h, mlim.wn,
                              None if s_lim is None else s_lim.wn)

        # manipulator ------------------------------------------------------
        arm = state.arm
        if self.mode in (0, 1):
            arm = self._step_arm(state.arm, u, h, warn_once, tangents)
        else:
            pos = [u[name] + x for name, x in zip(_ROBOT_NAMES, self._offset_pos)]
            self._check_workspace(pos, "robot_* + p*offset (absolute magnet position)")

        # spin axis --------------------------------------------------------
        axis, ref, axis_rate = state.axis, state.ref, state.axis_rate
        tans = (state.s_axis, state.s_ref, state.s_axis_rate)  # modes 1-3: a constant frame
        if self.mode == 0:
            axis, ref, axis_rate, tans = self._step_axis(state, inputs, h, tangents)

        new = ActuatorState(motor, arm, axis, ref, axis_rate, state.n_steps + 1, warned, *tans)
        return new, warnings

    def _check_workspace(self, pos, what: str) -> None:
        for c, x, (lo, hi) in zip(_XYZ, pos, self._ws):
            if not lo <= x <= hi:
                raise WorkspaceError(f"{what}: {c} = {float(x)!r} m is outside the workspace "
                                     f"[ws_{c}min, ws_{c}max] = [{lo!r}, {hi!r}]")

    def _step_arm(self, arm, u: Mapping[str, float], h: float, warn_once, tangents=None):
        lim = self.arm_lim
        s_lim = self._arm_s_lim
        s_wn = None if s_lim is None else s_lim.wn
        new = []
        for i, c in enumerate(_XYZ):
            st = arm[i]
            lo, hi = self._ws[i]
            if self.mode == 1:
                s_t = self._s_travel if i == 0 else self._zero
                if not any(s_t) and not any(st.s_v) and s_lim is None:
                    s_t = None  # nothing to carry (the profile as without sensitivities)
                segs = velocity_profile(st.v, self.travel_speed if i == 0 else 0.0, lim, s_t,
                                        s_lim)
            elif self.cmd_kind == 0:
                vc = u[_VEL_CMD_NAMES[i]]
                if abs(vc) > lim.v_max:
                    warn_once(f"vel_cmd_{c}", f"vel_cmd_{c} = {vc!r} m/s exceeds arm_v_max = "
                              f"{lim.v_max!r} m/s; clipped")
                s_t = self.input_columns(tangents, _VEL_CMD_NAMES[i])
                if not any(s_t) and not any(st.s_v) and s_lim is None:
                    s_t = None
                segs = velocity_profile(st.v, vc, lim, s_t, s_lim)
            else:
                xc = u[_POS_CMD_NAMES[i]]
                if not lo <= xc <= hi:
                    raise WorkspaceError(f"pos_cmd_{c} = {xc!r} m is outside the workspace "
                                         f"[ws_{c}min, ws_{c}max] = [{lo!r}, {hi!r}]")
                s_t = self.input_columns(tangents, _POS_CMD_NAMES[i])
                if (any(s_t) or any(st.s_r) or any(st.s_v) or any(st.s_e) or any(st.s_ed)
                        or s_lim is not None):
                    segs = position_profile(st.r, st.v, xc, lim, (st.s_r, st.s_v, s_t, s_lim))
                else:
                    segs = position_profile(st.r, st.v, xc, lim)
            st_new, rmin, rmax = advance(st, segs, h, lim.wn, s_wn)
            for val in (rmin, rmax, st_new.y):
                if not lo <= val <= hi:
                    raise WorkspaceError(f"magnet {self._arm_reference(i, u)} would reach "
                                         f"{c} = {float(val)!r} m, outside the workspace "
                                         f"[ws_{c}min, ws_{c}max] = [{lo!r}, {hi!r}]")
            new.append(st_new)
        return tuple(new)

    def _arm_reference(self, i: int, u: Mapping[str, float]) -> str:
        """What drives the reference of arm axis ``i`` (for the workspace message)."""
        c = _XYZ[i]
        if self.mode == 1:
            return f"mode 1 travel reference {c}"
        if self.cmd_kind == 0:
            return f"reference {c} driven by vel_cmd_{c} = {u[_VEL_CMD_NAMES[i]]!r} m/s"
        return f"reference {c} towards pos_cmd_{c} = {u[_POS_CMD_NAMES[i]]!r} m (braking overshoot)"

    def _step_axis(self, state: ActuatorState, inputs: ActuatorInputs, h: float, tangents=None):
        a, ref = state.axis, state.ref
        try:
            if self.axis_from_field:
                pos = np.array([s.y for s in state.arm])
                target = spin_axis_for_field_axis(inputs.vec("robot_") - pos,
                                                  inputs.vec("field_axis_"))
            else:
                target = unit(inputs.vec("axis_cmd_"), "axis_cmd_x/y/z")
        except DipoleGeometryError as exc:
            names = ("robot_x/y/z (coincides with the magnet) or field_axis_x/y/z"
                     if self.axis_from_field else "axis_cmd_x/y/z")
            raise ActuatorInputError(f"{names}: {exc}") from None
        cross = cross3(a, target)
        sin_t = norm3(cross)
        cos_t = float(a @ target)
        theta = math.atan2(sin_t, cos_t)
        s_t = self._target_tangents(state, inputs, target, tangents)
        carry = s_t is not None or state.s_axis is not None or any(self._s_tau)
        # the tangents are of the step from (a, ref): the same in both branches below
        tans = (self._axis_tangents(a, ref, target, sin_t, cos_t, theta, h, state, s_t)
                if carry else (None, None, None))
        if theta == 0.0:
            return a, ref, np.zeros(3), tans
        n = cross / sin_t if sin_t > 1e-12 else ref.copy()  # antipodal: turn about û
        step = theta * -math.expm1(-h / self.axis_tau)
        rot = n * step
        a_new = unit(rodrigues(a, rot))
        ref_new = rodrigues(ref, rot)
        ref_new = unit(ref_new - a_new * float(a_new @ ref_new))
        rate = n * ((theta - step) / self.axis_tau)
        return a_new, ref_new, rate, tans

    def _target_tangents(self, state: ActuatorState, inputs: ActuatorInputs, target, tangents):
        """Sensitivity columns of the spin-axis target (rows: columns; None when all zero)."""
        def cols(prefix: str) -> NDArray[np.float64]:
            return np.array([self.input_columns(tangents, prefix + c) for c in _XYZ]).T

        if not tangents and not (self.axis_from_field and any(any(s.s_y) for s in state.arm)):
            return None  # every column below would be zero (no input tangents, the arm's zero)
        if self.axis_from_field:
            # t = unit(H ŵ), H = 3 r̂ r̂ᵀ − I, r = robot − magnet, ŵ = unit(field_axis)
            r_l = cols("robot_") - np.array([s.s_y for s in state.arm]).T
            fa = inputs.vec("field_axis_")
            fa_l = cols("field_axis_")
            if not (r_l.any() or fa_l.any()):
                return None
            rv = inputs.vec("robot_") - np.array([s.y for s in state.arm])
            nr, nf = norm3(rv), norm3(fa)
            rh, w = rv / nr, fa / nf
            rh_l = (r_l - np.outer(r_l @ rh, rh)) / nr
            w_l = (fa_l - np.outer(fa_l @ w, w)) / nf
            rw = float(rh @ w)
            g = 3.0 * rh * rw - w
            g_l = 3.0 * (rh_l * rw + np.outer(rh_l @ w + w_l @ rh, rh)) - w_l
            return (g_l - np.outer(g_l @ target, target)) / norm3(g)
        c = inputs.vec("axis_cmd_")
        c_l = cols("axis_cmd_")
        if not c_l.any():
            return None
        return (c_l - np.outer(c_l @ target, target)) / norm3(c)

    def _axis_tangents(self, a, ref, t, sin_t, cos_t, theta, h, state, t_l):
        """Sensitivity columns of ``(axis, ref, axis_rate)`` after the geodesic lag step.

        The exact derivative of :meth:`_step_axis`: with ``b = (t − a cos θ)/sin θ``,
        ``n = a × b``, ``σ = θ c``, ``c = 1 − e^{−h/τ}``: ``a⁺ = a cos σ + b sin σ``,
        ``û⁺ = unit(P⊥a⁺ R(nσ) û)``, ``w_axis = n (θ − σ)/τ``.  Near ``θ = 0`` (``sin θ <
        1e-7``) the limit ``a⁺ ≈ a + c (t − a)``: ``a⁺_λ = (1 − c) a_λ + c t_λ``, rotation
        vector ``c a × (t_λ − a_λ)``.  Rows: columns.
        """
        nd, tau = self.nd, self.axis_tau
        Z = np.zeros((nd, 3))
        a_l = Z if state.s_axis is None else np.array(state.s_axis)
        u_l = Z if state.s_ref is None else np.array(state.s_ref)
        t_l = Z if t_l is None else t_l
        ex = math.exp(-h / tau)
        c = -math.expm1(-h / tau)
        c_l = -(h / (tau * tau)) * ex * np.array(self._s_tau)  # dc/dλ
        tau_l = np.array(self._s_tau)
        if sin_t < 1e-7 and cos_t > 0.0:  # θ → 0: the linearised slerp
            d = t_l - a_l
            an_l = (1.0 - c) * a_l + c * t_l
            rho_l = c * _cross(a, d)                 # rotation vector
            rr_l = u_l + _cross(rho_l, ref)          # R(ρ) û
            # the re-orthonormalisation P⊥a⁺ then unit (at a⁺ = a, û ⊥ a)
            w_l = rr_l - np.outer(an_l @ ref + rr_l @ a, a)
            un_l = w_l - np.outer(w_l @ ref, ref)
            rate_l = ((1.0 - c) / tau) * _cross(a, d)
            return tuple(map(tuple, an_l)), tuple(map(tuple, un_l)), tuple(map(tuple, rate_l))
        if sin_t <= 1e-12:  # antipodal: the turn axis û is a choice, not a function
            n = ref
            b = _cross(n, a)
            th_l = np.zeros(nd)
            b_l = _cross(u_l, a) + _cross(n, a_l)
            n_l = u_l
        else:
            b = (t - a * cos_t) / sin_t
            n = _cross(a, b)
            th_l = -(a_l @ t + t_l @ a) / sin_t
            b_l = (t_l - a_l * cos_t + np.outer(th_l, a * sin_t - b * cos_t)) / sin_t
            n_l = _cross(a_l, b) + _cross(a, b_l)
        sg = theta * c
        sg_l = th_l * c + theta * c_l
        cs, ss = math.cos(sg), math.sin(sg)
        a_new = a * cs + b * ss
        ar_l = a_l * cs + b_l * ss + np.outer(sg_l, b * cs - a * ss)
        a_new = a_new / norm3(a_new)
        an_l = ar_l - np.outer(ar_l @ a_new, a_new)
        # R(nσ) û = û cos σ + (n × û) sin σ + n (n·û)(1 − cos σ)
        nu = float(n @ ref)
        nxu = _cross(n, ref)
        rr = ref * cs + nxu * ss + n * nu * (1.0 - cs)
        rr_l = (u_l * cs + np.outer(sg_l, nxu * cs - ref * ss + n * nu * ss)
                + (_cross(n_l, ref) + _cross(n, u_l)) * ss
                + (n_l * nu + np.outer(n_l @ ref + u_l @ n, n)) * (1.0 - cs))
        ar = float(a_new @ rr)
        w = rr - a_new * ar
        w_l = rr_l - an_l * ar - np.outer(an_l @ rr + rr_l @ a_new, a_new)
        nw = norm3(w)
        un = w / nw
        un_l = (w_l - np.outer(w_l @ un, un)) / nw
        rate_l = (n_l * ((theta - sg) / tau) + np.outer((th_l - sg_l) / tau, n)
                  - np.outer((theta - sg) * tau_l / (tau * tau), n))
        return tuple(map(tuple, an_l)), tuple(map(tuple, un_l)), tuple(map(tuple, rate_l))

    # ------------------------------------------------------------------ outputs
    def outputs(self, state: ActuatorState) -> dict[str, float]:
        """Every output (see :data:`rpmactuator.interface.OUTPUTS`) of ``state``.

        Returns
        -------
        dict
            Name -> value (effective parameter values when a preset is active); the
            derivatives are :meth:`tangent_values`.
        """
        return dict(zip(OUTPUT_NAMES, self.output_values(state)))

    def output_values(self, state: ActuatorState) -> list[float]:
        """The values of :meth:`outputs`, in the order of :data:`OUTPUT_NAMES`.

        Plain-float arithmetic on the 3-vectors, with the same operations in the same
        order as the vector formulas in the comments (bit for bit).
        """
        return self.all_output_values(state)[0]

    def tangent_values(self, state: ActuatorState) -> list[float]:
        """The tangents of the magnet state, direction by direction (12 values per direction of
        ``tangent_params``, in the order of :data:`TANGENT_STATE_NAMES`)."""
        return self.all_output_values(state)[1]

    def all_output_values(self, state: ActuatorState) -> tuple[list[float], list[float]]:
        """:meth:`output_values` and :meth:`tangent_values` in one evaluation.

        Each sensitivity column ``j`` gives the 12 derivatives of the magnet outputs:
        ``y_λ`` (position, velocity: the followers' ``s_y, s_ẏ``; ideal modes ``ê ∂p``),
        ``M_λ = dM/dφ φ_λ + M/‖M‖ ∂‖M‖ + ‖M‖ (cos φ û_λ + sin φ (â_λ × û + â × û_λ))``,
        ``w_λ = â φ̇_λ + φ̇ â_λ + w_axis,λ``.
        """
        arm = state.arm
        if arm is not None:
            wn = self.arm_lim.wn
            pos = [s.y for s in arm]
            vel = [s.yd for s in arm]
            acc = [s.ydd(wn) for s in arm]
            s_pos = [s.s_y for s in arm]   # rows x, y, z of the (3, nd) sensitivities
            s_vel = [s.s_yd for s in arm]
        else:  # ideal modes: the constant offset p ê
            pos = self._offset_pos
            vel = acc = [0.0, 0.0, 0.0]
            s_pos, s_vel = self._ideal_s_pos, self._zero_rows
        m = state.motor
        phi, rate = m.y, m.yd
        a = state.axis.tolist()
        u0 = state.ref.tolist()
        a0, a1, a2 = a
        b0, b1, b2 = u0
        v0 = (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)  # â × û
        c, s = math.cos(phi), math.sin(phi)
        moment = self.moment
        mom = [moment * (c * x + s * y) for x, y in zip(u0, v0)]          # ‖M‖ (c û + s v)
        dmom_dphi = [moment * (-s * x + c * y) for x, y in zip(u0, v0)]  # ‖M‖ (−s û + c v)
        w = [rate * x + y for x, y in zip(a, state.axis_rate.tolist())]  # φ̇ â + w_axis
        s_phi, s_rate = m.s_y, m.s_yd
        s_mom = [[d * x for x in s_phi] for d in dmom_dphi]               # dM/dφ ⊗ s_φ ...
        s_w = [[x * y for y in s_rate] for x in a]                         # â ⊗ s_φ̇
        if self.nd:  # the moment seeds and the axis / reference tangents of the directions
            for j, seed in enumerate(self.seeds):
                if seed == "moment":
                    for row, mi in zip(s_mom, mom):
                        row[j] += mi / moment                              # ... + M/‖M‖ e_moment
            if state.s_axis is not None:
                for j in range(self.nd):
                    al, ul = state.s_axis[j], state.s_ref[j]
                    if not (any(al) or any(ul) or any(state.s_axis_rate[j])):
                        continue
                    al0, al1, al2 = al
                    ul0, ul1, ul2 = ul
                    # â_λ × û + â × û_λ
                    vl = (al1 * b2 - al2 * b1 + a1 * ul2 - a2 * ul1,
                          al2 * b0 - al0 * b2 + a2 * ul0 - a0 * ul2,
                          al0 * b1 - al1 * b0 + a0 * ul1 - a1 * ul0)
                    for i in range(3):
                        s_mom[i][j] += moment * (c * ul[i] + s * vl[i])
                        s_w[i][j] += rate * al[i] + state.s_axis_rate[j][i]

        out = [*pos, *vel, *mom, *w]
        cols = list(zip(*s_pos, *s_vel, *s_mom, *s_w))  # one column at a time
        out += acc
        out += a
        out += (phi, rate, self.gear * rate, self.gear * m.ydd(self.motor_lim.wn), self._b_ref)
        tan: list[float] = []
        for column in cols:
            tan += column
        return out, tan

    # -------------------------------------------------------------- convenience
    def simulate(self, t_end: float, h: float,
                 inputs: Callable[[float], Mapping[str, float]] | None = None
                 ) -> dict[str, NDArray[np.float64]]:
        """Run from 0 to ``t_end`` with fixed steps (for design and tests).

        Parameters
        ----------
        t_end : float
            End time [s]; ``round(t_end / h)`` steps are taken.
        h : float
            Step [s].
        inputs : callable, optional
            ``inputs(t) -> mapping`` of input values held over ``[t, t + h)``.

        Returns
        -------
        dict
            ``"time"`` and every output, arrays of shape (n_steps + 1,).
        """
        n = int(round(t_end / h))
        state = self.initial_state()
        rows = [self.outputs(state)]
        for k in range(n):
            t = k * h
            u = ActuatorInputs.from_mapping(inputs(t) if inputs is not None else None)
            state, _ = self.step(state, u, h)
            rows.append(self.outputs(state))
        res = {name: np.array([r[name] for r in rows]) for name in rows[0]}
        res["time"] = np.arange(n + 1) * h
        return res
