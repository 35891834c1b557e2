"""Ingest stage library: statistical outlier flags, cloud statistics, the stage function.

Frame: the cloud's projected CRS, x = East, y = North, z = Up, metres.
"""

from jointmap.ingest.outliers import flag_outliers
from jointmap.ingest.stage import ingest_cloud
from jointmap.ingest.stats import cloud_stats, median_spacing, z_range_m

__all__ = ["cloud_stats", "flag_outliers", "ingest_cloud", "median_spacing", "z_range_m"]
