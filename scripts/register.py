"""Snakemake wrapper of the register stage: SfM model -> TLS frame (similarity + scaled ICP)."""

from jointmap.register import register_stage
from jointmap.workflow import run_stage

run_stage(
    snakemake.log[0],
    "register",
    register_stage,
    snakemake.params.sfm_dir,
    snakemake.input.cloud,
    snakemake.params.out_dir,
    poses_csv=snakemake.input.get("poses"),
    image_dir=snakemake.input.images,
    truth_cameras=snakemake.params.truth_cameras,
    config={**snakemake.params.cfg, "seed": snakemake.params.seed},
)
