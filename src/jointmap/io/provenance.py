"""Provenance: file and config hashes, and the ``jointmap`` metadata record.

Every stage output carries a JSON record (DESIGN.md, "Every Parquet file carries key-value
metadata ``jointmap``")::

    {"version": "0.1.0", "stage": "ingest", "config_hash": "<sha256>",
     "inputs": {"<path>": "<sha256>"}, "wall_time_s": 1.2, "created_utc": "...", **extra}

Parquet files store it under the schema metadata key ``b"jointmap"``; LAS/LAZ files written by
:func:`jointmap.io.write_cloud` store it in a VLR (user_id ``"jointmap"``).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from jointmap.errors import InputError

__all__ = ["PROVENANCE_KEY", "config_hash", "file_hash", "make_provenance"]

PROVENANCE_KEY = b"jointmap"
_BLOCK = 1 << 20  # 1 MiB


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_BLOCK):
            h.update(block)
    return h.hexdigest()


def file_hash(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes, or of a folder's contents.

    Parameters
    ----------
    path : path-like
        File (hashed in streamed 1 MiB blocks) or directory.

    Returns
    -------
    digest : str
        64 hex characters. For a directory: the SHA-256 of the lines
        ``"<relative posix path>\\0<file sha256>\\n"`` over all files below it, sorted by
        relative path (independent of mtimes and of the folder's own location).

    Raises
    ------
    InputError
        If `path` does not exist or cannot be read.
    """
    path = Path(path)
    try:
        if path.is_dir():
            h = hashlib.sha256()
            files = sorted(
                (p.relative_to(path).as_posix(), p) for p in path.rglob("*") if p.is_file()
            )
            for rel, p in files:
                h.update(f"{rel}\0{_sha256_file(p)}\n".encode())
            return h.hexdigest()
        return _sha256_file(path)
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None


def _canonical(obj: Any) -> Any:
    """Convert to plain JSON types (numpy scalars/arrays, paths, tuples, sets)."""
    if isinstance(obj, Mapping):
        return {str(k): _canonical(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_canonical(v) for v in obj]
    if isinstance(obj, set | frozenset):
        return sorted((_canonical(v) for v in obj), key=repr)
    if isinstance(obj, np.ndarray):
        return _canonical(obj.tolist())
    if isinstance(obj, np.generic):
        return _canonical(obj.item())
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return repr(obj)  # "nan", "inf": JSON has no such numbers
    if obj is None or isinstance(obj, str | int | float | bool):
        return obj
    raise TypeError(f"config value of type {type(obj).__name__} is not JSON-serialisable")


def _dumps(obj: Any) -> str:
    return json.dumps(_canonical(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def config_hash(config: Mapping) -> str:
    """SHA-256 of a configuration mapping, stable across runs and key order.

    Parameters
    ----------
    config : Mapping
        Nested mapping of JSON-like values (numpy scalars, tuples and paths are accepted).

    Returns
    -------
    digest : str
        SHA-256 hex of the canonical JSON (``sort_keys=True``, ``separators=(",", ":")``).
    """
    if not isinstance(config, Mapping):
        raise TypeError(f"config must be a Mapping, got {type(config).__name__}")
    return hashlib.sha256(_dumps(config).encode()).hexdigest()


def make_provenance(
    *,
    stage: str,
    config: Mapping | None = None,
    inputs: Iterable[str | os.PathLike] = (),
    wall_time_s: float | None = None,
    extra: Mapping | None = None,
) -> dict:
    """Build the ``jointmap`` provenance record for one stage output.

    Parameters
    ----------
    stage : str
        Stage name (``"ingest"``, ``"segment"``...).
    config : Mapping, optional
        The configuration the stage ran with; stored as its :func:`config_hash` (None if not
        given).
    inputs : iterable of path-like
        Input files or folders; each is stored as ``{str(path): file_hash(path)}``.
    wall_time_s : float, optional
        Wall-clock time of the stage, seconds.
    extra : Mapping, optional
        Further JSON-serialisable keys (they may not override the standard keys).

    Returns
    -------
    record : dict
    """
    from jointmap import __version__

    if not isinstance(stage, str) or not stage:
        raise ValueError(f"stage must be a non-empty string, got {stage!r}")
    if isinstance(inputs, str | os.PathLike):
        inputs = [inputs]
    record = {
        "version": __version__,
        "stage": stage,
        "config_hash": None if config is None else config_hash(config),
        "inputs": {str(p): file_hash(p) for p in inputs},
        "wall_time_s": None if wall_time_s is None else float(wall_time_s),
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
    }
    if extra:
        clash = sorted(set(record) & {str(k) for k in extra})
        if clash:
            raise ValueError(f"extra may not override provenance keys {clash}")
        record.update(_canonical(extra))
    return record


def dumps_provenance(record: Mapping) -> bytes:
    """Serialise a provenance record to canonical JSON bytes."""
    return _dumps(record).encode()
