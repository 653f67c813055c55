"""The follower's reference profiles: the command turned into constant-acceleration segments.

:func:`velocity_profile` ramps the reference velocity to a velocity command at ``±a_max``;
:func:`position_profile` is the time-optimal (bang–coast–bang) profile to a position command.
Each returns :class:`Segment` s (with the sensitivities of their switching conditions when
asked) that :func:`rpmactuator.follower.advance` follows exactly.
"""
from __future__ import annotations

import math
from operator import sub
from typing import NamedTuple, Sequence

from .limits import FollowerLimits, LimitSensitivities

__all__ = ["Segment", "velocity_profile", "position_profile"]


class Segment(NamedTuple):
    """A piece of reference profile with constant acceleration.

    Attributes
    ----------
    duration : float
        Length [s]; ``math.inf`` for the final hold.
    accel : float
        Reference acceleration on the segment.
    v_end : float or None
        Reference velocity at the end (set exactly, removing rounding).
    r_end : float or None
        Reference position at the end (set exactly; position profile only).
    s_v_end : tuple of float, length nq, or None
        Sensitivity of the velocity at which the segment ends (velocity ramps: that of
        the target); ``None`` keeps it.  The segment's end time moves with the
        parameters so that ``v`` reaches it: the jump condition is applied there.
    r_end : see above; s_r_end : tuple of float, length nq, or None
        Sensitivity of ``r_end``: when the segment completes, the code sets ``r = r_end``
        (keeping ``y``), and so do the sensitivities (``s_e += s_r − s_r_end``).
    s_accel : tuple of float, length nq, or None
        Sensitivity of ``accel`` (``±a_max`` when ``a_max`` is a parameter).
    s_r_switch : tuple of float, length nq, or None
        The segment ends when ``r`` reaches a switching point with this sensitivity
        (the coast of a position profile: ``target − braking distance``).
    """

    duration: float
    accel: float
    v_end: float | None = None
    r_end: float | None = None
    s_v_end: Sequence[float] | None = None
    s_r_end: Sequence[float] | None = None
    s_accel: Sequence[float] | None = None
    s_r_switch: Sequence[float] | None = None


#: the final, infinite hold of every profile
_HOLD = Segment(math.inf, 0.0)


def velocity_profile(v: float, target: float, lim: FollowerLimits,
                     s_target: Sequence[float] | None = None,
                     s_lim: "LimitSensitivities | None" = None) -> tuple[Segment, ...]:
    """Ramp the reference velocity from ``v`` to ``clip(target, ±v_max)`` at ``a_max``.

    Parameters
    ----------
    v : float
        Current reference velocity.
    target : float
        Commanded velocity; clipped here to ``±v_max`` (its sensitivity then
        becomes zero).
    lim : FollowerLimits
    s_target : sequence of float, length nq, optional
        Sensitivity of the (clipped) target to the parameters.
    s_lim : LimitSensitivities, optional
        Sensitivities of the limits (when they are parameters): a clipped target
        then has that of ``±v_max``, the ramp's acceleration that of ``±a_max``.

    Returns
    -------
    tuple of Segment
        A ramp (if needed) and the final hold.
    """
    tgt = min(max(target, -lim.v_max), lim.v_max)
    if s_target is not None and tgt != target:
        # clipped: the target is ±v_max (the derivative of the branch taken)
        s_target = ((0.0,) * len(s_target) if s_lim is None
                    else tuple(math.copysign(1.0, tgt) * x for x in s_lim.v_max))
    dv = tgt - v
    if dv == 0.0:
        if s_target is None:
            return (_HOLD,)
        # a ramp of zero length: its end time still moves with q, so the jump applies now
        return (Segment(0.0, 0.0, v_end=tgt, s_v_end=s_target), _HOLD)
    s_acc = None if s_lim is None else tuple(math.copysign(1.0, dv) * x for x in s_lim.a_max)
    return (Segment(abs(dv) / lim.a_max, math.copysign(lim.a_max, dv), v_end=tgt, s_v_end=s_target,
                    s_accel=s_acc), _HOLD)


def position_profile(r: float, v: float, target: float, lim: FollowerLimits,
                     sens: "tuple[Sequence[float], Sequence[float], Sequence[float], LimitSensitivities | None] | None" = None
                     ) -> tuple[Segment, ...]:
    """Time-optimal reference profile from ``(r, v)`` to rest at ``target``.

    Accelerate at ``s a_max`` towards the target, coast at ``s v_max`` if the
    speed limit is reached, brake at ``−s a_max`` to stop exactly on the target.

    Parameters
    ----------
    r, v : float
        Current reference position and velocity (``|v| ≤ v_max``).
    target : float
        Wanted position.
    lim : FollowerLimits
    sens : (s_r, s_v, s_target, s_lim), optional
        Sensitivities of ``r``, ``v``, ``target`` (tuples of length nq) and of the
        limits (or None): the segments then carry the sensitivities of their
        switching conditions (peak velocity, braking point, end position) and of their
        accelerations, so that :func:`advance` applies the jump conditions.  On the
        braking curve (``|gap|`` within the rounding tolerance) the branch taken is
        differentiated; at rest the reference's jump to a moved target is applied at
        once (the limit of a vanishing bang-bang profile).

    Returns
    -------
    tuple of Segment
    """
    A, V = lim.a_max, lim.v_max
    e = target - r
    stop = v * abs(v) / (2.0 * A)  # signed stopping distance at full braking
    gap = e - stop
    tol = 1e-12 * (abs(e) + abs(stop)) + 1e-18
    if sens is not None:
        s_r, s_v, s_t, s_lim = sens
        nq = len(s_t)
        zero = (0.0,) * nq
        s_A = zero if s_lim is None else tuple(s_lim.a_max)
        s_V = zero if s_lim is None else tuple(s_lim.v_max)
        s_e = tuple(map(sub, s_t, s_r))
    if abs(gap) <= tol:
        if v == 0.0:
            if sens is None:
                return (Segment(math.inf, 0.0, v_end=0.0, r_end=target),) if e != 0.0 else (
                    _HOLD,)
            # at rest on the target: a moved target is reached by a vanishing bang-bang
            # profile, the reference jumps to it (applied at once, values unchanged)
            snap = Segment(0.0, 0.0, v_end=0.0, r_end=target, s_v_end=zero, s_r_end=tuple(s_t))
            return (snap, Segment(math.inf, 0.0, v_end=0.0, r_end=target)) if e != 0.0 else (
                snap, _HOLD)
        # already on the braking curve: brake to the target
        if sens is None:
            return (Segment(abs(v) / A, -math.copysign(A, v), v_end=0.0, r_end=target), _HOLD)
        return (Segment(abs(v) / A, -math.copysign(A, v), v_end=0.0, r_end=target,
                        s_v_end=zero, s_r_end=tuple(s_t),
                        s_accel=tuple(-math.copysign(1.0, v) * x for x in s_A)), _HOLD)
    s = 1.0 if gap > 0.0 else -1.0
    X = (2.0 * s * A * e + v * v) / 2.0
    vp = s * math.sqrt(max(X, 0.0))
    coast = 0.0
    coasting = abs(vp) > V
    if coasting:
        vp = s * V
        d_acc = (vp * vp - v * v) / (2.0 * s * A)
        d_brake = vp * vp / (2.0 * s * A)
        coast = max((e - d_acc - d_brake) / vp, 0.0)
    t1 = max((vp - v) / (s * A), 0.0)
    t3 = abs(vp) / A
    if sens is None:
        segs = []
        if t1 > 0.0:
            segs.append(Segment(t1, s * A, v_end=vp))
        if coast > 0.0:
            segs.append(Segment(coast, 0.0, v_end=vp))
        segs.append(Segment(t3, -s * A, v_end=0.0, r_end=target))
        segs.append(_HOLD)
        return tuple(segs)
    # sensitivities of the peak velocity and of the braking point
    if coasting:
        s_vp = tuple(s * x for x in s_V)
    elif X > 0.0:  # vp = s sqrt(X): s_vp = s_X / (2 vp)
        s_vp = tuple((s * (a_ * e + A * e_) + v * v_) / (2.0 * vp)
                     for a_, e_, v_ in zip(s_A, s_e, s_v))
    else:
        s_vp = zero
    s_acc = tuple(s * x for x in s_A)
    segs = []
    if t1 > 0.0:
        segs.append(Segment(t1, s * A, v_end=vp, s_v_end=s_vp, s_accel=s_acc))
    if coast > 0.0:
        # d_brake = vp² / (2 s A); the coast ends where r = target − d_brake
        s_sw = tuple(t_ - (vp * w / (s * A) - vp * vp * a_ / (2.0 * s * A * A))
                     for t_, w, a_ in zip(s_t, s_vp, s_A))
        segs.append(Segment(coast, 0.0, v_end=vp, s_r_switch=s_sw))
    segs.append(Segment(t3, -s * A, v_end=0.0, r_end=target, s_v_end=zero, s_r_end=tuple(s_t),
                        s_accel=tuple(-x for x in s_acc)))
    segs.append(_HOLD)
    return tuple(segs)
