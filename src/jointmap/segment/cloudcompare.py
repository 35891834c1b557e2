"""CloudCompare RANSAC shape detection (qRANSAC_SD, Schnabel et al. 2007) as a baseline.

Frame: x = East, y = North, z = Up, metres. The active points are written as a binary PLY
relative to a local origin (float64 shift first, then float32, so UTM offsets lose nothing),
CloudCompare is run headless, its per-plane sub-clouds are read back and mapped to input
indices by exact nearest neighbour, and every plane is split into spatially connected
exposures before the shared tail (:func:`jointmap.segment.baselines.finish_labels`).

The command line (CloudCompare 2.11.3, Debian 12 package ``cloudcompare``)::

    QT_QPA_PLATFORM=offscreen CloudCompare -SILENT -NO_TIMESTAMP -AUTO_SAVE OFF
        -C_EXPORT_FMT PLY -O cloud.ply
        -RANSAC EPSILON_ABSOLUTE e BITMAP_EPSILON_ABSOLUTE b SUPPORT_POINTS n
                MAX_NORMAL_DEV a PROBABILITY p ENABLE_PRIMITIVE PLANE
                OUT_CLOUD_DIR out OUTPUT_INDIVIDUAL_SUBCLOUDS

writes ``out/<name>_PLANE_<NNNN>_cloud.ply`` per detected plane.

References
----------
.. [1] Schnabel, R., Wahl, R., Klein, R. (2007). Efficient RANSAC for point-cloud shape
   detection. Computer Graphics Forum 26(2), 214-226. :DOI:`10.1111/j.1467-8659.2007.01016.x`
.. [2] CloudCompare command line mode, https://www.cloudcompare.org/doc/wiki/index.php/
   Command_line_mode (qRANSAC_SD options).
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from jointmap.segment.baselines import (
    SegmentConfig,
    SegmentResult,
    _config,
    _reject,
    finish_labels,
    prepare,
)
from jointmap.segment.planes import connected_exposures

__all__ = [
    "find_cloudcompare",
    "write_ply_xyz",
    "read_ply_xyz",
    "cloudcompare_command",
    "run_cloudcompare_ransac",
    "cloudcompare_baseline",
]

logger = logging.getLogger(__name__)

NOT_FOUND = "CloudCompare not found: apt-get install cloudcompare"


def find_cloudcompare(executable: str | os.PathLike | None = None) -> str | None:
    """Path of the CloudCompare executable (``executable``, $CLOUDCOMPARE, or on PATH)."""
    for cand in (executable, os.environ.get("CLOUDCOMPARE"), "CloudCompare", "cloudcompare"):
        if cand:
            found = shutil.which(str(cand))
            if found:
                return found
    return None


def write_ply_xyz(path: str | os.PathLike, xyz_local: np.ndarray) -> np.ndarray:
    """Write points (already relative to a local origin) as binary little-endian float32 PLY.

    Returns
    -------
    (N, 3) float32 ndarray
        The coordinates exactly as written (for matching CloudCompare's output back).
    """
    q = np.ascontiguousarray(np.asarray(xyz_local, np.float64).astype("<f4"))
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment jointmap local-origin cloud\n"
        f"element vertex {len(q)}\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(q.tobytes())
    return q


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def read_ply_xyz(path: str | os.PathLike) -> np.ndarray:
    """x, y, z of the vertices of a PLY file (binary either endianness, or ASCII).

    Only the ``vertex`` element is read; it must come first and have scalar properties
    (as CloudCompare writes point clouds).
    """
    data = Path(path).read_bytes()
    end = data.find(b"end_header")
    if end < 0:
        raise ValueError(f"{path}: not a PLY file (no end_header)")
    body_start = data.index(b"\n", end) + 1
    lines = data[:end].decode("ascii", "replace").splitlines()
    fmt, n_vert, props, in_vertex = None, 0, [], False
    for ln in lines:
        tok = ln.split()
        if not tok:
            continue
        if tok[0] == "format":
            fmt = tok[1]
        elif tok[0] == "element":
            in_vertex = tok[1] == "vertex"
            if in_vertex:
                n_vert = int(tok[2])
            elif not props:
                raise ValueError(f"{path}: the vertex element must come first")
        elif tok[0] == "property" and in_vertex:
            if tok[1] == "list":
                raise ValueError(f"{path}: list property in the vertex element")
            props.append((tok[2], _PLY_TYPES[tok[1]]))
    names = [p[0] for p in props]
    if not {"x", "y", "z"} <= set(names):
        raise ValueError(f"{path}: vertex element lacks x, y, z")
    if fmt == "ascii":
        txt = data[body_start:].decode("ascii").split("\n")[:n_vert]
        arr = np.loadtxt(txt, ndmin=2) if n_vert else np.zeros((0, len(names)))
        return arr[:, [names.index(c) for c in "xyz"]].astype(np.float64)
    endian = "<" if fmt == "binary_little_endian" else ">"
    dt = np.dtype([(nm, endian + t) for nm, t in props])
    rec = np.frombuffer(data, dtype=dt, count=n_vert, offset=body_start)
    return np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(np.float64)


def cloudcompare_command(
    exe: str,
    cloud: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    epsilon_m: float,
    bitmap_epsilon_m: float,
    support_points: int,
    max_normal_dev_deg: float,
    probability: float,
) -> list[str]:
    """The CloudCompare argument list (see the module docstring)."""
    return [
        exe,
        "-SILENT",
        "-NO_TIMESTAMP",
        "-AUTO_SAVE",
        "OFF",
        "-C_EXPORT_FMT",
        "PLY",
        "-O",
        str(cloud),
        "-RANSAC",
        "EPSILON_ABSOLUTE",
        f"{epsilon_m:.6g}",
        "BITMAP_EPSILON_ABSOLUTE",
        f"{bitmap_epsilon_m:.6g}",
        "SUPPORT_POINTS",
        str(int(support_points)),
        "MAX_NORMAL_DEV",
        f"{max_normal_dev_deg:.6g}",
        "PROBABILITY",
        f"{probability:.6g}",
        "ENABLE_PRIMITIVE",
        "PLANE",
        "OUT_CLOUD_DIR",
        str(out_dir),
        "OUTPUT_INDIVIDUAL_SUBCLOUDS",
    ]


def run_cloudcompare_ransac(
    xyz_local: np.ndarray,
    *,
    epsilon_m: float,
    bitmap_epsilon_m: float,
    support_points: int,
    max_normal_dev_deg: float = 25.0,
    probability: float = 0.01,
    executable: str | None = None,
    timeout_s: float = 3600.0,
) -> tuple[np.ndarray, dict]:
    """Run CloudCompare's RANSAC plane detection and label the input points.

    Parameters
    ----------
    xyz_local : (N, 3) float64 ndarray
        Points relative to a local origin (metres, |x| small enough for float32).
    epsilon_m : float
        Largest point-to-plane distance (EPSILON_ABSOLUTE).
    bitmap_epsilon_m : float
        Sampling resolution of CloudCompare's connectivity bitmap (BITMAP_EPSILON_ABSOLUTE).
    support_points : int
        Fewest points per plane (SUPPORT_POINTS).
    max_normal_dev_deg : float
        Largest deviation of a point normal from the plane normal (MAX_NORMAL_DEV).
    probability : float
        Probability of overlooking a better candidate (PROBABILITY; lower searches longer).
    executable : str, optional
    timeout_s : float

    Returns
    -------
    label : (N,) int64 ndarray
        CloudCompare plane per point (file order), -1 none.
    info : dict
        ``command`` (list), ``version``, ``n_planes``, ``n_unmatched`` (output points with no
        exact input match).

    Raises
    ------
    RuntimeError
        CloudCompare is not installed, exits with an error or times out.
    """
    exe = find_cloudcompare(executable)
    if exe is None:
        raise RuntimeError(NOT_FOUND)
    with tempfile.TemporaryDirectory(prefix="jointmap_cc_") as tmp:
        tmp = Path(tmp)
        cloud = tmp / "cloud.ply"
        out = tmp / "planes"
        out.mkdir()
        q = write_ply_xyz(cloud, xyz_local)
        cmd = cloudcompare_command(
            exe,
            cloud,
            out,
            epsilon_m=epsilon_m,
            bitmap_epsilon_m=bitmap_epsilon_m,
            support_points=support_points,
            max_normal_dev_deg=max_normal_dev_deg,
            probability=probability,
        )
        env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
        env.setdefault("XDG_RUNTIME_DIR", str(tmp))
        logger.info("running %s", " ".join(cmd))
        try:
            proc = subprocess.run(
                cmd, capture_output=True, text=True, env=env, timeout=timeout_s, cwd=tmp
            )
        except subprocess.TimeoutExpired as e:
            raise RuntimeError(f"CloudCompare timed out after {timeout_s} s") from e
        log = (proc.stdout or "") + (proc.stderr or "")
        if proc.returncode != 0:
            raise RuntimeError(f"CloudCompare failed (exit {proc.returncode}): {log[-2000:]}")
        version = ""
        files = sorted(out.glob("*PLANE_*_cloud.ply"))
        label = np.full(len(q), -1, np.int64)
        n_unmatched = 0
        if files:
            tree = cKDTree(q.astype(np.float64))
            scale = float(np.abs(q).max()) if len(q) else 1.0
            tol = max(scale, 1.0) * 1e-6
            for i, f in enumerate(files):
                pts = read_ply_xyz(f)
                if not version:
                    head = f.read_bytes()[:300].decode("ascii", "replace")
                    if "CloudCompare v" in head:
                        version = head.split("CloudCompare v", 1)[1].split()[0]
                dist, idx = tree.query(pts, k=1)
                ok = dist <= tol
                n_unmatched += int((~ok).sum())
                label[idx[ok]] = i
        else:
            logger.warning("CloudCompare found no plane; log tail: %s", log[-500:])
    info = {"command": cmd, "version": version, "n_planes": len(files), "n_unmatched": n_unmatched}
    if n_unmatched:
        logger.warning("%d CloudCompare output points had no exact input match", n_unmatched)
    return label, info


def split_exposures(
    xyz_m: np.ndarray, label: np.ndarray, *, radius_m: float, k: int = 9
) -> np.ndarray:
    """Split each labelled group into spatially connected parts (k-NN graph, edges <=
    ``radius_m`` between points of the same group), via
    :func:`jointmap.segment.planes.connected_exposures`.

    Returns
    -------
    (N,) int64 ndarray
        Exposure per point, 0..E-1, -1 for unlabelled points.
    """
    out = np.full(len(xyz_m), -1, np.int64)
    n_e = 0
    for g in np.unique(label[label >= 0]):
        idx = np.flatnonzero(label == g)
        q = xyz_m[idx]
        kk = int(min(k, len(q)))
        if kk < 2:
            out[idx] = n_e
            n_e += 1
            continue
        dist, nb = cKDTree(q).query(q, k=kk)
        nrm = np.tile([0.0, 0.0, 1.0], (len(q), 1))
        comp = connected_exposures(
            q,
            nrm,
            np.zeros(len(q), np.int64),
            nb.astype(np.int32),
            dist.astype(np.float32),
            radius_m=radius_m,
            max_angle_deg=90.0,
            max_offset_m=np.inf,
        )
        out[idx] = comp + n_e
        n_e += int(comp.max()) + 1
    return out


def cloudcompare_baseline(
    xyz: np.ndarray,
    *,
    rois: Sequence[np.ndarray] | None = None,
    spacing_m: float | None = None,
    seed: int = 0,
    config: SegmentConfig | None = None,
    epsilon_m: float | None = None,
    bitmap_epsilon_m: float | None = None,
    support_points: int | None = None,
    max_normal_dev_deg: float = 25.0,
    probability: float = 0.01,
    executable: str | None = None,
    timeout_s: float = 3600.0,
    **options,
) -> SegmentResult:
    """CloudCompare RANSAC planes, split into connected exposures, shared tables.

    ``epsilon_m`` None: the input-point inlier distance max(3 sigma_input, 0.25 s);
    ``bitmap_epsilon_m`` None: 2 s; ``support_points`` None: ``min_plane_points``;
    ``max_normal_dev_deg`` and ``probability`` keep CloudCompare's defaults (25 deg, 0.01).
    CloudCompare computes its own normals. Exposures are connected components with edges up
    to ``connect_spacings`` x the working spacing (as ``segment_cloud``). CloudCompare's
    sampling is its own (``seed`` does not reach it).

    Raises
    ------
    RuntimeError
        ``CloudCompare not found: apt-get install cloudcompare`` when it is not installed.
    """
    cfg = _config(config, seed, options)
    _reject(
        options,
        "cloudcompare",
        [
            "epsilon_m",
            "bitmap_epsilon_m",
            "support_points",
            "max_normal_dev_deg",
            "probability",
            "executable",
            "timeout_s",
        ],
    )
    if find_cloudcompare(executable) is None:
        raise RuntimeError(NOT_FOUND)
    ws = prepare("cloudcompare", xyz, rois=rois, spacing_m=spacing_m, config=cfg)
    if isinstance(ws, SegmentResult):
        return ws
    eps = epsilon_m or ws.thr_raw_m
    beps = bitmap_epsilon_m or 2.0 * ws.sp
    sup = support_points or cfg.min_plane_points
    lab, info = run_cloudcompare_ransac(
        ws.p,
        epsilon_m=eps,
        bitmap_epsilon_m=beps,
        support_points=sup,
        max_normal_dev_deg=max_normal_dev_deg,
        probability=probability,
        executable=executable,
        timeout_s=timeout_s,
    )
    expo = split_exposures(ws.p, lab, radius_m=ws.r_conn_m)
    ws.flags.update(
        epsilon_m=eps,
        bitmap_epsilon_m=beps,
        support_points=sup,
        max_normal_dev_deg=max_normal_dev_deg,
        probability=probability,
        cloudcompare=info,
        n_exposures=int(expo.max()) + 1 if (expo >= 0).any() else 0,
    )
    logger.info(
        "cloudcompare %s: %d planes -> %d connected exposures",
        info["version"],
        info["n_planes"],
        ws.flags["n_exposures"],
    )
    return finish_labels(ws, expo, on_working=False)
