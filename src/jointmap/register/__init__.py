"""Registration of the SfM model to the world (TLS) frame.

(a) a robust similarity from SfM camera centres to GNSS centres (Umeyama + RANSAC,
:mod:`jointmap.register.similarity`); (c) a trimmed, scaled point-to-plane ICP of the sparse
SfM points to the TLS cloud (:mod:`jointmap.register.icp`); the stage
(:func:`register_stage`) writes ``register/`` (DESIGN.md).
"""

from jointmap.register.icp import IcpResult, TargetSurface, point_to_plane, scaled_icp
from jointmap.register.similarity import (
    Similarity,
    exif_centres,
    ransac_similarity,
    read_poses_csv,
    umeyama,
)
from jointmap.register.stage import cameras_to_world, checkpoint_errors, register_stage

__all__ = [
    "IcpResult",
    "Similarity",
    "TargetSurface",
    "cameras_to_world",
    "checkpoint_errors",
    "exif_centres",
    "point_to_plane",
    "ransac_similarity",
    "read_poses_csv",
    "register_stage",
    "scaled_icp",
    "umeyama",
]
