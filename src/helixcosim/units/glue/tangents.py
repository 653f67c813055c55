"""The tangent protocol every unit speaks (units/TANGENTS.md), defined once: the number of
directions, the variables' names, and the check of the seeds.

Every unit (the FMUs, the controller units, a user's unit) carries beside each Real input and
output its derivatives along :data:`N_TAN` directions λ_0 .. λ_{N_TAN-1}: the variable
``tan{k}_<name>`` is d(name)/dλ_k.  The String parameter ``tan{k}_param`` (:func:`seed_name`)
names the unit's own Real parameter that λ_k is, or is empty when λ_k belongs to another unit
and reaches this one only through its input tangents.  This module imports only the standard
library (and :mod:`.reporting`): it is bundled into every FMU with the rest of the glue.
"""
from __future__ import annotations

from typing import Iterable, Mapping, Sequence

from .reporting import article

__all__ = ["N_TAN", "tangent_name", "seed_name", "SEED_NAMES", "tangent_names", "seed_problems"]

#: the number of tangent directions of every unit (a build constant: the FMUs' variables)
N_TAN = 4


def tangent_name(k: int, name: str) -> str:
    """The variable carrying d(name)/dλ_k: ``tan{k}_{name}``."""
    return f"tan{k}_{name}"


def seed_name(k: int) -> str:
    """The String parameter naming the seed of direction ``k``: ``tan{k}_param``."""
    return tangent_name(k, "param")


#: ``tan0_param`` .. ``tan{N_TAN-1}_param``
SEED_NAMES = tuple(seed_name(k) for k in range(N_TAN))


def tangent_names(names: Iterable[str]) -> tuple[str, ...]:
    """The tangent variables of ``names``, direction-major: tan0_a, tan0_b, ..., tan1_a, ..."""
    names = tuple(names)
    return tuple(tangent_name(k, n) for k in range(N_TAN) for n in names)


def seed_problems(values: Sequence, unit: str, seeds: Sequence[str],
                  parameters: Mapping[str, str] = {}, why_not: Mapping[str, str] = {}) -> list[str]:
    """What is wrong with the seeds ``values`` (one ``tan{k}_param`` per direction) of the unit
    ``unit`` (e.g. ``"HelixPlant"``), each problem naming the variable and its value; empty when
    all are valid.

    ``seeds``: the unit's parameters a direction may be; ``parameters``: the unit's other
    parameters and their FMI types (only to say what a refused name is); ``why_not``: a reason
    per parameter that cannot seed a direction (e.g. ``"a switch"``)."""
    out = []
    if len(values) != N_TAN:
        out.append(f"{len(values)} tangent directions given to the {unit}, {N_TAN} expected")
    allowed = ", ".join(seeds)
    for k, name in enumerate(values):
        head = f"{seed_name(k)} = {name!r}"
        if not isinstance(name, str):
            out.append(f"{head} must be a string")
        elif name == "" or name in seeds:
            continue
        elif parameters.get(name) != "Real":
            kind = parameters.get(name)
            it = f" (it is {article(kind)} {kind} parameter)" if kind else ""
            out.append(f"{head} is not a Real parameter of the {unit}{it}: expected empty or one "
                       f"of {allowed}")
        elif name in why_not:
            out.append(f"{head} cannot seed a tangent direction of the {unit}: {why_not[name]}")
        else:
            out.append(f"{head} is a Real parameter of the {unit} that its tangents do not "
                       f"differentiate with respect to: expected empty or one of {allowed}")
    return out
