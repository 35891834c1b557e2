"""``export/planes.ply``: the labelled cloud as binary PLY with per-point scalar fields.

Format choice: ``binary_little_endian 1.0``; vertex properties ``double x, y, z`` (world CRS,
metres, never through float32, DESIGN.md), ``int scalar_plane_id`` (-1 none), ``int
scalar_set_id`` (-1 none), optional ``uchar red, green, blue`` (colour per set) and further
``float scalar_<name>`` fields. CloudCompare loads PLY properties named ``scalar_*`` as
scalar fields and offers its own global shift for large (UTM) double coordinates, so no
shift is applied here.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from jointmap.io.atomic import atomic_output

__all__ = ["write_planes_ply", "read_ply_header"]

logger = logging.getLogger(__name__)

_PLY_TYPES = {"f8": "double", "f4": "float", "i4": "int", "i2": "short", "u1": "uchar"}


def _set_rgb(set_id: np.ndarray) -> np.ndarray:
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    ids = np.unique(set_id[set_id >= 0])
    rgb = np.full((len(set_id), 3), 160, dtype=np.uint8)
    for k, s in enumerate(ids):
        rgb[set_id == s] = np.round(np.asarray(cmap(k % 10)[:3]) * 255).astype(np.uint8)
    return rgb


def write_planes_ply(
    xyz,
    plane_id,
    set_id,
    path: str | os.PathLike,
    *,
    scalars: dict | None = None,
    colors: bool = True,
    comment: str | None = None,
) -> Path:
    """Write points with plane/set labels as binary little-endian PLY.

    Parameters
    ----------
    xyz : (N, 3) float64 array_like
        Point coordinates, world CRS (x = E, y = N, z = Up), metres.
    plane_id, set_id : (N,) int array_like
        Labels per point (-1 for none).
    path : path-like
        Output ``.ply``.
    scalars : dict of str -> (N,) array_like, optional
        Extra per-point fields, written as ``float scalar_<name>``.
    colors : bool
        Add ``red, green, blue`` (uchar) coloured by set (grey for -1).
    comment : str, optional
        Extra header comment line.

    Returns
    -------
    Path
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must have shape (N, 3), got {xyz.shape}")
    n = len(xyz)
    plane_id = np.asarray(plane_id)
    set_id = np.asarray(set_id)
    for name, arr in (("plane_id", plane_id), ("set_id", set_id)):
        if arr.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.isfinite(xyz).all():
        raise ValueError("xyz must be finite")
    fields = [
        ("x", "<f8"),
        ("y", "<f8"),
        ("z", "<f8"),
        ("scalar_plane_id", "<i4"),
        ("scalar_set_id", "<i4"),
    ]
    extra = {}
    for name, arr in (scalars or {}).items():
        arr = np.asarray(arr, dtype=np.float32)
        if arr.shape != (n,):
            raise ValueError(f"scalars[{name!r}] must have shape ({n},), got {arr.shape}")
        if not name.replace("_", "").isalnum():
            raise ValueError(f"scalar name must be alphanumeric/underscore, got {name!r}")
        extra[f"scalar_{name}"] = arr
        fields.append((f"scalar_{name}", "<f4"))
    if colors:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rec = np.empty(n, dtype=fields)
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rec["scalar_plane_id"] = plane_id.astype(np.int32)
    rec["scalar_set_id"] = set_id.astype(np.int32)
    for name, arr in extra.items():
        rec[name] = arr
    if colors:
        rgb = _set_rgb(set_id.astype(np.int64))
        rec["red"], rec["green"], rec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment jointmap planes: x y z double, world CRS (x=E, y=N, z=Up), metres",
        "comment scalar_plane_id / scalar_set_id: -1 = unlabelled",
    ]
    if comment:
        header.append("comment " + " ".join(str(comment).split()))
    header.append(f"element vertex {n}")
    for name, dt in fields:
        header.append(f"property {_PLY_TYPES[np.dtype(dt).str.lstrip('<|>')]} {name}")
    header.append("end_header")
    path = Path(path)
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(rec.tobytes())
    logger.info("wrote %s (%d points, %d fields)", path, n, len(fields))
    return path


def read_ply_header(path: str | os.PathLike) -> dict:
    """Parse a PLY header: format, vertex count, [(type, name)] properties, comments, offset."""
    props, comments, fmt, count = [], [], None, None
    with open(path, "rb") as fh:
        if fh.readline().strip() != b"ply":
            raise ValueError(f"{path}: not a PLY file")
        while True:
            line = fh.readline()
            if not line:
                raise ValueError(f"{path}: PLY header has no end_header")
            words = line.decode("ascii").split()
            if not words:
                continue
            if words[0] == "end_header":
                break
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "comment":
                comments.append(" ".join(words[1:]))
            elif words[0] == "element" and words[1] == "vertex":
                count = int(words[2])
            elif words[0] == "property":
                props.append((words[1], words[2]))
        offset = fh.tell()
    return {
        "format": fmt,
        "vertex_count": count,
        "properties": props,
        "comments": comments,
        "data_offset": offset,
    }
