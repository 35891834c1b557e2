# Snakemake profile for a single workstation: snakemake --profile config/profiles/local
cores: all
rerun-incomplete: true
printshellcmds: true
show-failed-logs: true
latency-wait: 5
