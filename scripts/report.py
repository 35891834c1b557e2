"""Snakemake wrapper of `jointmap report`: every stage output of a site -> report.html."""

from jointmap.report import report_stage
from jointmap.workflow import run_stage

run_stage(
    snakemake.log[0],
    "report",
    report_stage,
    snakemake.wildcards.site,
    snakemake.params.results,
    snakemake.output.html,
    benchmarks_dir=snakemake.params.benchmarks,
    site_info=snakemake.params.site_info,
)
