"""The checkpoint of a study: an append-only JSON-lines record of its completed runs, headed by
the study's definition and digest, fsync'd as each task completes; ``--resume`` continues it."""
from __future__ import annotations

import json
import os
import time as _time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from helixcosim.studies.designs import GsaError, is_int, digest

__all__ = ["Checkpoint", "CHECKPOINT", "dist_version"]

#: Name of the checkpoint file in a study's output folder.
CHECKPOINT = "checkpoint.jsonl"
_FORMAT = 1  # checkpoint format version


# ---------------------------------------------------------------------------
# checkpoint
# ---------------------------------------------------------------------------
class Checkpoint:
    """The append-only record of a study's completed runs (``checkpoint.jsonl``).

    Use :meth:`open`; then :meth:`append` a list of records as each task completes (written,
    flushed and fsync'd before it returns) and :meth:`close`.

    Attributes
    ----------
    path : Path
    records : dict of int to dict
        The runs recorded so far, by design index (the last record of an index wins).
    """

    def __init__(self, path: Path, records: dict[int, dict[str, Any]], fh):
        self.path, self.records, self._fh = path, records, fh

    @classmethod
    def open(cls, out: Path, definition: Mapping[str, Any], X: np.ndarray | None = None, *,
             resume: bool = False, kind: str = "helixcosim-gsa-checkpoint",
             n_runs: int | None = None, check=None) -> "Checkpoint":
        """Create the checkpoint in ``out``, or with ``resume`` read and continue an existing one.

        Parameters
        ----------
        out : Path
            The study's output folder.
        definition : mapping
            :meth:`Study.definition` with the evaluator's description.
        X : ndarray, shape (n_runs, D), optional
            A GSA design, to check recorded parameters against.
        resume : bool
            Continue an existing checkpoint (start a new one if there is none).
        kind : str
            The header's kind (a sweep's checkpoint is not a GSA's).
        n_runs, check : int, callable(record) -> str or None, optional
            Without ``X``: the number of runs, and the check of a record (the reason it is not
            one of this study's, or None).

        Raises
        ------
        GsaError
            A checkpoint exists and ``resume`` is False; it belongs to a different study
            (the keys that differ are named); or it is corrupt (the line is named).
        """
        path = Path(out) / CHECKPOINT
        dig = digest(definition)
        records: dict[int, dict[str, Any]] = {}
        if path.exists():
            if not resume:
                raise GsaError(f"{path} already exists; pass --resume (resume=True) to continue "
                               "that study, or choose another --out")
            records, good_size = cls._read(path, definition, dig, X, kind, n_runs, check)
            fh = open(path, "r+b")
            fh.truncate(good_size)  # drop a torn last line
            fh.seek(0, os.SEEK_END)
        else:
            Path(out).mkdir(parents=True, exist_ok=True)
            fh = open(path, "xb")
            header = {"kind": kind, "format": _FORMAT, "digest": dig,
                      "study": definition, "salib": dist_version("SALib"),
                      "created": _time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            cls._write(fh, [header])
        return cls(path, records, fh)

    @staticmethod
    def _read(path: Path, definition: Mapping[str, Any], dig: str, X: np.ndarray | None,
              kind: str = "helixcosim-gsa-checkpoint", n_runs: int | None = None, check=None
              ) -> tuple[dict[int, dict[str, Any]], int]:
        data = path.read_bytes()
        lines = data.split(b"\n")
        body = lines[:-1]  # a last line without its newline is torn: dropped, its run redone
        try:
            header = json.loads(body[0]) if body else None
        except json.JSONDecodeError:
            header = None
        if not isinstance(header, dict) or header.get("kind") != kind:
            raise GsaError(f"{path}: line 1 is not a {kind} header")
        if header.get("digest") != dig:
            old = header.get("study", {})
            diff = sorted(k for k in set(old) | set(definition) if old.get(k) != definition.get(k))
            detail = "; ".join(f"{k}: checkpoint {_short(old.get(k))} vs now {_short(definition.get(k))}"
                               for k in diff[:4]) or "definitions hash differently"
            raise GsaError(f"{path} belongs to a different study ({detail}); use another --out "
                           "or delete the checkpoint")
        records: dict[int, dict[str, Any]] = {}
        good = len(body[0]) + 1
        n = X.shape[0] if X is not None else int(n_runs or 0)
        for k, line in enumerate(body[1:], start=2):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise GsaError(f"{path}: line {k} is not valid JSON ({exc}); the checkpoint is "
                               "corrupt") from None
            i = rec.get("i") if isinstance(rec, dict) else None
            if not is_int(i) or not 0 <= i < n:
                raise GsaError(f"{path}: line {k}: {line[:120]!r} is not a run record of this study")
            if X is None:
                why = check(rec) if check is not None else None
                if why:
                    raise GsaError(f"{path}: line {k}: {why}")
                records[i] = rec
                good += len(line) + 1
                continue
            if ("y" in rec) == ("error" in rec):
                raise GsaError(f"{path}: line {k}: {line[:120]!r} is not a run record of this study")
            if rec.get("x") != X[i].tolist():
                raise GsaError(f"{path}: line {k}: run {i} has parameters {rec.get('x')!r} but the "
                               f"design gives {X[i].tolist()!r} (was it sampled by another SALib "
                               f"version than {dist_version('SALib')}?)")
            records[i] = rec
            good += len(line) + 1
        return records, good

    @staticmethod
    def _write(fh, records: Sequence[Mapping[str, Any]]) -> None:
        payload = b"".join(json.dumps(r, allow_nan=False, separators=(",", ":")).encode() + b"\n"
                           for r in records)
        fh.write(payload)
        fh.flush()
        os.fsync(fh.fileno())

    def append(self, records: Sequence[Mapping[str, Any]]) -> None:
        """Append completed runs (durable on disk when this returns)."""
        self._write(self._fh, records)
        for r in records:
            self.records[int(r["i"])] = dict(r)

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> "Checkpoint":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _short(v: Any, n: int = 60) -> str:
    s = json.dumps(v, sort_keys=True, default=str)
    return s if len(s) <= n else s[:n - 3] + "..."


def dist_version(dist: str) -> str | None:
    """The installed version of the distribution ``dist`` (e.g. ``"SALib"``), or None when it
    cannot be read (the checkpoint and the outputs record it for information only)."""
    try:
        from importlib.metadata import version
        return version(dist)
    except Exception:  # noqa: BLE001 - informational only
        return None


