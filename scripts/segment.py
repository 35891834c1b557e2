"""Snakemake wrapper of `jointmap segment`: cloud.laz -> segment/labels.laz, planes.parquet."""

from jointmap.segment.stage import segment_stage
from jointmap.workflow import run_stage

run_stage(
    snakemake.log[0],
    "segment",
    segment_stage,
    snakemake.input.cloud,
    snakemake.output.labels,
    snakemake.output.planes,
    members_path=snakemake.input.get("members"),
    config=snakemake.params.cfg,
    slope_dip=snakemake.params.slope["slope_dip"],
    slope_dip_direction=snakemake.params.slope["slope_dip_direction"],
    seed=snakemake.params.seed,
)
