"""The ingest stage: any point cloud in -> ``cloud.laz`` + ``cloud_stats.parquet``.

``results/{site}/cloud.laz`` keeps every input point, in input order, with all input
dimensions, plus ``point_id`` (uint64, 0..N-1 in input order) and ``outlier`` (uint8, 1 =
statistical outlier); outliers also get LAS classification 7 (low point / noise), other points
keep their classification. Nothing is deleted (DESIGN.md, ingest row).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from jointmap.errors import InputError
from jointmap.ingest.frame import check_frame
from jointmap.ingest.outliers import build_tree, sor_outliers
from jointmap.ingest.stats import cloud_stats
from jointmap.io import make_provenance, read_cloud, write_cloud, write_table

__all__ = ["ingest_cloud", "NOISE_CLASS", "STAGE"]


logger = logging.getLogger(__name__)

STAGE = "ingest"
#: ASPRS LAS class 7, "low point (noise)".
NOISE_CLASS = 7


def ingest_cloud(
    cloud_path: str | os.PathLike,
    out_cloud: str | os.PathLike,
    out_stats: str | os.PathLike,
    *,
    outlier_k: int = 16,
    outlier_std_ratio: float = 3.0,
    outlier_keep_surface: bool = True,
    config: Mapping | None = None,
    threads: int = 1,
) -> dict:
    """Ingest one site's cloud: tag points, flag outliers, write LAZ and statistics.

    Parameters
    ----------
    cloud_path : path-like
        Input cloud, any format :func:`jointmap.io.read_cloud` reads (LAS/LAZ/E57/PLY/text).
    out_cloud : path-like
        Output LAZ (``results/{site}/cloud.laz``): all input points and dims in input order,
        plus ``point_id`` (uint64), ``outlier`` (uint8) and classification 7 on outliers;
        carries the ``jointmap`` provenance VLR.
    out_stats : path-like
        Output Parquet (``results/{site}/cloud_stats.parquet``), one row: the returned dict.
    outlier_k : int
        Neighbours of the statistical outlier test (:func:`jointmap.ingest.flag_outliers`).
    outlier_std_ratio : float
        Threshold of the outlier test, in standard deviations (dimensionless).
    outlier_keep_surface : bool
        Keep points above the threshold that lie on the surface of their neighbours (the
        sparse far or steeply viewed parts of a face;
        :func:`jointmap.ingest.outliers.surface_points`).
    config : Mapping, optional
        Configuration recorded (as a hash) in the provenance; defaults to the outlier
        parameters.
    threads : int
        Threads for LAZ (de)compression and k-NN queries.

    Returns
    -------
    stats : dict
        :func:`jointmap.ingest.cloud_stats` keys plus ``outlier_k``, ``outlier_std_ratio``,
        ``outlier_keep_surface``, ``outlier_threshold_m`` (mean k-NN distance above which
        points are flagged, m) and ``outlier_n_kept_on_surface`` (points above it kept as
        surface).

    Raises
    ------
    jointmap.errors.InputError
        For a missing, unreadable, empty or non-finite input cloud (one line).
    """
    t0 = time.perf_counter()
    cloud_path, out_cloud, out_stats = Path(cloud_path), Path(out_cloud), Path(out_stats)
    params = {
        "outlier_k": int(outlier_k),
        "outlier_std_ratio": float(outlier_std_ratio),
        "outlier_keep_surface": bool(outlier_keep_surface),
    }
    logger.info(
        "ingest %s: outlier_k=%d outlier_std_ratio=%g outlier_keep_surface=%s threads=%d",
        cloud_path,
        outlier_k,
        outlier_std_ratio,
        bool(outlier_keep_surface),
        threads,
    )
    cloud = read_cloud(cloud_path, threads=threads)
    check_frame(cloud.xyz, cloud.crs_wkt, cloud_path)
    n = cloud.n_points
    logger.info("read %d points, dims %s (%.1f s)", n, sorted(cloud.dims), time.perf_counter() - t0)

    tree = build_tree(cloud.xyz)
    sor = sor_outliers(
        cloud.xyz,
        k=outlier_k,
        std_ratio=outlier_std_ratio,
        workers=threads,
        tree=tree,
        keep_surface=outlier_keep_surface,
    )
    stats = cloud_stats(cloud.xyz, sor.outlier, crs_wkt=cloud.crs_wkt, workers=threads, tree=tree)
    del tree
    stats.update(
        params,
        outlier_threshold_m=float(sor.threshold_m),
        outlier_n_kept_on_surface=int(sor.n_on_surface),
    )

    dims = dict(cloud.dims)
    for name in ("point_id", "outlier"):
        if name in dims:
            logger.warning("input already has a %r dimension; it is replaced", name)
    dims["point_id"] = np.arange(n, dtype=np.uint64)
    dims["outlier"] = sor.outlier.astype(np.uint8)
    classification = np.zeros(n, np.uint8)
    if "classification" in dims:
        classification[:] = dims["classification"]
    classification[sor.outlier] = NOISE_CLASS
    dims["classification"] = classification

    cfg = dict(params) if config is None else config
    provenance = make_provenance(
        stage=STAGE,
        config=cfg,
        inputs=[cloud_path],
        wall_time_s=time.perf_counter() - t0,
        extra={"n_points": n},
    )
    try:
        write_cloud(
            out_cloud,
            cloud.xyz,
            dims,
            crs_wkt=cloud.crs_wkt,
            provenance=provenance,
            threads=threads,
        )
    except ValueError as exc:  # an input dimension LAS cannot hold (name, dtype, range)
        raise InputError(f"{cloud_path}: cannot be written as LAZ ({exc})") from None
    write_table(
        pd.DataFrame([stats]),
        out_stats,
        stage=STAGE,
        config=cfg,
        inputs=[cloud_path],
        wall_time_s=time.perf_counter() - t0,
    )
    logger.info(
        "ingest done: %d points (%d outliers) -> %s, %s in %.1f s",
        n,
        stats["n_outliers"],
        out_cloud,
        out_stats,
        time.perf_counter() - t0,
    )
    return stats
