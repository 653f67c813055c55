"""A profiled, critically damped second-order follower, solved exactly.

This is the one dynamic element of the actuator, used for the motor (magnet
phase) and for each Cartesian axis of the manipulator.  It has two parts, in
the way an industrial drive (EPOS4 "profile" modes, a robot controller's path
planner) is built:

1. A **profile generator** (:mod:`rpmactuator.profiles`) turns the command into a reference ``r(t)`` whose
   velocity ``v(t) = ṙ`` never exceeds ``v_max`` in magnitude and whose
   acceleration ``a(t) = v̇`` is piecewise constant in ``{−a_max, 0, +a_max}``:

   * *velocity command* ``V``: ``v`` ramps at ``±a_max`` to ``clip(V, ±v_max)``
     and stays there;
   * *position command* ``X``: the time-optimal (bang–coast–bang) profile from
     the current ``(r, v)`` to ``(X, 0)``.

2. A **critically damped follower** of the reference (the closed position
   loop, bandwidth parameter ``wn`` [rad/s])::

       ÿ = wn² (r − y) − 2 wn ẏ,        Y(s)/R(s) = wn² / (s + wn)²

   whose impulse response ``g(t) = wn² t e^{−wn t}`` is non-negative with unit
   area.  The follower's velocity and acceleration are therefore weighted means
   of the reference's: ``|ẏ| ≤ v_max`` and ``|ÿ| ≤ a_max`` hold exactly, and a
   reference that stays inside a box keeps the follower inside it.  A steady
   ramp ``r = v t`` is followed with the constant lag ``r − y = 2 v / wn``.

On each constant-acceleration segment the error ``e = y − r`` obeys
``ë + 2 wn ė + wn² e = −2 wn v(τ) − a`` with ``v(τ) = v0 + a τ``, whose exact
solution is a first-degree polynomial plus ``e^{−wn τ}((1 + wn τ) c0 + τ c1)``.
The state is advanced with this closed form segment by segment, so results do
not depend on the communication step beyond rounding.

Forward sensitivities ``S = ∂(state)/∂q`` (one column per parameter ``q``)
are propagated by the same (affine → linear) map.  When a velocity ramp ends,
its end time depends on ``q`` and the sensitivity of ``v`` jumps to that of the
target while those of ``y``, ``ẏ`` and ``r`` stay continuous (the hybrid-system
jump condition ``S⁺ = S⁻ + (f⁻ − f⁺) ∂t*/∂q``).  The same holds at every switch of
a position profile built with sensitivities (:func:`rpmactuator.profiles.position_profile` ``sens``):
its segments carry the sensitivities of their switching conditions, and
:func:`advance` applies the jump there; one built without them refuses non-zero
sensitivities rather than silently dropping switching terms.  The limits
(``wn``, ``a_max``, ``v_max``) may depend on the parameters too
(:class:`LimitSensitivities`).
"""
from __future__ import annotations

import math
from operator import add, sub
from typing import NamedTuple, Sequence

import numpy as np
from numpy.typing import NDArray

from .profiles import Segment

__all__ = [
    "FollowerState",
    "advance",
    "ramp_response",
    "parabola_response",
]


class FollowerState(NamedTuple):
    """Exact state of one follower and its sensitivities (an immutable named tuple).

    Attributes
    ----------
    r : float
        Reference position.
    v : float
        Reference velocity ``ṙ``.
    e : float
        Following error ``y − r``.
    ed : float
        Its rate ``ẏ − v``.
    s_r, s_v, s_e, s_ed : tuple of float, length nq
        Sensitivities of ``r, v, e, ed`` to the ``nq`` parameters (any sequence of
        floats is accepted; :func:`advance` returns tuples).
    """

    r: float
    v: float
    e: float
    ed: float
    s_r: Sequence[float]
    s_v: Sequence[float]
    s_e: Sequence[float]
    s_ed: Sequence[float]

    @classmethod
    def at_rest(cls, y: float, nq: int, s_y: Sequence[float] | None = None) -> "FollowerState":
        """Follower and reference at rest at ``y`` (sensitivity ``s_y``, default zero)."""
        zero = (0.0,) * nq
        sy = zero if s_y is None else tuple(float(x) for x in s_y)
        return cls(float(y), 0.0, 0.0, 0.0, sy, zero, zero, zero)

    @classmethod
    def steady_ramp(cls, y: float, v: float, wn: float, nq: int,
                    s_y: Sequence[float] | None = None,
                    s_v: Sequence[float] | None = None,
                    s_wn: Sequence[float] | None = None) -> "FollowerState":
        """Steady following of a ramp of velocity ``v`` with the follower at ``y``.

        The reference leads by ``2 v / wn``; sensitivities ``s_y`` of ``y``,
        ``s_v`` of ``v`` and ``s_wn`` of ``wn`` (default zero) give those of the whole state.
        """
        zero = (0.0,) * nq
        sy = zero if s_y is None else tuple(float(x) for x in s_y)
        sv = zero if s_v is None else tuple(float(x) for x in s_v)
        e = -2.0 * v / wn
        s_e = tuple(-2.0 * x / wn for x in sv)
        if s_wn is not None and any(s_wn):  # e = −2 v / wn: + 2 v s_wn / wn²
            s_e = tuple(x + 2.0 * v * w / (wn * wn) for x, w in zip(s_e, s_wn))
        return cls(float(y) - e, float(v), e, 0.0, tuple(a - b for a, b in zip(sy, s_e)), sv,
                   s_e, zero)

    # derived quantities -------------------------------------------------
    @property
    def y(self) -> float:
        """Follower position."""
        return self.r + self.e

    @property
    def yd(self) -> float:
        """Follower velocity."""
        return self.v + self.ed

    def ydd(self, wn: float) -> float:
        """Follower acceleration ``wn² (r − y) − 2 wn ẏ``."""
        return -wn * wn * self.e - 2.0 * wn * self.yd

    @property
    def s_y(self) -> tuple[float, ...]:
        """Sensitivity of the follower position, length nq."""
        return tuple(map(add, self.s_r, self.s_e))

    @property
    def s_yd(self) -> tuple[float, ...]:
        """Sensitivity of the follower velocity, length nq."""
        return tuple(map(add, self.s_v, self.s_ed))


def _error_step(e0: float, ed0: float, v0: float, a: float, tau: float, wn: float):
    """Exact solution of ``ë + 2 wn ė + wn² e = −2 wn (v0 + a τ) − a`` after ``tau``."""
    beta = -2.0 * a / wn
    alpha = (-2.0 * wn * v0 + 3.0 * a) / (wn * wn)
    c0 = e0 - alpha
    c1 = ed0 - beta
    x = wn * tau
    ex = math.exp(-x)
    e = alpha + beta * tau + ex * ((1.0 + x) * c0 + tau * c1)
    ed = beta + ex * (-wn * x * c0 + (1.0 - x) * c1)
    return e, ed


def _sensitivity_step(s_r: Sequence[float], s_v: Sequence[float], s_e: Sequence[float],
                      s_ed: Sequence[float], tau: float, wn: float, state=None,
                      s_a: Sequence[float] | None = None, s_wn: Sequence[float] | None = None):
    """Advance the sensitivities ``s_r, s_e, s_ed`` (one entry per parameter) by ``tau``.

    ``s_e, s_ed`` follow :func:`_error_step` with ``a = 0`` and ``s_r`` grows by
    ``s_v tau``: the same operations in the same order as the scalar versions (bit for
    bit), with the factors that depend only on ``tau`` and ``wn`` computed once.

    With ``s_a`` (sensitivity of the segment's acceleration) or ``s_wn`` (of ``wn``)
    the terms of the exact derivative of :func:`_error_step` in ``a`` and ``wn`` are
    added (``state = (e0, ed0, v0, a)``, the values at the segment's start); columns
    whose ``s_a`` and ``s_wn`` are zero get exactly the numbers above.
    """
    beta = -2.0 * 0.0 / wn
    k_v = -2.0 * wn
    a3 = 3.0 * 0.0
    w2 = wn * wn
    x = wn * tau
    ex = math.exp(-x)
    bt = beta * tau
    k0, k1, k2 = 1.0 + x, -wn * x, 1.0 - x
    new_r, new_e, new_ed = [], [], []
    for r0, v0, e0, ed0 in zip(s_r, s_v, s_e, s_ed):
        alpha = (k_v * v0 + a3) / w2
        c0 = e0 - alpha
        c1 = ed0 - beta
        new_e.append(alpha + bt + ex * (k0 * c0 + tau * c1))
        new_ed.append(beta + ex * (k1 * c0 + k2 * c1))
        new_r.append(r0 + v0 * tau)
    if (s_a is not None and any(s_a)) or (s_wn is not None and any(s_wn)):
        e0, ed0, v0, a = state
        za = (0.0,) * len(s_r)
        s_a = za if s_a is None else s_a
        s_wn = za if s_wn is None else s_wn
        alpha = (-2.0 * wn * v0 + 3.0 * a) / w2
        beta_ = -2.0 * a / wn
        c0, c1 = e0 - alpha, ed0 - beta_
        for j, (da, dw) in enumerate(zip(s_a, s_wn)):
            if da == 0.0 and dw == 0.0:
                continue
            # the parts through a and wn (those through e0, ed0, v0 are above)
            dalpha = 3.0 * da / w2 + (2.0 * v0 / w2 - 6.0 * a / (w2 * wn)) * dw
            dbeta = -2.0 * da / wn + 2.0 * a * dw / w2
            dx = tau * dw
            dex = -ex * dx
            dc0, dc1 = -dalpha, -dbeta
            new_e[j] += (dalpha + tau * dbeta + dex * (k0 * c0 + tau * c1)
                         + ex * (dx * c0 + k0 * dc0 + tau * dc1))
            new_ed[j] += (dbeta + dex * (k1 * c0 + k2 * c1)
                          + ex * (-(dw * x + wn * dx) * c0 + k1 * dc0 - dx * c1 + k2 * dc1))
            new_r[j] += 0.5 * da * tau * tau
    return tuple(new_r), tuple(new_e), tuple(new_ed)


def _check_sensitivities_carried(state: FollowerState, segments: tuple[Segment, ...]) -> None:
    """Refuse (ValueError) a position profile built without sensitivities (a segment with
    ``r_end`` and no ``s_r_end``) for a state that carries non-zero ones: its switching terms
    would be missing."""
    for sg in segments:
        if sg.r_end is not None and sg.s_r_end is None:  # a position profile without sensitivities
            if any(state.s_r) or any(state.s_v) or any(state.s_e) or any(state.s_ed):
                raise ValueError("position profiles built without sensitivities carry none; "
                                 "the follower state has non-zero ones")
            break


def _segment_end_sensitivities(sens: tuple, sg: Segment, v: float, a_next: float) -> tuple:
    """The sensitivities ``(s_r, s_v, s_e, s_ed)`` at the end of the completed segment ``sg``
    (``v`` its end velocity, ``a_next`` the next segment's acceleration): the jump condition
    where its end time moves with the parameters, and ``r = r_end`` kept with ``y``."""
    s_r, s_v, s_e, s_ed = sens
    a, s_v_end, s_r_end, s_r_switch = sg.accel, sg.s_v_end, sg.s_r_end, sg.s_r_switch
    dt = None  # ∂t*/∂q of this segment's end
    if s_r_switch is not None:
        if v != 0.0:
            dt = tuple((x - y) / v for x, y in zip(s_r_switch, s_r))
    elif s_v_end is not None:
        if a_next == 0.0 or a == 0.0:
            # jump condition with a_next = 0 (or a ramp of zero length): s_ẏ continuous
            s_ed = tuple(map(add, s_ed, map(sub, s_v, s_v_end)))
            s_v = tuple(map(float, s_v_end))
        else:
            dt = tuple((x - y) / a for x, y in zip(s_v_end, s_v))
    if dt is not None:
        da = a - a_next
        s_v = tuple(x + da * t for x, t in zip(s_v, dt))
        s_ed = tuple(x - da * t for x, t in zip(s_ed, dt))
    if s_r_end is not None:  # r = r_end with y kept: so for the sensitivities
        s_e = tuple(x + (y - z) for x, y, z in zip(s_e, s_r, s_r_end))
        s_r = tuple(map(float, s_r_end))
    return s_r, s_v, s_e, s_ed


def advance(state: FollowerState, segments: tuple[Segment, ...], h: float,
            wn: float, s_wn: Sequence[float] | None = None
            ) -> tuple[FollowerState, float, float]:
    """Advance the follower exactly by ``h`` along a reference profile.

    Parameters
    ----------
    state : FollowerState
    segments : tuple of Segment
        From :func:`velocity_profile` or :func:`position_profile`; the last
        one must be infinite.
    h : float
        Time step [s], > 0.
    wn : float
        Loop natural frequency [rad/s].
    s_wn : sequence of float, length nq, optional
        Sensitivity of ``wn`` (when it is a parameter).

    Returns
    -------
    state : FollowerState
        The state after ``h``.
    r_min, r_max : float
        Extremes of the reference position over ``[0, h]``.

    Raises
    ------
    ValueError
        If a position profile built without sensitivities (a segment with ``r_end`` and
        no ``s_r_end``) is given non-zero ones: its switching terms would be missing.

    Notes
    -----
    The sensitivities are propagated by the exact derivative of the segment's closed
    form at its nominal length (in the state, and in ``a`` and ``wn`` when they depend on
    the parameters); where a segment ends at a time that moves with the parameters, the
    jump condition ``S⁺ = S⁻ + (f⁻ − f⁺) ∂t*/∂q`` is applied, with ``f = (ṙ, v̇, ė, ė̇)``:
    only ``v̇ = a`` and ``ë`` (by ``−a``) jump, so ``s_v += Δa t*_q`` and
    ``s_ed −= Δa t*_q``, ``Δa = a − a_next``.  ``t*_q`` follows from the switching
    condition: ``v`` reaching ``v_end`` (``t*_q = (s_v_end − s_v⁻)/a``) or ``r`` reaching the
    braking point (``t*_q = (s_r_switch − s_r⁻)/v``).  A zero-length segment with
    ``s_r_end`` changes only the sensitivities (the reference's jump to a moved target).
    """
    r, v, e, ed, s_r, s_v, s_e, s_ed = state
    _check_sensitivities_carried(state, segments)
    r_min = r_max = r
    left = h
    n_seg = len(segments)
    for i_seg, sg in enumerate(segments):
        if left <= 0.0:
            break
        duration, a, v_end, r_end, s_v_end, s_r_end, s_a, s_r_switch = sg
        tau = min(duration, left)
        if duration == 0.0 and s_r_end is not None:
            # the reference jumps to a moved target (sensitivities only; y, ẏ continuous)
            s_e = tuple(x + (y - z) for x, y, z in zip(s_e, s_r, s_r_end))
            s_ed = tuple(map(add, s_ed, map(sub, s_v, s_v_end)))
            s_r, s_v = tuple(map(float, s_r_end)), tuple(map(float, s_v_end))
            continue
        # extreme of the reference inside the segment
        if a != 0.0:
            tz = -v / a
            if 0.0 < tz < tau:
                rz = r + v * tz + 0.5 * a * tz * tz
                r_min, r_max = min(r_min, rz), max(r_max, rz)
        e0, ed0, v0 = e, ed, v
        e, ed = _error_step(e, ed, v, a, tau, wn)
        s_r, s_e, s_ed = _sensitivity_step(s_r, s_v, s_e, s_ed, tau, wn, (e0, ed0, v0, a),
                                           s_a, s_wn)
        if s_a is not None and any(s_a):
            s_v = tuple(x + y * tau for x, y in zip(s_v, s_a))
        r = r + v * tau + 0.5 * a * tau * tau
        v = v + a * tau
        if tau == duration:  # segment completed: snap to its exact end values
            if r_end is not None:
                e = e + (r - r_end)  # keep y = r + e continuous
                r = r_end
            if v_end is not None:
                ed = ed + (v - v_end)  # keep ẏ = v + ed continuous
                v = v_end
            a_next = segments[i_seg + 1].accel if i_seg + 1 < n_seg else 0.0
            s_r, s_v, s_e, s_ed = _segment_end_sensitivities((s_r, s_v, s_e, s_ed), sg, v, a_next)
        r_min, r_max = min(r_min, r), max(r_max, r)
        left -= tau
    return FollowerState(r, v, e, ed, s_r, s_v, s_e, s_ed), r_min, r_max


def ramp_response(t: NDArray[np.float64] | float, wn: float) -> NDArray[np.float64]:
    """Response of ``wn²/(s+wn)²`` to the unit ramp ``t·1(t)`` (zero for ``t < 0``).

    ``ρ(t) = t − 2/wn + e^{−wn t}(t + 2/wn)``; its derivative
    ``1 − (1 + wn t) e^{−wn t}`` is the unit step response.
    """
    tt = np.maximum(np.asarray(t, dtype=float), 0.0)
    return tt - 2.0 / wn + np.exp(-wn * tt) * (tt + 2.0 / wn)


def parabola_response(t: NDArray[np.float64] | float, wn: float) -> NDArray[np.float64]:
    """Response of ``wn²/(s+wn)²`` to ``t²/2·1(t)`` (the integral of :func:`ramp_response`).

    ``q(t) = t²/2 − 2t/wn + 3/wn² − e^{−wn t}(3 + wn t)/wn²``.
    """
    tt = np.maximum(np.asarray(t, dtype=float), 0.0)
    return (0.5 * tt * tt - 2.0 * tt / wn + 3.0 / wn**2
            - np.exp(-wn * tt) * (3.0 + wn * tt) / wn**2)
