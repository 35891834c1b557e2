"""Regions of interest: detection boxes back-projected through registered cameras.

Frame: world = the cloud's CRS (x = E, y = N, z = Up, metres); cameras in COLMAP
conventions (cam_from_world, pixel centres at +0.5).
"""

from jointmap.roi.backproject import ROI_COLUMNS, RoiResult, rois_from_boxes
from jointmap.roi.project import Camera, project_points, quat2rotmat, visible_mask

__all__ = [
    "ROI_COLUMNS",
    "Camera",
    "RoiResult",
    "project_points",
    "quat2rotmat",
    "rois_from_boxes",
    "visible_mask",
]
