"""Table-driven glue between the project's physics packages and pythonfmu (re-exports its modules).

Every FMU of the project declares its variables once, as a tuple of :class:`Var`
(name, causality, unit, description, start, type, variability, direct-feedthrough
inputs, value reference).  :class:`TableSlave` registers them with pythonfmu at their value
references, writes what
pythonfmu 0.7 leaves out of ``modelDescription.xml`` (units, a complete
``ModelStructure`` with output dependencies and initial unknowns), checks the
parameters when initialisation ends, refuses calls out of the FMI 2.0 call order
(a lifecycle state machine, see :class:`TableSlave`), turns exceptions into logged
FMI statuses, and saves/restores the whole instance state (including numpy arrays)
with pickle.

The modules (everything the FMU scripts and the orchestrator use is re-exported here):

* :mod:`.variables` -- the variable table: :class:`Var` (with its value reference), :func:`numbered`,
  :func:`from_rows`, :func:`table_problems`, :data:`SI_UNITS`, :class:`FmuInputError`;
* :mod:`.markdown` -- a table rendered as the Markdown of a unit's README (generated, not copied);
* :mod:`.reporting` -- failures as logged FMI statuses (:func:`~.reporting.fmi_entry`), safe message text;
* :mod:`.lifecycle` -- the lifecycle phases (:data:`INSTANTIATED`, ...) and what each call expects;
* :mod:`.slave` -- :class:`TableSlave`, the slave and its state machine (and :data:`STARTS_FILE`);
* :mod:`.fmustate` -- a saved FMU state's checks and byte form;
* :mod:`.model_description` -- the ``modelDescription.xml`` completed from the table;
* :mod:`.pythonfmu_fixes` -- work-arounds for pythonfmu (:func:`guard_library_exit`, the slave's
  metaclass, :func:`register_at`: a variable at its table's value reference);
* :mod:`.tangents` -- the tangent protocol: :data:`~.tangents.N_TAN`, the names, the seeds' check;
* :mod:`.fmi3` -- the FMI 3.0 adapter, loaded on demand by :func:`load_fmi3`.

The package is vendored into every FMU under a name unique to that FMU
(``<package>_fmuglue``) by :mod:`helixcosim.cosim.build`, so that FMUs built at
different times never collide in one interpreter's ``sys.modules``.  Its modules import each
other relatively, and this file imports them all, so a process that holds the package from an
extraction whose folder is gone still has every module but :mod:`.fmi3` (see :func:`load_fmi3`) and
:mod:`.markdown` (the READMEs', never used in an FMU).
The source package itself (``helixcosim.units.glue``, whose folder stays) imports the two modules
that need pythonfmu (:mod:`.slave`, :mod:`.pythonfmu_fixes`) on first use of one of their names,
so that the orchestrator's use of :mod:`.tangents` (a scenario, the master) imports no pythonfmu.
"""
from __future__ import annotations

from . import fmustate, lifecycle, model_description, reporting, tangents, variables  # noqa: F401
from .lifecycle import INITIALISATION_MODE, INITIALISED, INSTANTIATED, TERMINATED  # noqa: F401
from .model_description import complete_model_description  # noqa: F401
from .variables import (BAD_VALUE, PY_TYPES, SI_UNITS, FmuInputError, Var, from_rows,  # noqa: F401
                        numbered, table_problems)

__all__ = ["Var", "TableSlave", "FmuInputError", "SI_UNITS", "PY_TYPES", "BAD_VALUE", "numbered",
           "from_rows", "table_problems", "INSTANTIATED", "INITIALISATION_MODE", "INITIALISED",
           "TERMINATED"]

#: the names of the modules that import pythonfmu, re-exported here (on first use in the source package)
_PYTHONFMU_NAMES = {
    "pythonfmu_fixes": ("guard_library_exit", "register_at"),
    "slave": ("STARTS_FILE", "TableSlave"),
}


def __getattr__(name: str):
    """A name of :mod:`.slave` or :mod:`.pythonfmu_fixes`, importing its module (and pythonfmu)."""
    import importlib
    for module, names in _PYTHONFMU_NAMES.items():
        if name in names or name == module:
            mod = importlib.import_module(f"{__name__}.{module}")
            return mod if name == module else getattr(mod, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


if __name__ != "helixcosim.units.glue":  # a copy vendored into an FMU: every module now (see above)
    for _module, _names in _PYTHONFMU_NAMES.items():
        for _name in _names:
            globals()[_name] = __getattr__(_name)
    del _module, _names, _name


def load_fmi3(script: str):
    """This glue's FMI 3 adapter (:mod:`.fmi3`) for the FMI 3 slave script at ``script``.

    A process can hold this package from an earlier extraction of the FMU (FMI 2 and FMI 3
    FMUs share its name) whose folder is gone, and then its submodule cannot be found there:
    the copy bundled next to ``script`` is added to the package's path first."""
    import importlib
    from pathlib import Path
    mine = Path(script).resolve().parent / __name__.rsplit(".", 1)[-1]
    if mine.is_dir() and all(Path(p).resolve() != mine for p in __path__):
        __path__.append(str(mine))
    try:
        return importlib.import_module(f"{__name__}.fmi3")
    except ModuleNotFoundError:  # a script of the source tree, run where such a stale copy is loaded
        return importlib.import_module("helixcosim.units.glue.fmi3")
