"""Engineering analysis of discontinuity sets: kinematics, wedge stability, stereonets.

Pure functions over numpy arrays and pandas DataFrames; angles in degrees (DESIGN.md).
:mod:`jointmap.analysis.stereonet` (matplotlib) is imported on demand, not here.
"""

from jointmap.analysis.kinematics import (
    MODES,
    apparent_dip,
    intersection_trend_plunge,
    kinematic_analysis,
    summarize_kinematics,
)
from jointmap.analysis.wedge import (
    WedgeResult,
    wedge_factor_of_safety,
    wedge_factors,
    wedge_fs_frictional,
    wedge_table,
)

__all__ = [
    "MODES",
    "WedgeResult",
    "apparent_dip",
    "intersection_trend_plunge",
    "kinematic_analysis",
    "summarize_kinematics",
    "wedge_factor_of_safety",
    "wedge_factors",
    "wedge_fs_frictional",
    "wedge_table",
]
