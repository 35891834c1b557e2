"""Snakemake wrapper of `jointmap analyse`: planes.parquet -> analyse/sets, spacing."""

from jointmap.analysis.stage import analyse_stage
from jointmap.workflow import run_stage

run_stage(
    snakemake.log[0],
    "analyse",
    analyse_stage,
    snakemake.input.planes,
    snakemake.output.sets,
    snakemake.output.spacing,
    config=snakemake.params.cfg,
)
