"""Tangents through a controller unit (``units/TANGENTS.md``; the protocol is the glue's
:mod:`helixcosim.units.glue.tangents`).

The controller unit (:class:`helixcosim.control.controllers.ControllerUnit`) carries, beside its values,
their derivatives along ``N_TAN`` directions λ_k:

* inputs ``tan{k}_<input>`` for the tracked position and axis and the magnet position;
* outputs ``tan{k}_<output>`` for the commands (magnet velocity, field axis, its two angles);
* ``tan{k}_param`` (String) naming one of the unit's own parameters that seeds direction k.

What is differentiated, step by step, exactly as :meth:`ControllerUnit.do_step` computes:

* the signals, taken at the path's point nearest to the tracked position
  (:func:`helixcosim.control.refpath.project`): e_y = (p − foot) · n, e_z = z − z_ref, β = −asin(a_z)
  (clip: 0), γ_err = atan2(a_y, a_x) − h.  The projection is differentiated in closed form:
  ∂e_y/∂p = n (the foot moves along the tangent) and ∂h/∂p = κ t / (1 − κ e_y) (κ the
  curvature; at a polyline's corner, outside it, the zero-radius arc's 1/ρ); where the foot is
  held at a piece's end, and at a switch of piece, the derivative of the branch taken;
* the core system, which must be LTI (its discrete A, B, C, D): t_y = C t_x + D t_u + (dC x +
  dD u), t_x⁺ = A t_x + B t_u + (dA x + dB u).  A seed that changes the design (gains, design
  points, p) gets dA … dD by central differences of the whole design, sampling included, at a
  relative step of 1e-6 (exact to rounding where the realisation is affine in λ, as the PID's
  gains are; the LQR's design point to about 1e-9).  A nonlinear core refuses tangents;
* the commands: the field axis (cos θ cos ψ, cos θ sin ψ, sin θ) of ψ = heading(x) + δψ + bias,
  θ = δθ + bias, and the magnet velocity k (est + p e_z − magnet) + v_ff (cos h, sin h, 0); a
  gain-scheduled unit differentiates the design it steps (oil or gel); a clipped command has
  tangent 0 (the derivative of the branch taken), as have the commands held before the first
  frame and the open loop's constant travel (except along v_ff).
"""
from __future__ import annotations

import math
import operator
from typing import Any, Callable, Mapping

import numpy as np

from helixcosim.control.coresystem import wrap_system
from helixcosim.control.refpath import ControllerError
from helixcosim.cosim.contract import VarInfo
from helixcosim.units.glue import tangents as glue_tangents
from helixcosim.units.glue.tangents import N_TAN, seed_name, tangent_name

__all__ = ["TAN_INPUTS", "TAN_OUTPUTS", "tangent_variables", "design_derivatives", "UnitTangents"]

#: the controller's Real inputs that carry tangents
TAN_INPUTS = ("est_x", "est_y", "est_z", "axis_x", "axis_y", "axis_z", "magnet_x", "magnet_y", "magnet_z")
#: the outputs whose tangents it publishes
TAN_OUTPUTS = ("vel_cmd_x", "vel_cmd_y", "vel_cmd_z", "field_axis_x", "field_axis_y", "field_axis_z",
               "u_yaw", "u_pitch")
#: the magnet velocity commands, x, y, z
VEL_CMDS = ("vel_cmd_x", "vel_cmd_y", "vel_cmd_z")
#: per direction k, the variable names of its input tangents {input: tan<k>_input} and outputs
#: (made once: the unit reads them every camera frame)
IN_NAMES = tuple({n: tangent_name(k, n) for n in TAN_INPUTS} for k in range(N_TAN))
OUT_NAMES = tuple({n: tangent_name(k, n) for n in TAN_OUTPUTS} for k in range(N_TAN))
#: per direction k, ``IN_VALUES[k](values)``: the values of its input tangents, in TAN_INPUTS' order
IN_VALUES = tuple(operator.itemgetter(*names.values()) for names in IN_NAMES)
#: every input tangent's variable name
IN_TANGENTS = frozenset(name for names in IN_NAMES for name in names.values())
#: parameters that cannot seed a direction, and why
NOT_SEEDS = {"closed_loop": "a switch", "ref_kind": "a choice", "dt": "the sample time",
             "max_angle": "a clip (the derivative of the branch taken is 0 or 1)",
             "arm_v_max": "a clip (the derivative of the branch taken is 0 or 1)",
             "decouple": "a switch", "amplitude": "not differentiated yet",
             "wavelength": "not differentiated yet", "x_start": "not differentiated yet",
             "radius": "not differentiated yet", "sweep": "not differentiated yet",
             "max_pitch": "a clip (the derivative of the branch taken is 0 or 1)",
             "max_turn_rate": "a rate limit (the derivative of the branch taken)",
             "interface_x": "where the gain schedule switches (the derivative of the branch taken is 0)"}


def tangent_variables(vr: int, inputs: Mapping[str, str], outputs: Mapping[str, str]) -> list[VarInfo]:
    """The tangent variables from value reference ``vr`` on."""
    out = []
    for k in range(N_TAN):
        out.append(VarInfo(seed_name(k), vr, "String", "parameter", "fixed",
                           f"tangent direction {k}: the name of this unit's own Real parameter it "
                           "differentiates with respect to, or '' (the direction comes in through "
                           "the input tangents)", ""))
        vr += 1
        for n in TAN_INPUTS:
            out.append(VarInfo(tangent_name(k, n), vr, "Real", "input", "discrete",
                               f"d({n})/dλ_{k} ({inputs[n]} per unit of the parameter named by "
                               f"tan{k}_param)", 0.0))
            vr += 1
        for n in TAN_OUTPUTS:
            out.append(VarInfo(tangent_name(k, n), vr, "Real", "output", "discrete",
                               f"d({n})/dλ_{k} ({outputs[n]} per unit of the parameter named by "
                               f"tan{k}_param)", 0.0))
            vr += 1
    return out


def design_derivatives(build: Callable[[dict], tuple[np.ndarray, ...]], values: Mapping[str, Any],
                       name: str, unit: str) -> tuple[np.ndarray, ...] | None:
    """d(A, B, C, D)/dλ of the sampled core system for the parameter ``name`` by central
    differences of ``build(values)`` at λ (1 ± 1e-6) (step 1e-6 where λ = 0); None when the
    design does not depend on it."""
    lam = float(values[name])
    d = 1e-6 * max(abs(lam), 1.0)
    d = (lam + d) - lam
    plus = build({**values, name: lam + d})
    minus = build({**values, name: lam - d})
    if any(a.shape != b.shape for a, b in zip(plus, minus)):
        raise ControllerError(f"{unit}: the controller's realisation changes its size with {name} "
                              f"near {lam!r} (e.g. a derivative term switched on at 0): {name} cannot "
                              "seed a tangent direction here")
    out = tuple((a - b) / (2 * d) for a, b in zip(plus, minus))
    if all(not np.any(m) for m in out):
        return None
    return out


class UnitTangents:
    """The tangent steps of :class:`helixcosim.control.controllers.ControllerUnit` (its base
    class): the seeds checked and the design differentiated at ``initialize``, then per step the
    output tangents, as this module's docstring describes.  They read the unit's step state
    (projection, plan, clips, core system, estimator), so they run only as its methods."""

    def _init_tangents(self, nx: int) -> None:
        """Check the ``tan{k}_param`` seeds and differentiate the design for them."""
        v = self.values
        self._tx = np.zeros((N_TAN, nx))
        params = {n: var.type for n, var in self.variables.items() if var.causality == "parameter"}
        seeds = [n for n, typ in params.items() if typ == "Real" and n not in NOT_SEEDS]
        problems = glue_tangents.seed_problems([v[n] for n in glue_tangents.SEED_NAMES], self.model, seeds,
                                               params, NOT_SEEDS)
        if problems:
            raise ControllerError(f"{self.name}: " + "; ".join(problems))
        for k in range(N_TAN):
            name = v[seed_name(k)]
            self._seeds[k], self._dM[k] = name, None
            if not name:
                continue
            if getattr(self._step, "state", None) is None:
                raise ControllerError(f"{self.name}: tan{k}_param = {name!r}: tangents need an LTI core "
                                      f"system, and {type(self.core).__name__} is not one")
            sys = self._system
            if callable(sys) and not hasattr(sys, "ninputs"):
                dt = float(v["dt"])

                def build(values, sys=sys, dt=dt):
                    step = wrap_system(sys(dt, dict(values)), dt, self.name)[0]
                    return step.state["matrices"]

                dM = [design_derivatives(build, dict(v), name, self.name)]
                if self._designs is not None:
                    gel = type(self).system_gel

                    def build_gel(values, dt=dt):
                        return wrap_system(gel(dt, dict(values)), dt, self.name)[0].state["matrices"]

                    dM.append(design_derivatives(build_gel, dict(v), name, self.name))
                self._dM[k] = tuple(dM)

    def _note_inputs(self, names) -> None:
        """Called with the names of every setter made and every start value: once one names an
        input tangent, each step looks at the input tangents' values (until then they are all 0)."""
        if not self._tangent_inputs_written and not IN_TANGENTS.isdisjoint(names):
            self._tangent_inputs_written = True

    def _tangents_active(self) -> list[int]:
        """The directions this step computes: those seeded here, and those with a non-zero input tangent."""
        if not self._tangent_inputs_written:
            return [k for k in range(N_TAN) if self._seeds[k]]
        v = self.values
        return [k for k in range(N_TAN) if self._seeds[k] or any(IN_VALUES[k](v))]

    def _step_tangents(self, hold: bool) -> None:
        """The output tangents of this step (after :meth:`_set_commands`; see the module
        :mod:`helixcosim.control.tangents`)."""
        v, st = self.values, self.settings
        active = self._tangents_active()
        if not active:
            return
        state = self._core_state
        if state is None:
            raise ControllerError(f"{self.name}: tangents need an LTI core system, and "
                                  f"{type(self.core).__name__} is not one")
        A, B, C, D = state["matrices"]
        pr = self._proj
        (nx_, ny_), (hx, hy) = pr.normal, pr.dheading
        plan = pr.heading if hold else self._hff
        ax, ay, az = float(v["axis_x"]), float(v["axis_y"]), float(v["axis_z"])
        sa = self._axis_sign(plan)
        # the field axis's angles and the plan's heading, the same in every direction
        ya, pa = v["u_yaw"] + st.bias_yaw, v["u_pitch"] + st.bias_pitch
        sya, cya, spa, cpa = math.sin(ya), math.cos(ya), math.sin(pa), math.cos(pa)
        vff, ch, sh = st.v_ff, math.cos(plan), math.sin(plan)
        for k in active:
            seed = self._seeds[k]
            t = dict(zip(TAN_INPUTS, map(float, IN_VALUES[k](v))))
            one = lambda name: 1.0 if seed == name else 0.0  # noqa: E731
            # the projection's derivative: de_n/dp = n, dh/dp = dheading; y_ref shifts the path in y
            t_head = hx * t["est_x"] + hy * (t["est_y"] - one("y_ref"))
            if not hold:  # the plan's heading: held by the rate limit, else the path's tangent
                self._t_hff[k] = self._t_hff[k] if self._slewed else t_head
            t_plan = t_head if hold else float(self._t_hff[k])
            if hold:
                ty = np.zeros(len(self._out))
            else:
                r2 = ax * ax + ay * ay
                tu_all = {"e_y": nx_ * t["est_x"] + ny_ * (t["est_y"] - one("y_ref")),
                          "e_z": t["est_z"] - one("z_ref"),
                          "beta": (-sa * t["axis_z"] / math.sqrt(1.0 - az * az)) if abs(az) < 1.0 else 0.0,
                          # atan2 of a zero vector is 0 whatever the tangent: the branch taken
                          "gamma_err": ((ax * t["axis_y"] - ay * t["axis_x"]) / r2 if r2 > 0 else 0.0)
                          - t_plan,
                          "est_x": t["est_x"], "est_y": t["est_y"], "est_z": t["est_z"]}
                if self._kf is not None:
                    tu_all = self._estimator_update_tangent(k, tu_all)
                tu = np.array([tu_all[n] for n in self._in])
                tx = self._tx[k]
                ty = C @ tx + D @ tu
                txn = A @ tx + B @ tu
                dM = None if self._dM[k] is None else self._dM[k][1 if self._in_gel and len(self._dM[k]) > 1 else 0]
                if dM is not None:
                    dA, dB, dC, dD = dM
                    xb, ub = state["x_before"], state["u"]
                    ty = ty + dC @ xb + dD @ ub
                    txn = txn + dA @ xb + dB @ ub
                self._tx[k] = tx if self._held else txn  # anti-windup: the state held
                if not st.closed_loop:
                    ty = np.zeros_like(ty)
            tcmd = dict(zip(self._out, ty))
            t_dyaw = 0.0 if self._clip["yaw"] else float(tcmd.get("yaw", 0.0))
            t_pitch = 0.0 if self._clip["pitch"] else float(tcmd.get("pitch", 0.0))
            if self._kf is not None and not hold:
                self._estimator_predict_tangent(k, t_dyaw, t_pitch)
            t_yaw = t_plan + t_dyaw
            t_ya, t_pa = t_yaw + one("bias_yaw"), t_pitch + one("bias_pitch")
            out = {"u_yaw": t_yaw, "u_pitch": t_pitch,
                   "field_axis_x": -spa * cya * t_pa - cpa * sya * t_ya,
                   "field_axis_y": -spa * sya * t_pa + cpa * cya * t_ya,
                   "field_axis_z": cpa * t_pa}
            ff = [one("v_ff") * ch - vff * sh * t_plan, one("v_ff") * sh + vff * ch * t_plan]
            if hold:
                vel = [0.0, 0.0, 0.0]
            elif not st.closed_loop:
                vel = [ff[0], ff[1], 0.0]
            else:
                kf = st.k_follow
                dk = one("k_follow")
                vel = [ff[0] + dk * (v["est_x"] - v["magnet_x"]) + kf * (t["est_x"] - t["magnet_x"]),
                       ff[1] + dk * (v["est_y"] - v["magnet_y"]) + kf * (t["est_y"] - t["magnet_y"])
                       + float(tcmd.get("vel_y", 0.0)),
                       dk * (v["est_z"] + st.p - v["magnet_z"])
                       + kf * (t["est_z"] + one("p") - t["magnet_z"])
                       + float(tcmd.get("vel_z", 0.0))]
            for i, name in enumerate(VEL_CMDS):
                out[name] = 0.0 if self._clip["vel"][i] else vel[i]
            names = OUT_NAMES[k]
            v.update({names[n]: val for n, val in out.items()})
