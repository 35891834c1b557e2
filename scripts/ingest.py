"""Snakemake wrapper of `jointmap ingest`: cloud -> cloud.laz (point_id, outliers) + stats."""

from jointmap.ingest import ingest_cloud
from jointmap.workflow import run_stage

cfg = snakemake.params.cfg
run_stage(
    snakemake.log[0],
    "ingest",
    ingest_cloud,
    snakemake.input.cloud,
    snakemake.output.cloud,
    snakemake.output.stats,
    outlier_k=cfg["outlier_k"],
    outlier_std_ratio=cfg["outlier_std_ratio"],
    outlier_keep_surface=cfg.get("outlier_keep_surface", True),
    config=cfg,
    threads=snakemake.threads,
)
