"""How the glue reports: a failure becomes a logged FMI status, never an exception in pythonfmu.

:func:`fmi_entry` decorates a slave method pythonfmu calls from C++ (an exception is logged as an
fmi2Error naming the call, the instance is marked failed, a fallback value is returned);
:func:`safe_text` makes a message encodable by the C++ logger; :func:`article` is the "a"/"an"
of the refusal messages.  Nothing here imports pythonfmu.
"""
from __future__ import annotations

import functools
from typing import Any

__all__ = ["article", "safe_text", "fmi_entry"]


def article(word: str) -> str:
    """The indefinite article for ``word`` ("an" before a vowel, else "a")."""
    return "an" if word[:1].lower() in "aeiou" else "a"


def safe_text(msg: Any) -> str:
    """``msg`` as text the FMU's C++ logger can always encode (no lone surrogates)."""
    return str(msg).encode("utf-8", "backslashreplace").decode("utf-8")


def fmi_entry(call: str, on_error: Any):
    """Decorate a method pythonfmu calls from C++: an exception never escapes (pythonfmu 0.7
    would turn it into fmi2Fatal); it is logged as an fmi2Error naming ``call`` (the slave's
    ``_internal_error``), the instance is marked failed, and ``on_error(*args)`` (or
    ``on_error``) is returned instead."""
    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(self, *args, **kwargs):
            try:
                return fn(self, *args, **kwargs)
            except Exception as exc:  # noqa: BLE001 - reported as a logged error, never raised
                self._internal_error(call, exc)
                return on_error(*args) if callable(on_error) else on_error
        return wrapper
    return decorate
