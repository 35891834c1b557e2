# Site table, config validation and input functions shared by all rules.
import sys

from jointmap.config import load_sites, validate_config
from jointmap.errors import ConfigError


def _stop(message):
    """Print one line and stop before any rule runs."""
    print(f"jointmap: config error: {message}", file=sys.stderr)
    sys.exit(1)


try:
    config.update(validate_config(config, source="config"))
    SITES = {s.site: s for s in load_sites(config["sites"])}
except ConfigError as exc:
    _stop(exc)

RESULTS = config["results"].rstrip("/")
LOGS = config["logs"].rstrip("/")
BENCH = config["benchmarks"].rstrip("/")


wildcard_constraints:
    site="|".join(re.escape(s) for s in SITES),


def get_cloud(wildcards):
    """The site's input cloud (absolute path from the site table)."""
    return str(SITES[wildcards.site].cloud)


def get_ingest_mem_mb(wildcards, input):
    """~160 bytes per point (float64 xyz, kNN, LAZ buffers); at least 1 GB."""
    return max(1000, int(input.size_mb * 12))


def get_final_output():
    """Every output of the stages that exist, for every site in the table."""
    out = []
    for site in SITES:
        out += [f"{RESULTS}/{site}/cloud.laz", f"{RESULTS}/{site}/cloud_stats.parquet"]
    return out
