"""Discontinuity segmentation of TLS point clouds (pure library: arrays in, tables out).

Frame: x = East, y = North, z = Up, metres; normals upward; angles in degrees.
Entry point: :func:`segment_cloud` (unguided, or ROI-guided with ``rois=``).
"""

from jointmap.segment.pipeline import (
    PLANE_COLUMNS,
    SET_COLUMNS,
    SegmentConfig,
    SegmentResult,
    segment_cloud,
    set_table,
)

__all__ = [
    "PLANE_COLUMNS",
    "SET_COLUMNS",
    "SegmentConfig",
    "SegmentResult",
    "segment_cloud",
    "set_table",
]
