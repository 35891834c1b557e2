"""Snakemake wrapper of the sfm stage: images -> sfm/ (COLMAP model, cameras, images, sparse)."""

from jointmap.sfm import sfm_stage
from jointmap.workflow import run_stage

cfg = {**snakemake.params.cfg, "seed": snakemake.params.seed, "num_threads": snakemake.threads}
run_stage(
    snakemake.log[0], "sfm", sfm_stage, snakemake.input.images, snakemake.params.out_dir, config=cfg
)
