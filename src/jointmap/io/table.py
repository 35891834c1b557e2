"""Parquet tables with ``jointmap`` provenance metadata, written atomically."""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from jointmap.errors import InputError
from jointmap.io.atomic import atomic_output
from jointmap.io.cloud import LAS_SUFFIXES, read_las_provenance
from jointmap.io.provenance import PROVENANCE_KEY, dumps_provenance, make_provenance

__all__ = ["write_table", "read_table", "read_provenance"]

logger = logging.getLogger(__name__)


def write_table(
    table: pd.DataFrame | pa.Table,
    path: str | os.PathLike,
    *,
    stage: str,
    config: Mapping | None = None,
    inputs: Iterable[str | os.PathLike] = (),
    wall_time_s: float | None = None,
    extra: Mapping | None = None,
) -> Path:
    """Write a Parquet file with ``jointmap`` provenance, atomically.

    Parameters
    ----------
    table : pandas.DataFrame or pyarrow.Table
        The data. A DataFrame's index is kept only where it is not a default RangeIndex
        (pyarrow's ``preserve_index=None``).
    path : path-like
        Output ``.parquet`` path; parent folders are created.
    stage : str
        Stage that produced the table.
    config : Mapping, optional
        Stage configuration; stored as its hash.
    inputs : iterable of path-like
        Input files/folders; stored with their SHA-256.
    wall_time_s : float, optional
        Stage wall time, seconds.
    extra : Mapping, optional
        Further JSON keys for the provenance record.

    Returns
    -------
    path : Path

    Notes
    -----
    The schema metadata key ``b"jointmap"`` holds the JSON record
    ``{"version", "stage", "config_hash", "inputs": {path: sha256}, "wall_time_s",
    "created_utc", **extra}`` (:func:`jointmap.io.provenance.make_provenance`). Other schema
    metadata (e.g. pandas') is kept.
    """
    if isinstance(table, pd.DataFrame):
        table = pa.Table.from_pandas(table, preserve_index=None)
    elif not isinstance(table, pa.Table):
        raise TypeError(f"table must be a pandas DataFrame or pyarrow Table, got {type(table)}")
    record = make_provenance(
        stage=stage, config=config, inputs=inputs, wall_time_s=wall_time_s, extra=extra
    )
    metadata = dict(table.schema.metadata or {})
    metadata[PROVENANCE_KEY] = dumps_provenance(record)
    table = table.replace_schema_metadata(metadata)
    p = Path(path)
    with atomic_output(p) as tmp:
        pq.write_table(table, tmp)
    logger.info("wrote %d rows x %d columns to %s", table.num_rows, table.num_columns, p)
    return p


def read_table(path: str | os.PathLike) -> pd.DataFrame:
    """Read a Parquet file into a DataFrame.

    Raises
    ------
    InputError
        If the file is missing, a directory, or not a readable Parquet file.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: table not found")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, not a Parquet file")
    try:
        return pq.read_table(p).to_pandas()
    except Exception as exc:
        msg = " ".join(str(exc).split())[:300]
        raise InputError(f"{p}: not a readable Parquet file ({msg})") from None


def read_provenance(path: str | os.PathLike) -> dict:
    """The ``jointmap`` provenance record of a Parquet or LAS/LAZ output.

    Parameters
    ----------
    path : path-like
        A Parquet file written by :func:`write_table`, or a LAS/LAZ file written by
        :func:`jointmap.io.write_cloud` with ``provenance=``.

    Returns
    -------
    record : dict
        ``{"version", "stage", "config_hash", "inputs", "wall_time_s", "created_utc", ...}``.

    Raises
    ------
    InputError
        If the file is missing or unreadable, or carries no ``jointmap`` record.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: file not found")
    with open(p, "rb") as f:
        magic = f.read(4)
    if magic == b"LASF" or p.suffix.lower() in LAS_SUFFIXES:
        record = read_las_provenance(p)
    else:
        try:
            metadata = pq.read_schema(p).metadata or {}
        except Exception as exc:
            msg = " ".join(str(exc).split())[:300]
            raise InputError(f"{p}: not a readable Parquet file ({msg})") from None
        raw = metadata.get(PROVENANCE_KEY)
        try:
            record = None if raw is None else json.loads(raw)
        except ValueError as exc:
            raise InputError(f"{p}: corrupt jointmap provenance metadata ({exc})") from None
    if record is None:
        raise InputError(f"{p}: no jointmap provenance metadata")
    return record
