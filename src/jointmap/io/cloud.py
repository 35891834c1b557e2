"""Point clouds: read anything PDAL reads, write LAS 1.4 / LAZ with extra dimensions.

Frame: the cloud's projected CRS (e.g. UTM), x = East, y = North, z = Up, metres.
Coordinates are float64 everywhere; they never pass through float32.

LAS/LAZ are read and written with laspy (lazrs backend), E57 with pye57
(:mod:`jointmap.io.e57`: every scan with its pose); every other format (PLY, text, BPF, ...)
is read through PDAL. Written LAS files use point format 6 (7 when colour is
given), offsets = floor of the per-axis minimum and a 0.1 mm scale, so the stored coordinates
are within ``scale_m / 2`` (0.05 mm) of the input even at UTM magnitudes (E 500 000,
N 4 000 000 m).
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import laspy
import numpy as np

from jointmap.errors import InputError
from jointmap.io.atomic import atomic_output
from jointmap.io.provenance import PROVENANCE_KEY, dumps_provenance

__all__ = ["PointCloud", "read_cloud", "write_cloud", "read_las_provenance"]

logger = logging.getLogger(__name__)

LAS_SUFFIXES = (".las", ".laz")
TEXT_SUFFIXES = (".txt", ".xyz", ".csv", ".pts", ".asc", ".tsv")
PROVENANCE_USER_ID = PROVENANCE_KEY.decode()  # "jointmap"
_PROVENANCE_RECORD_ID = 1
_VLR_MAX_BYTES = 65535
_INT32_MAX = 2**31 - 1

# PDAL dimension names -> LAS (laspy) names; dims not listed keep their PDAL name.
_PDAL_TO_LAS = {
    "Intensity": "intensity",
    "ReturnNumber": "return_number",
    "NumberOfReturns": "number_of_returns",
    "ScanDirectionFlag": "scan_direction_flag",
    "EdgeOfFlightLine": "edge_of_flight_line",
    "Classification": "classification",
    "Synthetic": "synthetic",
    "KeyPoint": "key_point",
    "Withheld": "withheld",
    "Overlap": "overlap",
    "ScanChannel": "scanner_channel",
    "UserData": "user_data",
    "PointSourceId": "point_source_id",
    "GpsTime": "gps_time",
    "Red": "red",
    "Green": "green",
    "Blue": "blue",
    "Infrared": "nir",
    "ScanAngleRank": "scan_angle_rank",
}
# writers.las / readers.* spell normals NormalX...; jointmap uses nx, ny, nz.
_NORMAL_ALIASES = {"NormalX": "nx", "NormalY": "ny", "NormalZ": "nz"}
_RGB = ("red", "green", "blue")
_XYZ_NAMES = {"x", "y", "z"}


@dataclass(frozen=True)
class PointCloud:
    """A point cloud in the world frame.

    Attributes
    ----------
    xyz : (N, 3) float64 ndarray
        Coordinates, metres, in the cloud's projected CRS (x = E, y = N, z = Up).
    dims : dict of str -> (N,) ndarray
        Per-point attributes by LAS name (``intensity``, ``classification``, ``gps_time``,
        ``red``...) and extra dimensions by their own names (``point_id``, ``nx``...).
    crs_wkt : str or None
        CRS as WKT, where the file carries one.
    path : Path or None
        The file the cloud was read from.
    """

    xyz: np.ndarray
    dims: dict[str, np.ndarray] = field(default_factory=dict)
    crs_wkt: str | None = None
    path: Path | None = None

    @property
    def n_points(self) -> int:
        """Number of points N."""
        return int(self.xyz.shape[0])

    def __len__(self) -> int:
        return self.n_points


# --------------------------------------------------------------------------------- reading


def _one_line(exc: BaseException | str, limit: int = 300) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _laz_backend(threads: int | None):
    """LazrsParallel for threads None/>1 (all cores), single-threaded Lazrs for threads=1."""
    if threads == 1:
        return laspy.LazBackend.Lazrs
    return laspy.LazBackend.LazrsParallel


def _check_finite(path: Path, xyz: np.ndarray) -> None:
    bad = ~np.isfinite(xyz).all(axis=1)
    n_bad = int(np.count_nonzero(bad))
    if n_bad:
        first = int(np.flatnonzero(bad)[0])
        noun = "point has" if n_bad == 1 else "points have"
        raise InputError(
            f"{path}: {n_bad} {noun} non-finite coordinates (NaN or inf; first at index {first})"
        )


def _read_las(path: Path, threads: int | None) -> PointCloud:
    try:
        with laspy.open(path, laz_backend=_laz_backend(threads)) as reader:
            header = reader.header
            n_expected = int(header.point_count)
            if n_expected == 0:
                raise InputError(f"{path}: empty point cloud (0 points)")
            las = reader.read()
    except InputError:
        raise
    except Exception as exc:  # laspy/lazrs raise many types on corrupt input
        raise InputError(f"{path}: corrupt or truncated LAS/LAZ ({_one_line(exc)})") from None
    n = len(las.points)
    if n != n_expected:
        raise InputError(f"{path}: truncated LAS/LAZ (header says {n_expected} points, read {n})")
    xyz = np.empty((n, 3), dtype=np.float64)
    xyz[:, 0] = las.x
    xyz[:, 1] = las.y
    xyz[:, 2] = las.z
    _check_finite(path, xyz)
    dims: dict[str, np.ndarray] = {}
    for name in las.point_format.dimension_names:
        if name in ("X", "Y", "Z"):
            continue
        values = np.array(las[name])
        if values.ndim == 2:  # array-valued extra bytes (e.g. "3f8"): one dim per component
            for j in range(values.shape[1]):
                dims[f"{name}_{j}"] = np.ascontiguousarray(values[:, j])
        else:
            dims[_NORMAL_ALIASES.get(name, name)] = values
    crs_wkt = None
    for vlr in list(header.vlrs) + list(getattr(las, "evlrs", None) or []):
        if isinstance(vlr, laspy.vlrs.known.WktCoordinateSystemVlr):
            crs_wkt = vlr.string.rstrip("\0") or None
            break
    return PointCloud(xyz=xyz, dims=dims, crs_wkt=crs_wkt, path=path)


def _text_reader(path: Path):
    """A readers.text stage; header-less files get X,Y,Z,c3,c4... column names."""
    import pdal

    first = ""
    with open(path, errors="replace") as f:
        for line in f:
            if line.strip() and not line.lstrip().startswith("#"):
                first = line.strip()
                break
    if not first:
        raise InputError(f"{path}: empty point cloud (no data lines)")
    sep = "," if "," in first else (";" if ";" in first else (None if "\t" not in first else "\t"))
    tokens = [t for t in (first.split(sep) if sep else first.split()) if t.strip()]
    try:
        [float(t) for t in tokens]
        numeric = True
    except ValueError:
        numeric = False
    if not numeric:
        return pdal.Reader.text(filename=str(path))
    if len(tokens) < 3:
        raise InputError(f"{path}: not a point cloud (fewer than 3 columns per line)")
    names = ["X", "Y", "Z"] + [f"c{i}" for i in range(3, len(tokens))]
    separator = sep or " "
    return pdal.Reader.text(filename=str(path), header=separator.join(names), separator=separator)


def _read_pdal(path: Path) -> PointCloud:
    try:
        import pdal
    except ImportError:  # pragma: no cover - PDAL is a pinned dependency
        raise InputError(f"{path}: reading {path.suffix or 'this'} files needs PDAL") from None
    try:
        if path.suffix.lower() in TEXT_SUFFIXES:
            reader = _text_reader(path)
        else:
            reader = pdal.Reader(str(path))
            if not getattr(reader, "type", None):
                raise InputError(
                    f"{path}: unknown point-cloud format {path.suffix or '(no suffix)'!r} "
                    "(not LAS/LAZ and PDAL has no reader for it)"
                )
        pipeline = reader.pipeline()
        pipeline.loglevel = logging.ERROR  # PDAL stays quiet; errors arrive as exceptions
        pipeline.execute()
        arrays = list(pipeline.arrays)
        crs_wkt = pipeline.srswkt2 or None
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: not a readable point cloud ({_one_line(exc)})") from None
    arrays = [a for a in arrays if a.size]
    if not arrays:
        raise InputError(f"{path}: empty point cloud (0 points)")
    arr = np.concatenate(arrays) if len(arrays) > 1 else arrays[0]
    names = arr.dtype.names or ()
    if not {"X", "Y", "Z"} <= set(names):
        raise InputError(f"{path}: not a point cloud (no X, Y, Z columns; found {list(names)})")
    xyz = np.empty((arr.shape[0], 3), dtype=np.float64)
    for j, c in enumerate("XYZ"):
        xyz[:, j] = arr[c]
    _check_finite(path, xyz)
    dims = {}
    for name in names:
        if name in ("X", "Y", "Z"):
            continue
        key = _NORMAL_ALIASES.get(name) or _PDAL_TO_LAS.get(name, name)
        dims[key] = np.ascontiguousarray(arr[name])
    return PointCloud(xyz=xyz, dims=dims, crs_wkt=crs_wkt, path=path)


def read_cloud(path: str | os.PathLike, *, threads: int | None = None) -> PointCloud:
    """Read a point cloud from any format PDAL reads.

    Parameters
    ----------
    path : path-like
        ``.las``/``.laz`` (read with laspy, lazrs backend; recognised by the ``LASF``
        signature), ``.e57`` (pye57, every scan with its pose applied; ``point_source_id``
        = the scan's index) or any format PDAL infers from the name (``.ply``, ``.bpf``...);
        text (``.txt``, ``.xyz``, ``.csv``, ``.pts``) goes to PDAL's ``readers.text``, with
        columns X, Y, Z, c3, ... where the file has no header line.
    threads : int, optional
        LAZ decompression threads: 1 = single-threaded, None (default) = all cores.

    Returns
    -------
    cloud : PointCloud
        All points, in file order. Standard dims carry their LAS names, extra dims their own
        names; PDAL's ``NormalX/NormalY/NormalZ`` come back as ``nx, ny, nz``.

    Raises
    ------
    InputError
        One line naming the file: missing, a directory, not a point cloud or unknown
        format, corrupt or truncated LAS/LAZ (all points are decoded, so truncation is
        caught), empty (0 points), or non-finite coordinates.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: point cloud not found")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, not a point-cloud file")
    try:
        with open(p, "rb") as f:
            magic = f.read(4)
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({_one_line(exc.strerror or exc)})") from None
    if not magic:
        raise InputError(f"{p}: empty file (0 bytes)")
    if magic == b"LASF":
        cloud = _read_las(p, threads)
    elif p.suffix.lower() in LAS_SUFFIXES:
        raise InputError(f"{p}: not a LAS/LAZ file (no 'LASF' signature)")
    elif p.suffix.lower() == ".e57" or magic == b"ASTM":
        from jointmap.io.e57 import read_e57

        cloud = read_e57(p)
    else:
        cloud = _read_pdal(p)
    logger.info("read %d points with %d dims from %s", cloud.n_points, len(cloud.dims), p)
    return cloud


def read_las_provenance(path: str | os.PathLike) -> dict | None:
    """The ``jointmap`` provenance record of a LAS/LAZ file, or None if it has none.

    Reads the header (VLRs and EVLRs) only, not the points.
    """
    p = Path(path)
    try:
        with laspy.open(p) as reader:
            records = list(reader.header.vlrs) + list(reader.header.evlrs or [])
    except Exception as exc:
        raise InputError(f"{p}: cannot read LAS/LAZ header ({_one_line(exc)})") from None
    for vlr in records:
        if getattr(vlr, "user_id", "") == PROVENANCE_USER_ID and hasattr(vlr, "record_data"):
            try:
                return json.loads(bytes(vlr.record_data).rstrip(b"\0").decode())
            except ValueError as exc:
                raise InputError(f"{p}: corrupt jointmap provenance VLR ({exc})") from None
    return None


# --------------------------------------------------------------------------------- writing

_EXTRA_NAME = re.compile(r"^[\x21-\x7e][\x20-\x7e]{0,31}$")  # printable ASCII, <= 32 bytes


def _as_field(name: str, values: np.ndarray, target: np.dtype) -> np.ndarray:
    """Cast a standard-field array to the LAS dtype, refusing lossy casts."""
    if values.dtype == target:
        return values
    if np.issubdtype(target, np.integer):
        if values.dtype.kind == "b":
            values = values.astype(np.uint8)
        if values.dtype.kind == "f":
            if not np.all(np.isfinite(values)) or np.any(values != np.round(values)):
                raise ValueError(f"dims[{name!r}] must hold integers for LAS field {name}")
        if values.dtype.kind not in "iuf":
            raise ValueError(f"dims[{name!r}] has dtype {values.dtype}, LAS needs {target}")
        info = np.iinfo(target)
        if values.size and (values.min() < info.min or values.max() > info.max):
            raise ValueError(
                f"dims[{name!r}] values {values.min()}..{values.max()} do not fit "
                f"LAS field {name} ({target})"
            )
    return values.astype(target)


def _extra_dtype(name: str, values: np.ndarray) -> np.dtype:
    if values.dtype.kind == "b":
        return np.dtype(np.uint8)
    if values.dtype.kind in "iuf" and values.dtype.itemsize in (1, 2, 4, 8):
        if values.dtype.kind == "f" and values.dtype.itemsize < 4:
            raise ValueError(f"dims[{name!r}]: float16 is not a LAS extra-bytes type")
        return values.dtype.newbyteorder("=")
    raise ValueError(f"dims[{name!r}] has dtype {values.dtype}; LAS extra dims must be numeric")


def _vlr(record: bytes):
    return laspy.VLR(
        user_id=PROVENANCE_USER_ID,
        record_id=_PROVENANCE_RECORD_ID,
        description="jointmap provenance (JSON)",
        record_data=record,
    )


class _WriteErrorRecorder:
    """File proxy that remembers the first :class:`OSError` of ``write`` (e.g. ENOSPC)."""

    def __init__(self, f):
        self._f = f
        self.error: OSError | None = None

    def write(self, data) -> int:
        try:
            return self._f.write(data)
        except OSError as exc:
            if self.error is None:
                self.error = exc
            raise

    def __getattr__(self, name):
        return getattr(self._f, name)


def write_cloud(
    path: str | os.PathLike,
    xyz: np.ndarray,
    dims: Mapping[str, np.ndarray] | None = None,
    *,
    crs_wkt: str | None = None,
    scale_m: float = 1e-4,
    provenance: Mapping | None = None,
    threads: int | None = None,
) -> Path:
    """Write a LAS 1.4 (``.las``) or LAZ (``.laz``) file, atomically.

    Parameters
    ----------
    path : path-like
        Output path; the suffix (``.las`` / ``.laz``) picks compression.
    xyz : (N, 3) float64 array_like
        Coordinates, metres (projected CRS). Must be finite.
    dims : Mapping of str -> (N,) ndarray, optional
        Per-point attributes. LAS point-format-6/7 names (``intensity``, ``return_number``,
        ``classification``, ``gps_time``, ``red``, ``green``, ``blue``...) go to the standard
        fields (lossless casts only); every other name becomes an extra-bytes dimension with
        the array's own dtype (u/int8-64, float32/64; bool is stored as uint8).
    crs_wkt : str, optional
        CRS as WKT, stored as an OGC WKT coordinate-system VLR.
    scale_m : float
        Coordinate resolution, metres (default 0.1 mm; round-trip error <= scale_m / 2).
    provenance : Mapping, optional
        ``jointmap`` provenance record (see :mod:`jointmap.io.provenance`), stored as JSON in
        a VLR with user_id ``"jointmap"`` (an EVLR when above 64 KiB); read it back with
        :func:`jointmap.io.read_provenance`.
    threads : int, optional
        LAZ compression threads: 1 = single-threaded, None (default) = all cores.

    Returns
    -------
    path : Path

    Notes
    -----
    Point format 6, or 7 when any of red/green/blue is given. Offsets are
    ``floor(min(xyz, axis=0))`` (float64) and the stored integers
    ``rint((xyz - offset) / scale_m)``; the extent along each axis must stay below
    ``(2**31 - 1) * scale_m`` (214 km at 0.1 mm).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in LAS_SUFFIXES:
        raise ValueError(f"path must end in .las or .laz, got {str(path)!r}")
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must have shape (N, 3), got {xyz.shape}")
    n = xyz.shape[0]
    n_bad = int(np.count_nonzero(~np.isfinite(xyz).all(axis=1)))
    if n_bad:
        raise ValueError(f"xyz has {n_bad} rows with non-finite coordinates")
    if not (np.isfinite(scale_m) and scale_m > 0):
        raise ValueError(f"scale_m must be a positive finite number, got {scale_m!r}")
    dims = dict(dims or {})
    arrays: dict[str, np.ndarray] = {}
    for name, values in dims.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"dims keys must be non-empty strings, got {name!r}")
        if name.lower() in _XYZ_NAMES:
            raise ValueError(f"dims may not contain {name!r}; coordinates go in xyz")
        values = np.asarray(values)
        if values.shape != (n,):
            raise ValueError(f"dims[{name!r}] must have shape ({n},), got {values.shape}")
        arrays[name] = values

    point_format = 7 if any(c in arrays for c in _RGB) else 6
    header = laspy.LasHeader(point_format=point_format, version="1.4")
    standard = set(header.point_format.standard_dimension_names) - {"X", "Y", "Z"}
    extras = [name for name in arrays if name not in standard]
    for name in extras:
        if not _EXTRA_NAME.match(name):
            raise ValueError(f"dims name {name!r} is not a valid LAS extra-bytes name (<= 32)")
    header.add_extra_dims(
        [
            laspy.ExtraBytesParams(name=name, type=_extra_dtype(name, arrays[name]))
            for name in extras
        ]
    )

    if n:
        offsets = np.floor(xyz.min(axis=0))
        extent = xyz.max(axis=0) - offsets
    else:
        offsets = np.zeros(3)
        extent = np.zeros(3)
    if np.any(extent / scale_m > _INT32_MAX):
        raise ValueError(
            f"xyz extent {extent.max():.1f} m is too large for scale_m={scale_m} "
            f"(max {_INT32_MAX * scale_m:.0f} m); use a coarser scale_m"
        )
    header.offsets = offsets
    header.scales = np.full(3, float(scale_m))
    if crs_wkt:
        header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(crs_wkt))
        header.global_encoding.wkt = True
    evlrs = []
    if provenance is not None:
        record = dumps_provenance(provenance)
        if len(record) <= _VLR_MAX_BYTES:
            header.vlrs.append(_vlr(record))
        else:
            evlrs.append(_vlr(record))

    las = laspy.LasData(header)
    las.points = laspy.ScaleAwarePointRecord.zeros(n, header=header)
    for j, c in enumerate("XYZ"):
        las[c] = np.rint((xyz[:, j] - offsets[j]) / scale_m).astype(np.int32)
    for name, values in arrays.items():
        if name in standard:
            target = np.asarray(las[name]).dtype
            try:
                las[name] = _as_field(name, values, target)
            except (OverflowError, TypeError) as exc:
                raise ValueError(f"dims[{name!r}]: {exc}") from None
        else:
            las[name] = values.astype(_extra_dtype(name, values), copy=False)
    if evlrs:
        las.evlrs = laspy.vlrs.vlrlist.VLRList(evlrs)

    with atomic_output(p) as tmp, open(tmp, "wb") as raw:
        f = _WriteErrorRecorder(raw)
        try:
            las.write(f, do_compress=suffix == ".laz", laz_backend=_laz_backend(threads))
        except Exception:
            if f.error is not None:  # lazrs hides it behind LazrsError("Failed to call write")
                raise f.error from None
            raise
    logger.info("wrote %d points, %d dims (%d extra) to %s", n, len(arrays), len(extras), p)
    return p
