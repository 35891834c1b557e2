"""Accuracy of a run against synthetic ground truth (the ``evaluate`` stage)."""

from jointmap.evaluate.metrics import (
    MISS_REASONS,
    Matching,
    angle_diff_deg,
    axial_angle_deg,
    evaluate_segmentation,
    match_planes,
    missed_facet_reasons,
)

__all__ = [
    "MISS_REASONS",
    "Matching",
    "angle_diff_deg",
    "axial_angle_deg",
    "evaluate_segmentation",
    "match_planes",
    "missed_facet_reasons",
]
