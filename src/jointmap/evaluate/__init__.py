"""Accuracy of a run against synthetic ground truth (the ``evaluate`` stage)."""

from jointmap.evaluate.metrics import (
    Matching,
    angle_diff_deg,
    axial_angle_deg,
    evaluate_segmentation,
    match_planes,
)

__all__ = [
    "Matching",
    "angle_diff_deg",
    "axial_angle_deg",
    "evaluate_segmentation",
    "match_planes",
]
