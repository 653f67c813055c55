"""File-writing helpers: atomic writes (one file or a set of files) and JSON with plain, finite values.

Every module of the package that writes a file uses these; this module imports nothing of the
package (only the standard library and numpy), so any module can import it.

- :func:`write_atomic` / :func:`write_atomic_set` -- a file (or files that belong together)
  written through a unique temporary sibling ``.NAME.<random>.partial``, flushed to disk and
  renamed when complete: a reader never sees a half-written file nor half of a new set;
- :func:`jsonable` -- an object made JSON-serialisable: numpy types made plain, NaN and ±inf
  made None (or refused with ``strict``), optionally large arrays left out;
- :func:`finite_or_none` -- one number as a finite float, or None;
- :func:`write_json` -- :func:`jsonable` written as indented JSON, atomically.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["write_atomic", "write_atomic_set", "write_json", "jsonable", "finite_or_none",
           "UsageError", "check_output_folder", "check_output_file"]


class UsageError(ValueError):
    """A command-line value that cannot be used (exit status 2, nothing written)."""


def check_output_folder(out: Path, option: str = "--out") -> None:
    """Refuse ``out`` as a results folder if it is a file, or cannot be made or written: checked
    before anything runs, and without creating it (the writers create it with the results)."""
    import os
    out = Path(out)
    if out.exists():
        if not out.is_dir():
            raise UsageError(f"{option}: {str(out)!r} exists and is not a folder")
        if not os.access(out, os.W_OK | os.X_OK):
            raise UsageError(f"{option}: {str(out)!r} is not writable")
        return
    parent = out.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{option}: {str(out)!r} cannot be created: Not a directory ({str(parent)!r} "
                         "is a file)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{option}: {str(out)!r} cannot be created: {str(parent)!r} is not writable")


def check_output_file(path: Path, option: str = "--out") -> None:
    """Refuse ``path`` as a result file if it is a folder or its folder does not exist."""
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{option}: {str(path)!r} is a folder, so the result file cannot replace it")
    parent = path.absolute().parent
    if not parent.is_dir():
        raise UsageError(f"{option}: {str(path)!r}: its folder {str(parent)!r} does not exist")


def _temp_sibling(path: Path) -> Path:
    """A new, unique hidden file ``.NAME.<random>.partial`` next to ``path`` (ordinary permissions)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600
    return Path(tmp)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic_set(files: list[tuple[Path, Callable[[Path], None]]]) -> list[Path]:
    """Write files that belong together: each through a unique temporary sibling, flushed to disk;
    only when every one is written are they renamed, in the given order (put the file that says
    the set is done last).  On any failure nothing is renamed and the temporary files are removed,
    so a reader never sees a half-written file nor half of a new set.

    Each ``write(tmp)`` writes the whole file to the path ``tmp`` it is given.  A target that is a
    folder (which no rename can replace) is refused before anything is written."""
    for path, _ in files:
        if Path(path).is_dir():
            raise IsADirectoryError(f"{path} is a folder, so the result file cannot replace it; "
                                    "nothing of the new set was written")
    tmps: list[Path] = []
    try:
        for path, write in files:
            tmp = _temp_sibling(Path(path))
            tmps.append(tmp)
            write(tmp)
            _fsync(tmp)
        for (path, _), tmp in zip(files, tmps):
            os.replace(tmp, path)
    finally:
        for tmp in tmps:
            if tmp.exists():
                tmp.unlink()
    return [Path(p) for p, _ in files]


def write_atomic(path: Path, write: Callable[[Path], None]) -> Path:
    """Write ``path`` through a unique temporary sibling (``.NAME.*.partial``: concurrent writers
    never share one), flushed to disk, and rename it on success (never half-written)."""
    return write_atomic_set([(Path(path), write)])[0]


def finite_or_none(x: Any) -> float | None:
    """``x`` as a finite float, or None when it is None, a bool, NaN or ±inf."""
    if x is None or isinstance(x, (bool, np.bool_)):
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def jsonable(obj: Any, default: Callable[[Any], Any] | None = None, *, strict: bool = False,
             max_array: int | None = None) -> Any:
    """``obj`` with numpy types turned into plain Python ones and non-finite floats into None.

    Mappings become dicts with str keys, sequences and arrays become lists, numpy scalars become
    int/float/bool; NaN and ±inf become None, so ``json.dumps(jsonable(obj), allow_nan=False)``
    succeeds.  Any other object is passed to ``default`` (e.g. ``str``, or a function that raises
    the caller's own error), or refused with a TypeError without one.

    Parameters
    ----------
    strict : bool
        Refuse a non-finite float with a ValueError instead of making it None (for documents
        that must hold exactly what they were given, e.g. a definition that is hashed).
    max_array : int, optional
        Leave out every entry of a mapping whose value is a numpy array of more than
        ``max_array`` elements (a report's details without the long time series).
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if math.isfinite(x):
            return x
        if strict:
            raise ValueError(f"{x!r} is not a finite number (JSON has no NaN or infinity)")
        return None
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v, default, strict=strict, max_array=max_array)
                for k, v in obj.items()
                if max_array is None or not (isinstance(v, np.ndarray) and v.size > max_array)}
    if isinstance(obj, np.ndarray):
        return [jsonable(v, default, strict=strict, max_array=max_array) for v in obj.tolist()]
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, default, strict=strict, max_array=max_array) for v in obj]
    if default is not None:
        return default(obj)
    raise TypeError(f"cannot make {type(obj).__name__} JSON-serialisable")


def write_json(path: Path, doc: Any, default: Callable[[Any], Any] | None = None) -> Path:
    """Write ``doc`` as indented JSON to ``path`` atomically (:func:`write_atomic`), numpy types
    made plain and non-finite numbers null (:func:`jsonable`, ``default`` as there)."""
    text = json.dumps(jsonable(doc, default), indent=2, allow_nan=False)
    return write_atomic(Path(path), lambda p: p.write_text(text))
