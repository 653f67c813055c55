"""Work-arounds for pythonfmu's C++ wrapper: heap corruption at unload, class copies per instance.

:func:`guard_library_exit` (called at every instantiation) keeps the wrapper's library destructor
from writing into freed memory when the library is unloaded or the process exits;
:class:`OnceSlaveMeta` (the metaclass of :class:`~.slave.TableSlave`) keeps fmi2Instantiate's
re-execution of the slave script from creating and leaking a new slave class per instance;
:func:`register_at` registers a variable at the value reference its table gives (pythonfmu and
pythonfmu3 number them in registration order).
"""
from __future__ import annotations

import sys

from pythonfmu import Fmi2Slave

__all__ = ["guard_library_exit", "OnceSlaveMeta", "register_at"]

#: the FMU libraries whose exit handler is registered (see :func:`guard_library_exit`), process-wide
#: (a set kept on ``sys``, because every FMU has its own copy of this module)
_GUARDED: set = sys.__dict__.setdefault("_helixcosim_fmu_exit_guards", set())


def guard_library_exit(resources: str | None) -> list[str]:
    """Keep pythonfmu's wrapper from corrupting the heap when its library is unloaded or the
    process exits (in any host).

    pythonfmu's C++ wrapper (0.7; pythonfmu3 0.3 alike) keeps the interpreter's owner in a
    static ``std::shared_ptr<PyState>`` and also resets it from a library destructor
    (``__attribute__((destructor))`` -> ``finalizePythonInterpreter``).  When the library is
    unloaded (``dlclose`` in fmpy, or ``_dl_fini`` at process exit) the C++ static destructor
    runs first and frees the ``PyState``; then the library destructor assigns ``nullptr`` to
    the destroyed ``shared_ptr`` and so decrements a use count inside the freed block: a write
    into the heap's free lists, and a later ``free`` (numpy's bundled libgfortran closing its
    units in ``_dl_fini``) aborts with ``free(): corrupted unsorted chunks`` (exit 134).  The
    cure is to reset the pointer, through the library's own exported
    ``finalizePythonInterpreter``, while it is alive; the later resets then find it empty:

    * in a Python program (``sys.orig_argv`` not empty: the interpreter existed before the
      FMU), the wrapper's ``PyState`` owns nothing (its thread saw an initialised interpreter
      and ended), so it is reset at once, at every instantiation;
    * where the wrapper (or another embedder) started the interpreter (``sys.orig_argv``
      empty: a C host), resetting it finalises the interpreter, which must wait for the exit:
      the function is registered as a plain C exit handler (``__cxa_atexit``, no Python in
      it), which runs before the static destructor, and the library is pinned
      (``RTLD_NODELETE``) so that the handler cannot outlive it (one mapping per extraction
      stays until the exit).

    Returns the libraries handled (none outside an FMU)."""
    import _ctypes
    import ctypes
    import os
    from pathlib import Path

    if not resources or not sys.platform.startswith("linux"):
        return []
    embedded = not getattr(sys, "orig_argv", None)
    done = []
    root = Path(resources).resolve().parent / "binaries"
    for lib in sorted(root.glob("*/*.so")) if root.is_dir() else []:
        key = str(lib)
        if embedded and key in _GUARDED:
            continue
        mode = os.RTLD_NOLOAD | os.RTLD_LAZY | (os.RTLD_NODELETE if embedded else 0)
        try:  # only a library this process has loaded: RTLD_NOLOAD never loads one
            handle = ctypes.CDLL(key, mode=mode)
        except OSError:
            continue
        try:
            reset = handle.finalizePythonInterpreter
        except AttributeError:
            _ctypes.dlclose(handle._handle)
            continue
        if embedded:
            cxa_atexit = ctypes.CDLL(None).__cxa_atexit
            cxa_atexit.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
            cxa_atexit.restype = ctypes.c_int
            if cxa_atexit(ctypes.cast(reset, ctypes.c_void_p), None, None) == 0:
                _GUARDED.add(key)
                done.append(key)
        else:
            reset.restype = None
            reset()
            done.append(key)
        _ctypes.dlclose(handle._handle)  # this lookup's own reference (the pin stays)
    return done


#: one reference to a slave module's globals per re-execution (see :class:`OnceSlaveMeta`)
_REEXECUTED_GLOBALS: list[dict] = []


class OnceSlaveMeta(type(Fmi2Slave)):
    """Metaclass of :class:`TableSlave`: a slave class is created once per module.

    pythonfmu 0.7's fmi2Instantiate re-executes the whole slave script (``resources/<Model>.py``,
    in the module's globals with separate locals) to find the class deriving from Fmi2Slave,
    and leaks a list of each new class's MRO: every instantiation kept a new copy of the class
    and all it references alive (16-70 KiB per instance).  Here a class statement executed
    again that way, in a module that already has the class, returns the existing class.  The
    same C++ code also releases a reference to the module's globals that it does not own
    (``Py_DECREF`` of ``PyModule_GetDict``); the leaked copies' methods used to make up for it,
    so one reference is kept here per re-execution instead (8 bytes).  What pythonfmu still
    leaks per instance is about 1 KiB (the class's MRO list and names, a ``sys.path`` entry).
    """

    def __new__(mcls, name, bases, namespace, **kwargs):
        frame = sys._getframe(1)  # the code running the class statement
        module = sys.modules.get(namespace.get("__module__", ""))
        existing = getattr(module, name, None) if module is not None else None
        if (isinstance(existing, mcls) and frame.f_globals is vars(module)
                and frame.f_locals is not frame.f_globals
                and existing.__qualname__ == namespace.get("__qualname__")):
            _REEXECUTED_GLOBALS.append(frame.f_globals)
            # it also leaks repr strings and a list for every other class bound at the top level
            # of the script (imports): drop those from the re-execution's locals (the code that
            # follows finds the same objects in the module's globals)
            for key in [k for k, v in frame.f_locals.items() if isinstance(v, type)]:
                del frame.f_locals[key]
            cell = namespace.get("__classcell__")
            if cell is not None:  # zero-argument super() in the discarded class body
                cell.cell_contents = existing
            return existing
        return super().__new__(mcls, name, bases, namespace, **kwargs)


def register_at(slave, variable, vr: int) -> None:
    """Register the pythonfmu (or pythonfmu3) ``variable`` of ``slave`` at the value reference
    ``vr`` (its table's), where ``register_variable`` would number it ``len(slave.vars)``.

    ``variable`` must come with its getter (and, to be settable, its setter): this is the part
    of ``register_variable`` the glue uses with ``nested=False`` and a getter, the value
    reference aside.  Raises ValueError when ``vr`` is taken."""
    if vr in slave.vars:
        raise ValueError(f"{variable.name}: value reference {vr} is already {slave.vars[vr].name}")
    if variable.getter is None:
        raise ValueError(f"{variable.name}: registered without a getter")
    slave.vars[vr] = variable
    variable.value_reference = vr
