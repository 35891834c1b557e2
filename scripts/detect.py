"""Snakemake wrapper of the detect stage in labels mode: YOLO label files -> detections."""

from jointmap.roi.stage import detect_labels_stage
from jointmap.workflow import run_stage

run_stage(
    snakemake.log[0],
    "detect",
    detect_labels_stage,
    snakemake.input.labels,
    snakemake.input.images,
    snakemake.output.detections,
)
