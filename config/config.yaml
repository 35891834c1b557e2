# jointmap workflow configuration (defaults). Every key is validated against
# config/config.schema.yaml when the workflow starts; unknown keys are errors.
# Override on the command line: snakemake --config sites=other/sites.tsv results=out

# Site table (TSV, one row per site; columns in DESIGN.md and config/sites.tsv).
# Relative paths inside the table are resolved against the table's own folder.
sites: config/sites.tsv

# Folder that receives results/{site}/... (relative to the working directory).
results: results

# Folders for per-rule logs (logs/{site}/{stage}.log) and Snakemake benchmark tables
# (benchmarks/{site}/{stage}.tsv), relative to the working directory.
logs: logs
benchmarks: benchmarks

# Seed for every randomised step (RANSAC, subsampling); change only to test stability.
seed: 0

ingest:
  # Statistical outlier flag (Rusu et al. 2008): a point is flagged when the mean distance to
  # its outlier_k nearest neighbours exceeds the cloud mean by outlier_std_ratio standard
  # deviations. Flagged points are kept (classification 7, dim `outlier`), never deleted.
  # Raise outlier_std_ratio to flag fewer points on noisy scanners; outlier_k ~ 8-32.
  outlier_k: 16
  outlier_std_ratio: 3.0
