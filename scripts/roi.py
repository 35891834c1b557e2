"""Snakemake wrapper of the roi stage: detection boxes -> 3D ROIs (rois, members)."""

from jointmap.roi.stage import roi_stage
from jointmap.workflow import run_stage

inp = snakemake.input
run_stage(
    snakemake.log[0],
    "roi",
    roi_stage,
    inp.cloud,
    inp.detections,
    inp.cameras,
    inp.stats,
    snakemake.output.rois,
    snakemake.output.members,
    config=snakemake.params.cfg,
)
