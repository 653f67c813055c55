"""The limits of a profiled follower (speed, acceleration, bandwidth) and their sensitivities to
the parameters: shared by the reference profiles (:mod:`.profiles`) and the follower
(:mod:`.follower`)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

__all__ = ["FollowerLimits", "LimitSensitivities"]


@dataclass(frozen=True)
class FollowerLimits:
    """Limits and bandwidth of one follower.

    Attributes
    ----------
    wn : float
        Natural frequency of the critically damped loop [rad/s], > 0.
    v_max : float
        Reference speed limit [unit/s], > 0.
    a_max : float
        Reference acceleration limit [unit/s²], > 0.
    """

    wn: float
    v_max: float
    a_max: float


class LimitSensitivities(NamedTuple):
    """Sensitivities of a follower's limits to the parameters (one entry per column).

    Attributes
    ----------
    wn, v_max, a_max : tuple of float, length nq
    """

    wn: Sequence[float]
    v_max: Sequence[float]
    a_max: Sequence[float]

    def any(self) -> bool:
        """Whether any limit depends on a parameter."""
        return any(self.wn) or any(self.v_max) or any(self.a_max)
