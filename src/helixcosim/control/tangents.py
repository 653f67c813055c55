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

from typing import Any, Callable, Mapping

import numpy as np

from helixcosim.control.refpath import ControllerError
from helixcosim.cosim.units import VarInfo
from helixcosim.units.glue.tangents import N_TAN, seed_name, tangent_name

__all__ = ["TAN_INPUTS", "TAN_OUTPUTS", "tangent_variables", "design_derivatives"]

#: the controller's Real inputs that carry tangents
TAN_INPUTS = ("est_x", "est_y", "est_z", "axis_x", "axis_y", "axis_z", "magnet_x", "magnet_y", "magnet_z")
#: the outputs whose tangents it publishes
TAN_OUTPUTS = ("vel_cmd_x", "vel_cmd_y", "vel_cmd_z", "field_axis_x", "field_axis_y", "field_axis_z",
               "u_yaw", "u_pitch")
#: per direction k, the variable names of its input tangents {input: tan<k>_input} and outputs
#: (made once: the unit reads them every camera frame)
IN_NAMES = tuple({n: tangent_name(k, n) for n in TAN_INPUTS} for k in range(N_TAN))
OUT_NAMES = tuple({n: tangent_name(k, n) for n in TAN_OUTPUTS} for k in range(N_TAN))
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
