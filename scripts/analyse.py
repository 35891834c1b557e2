"""Snakemake wrapper of `jointmap analyse`: planes -> sets, spacing, kinematics, wedges, plots."""

from jointmap.analysis.stage import analyse_stage
from jointmap.ingest import z_range_m
from jointmap.workflow import run_stage

out = snakemake.output
run_stage(
    snakemake.log[0],
    "analyse",
    analyse_stage,
    snakemake.input.planes,
    out.sets,
    out.spacing,
    out_kinematics=out.kinematics,
    out_wedges=out.wedges,
    out_stereonet_svg=out.stereonet_svg,
    out_stereonet_png=out.stereonet_png,
    out_rose_svg=out.rose_svg,
    height_m=z_range_m(snakemake.input.stats),
    config=snakemake.params.cfg,
    **snakemake.params.slope,
)
