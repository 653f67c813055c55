"""The wiring a scenario asks of its units, checked against what they declare.

:func:`check_names` refuses a parameter, connection, event or recorded variable the units do not
have; :func:`tangent_wiring` sets each tangent direction's seed and adds the tangent connections beside
the value connections (units/TANGENTS.md).  The master and the exports (SSP, container FMU) use both,
so an exported system is wired exactly as a run is.
"""
from __future__ import annotations

from typing import Any, Mapping

from helixcosim.cosim.loop import TANGENT
from helixcosim.cosim.scenario import Connection, Scenario, ScenarioError
from helixcosim.units.glue.tangents import seed_name, tangent_name

__all__ = ["check_names", "tangent_wiring"]


def tangent_wiring(scenario: Scenario, units: Mapping[str, Any],
                   starts: dict[str, dict[str, Any]]) -> tuple[tuple, list[str]]:
    """For ``scenario.tangents`` (units/TANGENTS.md): set ``tan<k>_param`` on the unit that owns
    parameter k (in ``starts``) and return the tangent connections ``tan<k>_<src>`` ->
    ``tan<k>_<dst>`` beside every value connection whose two ends both carry direction k, and
    the value connections that do not (they break the tangent chain: named in the results)."""
    if not scenario.tangents:
        return (), []
    links, breaks = [], []
    for k, ref in enumerate(scenario.tangents):
        unit, var = ref.split(".", 1)
        u = units[unit]
        info = u.variables.get(var)
        if info is None or info.causality != "parameter" or info.type != "Real":
            raise ScenarioError(f"tangents[{k}]: {ref!r}: {u.model} has no Real parameter {var!r}")
        if seed_name(k) not in u.variables:
            raise ScenarioError(f"tangents[{k}]: {ref!r}: {u.model} carries no tangent directions "
                                "(tan<k>_param; see units/TANGENTS.md)")
        starts.setdefault(unit, {})[seed_name(k)] = var
    for c in scenario.connections:
        if TANGENT.match(c.src_var):
            continue
        src, dst = units[c.src_unit], units[c.dst_unit]
        ok = True
        for k in range(len(scenario.tangents)):
            s_name, d_name = tangent_name(k, c.src_var), tangent_name(k, c.dst_var)
            s_info, d_info = src.variables.get(s_name), dst.variables.get(d_name)
            if s_info is not None and s_info.causality == "output" and d_info is not None \
                    and d_info.causality == "input":
                links.append(Connection(f"{c.src_unit}.{s_name}", f"{c.dst_unit}.{d_name}"))
            elif src.variables[c.src_var].type == "Real" and dst.variables[c.dst_var].type == "Real":
                ok = False
        if not ok:
            breaks.append(f"{c.src} -> {c.dst}")
    return tuple(links), breaks


def check_names(scenario: Scenario, units: Mapping[str, Any]) -> None:
    """Refuse, with a ScenarioError naming the key, what the scenario names that the units do not
    have: a parameter (or one of the wrong type or causality), a connection's end (or one of the
    wrong causality), an event's target (an input or a tunable parameter), a recorded variable.

    ``units`` maps each component to anything with ``model`` and ``variables`` (name -> an object with
    ``type``, ``causality``, ``variability``): the loaded units, or an export's model descriptions."""
    for n, c in scenario.components.items():
        for k in c.parameters:
            info = units[n].variables.get(k)
            if info is None:
                raise ScenarioError(f"components.{n}.parameters.{k}: {units[n].model} has no such variable")
            if info.causality not in ("parameter", "input"):
                raise ScenarioError(f"components.{n}.parameters.{k}: {c.parameters[k]!r} cannot be set: "
                                    f"{k} is an {info.causality}, not a parameter or input")
            if (info.type == "String") != isinstance(c.parameters[k], str):
                raise ScenarioError(f"components.{n}.parameters.{k}: {c.parameters[k]!r} must be "
                                    + ("a string" if info.type == "String" else "a number or a boolean")
                                    + f" ({k} is a {info.type} {info.causality} of {units[n].model})")
    for c in scenario.connections:
        for ref, want in ((c.src, "output"), (c.dst, "input")):
            unit, var = ref.split(".", 1)
            info = units[unit].variables.get(var)
            if info is None:
                raise ScenarioError(f"connections: {ref!r}: {units[unit].model} has no variable {var!r}")
            if info.causality != want:
                raise ScenarioError(f"connections: {ref!r} is an {info.causality}, expected an {want}")
    for i, e in enumerate(scenario.events):
        unit, var = e.target.split(".", 1)
        info = units[unit].variables.get(var)
        if info is None or not (info.causality == "input" or info.variability == "tunable"):
            raise ScenarioError(f"events[{i}].target: {e.target!r} is not an input or tunable "
                                f"parameter of {units[unit].model}")
    for i, v in enumerate(scenario.outputs.variables or ()):
        unit, var = v.split(".", 1)
        if var not in units[unit].variables:
            raise ScenarioError(f"outputs.variables[{i}]: {v!r}: {units[unit].model} has no such variable")
