"""Snakemake wrapper of `jointmap evaluate`: labels/planes/sets vs truth -> metrics.json."""

from jointmap.evaluate.stage import evaluate_stage
from jointmap.workflow import run_stage

run_stage(
    snakemake.log[0],
    "evaluate",
    evaluate_stage,
    snakemake.input.labels,
    snakemake.input.planes,
    snakemake.input.sets,
    snakemake.input.truth,
    snakemake.output.metrics,
    config=snakemake.params.cfg,
)
