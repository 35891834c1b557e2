"""I/O: point clouds (LAS/LAZ via laspy, other formats via PDAL), Parquet with provenance.

Every writer here is atomic (temporary name in the same folder, fsync, :func:`os.replace`),
and every stage output carries a ``jointmap`` provenance record (see
:mod:`jointmap.io.provenance`).
"""

from jointmap.io.atomic import atomic_output
from jointmap.io.cloud import PointCloud, read_cloud, write_cloud
from jointmap.io.provenance import config_hash, file_hash, make_provenance
from jointmap.io.table import read_provenance, read_table, write_table

__all__ = [
    "PointCloud",
    "atomic_output",
    "config_hash",
    "file_hash",
    "make_provenance",
    "read_cloud",
    "read_provenance",
    "read_table",
    "write_cloud",
    "write_table",
]
