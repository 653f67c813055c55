"""The master's watch on the units that say when their run ended or left its model.

A unit that declares the outputs ``valid``, ``terminated``, ``outcome`` and ``outcome_time``
(units/OUTCOMES.md) is read after each of its steps, through a getter prepared once (one call per
variable type on an FMU).  The first event of each unit is recorded with its logged reason (the
unit's newest warning, :func:`~helixcosim.cosim.units.newest_message`); the first unit that turns
invalid and the first that terminates are the run's ``invalid`` and ``terminated``.
"""
from __future__ import annotations

from typing import Any, Sequence

from helixcosim.cosim.units import newest_message, outcome_outputs

__all__ = ["OutcomeWatch"]


class OutcomeWatch:
    """The outcome outputs of the units (by unit index) that declare them.

    Parameters
    ----------
    units : sequence of units
        In the scenario's component order (the index the master uses).

    Raises
    ------
    ValueError
        A unit declares only some of the four outputs (named).
    """

    def __init__(self, units: Sequence[Any]):
        self.units = list(units)
        n = len(self.units)
        #: per unit index: a getter of [valid, terminated, outcome], or None (no contract)
        self.getters: list[Any] = [None] * n
        self._time_get: list[Any] = [None] * n
        self._seen = [False] * n       # the unit's first event is recorded
        self._left = [False] * n       # the unit is recorded as invalid
        self.events: list[dict[str, Any]] = []
        self.invalid: dict[str, Any] | None = None
        self.terminated: dict[str, Any] | None = None
        for i, u in enumerate(self.units):
            if outcome_outputs(u):
                self.getters[i] = u.getter(["valid", "terminated", "outcome"])
                self._time_get[i] = u.getter(["outcome_time"])

    @property
    def any(self) -> bool:
        return any(g is not None for g in self.getters)

    def check(self, i: int, t_end: float) -> bool:
        """Read unit ``i``'s outcome outputs after its step to ``t_end`` [s]; True when it has
        terminated (the run ends after this step's row).  A unit without the outputs: False."""
        get = self.getters[i]
        if get is None:
            return False
        valid, term, code = get(t_end)
        if valid and not term and not code:
            return False
        return self._note(i, t_end, bool(valid), bool(term), int(code))

    def _note(self, i: int, t_end: float, valid: bool, term: bool, code: int) -> bool:
        u = self.units[i]
        new_event = bool(code) and not self._seen[i]
        if not (new_event or (not valid and not self._left[i]) or (term and self.terminated is None)):
            return term
        reason = newest_message(u) or f"{u.name} reported outcome {code} (no reason logged)"
        t_ev = t_end
        if new_event:
            self._seen[i] = True
            t_ev = float(self._time_get[i](t_end)[0])
            self.events.append({"unit": u.name, "time": t_ev, "code": code, "reason": reason})
        if not valid and not self._left[i]:
            self._left[i] = True
            rec = {"unit": u.name, "time": t_ev, "code": code, "reason": reason}
            if self.invalid is None or rec["time"] < self.invalid["time"]:
                self.invalid = rec
        if term and self.terminated is None:
            self.terminated = {"unit": u.name, "time": t_ev, "code": code, "reason": reason}
        return term
