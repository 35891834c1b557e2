"""ASTM E57 scans (the exchange format of terrestrial laser scanners), read with pye57.

The vendored PDAL build has no ``readers.e57``, so E57 files are read here (pye57, a binding
of libE57Format). Every scan ("data3D" entry) of the file is read with its pose applied,
so a multi-station project comes back in the file's common frame; spherical scans
(range, azimuth, elevation) are converted to Cartesian coordinates by pye57 (not covered by
the tests: pye57 writes Cartesian scans only). Points the scanner
marked invalid are dropped. Per point: ``point_source_id`` = the scan's index in the file
(one id per station, as LAS does for flight lines), ``intensity`` scaled from the scan's
intensity limits to 0-65535 where every scan has intensity, ``red``/``green``/``blue``
scaled from the colour limits (default 0-255) to 0-65535 where every scan has colour.
The CRS is the file's ``coordinateMetadata`` where that is WKT.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from jointmap.errors import InputError

__all__ = ["read_e57"]

logger = logging.getLogger(__name__)


def _u16(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``values`` mapped from [lo, hi] to 0-65535 (clipped; NaN -> 0)."""
    v = np.nan_to_num(np.asarray(values, np.float64), nan=lo)
    return np.round(np.clip((v - lo) / (hi - lo), 0.0, 1.0) * 65535.0).astype(np.uint16)


def _intensity_u16(values: np.ndarray, header) -> np.ndarray:
    """Intensity scaled from the scan's limits (or the data's range) to 0-65535."""
    v = np.asarray(values, np.float64)
    lo = hi = None
    try:
        lo, hi = float(header.intensityMinimum), float(header.intensityMaximum)
    except Exception:  # noqa: BLE001 - the limits are optional in E57
        pass
    if lo is None or not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        fin = v[np.isfinite(v)]
        lo, hi = (float(fin.min()), float(fin.max())) if len(fin) else (0.0, 1.0)
    if hi <= lo:
        return np.zeros(len(v), np.uint16)
    return _u16(v, lo, hi)


def _colour_u16(values: np.ndarray, header) -> np.ndarray:
    """Colour scaled from the scan's colour limits (default 0-255) to 0-65535."""
    hi = 255.0
    try:
        hi = float(header.node["colorLimits"]["colorRedMaximum"].value())
    except Exception:  # noqa: BLE001 - optional
        pass
    return _u16(values, 0.0, hi if np.isfinite(hi) and hi > 0 else 255.0)


def _crs_wkt(e57) -> str | None:
    try:
        text = str(e57.root["coordinateMetadata"].value()).strip()
    except Exception:  # noqa: BLE001 - optional
        return None
    head = text.split("[", 1)[0].strip().upper()
    return text if head in {"PROJCS", "GEOGCS", "PROJCRS", "GEOGCRS", "COMPOUNDCRS"} else None


def _close(e57) -> None:
    """Close the file; libE57Format may fail again on a file it could not parse."""
    try:
        e57.close()
    except Exception:  # noqa: BLE001
        e57.close = lambda: None  # pye57's __del__ would call it once more


def read_e57(path: str | Path):
    """Read every scan of an E57 file into one :class:`jointmap.io.cloud.PointCloud`.

    Raises
    ------
    InputError
        One line naming the file: not an E57 file or corrupt, no scans, no points, a scan
        without coordinates, or non-finite coordinates.
    """
    from jointmap.io.cloud import PointCloud, _check_finite, _one_line

    p = Path(path)
    try:
        import pye57
    except ImportError:  # pragma: no cover - pinned in envs/requirements.txt
        raise InputError(f"{p}: reading E57 files needs pye57 (envs/requirements.txt)") from None
    try:
        e57 = pye57.E57(str(p))
    except Exception as exc:  # noqa: BLE001 - libE57Format raises its own types
        raise InputError(f"{p}: not a readable E57 file ({_one_line(exc)})") from None
    try:
        n_scans = int(e57.scan_count)
        if n_scans == 0:
            raise InputError(f"{p}: E57 file without scans (no data3D entries)")
        xyz, source, inten, rgb = [], [], [], []
        want_i = want_c = True
        for i in range(n_scans):
            try:
                d = e57.read_scan(i, intensity=True, colors=True, ignore_missing_fields=True)
            except Exception as exc:  # noqa: BLE001
                raise InputError(f"{p}: scan {i} cannot be read ({_one_line(exc)})") from None
            if "cartesianX" not in d:
                raise InputError(f"{p}: scan {i} has no coordinates")
            q = np.column_stack([d["cartesianX"], d["cartesianY"], d["cartesianZ"]]).astype(
                np.float64
            )
            xyz.append(q)
            source.append(np.full(len(q), i, np.uint16))
            header = e57.get_header(i)
            want_i &= "intensity" in d
            inten.append(_intensity_u16(d["intensity"], header) if "intensity" in d else None)
            has_c = all(c in d for c in ("colorRed", "colorGreen", "colorBlue"))
            want_c &= has_c
            rgb.append(
                _colour_u16(
                    np.column_stack([d["colorRed"], d["colorGreen"], d["colorBlue"]]), header
                )
                if has_c
                else None
            )
            logger.info(
                "E57 %s: scan %d of %d, %d points, station at %s",
                p.name,
                i + 1,
                n_scans,
                len(q),
                np.round(np.asarray(e57.scan_position(i)).ravel(), 3).tolist(),
            )
        crs = _crs_wkt(e57)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - libE57Format raises its own types
        raise InputError(f"{p}: not a readable E57 file ({_one_line(exc)})") from None
    finally:
        _close(e57)
    pts = np.concatenate(xyz) if xyz else np.zeros((0, 3))
    if len(pts) == 0:
        raise InputError(f"{p}: empty point cloud (0 points)")
    _check_finite(p, pts)
    dims = {"point_source_id": np.concatenate(source)}
    if want_i:
        dims["intensity"] = np.concatenate(inten)
    if want_c:
        c = np.concatenate(rgb)
        dims.update(red=c[:, 0].copy(), green=c[:, 1].copy(), blue=c[:, 2].copy())
    return PointCloud(xyz=pts, dims=dims, crs_wkt=crs, path=p)
