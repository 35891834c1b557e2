"""Exports for other tools: plane tables (CSV, Dips), Itasca 3DEC/UDEC joint files, PLY clouds.

Every writer goes through :func:`jointmap.io.atomic.atomic_output` (temporary name in the
target folder, then rename), so an interrupted run leaves no half-written file.
"""

from jointmap.export.dips import write_dips_csv
from jointmap.export.itasca import write_3dec_joints, write_udec_joints
from jointmap.export.ply import read_ply_header, write_planes_ply
from jointmap.export.tables import write_planes_csv

__all__ = [
    "read_ply_header",
    "write_3dec_joints",
    "write_dips_csv",
    "write_planes_csv",
    "write_planes_ply",
    "write_udec_joints",
]
