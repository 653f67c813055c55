"""A slave's saved FMU state: its tag, the checks a state to restore must pass, its byte form.

:class:`~.slave.TableSlave` saves its state as a dict (:meth:`~.slave.TableSlave._get_fmu_state`)
and restores one only if :func:`state_problem` finds nothing wrong with it; serialised, a state
is a header naming the model followed by the dict's pickle (:func:`state_to_bytes`,
:func:`state_from_bytes`, which never raise: bytes that are not such a state become a marker
that restoring refuses with the reason).
"""
from __future__ import annotations

import pickle
from typing import Any, Iterable

from .lifecycle import INITIALISATION_MODE, INITIALISED, INSTANTIATED, TERMINATED

__all__ = ["state_problem", "state_to_bytes", "state_from_bytes", "STATE_TAG", "STATE_MAGIC",
           "INVALID_STATE"]

#: the ``tag`` of every saved state (a state without it was not saved by such an FMU)
STATE_TAG = "helixcosim-fmu-state-1"
#: the start of every serialised state, before the model's name
STATE_MAGIC = b"HELIXCOSIM-FMU-STATE-1\x00"
#: the key of the marker that stands for a state that could not be saved or read (its value: why)
INVALID_STATE = "__helixcosim_invalid_state__"


def state_problem(state: Any, model: str, names: Iterable[str], attributes: Iterable[str]) -> str | None:
    """Why ``state`` is not a state of the FMU ``model`` whose variables are ``names`` and whose
    saved attributes are ``attributes`` (or None)."""
    if not isinstance(state, dict):
        return f"the state is a {type(state).__name__}, not a state saved by {model}"
    if INVALID_STATE in state:
        return str(state[INVALID_STATE])
    if state.get("tag") != STATE_TAG:
        return f"the state was not saved by an FMU of this kind (expected a {model} state)"
    if state.get("model") != model:
        return f"the state was saved by a {state.get('model')!r} FMU, not by {model}"
    missing = [k for k in ("v", "failed", "initialized", "phase", "t_next", "h_last",
                           "attributes") if k not in state]
    missing += [k for k in attributes if k not in state.get("attributes", {})]
    if missing:
        return f"the state lacks {', '.join(missing)}"
    if state["phase"] not in (INSTANTIATED, INITIALISATION_MODE, INITIALISED, TERMINATED):
        return f"the state's lifecycle phase {state['phase']!r} is not one of this FMU's"
    if not isinstance(state["v"], dict) or set(state["v"]) != set(names):
        return f"the state's variables are not those of this {model} build"
    return None


# Only bytes that start with this model's header are unpickled (pickle of untrusted bytes can run
# code: restore only states you saved).
def state_to_bytes(model: str, state: dict[str, Any]) -> bytes:
    """The state saved by an FMU ``model`` as bytes (a state that cannot be pickled becomes the
    marker of an invalid state, naming why)."""
    head = STATE_MAGIC + model.encode() + b"\x00"
    try:
        return head + pickle.dumps(state, protocol=4)
    except Exception as exc:  # noqa: BLE001 - never raised into pythonfmu
        return head + pickle.dumps({INVALID_STATE: f"the state could not be serialised: "
                                                    f"{type(exc).__name__}: {exc}"}, protocol=4)


def state_from_bytes(model: str, state: bytes) -> dict[str, Any]:
    """The state of an FMU ``model`` from its bytes (or the marker of an invalid state, naming
    why the bytes are not one)."""
    head = STATE_MAGIC + model.encode() + b"\x00"
    data = bytes(state)
    if not data.startswith(head):
        other = b""
        if data.startswith(STATE_MAGIC):
            other = data[len(STATE_MAGIC):].split(b"\x00", 1)[0]
        what = (f"saved by a {other.decode(errors='replace')!r} FMU" if other
                else f"not a serialised state of {model} ({len(data)} bytes without "
                     "its header)")
        return {INVALID_STATE: f"the deserialised bytes were {what}"}
    try:
        return pickle.loads(data[len(head):])
    except Exception as exc:  # noqa: BLE001 - never raised into pythonfmu
        return {INVALID_STATE: f"the deserialised bytes are a damaged {model} state: "
                                f"{type(exc).__name__}: {exc}"}
