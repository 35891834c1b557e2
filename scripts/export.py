"""Snakemake wrapper of `jointmap export`: planes/sets -> CSV, Dips, 3DEC, UDEC, PLY."""

from jointmap.export.stage import export_stage
from jointmap.workflow import run_stage

cfg = dict(snakemake.params.cfg)
out = snakemake.output
run_stage(
    snakemake.log[0],
    "export",
    export_stage,
    snakemake.input.labels,
    snakemake.input.planes,
    snakemake.input.sets,
    out_planes_csv=out.planes_csv,
    out_dips_csv=out.dips_csv,
    out_3dec=out.threedec,
    out_udec=out.udec,
    out_ply=out.ply,
    slope_dip_direction=snakemake.params.slope["slope_dip_direction"],
    udec_section_azimuth_deg=cfg.pop("udec_section_azimuth_deg"),
    per_plane_3dec=cfg.pop("per_plane_3dec"),
    config=cfg,
)
