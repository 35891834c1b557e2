"""Discontinuity segmentation of a TLS cloud: normals -> sets -> planes -> parameters.

Frame: the cloud's projected CRS, x = East, y = North, z = Up, metres; normals upward
(n_z >= 0); dip / dip direction in degrees (DESIGN.md). Coordinates are shifted to a local
origin in float64 before any arithmetic and shifted back for the centroids.

Method (improving on Liu et al. 2026, Sec. 2.3.2):

1. Voxel thinning to a working set (edge ``voxel_spacings`` x median spacing, enlarged
   so that at most ``max_working_points`` remain); every input point keeps the index of
   its voxel, which carries results back to all points.
2. PCA normals, curvature and planarity over k nearest working points, k from
   ``normal_radius_spacings``.
3. Exposures: connected components of the planar working points on the k-NN graph
   (edges need parallel local normals and a small tangent-plane offset), found without
   any set labels, so that recall does not depend on set detection.
4. Planes: inside each exposure, planes are extracted one after another (MSAC, then
   least squares on the points inside a band that adapts to the plane's own scatter,
   counting only points whose local normal is within ``plane_normal_max_deg``); the
   inliers of each plane are split into connected exposures (one plane per exposure);
   region growth into edge points, merging of touching coplanar exposures (and of
   touching pieces of one wavy or curved joint: continuous, no kink, the union still
   planar for its extent, a curved one about its quadratic surface;
   ``curved_merge_max_deg``), splitting of
   a plane into the exposures that a crossing surface separates, carry-back to
   all points by a plane distance test; fragments under ``min_plane_points`` and the
   scanned ground (near-horizontal planes at the cloud's base) and non-planar patches
   (noise-corrected relief too large for their extent: broken rock) are dropped.
5. Sets: density peaks of the plane poles (one pole per plane, the coplanar exposures of
   one joint sharing one unit of weight) seed a mixture of axial Fisher distributions
   (each set its own kappa) and a uniform background; modes of one broad set are merged
   by the Bayesian information criterion, each plane joins its most probable set.
6. Parameters per plane and per set (module :mod:`jointmap.params`); set spacing counts
   coplanar planes of a set as one joint, along a scanline through the site's reference
   point (:func:`jointmap.params.spacing.normal_set_spacing`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from jointmap.params.aperture import pair_apertures_m
from jointmap.params.fisher import fisher_stats
from jointmap.params.orientation import dip_dipdir2normal, normal2dip_dipdir
from jointmap.params.roughness import jrc_from_z2, local_rms_m, plane_z2
from jointmap.params.spacing import (
    SetSpacing,
    normal_set_spacing,
    reference_point_m,
    rqd_priest_hudson,
)
from jointmap.params.trace import (
    face_trace_length_m,
    footprint_area_m2,
    project_to_plane,
    trace_and_hull_area,
)
from jointmap.segment import groups
from jointmap.segment.normals import (
    local_geometry,
    median_spacing_m,
    shift_neighbourhoods,
    working_set,
)
from jointmap.segment.planes import (
    cloud_noise_m,
    connected_exposures,
    contact_edges,
    drop_stray_parts,
    fit_plane_lsq,
    fit_plane_msac,
    group_median,
    grow_beyond,
    grow_labels,
    local_relief_m,
    moments_fit,
    relief_from_terms,
    relief_terms,
    same_label_scatter_m,
    split_at_barriers,
    split_disconnected,
    touching_pairs,
)
from jointmap.segment.sets import (
    find_sets,
    merge_set_mixture,
    mixture_labels,
    refine_sets,
    window_sets,
)

__all__ = ["SegmentConfig", "SegmentResult", "segment_cloud", "PLANE_COLUMNS", "SET_COLUMNS"]

logger = logging.getLogger(__name__)

PLANE_COLUMNS = {
    "plane_id": "int32",
    "set_id": "int16",
    "roi_id": "int32",
    "n_points": "int64",
    "nx": "float64",
    "ny": "float64",
    "nz": "float64",
    "d": "float64",
    "dip_direction": "float64",
    "dip": "float64",
    "centroid_x": "float64",
    "centroid_y": "float64",
    "centroid_z": "float64",
    "rms_m": "float64",
    "trace_length_m": "float64",
    "trace_face_length_m": "float64",
    "area_m2": "float64",
    "persistence": "float64",
    "roughness_rms_mm": "float64",
    "z2": "float64",
    "jrc": "float64",
    "aperture_mm": "float64",
    "flag_small": "bool",
    "flag_curved": "bool",
    "flag_unset": "bool",
}
SET_COLUMNS = {
    "set_id": "int16",
    "dip_direction": "float64",
    "dip": "float64",
    "fisher_k": "float64",
    "alpha95_deg": "float64",
    "n_planes": "int64",
    "n_points": "int64",
    "spacing_mean_m": "float64",
    "spacing_std_m": "float64",
    "frequency_per_m": "float64",
    "rqd_pct": "float64",
}


@dataclass(frozen=True)
class SegmentConfig:
    """Tunables of :func:`segment_cloud`. Distances are in multiples of the cloud's median
    point spacing s (``*_spacings``) unless named ``_m``; ``None`` means automatic.

    Attributes
    ----------
    voxel_spacings : float
        Working voxel edge / s (thinning for speed; centroids also average noise).
    max_working_points : int
        The voxel grows until the working set is at most this large.
    normal_radius_spacings : float
        PCA neighbourhood radius / s; k = pi (r / voxel)^2, clipped to [10, 48].
    curvature_max : float
        A working point is planar if its change of curvature is below
        max(curvature_max, 2 x median curvature) (noise adaptive), capped at 0.1.
    kde_cone_deg, peak_separation_deg, min_set_share, max_sets :
        Point-normal set detection (baselines), see :func:`jointmap.segment.sets.find_sets`.
    assign_max_deg : float
        Point-normal set assignment radius (baselines).
    plane_normal_max_deg : float
        A working point joins a plane only if its local normal is within this angle of the
        plane's normal (fit and growth); neighbouring facets of one set that differ by
        more stay apart. Default 10, the exposure graph's ``edge_angle_deg`` (9-12 give
        recall 0.867-0.879 and precision 0.887-0.899 on the 9-site benchmark, 10: 0.876 /
        0.899 against 0.867 / 0.897 at the earlier 12).
    plane_normal_scatter_factor, plane_normal_adaptive_max_deg : float
        Where a plane's working normals scatter more than the fixed angle allows (high
        noise or relief for the working voxel: a noisy, rough or capped dense cloud), the
        angle of the plane's fit is raised to ``plane_normal_scatter_factor`` x the median
        angle between its MSAC inliers' normals and its normal (2.6: about the 99th
        percentile of a 2-D Gaussian scatter of the normal), at most
        ``plane_normal_adaptive_max_deg`` (never below ``plane_normal_max_deg``), and only
        where those angles spread like noise (quartiles q25 >= 0.3 q75, a Rayleigh law
        gives 0.455), not as a second surface inside the band; a fixed 10 deg kept half
        the points of small facets whose normals scatter 8-10 deg (median) and cut them
        below the smallest exposure. 0 disables.
    unset_planes : bool
        Keep planes whose normal is near no set mean (random joints), set_id -1.
    plane_kde_cone_deg, plane_peak_separation_deg, plane_min_set_share : float
        Set detection on the poles of the segmented planes (one pole per discontinuity
        exposure, as on a field stereonet), weighted by ``plane_pole_weight``.
    plane_pole_weight : {"uniform", "sqrt"}
        Weight of each plane's pole: 1 (default; a set is as visible as its number of
        exposures, so a set that the slope face cuts at a low angle, and that shows many
        small facets, is not swamped by one face-parallel set covering most of the
        points), or sqrt(point count).
    plane_min_peak_share : float
        A pole-density peak seeds a set when this share of the poles lies in its cone;
        the set is kept when ``plane_min_set_share`` of the poles and at least
        ``plane_min_set_planes`` planes lie within ``plane_assign_max_deg`` of its mean
        (a sparse set of low Fisher K spreads wider than the cone).
    plane_min_set_planes : int
        Fewest planes a set may have, counting the coplanar exposures of one joint once
        (:func:`joint_pole_weights`).
    plane_assign_max_deg : float
        A plane belongs to the nearest set mean within this angle, else set_id -1; with
        ``plane_set_mixture`` a plane joins its most probable set, and is unset only where
        the background is more probable and it lies farther than this from that set's
        mean (so a broad set keeps its tail beyond this angle).
    plane_set_mixture : bool
        Sets from a mixture of axial Fisher distributions, each set with its own mean and
        kappa, and a uniform background of random joints, fitted by EM from the density
        modes; pairs of modes are merged while one Fisher distribution explains their
        union better by the Bayesian information criterion
        (:func:`jointmap.segment.sets.merge_set_mixture`), the share and plane-count tests
        applied to the merged sets. False: the density modes are the sets.
    plane_set_kappa_max : float
        Largest kappa a set may claim in the mixture (60: an angular standard deviation
        of ~7 deg per axis, a dispersion floor of waviness and facet orientation error);
        without it three or four near-coplanar joints of a broad set claim a kappa of
        several hundred and the criterion splits the broad set (limestone J1 / J2 on the
        benchmark; 50-80 give identical sets on the 9 benchmark sites, 100 splits J2 of
        limestone s1 at 2x noise).
    plane_set_background_min, plane_set_background_max : float
        Bounds of the background (random-joint) share in the mixture; the cap keeps a
        sparse broad set (six joints spread over 60 deg of dip direction) from being
        explained as background.
    set_windows : tuple of (dip_deg, dip_direction_deg, cone_deg), optional
        Sets drawn by the user, as windows on a stereonet: each plane joins the window
        nearest its pole within that window's cone (set i = window i,
        :func:`jointmap.segment.sets.window_sets`), the others are unset; replaces the
        automatic plane-level grouping above (the extraction of the planes is the same).
    max_planes_per_exposure : int
        Most planes extracted one after another (MSAC on the rest) from one connected
        exposure; extraction also stops after three rounds that yield no plane.
    edge_angle_deg : float
        Largest angle between local normals of two connected points.
    connect_spacings : float
        Longest graph edge / voxel edge.
    part_connect_spacings : float
        Longest edge / voxel edge when the inliers of a fitted plane are split into
        connected exposures (one plane per exposure, DESIGN.md).
    ransac_distance_m : float or None
        MSAC inlier distance; None: max(3 sigma_w, 0.25 s), sigma_w the median local
        scatter of planar working points.
    ransac_trials : int
    band_sigma : float
        Final membership band = band_sigma x 1.4826 MAD of the residuals (>= the MSAC
        distance), so wavy or noisier planes keep all their points.
    band_max_spacings : float
        Upper bound of the band / s.
    merge_angle_deg : float
        Touching exposures closer than this in orientation are merged if coplanar.
    curved_merge_max_deg : float
        Touching exposures whose normals differ by more than ``merge_angle_deg`` but at
        most this are merged when they are one curved joint: a continuous contact that
        bends smoothly (no kink, :meth:`_WavyContinuation._sharp` with ``curved``), pieces
        of the union within this angle of each other, and a union whose relief about its
        quadratic surface passes the ``plane_max_relief_ratio`` test (the merged plane's
        carry-back follows that surface). Default 20, the smallest
        separation of two plane-pole sets (``plane_peak_separation_deg``): a curved
        sheet's pieces further apart could be two sets. 0 (or at most
        ``merge_angle_deg``) disables; so does ``plane_max_relief_ratio`` 0.
    split_at_crossings : bool
        After merging, split a plane into the exposures that points of other surfaces
        (a crossing joint's trace strip, a step) separate
        (:func:`jointmap.segment.planes.split_at_barriers`); scan holes split nothing.
    split_disconnected : bool
        Last, split each plane's full-resolution points into connected exposures
        (connection radius as ``connect_spacings``) and make every part of at least
        ``min_plane_points`` points but the largest its own plane
        (:func:`jointmap.segment.planes.split_disconnected`): a band of broken rock or a
        carried-back point can link coplanar exposures that do not touch.
    split_normal_max_deg : float
        In that split, points whose local normal is farther than this from their plane's
        do not link to one another (``connector`` of
        :func:`jointmap.segment.planes.split_disconnected`): the edge strip of a crossing
        facet or broken rock inside the plane's band no longer chains two coplanar
        exposures into one plane, while a single row of them inside an exposure does not
        cut it. 0 disables.
    normal_shift_share : float
        Points that are not locally planar (mostly those within a neighbourhood radius of an
        edge) take the normal and curvature of the least curved neighbourhood, among those
        of their ``normal_shift_share * k`` nearest neighbours, whose plane holds them
        (:func:`jointmap.segment.normals.shift_neighbourhoods`); 0.5: the inner half of
        the neighbourhood. 0 disables. Small facets, whose points are mostly near an
        edge, keep their points.
    roi_grow : bool
        ROI-guided runs: grow each plane found inside the ROIs into the points outside
        them (:func:`jointmap.segment.planes.grow_beyond`: connected, within the plane's
        band, normal within ``plane_normal_max_deg``), so that an exposure is not cut
        where a box, a photograph's view or the z-buffer ends. No effect unguided.
    merge_distance_m : float or None
        Coplanarity tolerance for merging, and the smallest spacing between distinct
        parallel planes; None: max(3 sigma_full, 2 s).
    min_plane_points : int
        Planes with fewer input points are dropped.
    plane_max_relief_ratio : float
        Planes whose noise-corrected off-plane relief exceeds this share of their in-plane
        extent are not planar (broken rock, rubble, fill): their points stay unassigned
        (-1); :func:`jointmap.segment.planes.relief_ratio`, the noise measured per plane
        in in-plane cells of the working voxel edge, at most the cloud's noise (their
        point-weighted median, :func:`jointmap.segment.planes.cloud_noise_m`). Touching
        exposures of one wavy surface (continuous, no kink) whose union passes this test
        are merged. 0 disables both.
    plane_max_scatter_ratio : float
        Broken rock that is planar on the whole but rough between neighbouring points:
        planes whose median off-plane scatter within their own points
        (:func:`jointmap.segment.planes.same_label_scatter_m` on the working set) exceeds
        this multiple of the cloud's (the point-weighted median over the planes) are
        dropped, their points unassigned. 6: on the nine benchmark sites the joint facets
        reach 4.6 x (far, grazing-incidence facets: range noise grows with range and
        incidence), broken-rock planes 0.97-8.1 x. 0 disables.
    plane_max_local_relief_ratio : float
        Broken rock that is smooth between neighbours and planar on the whole but bumpy
        at the scale of a few working spacings (a strip of blast-damaged rock between two
        joints): planes whose RMS residual about local planes in square windows of
        ``local_relief_window_spacings`` working spacings
        (:func:`jointmap.segment.planes.local_relief_m`) exceeds this multiple of the
        median over the planes kept so far are dropped, their points unassigned. A joint
        bends over its waviness wavelength, so in such windows it leaves its noise and
        roughness. 3: on the 18 benchmark sites of seeds 1-6 (windows of 12 point spacings,
        the default's 6 working spacings there) the matched planes reach 3.9 x (3 of 913
        above 3), unmatched broken-rock planes 0.5-5.7 x (16 of 46 above 3). 0 disables.
    local_relief_window_spacings : float
        Edge of those windows / working spacing (6: 0.42 m at 3.5 cm point spacing, whose
        working voxel is 2 spacings).
    ground_max_dip_deg, ground_band_m : float
        The scanned ground (bench, toe platform): planes dipping at most
        ``ground_max_dip_deg`` whose centroid lies within ``ground_band_m`` of the cloud's
        1st-percentile elevation are not discontinuities and are dropped (0 disables).
        Applied only to clouds that rise at least 10 x ``ground_band_m`` above that level
        (a slope, not a small patch).
    min_points : int
        Clouds (or ROI unions) with fewer valid points give an empty, flagged result.
    roughness_step_spacings : float
        Profile sampling interval for Z2 / s (Z2 and hence JRC depend on it).
    roughness_window_m : float
        Profile window length (Barton's 100 mm), metres.
    roughness_max_step_m : float
        JRC is reported only where the profile step is at most this (metres); coarser
        sampling cannot see the asperities that set JRC (Tse & Cruden calibrated Z2 at
        1.27 mm), so ``jrc`` is NaN there (``z2`` at the cloud's own step is kept).
    roughness_min_snr : float
        Z2 (and JRC) are NaN for a plane whose pooled squared profile differences are under
        this multiple of the noise correction (:func:`jointmap.params.roughness.plane_z2`):
        the step resolves noise, not roughness. 0 disables the test.
    roughness_hurst : float
        Hurst exponent H of the self-affine scale correction of Z2 from the profile step
        dx to 1.27 mm: Z2(1.27 mm) = Z2(dx) (dx / 1.27 mm)^(1 - H) (rock joints: H ~ 0.7).
    area_cell_spacings : float
        Raster cell for the exposed area / s.
    aperture_max_m, aperture_angle_deg : float
        Opposing walls: largest gap and largest angle.
    slope_dip_deg, slope_dip_direction_deg : float or None
        Slope face orientation; when given, ``trace_face_length_m`` is computed.
    tile_max_points : int
        The segment stage processes clouds with more points in tiles
        (:func:`jointmap.segment.tiling.segment_tiled`); 0 never tiles.
    tile_points : int
        Automatic tile edge: about this many points per tile core.
    tile_size_m : float or None
        Tile edge in plan (x / y), metres; None: from ``tile_points``.
    tile_overlap_m : float or None
        Margin of each tile beyond its core, metres; None: 10 PCA radii and at least 5 %
        of the tile edge.
    seed : int
    """

    voxel_spacings: float = 2.0
    max_working_points: int = 800_000
    normal_radius_spacings: float = 6.0
    curvature_max: float = 0.02
    kde_cone_deg: float = 4.0
    peak_separation_deg: float = 12.0
    min_set_share: float = 0.02
    assign_max_deg: float = 20.0
    plane_normal_max_deg: float = 10.0
    plane_normal_scatter_factor: float = 2.6
    plane_normal_adaptive_max_deg: float = 25.0
    max_sets: int = 12
    unset_planes: bool = True
    plane_kde_cone_deg: float = 9.0
    plane_peak_separation_deg: float = 20.0
    plane_min_set_share: float = 0.04
    plane_pole_weight: str = "uniform"
    plane_min_peak_share: float = 0.02
    plane_min_set_planes: int = 3
    plane_assign_max_deg: float = 30.0
    plane_set_mixture: bool = True
    plane_set_kappa_max: float = 60.0
    plane_set_background_min: float = 0.01
    plane_set_background_max: float = 0.05
    set_windows: tuple | None = None
    max_planes_per_exposure: int = 10000
    edge_angle_deg: float = 10.0
    connect_spacings: float = 2.5
    part_connect_spacings: float = 2.5
    ransac_distance_m: float | None = None
    ransac_trials: int = 200
    band_sigma: float = 3.0
    band_max_spacings: float = 10.0
    merge_angle_deg: float = 8.0
    curved_merge_max_deg: float = 20.0
    split_at_crossings: bool = True
    split_disconnected: bool = True
    split_normal_max_deg: float = 30.0
    roi_grow: bool = True
    normal_shift_share: float = 0.5
    merge_distance_m: float | None = None
    min_plane_points: int = 200
    plane_max_relief_ratio: float = 0.015
    plane_max_scatter_ratio: float = 6.0
    plane_max_local_relief_ratio: float = 3.0
    local_relief_window_spacings: float = 6.0
    ground_max_dip_deg: float = 5.0
    ground_band_m: float = 0.5
    min_points: int = 500
    roughness_step_spacings: float = 2.0
    roughness_window_m: float = 0.1
    roughness_max_step_m: float = 0.005
    roughness_min_snr: float = 1.5
    roughness_hurst: float = 0.7
    area_cell_spacings: float = 2.5
    aperture_max_m: float = 0.03
    aperture_angle_deg: float = 3.0
    slope_dip_deg: float | None = None
    slope_dip_direction_deg: float | None = None
    tile_max_points: int = 20_000_000
    tile_points: int = 5_000_000
    tile_size_m: float | None = None
    tile_overlap_m: float | None = None
    seed: int = 0

    def __post_init__(self):
        for name in (
            "voxel_spacings",
            "normal_radius_spacings",
            "connect_spacings",
            "band_sigma",
            "band_max_spacings",
            "roughness_step_spacings",
            "roughness_window_m",
            "area_cell_spacings",
            "kde_cone_deg",
        ):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"SegmentConfig.{name} must be > 0, got {v}")
        if not 0 < self.min_set_share < 1:
            raise ValueError(
                f"SegmentConfig.min_set_share must be in (0, 1), got {self.min_set_share}"
            )
        if self.plane_pole_weight not in ("uniform", "sqrt"):
            raise ValueError(
                "SegmentConfig.plane_pole_weight must be 'uniform' or 'sqrt', got "
                f"{self.plane_pole_weight!r}"
            )
        if self.tile_max_points < 0 or self.tile_points < 1000:
            raise ValueError(
                "SegmentConfig.tile_max_points must be >= 0 and tile_points >= 1000, got "
                f"{self.tile_max_points}, {self.tile_points}"
            )
        for name in ("tile_size_m", "tile_overlap_m"):
            v = getattr(self, name)
            if v is not None and not (v > 0 if name == "tile_size_m" else v >= 0):
                raise ValueError(f"SegmentConfig.{name} must be > 0 (overlap >= 0), got {v}")
        if not 0 <= self.normal_shift_share <= 1:
            raise ValueError(
                f"SegmentConfig.normal_shift_share must be in [0, 1], got {self.normal_shift_share}"
            )
        if not self.plane_normal_scatter_factor >= 0:
            raise ValueError(
                "SegmentConfig.plane_normal_scatter_factor must be >= 0, got "
                f"{self.plane_normal_scatter_factor}"
            )
        if not 0 < self.plane_normal_adaptive_max_deg <= 90:
            raise ValueError(
                "SegmentConfig.plane_normal_adaptive_max_deg must be in (0, 90], got "
                f"{self.plane_normal_adaptive_max_deg}"
            )
        if not self.plane_max_scatter_ratio >= 0:
            raise ValueError(
                "SegmentConfig.plane_max_scatter_ratio must be >= 0, got "
                f"{self.plane_max_scatter_ratio}"
            )
        if not self.plane_max_local_relief_ratio >= 0:
            raise ValueError(
                "SegmentConfig.plane_max_local_relief_ratio must be >= 0, got "
                f"{self.plane_max_local_relief_ratio}"
            )
        if not self.local_relief_window_spacings > 0:
            raise ValueError(
                "SegmentConfig.local_relief_window_spacings must be > 0, got "
                f"{self.local_relief_window_spacings}"
            )
        if self.set_windows is not None:
            object.__setattr__(self, "set_windows", _set_windows(self.set_windows))
        if not self.plane_max_relief_ratio >= 0:
            raise ValueError(
                "SegmentConfig.plane_max_relief_ratio must be >= 0, got "
                f"{self.plane_max_relief_ratio}"
            )
        if not 0 <= self.split_normal_max_deg <= 90:
            raise ValueError(
                "SegmentConfig.split_normal_max_deg must be in [0, 90], got "
                f"{self.split_normal_max_deg}"
            )
        if not self.roughness_min_snr >= 0:
            raise ValueError(
                f"SegmentConfig.roughness_min_snr must be >= 0, got {self.roughness_min_snr}"
            )
        if not self.curved_merge_max_deg >= 0:
            raise ValueError(
                f"SegmentConfig.curved_merge_max_deg must be >= 0, got {self.curved_merge_max_deg}"
            )
        if self.min_plane_points < 3:
            raise ValueError(
                f"SegmentConfig.min_plane_points must be >= 3, got {self.min_plane_points}"
            )


def _set_windows(windows) -> tuple | None:
    """``set_windows`` as a tuple of (dip, dip_direction, cone_deg) float triples, from
    mappings (``{dip, dip_direction, cone_deg}``, as in config.yaml) or triples; an empty
    list is None (automatic sets). ValueError naming the window for a bad one."""
    out = []
    for i, w in enumerate(windows):
        try:
            if isinstance(w, Mapping):
                extra = set(w) - {"dip", "dip_direction", "cone_deg"}
                if extra:
                    raise ValueError(f"unknown key {sorted(extra)[0]!r}")
                w = (w["dip"], w["dip_direction"], w["cone_deg"])
            dip, dd, cone = (float(v) for v in w)
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(
                f"SegmentConfig.set_windows[{i}]: expected dip, dip_direction, cone_deg ({e})"
            ) from None
        if not (0 <= dip <= 90 and 0 <= dd < 360 and 0 < cone <= 90):
            raise ValueError(
                f"SegmentConfig.set_windows[{i}]: dip {dip:g} (0-90), dip_direction {dd:g} "
                f"(0-360), cone_deg {cone:g} (0-90] out of range"
            )
        out.append((dip, dd, cone))
    return tuple(out) or None


@dataclass(frozen=True)
class SegmentResult:
    """Output of :func:`segment_cloud` (all per-point arrays in input order).

    Attributes
    ----------
    plane_id : (N,) int32 ndarray
        Plane per input point, -1 none.
    set_id : (N,) int16 ndarray
        Set of the point's plane, -1 none.
    roi_id : (N,) int32 ndarray
        First ROI containing the point, -1 none (unguided: all -1).
    normals : (N, 3) float32 ndarray
        Local PCA normal of the point's working voxel (upward); NaN where undefined.
    planes : pandas.DataFrame
        One row per plane, columns :data:`PLANE_COLUMNS` (DESIGN.md planes.parquet).
    sets : pandas.DataFrame
        One row per set, columns :data:`SET_COLUMNS` (DESIGN.md sets.parquet +
        frequency and RQD from the total frequency).
    warnings : list of str
        Human-readable problems with the data (bad input, empty ROIs, no planes...).
    flags : dict
        ``status`` ("ok" or "empty"), ``reasons`` (list of codes such as "too_few_points",
        "collinear", "no_planar_surfaces", "no_sets", "no_planes", "nonfinite_points",
        "empty_rois"), and the parameters actually used (spacing_m, voxel_m, k, ...).
    """

    plane_id: np.ndarray
    set_id: np.ndarray
    roi_id: np.ndarray
    normals: np.ndarray
    planes: pd.DataFrame
    sets: pd.DataFrame
    warnings: list[str] = field(default_factory=list)
    flags: dict = field(default_factory=dict)

    @property
    def empty(self) -> bool:
        """True when no plane was found."""
        return len(self.planes) == 0


def roi_union(rois, n_all: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Points inside any ROI and the first ROI of each point.

    Parameters
    ----------
    rois : sequence of integer index arrays, or None (every point is active, roi_id -1)
    n_all : int
        Number of points the indices refer to.

    Returns
    -------
    active : (n_all,) bool ndarray
    roi_id : (n_all,) int32 ndarray
        First ROI containing the point, -1 none.
    empty_rois : list of int
        ROIs without points.
    """
    roi_id = np.full(n_all, -1, np.int32)
    if rois is None:
        return np.ones(n_all, bool), roi_id, []
    active = np.zeros(n_all, bool)
    empty_rois = []
    for r, idx in enumerate(rois):
        idx = np.asarray(idx)
        if idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"rois[{r}] must hold integer indices, got {idx.dtype}")
        idx = idx.astype(np.int64).ravel()
        if idx.size and (idx.min() < 0 or idx.max() >= n_all):
            raise ValueError(
                f"rois[{r}] has indices outside [0, {n_all}): {idx.min()}..{idx.max()}"
            )
        if idx.size == 0:
            empty_rois.append(r)
            continue
        free = idx[roi_id[idx] < 0]
        roi_id[free] = r
        active[idx] = True
    return active, roi_id, empty_rois


def _empty_frame(cols: dict) -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series([], dtype=t) for c, t in cols.items()})


def _robust_sigma(res: np.ndarray, lab: np.ndarray, n_lab: int) -> np.ndarray:
    """1.4826 x median |res| per label (labels >= 0; NaN for empty labels)."""
    sel = lab >= 0
    return 1.4826 * groups.group_median(np.abs(res[sel]), lab[sel], n_lab)


def _point_plane_res(p: np.ndarray, lab: np.ndarray, n: np.ndarray, d: np.ndarray) -> np.ndarray:
    """|n . p + d| of each point to its plane ``lab`` (inf where lab < 0)."""
    return groups.plane_residuals(p, lab, n, d)


def _quadric_terms(c: np.ndarray, vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Height along the frame's normal and the design matrix (1, u, v, u^2, uv, v^2) of
    centred points ``c`` in a PCA frame ``vec`` (columns: normal, minor, major axis)."""
    h, v, u = c @ vec[:, 0], c @ vec[:, 1], c @ vec[:, 2]
    return h, np.column_stack([np.ones_like(u), u, v, u * u, u * v, v * v])


def _quadric_fit(q: np.ndarray):
    """Least-squares quadratic surface h = f(u, v) of points ``q`` in their PCA frame:
    (centre, frame, 6 coefficients, largest in-plane variance)."""
    c0 = q.mean(axis=0)
    ev, vec = np.linalg.eigh(np.cov((q - c0).T, bias=True))
    h, a = _quadric_terms(q - c0, vec)
    return c0, vec, np.linalg.lstsq(a, h, rcond=None)[0], float(ev[2])


def _quadric_res(p: np.ndarray, fit) -> np.ndarray:
    """Offsets of points ``p`` from a :func:`_quadric_fit` surface along its normal."""
    c0, vec, coef, _ = fit
    h, a = _quadric_terms(p - c0, vec)
    return h - a @ coef


def _quadric_residual_var(q: np.ndarray) -> tuple[float, float]:
    """(residual variance about the least-squares quadratic surface, largest in-plane
    variance) of points ``q``: a smoothly curved sheet has the relief of its roughness
    there, not of its bend."""
    fit = _quadric_fit(q)
    return float(np.mean(_quadric_res(q, fit) ** 2)), fit[3]


class _UnionFind:
    def __init__(self, n: int):
        self.p = np.arange(n)

    def find(self, a: int) -> int:
        while self.p[a] != a:
            self.p[a] = self.p[self.p[a]]
            a = self.p[a]
        return a

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.p[max(ra, rb)] = min(ra, rb)


class _WavyContinuation:
    """Merge test for touching exposures of one wavy joint (working points).

    Accepts a pair whose contact is continuous (median offset along the pair's mean
    normal across the contact edges at most ``offset``, the exposure-graph tolerance: no
    step between parallel joints), smooth (no kink where two joints meet, :meth:`_sharp`)
    and whose union of the current merge groups stays planar: noise-corrected relief /
    extent (as :func:`jointmap.segment.planes.relief_ratio`, working-set noise
    ``sigma_w``) at most ``max_ratio``.

    With ``curved`` (pieces beyond the coplanar gate, ``curved_merge_max_deg``) the kink
    test is stricter, the union's pieces stay within ``max_bend_deg`` of each other
    (``normals``: the pieces' normals), and the relief is measured about the union's
    least-squares quadratic surface instead of its plane: a cylindrical sheet of radius R
    bent over a length L has a relief RMS of about L^2 / (27 R) about its plane (it would
    pass only up to L / R ~ 0.23 at 0.015, a 13 deg arc), but only its roughness about a
    quadric; broken rock has no smooth second-order shape. :func:`segment_cloud` then
    measures such a plane's carry-back band and its non-planar test about its quadric too.
    """

    def __init__(
        self, w, wl, n_pl, edges, r_conn, sigma_w, *, max_ratio, normals=None, max_bend_deg=90.0
    ):
        self.w, self.near_m = w, 4.0 * r_conn
        self.normals, self.cos_bend = normals, np.cos(np.radians(max_bend_deg))
        self.sigma_w, self.max_ratio = sigma_w, max_ratio
        ei, ej = edges  # contact edges: neighbours within r_conn with different labels
        la, lb = wl[ei], wl[ej]
        key = np.minimum(la, lb) * n_pl + np.maximum(la, lb)
        o = np.argsort(key, kind="stable")
        self.key, self.ei, self.ej, self.n_pl = key[o], ei[o], ej[o], n_pl
        o = np.argsort(wl, kind="stable")
        ls = wl[o]
        self.order = o
        self.starts = np.searchsorted(ls, np.arange(n_pl))
        self.ends = np.searchsorted(ls, np.arange(n_pl), side="right")
        self.groups: dict[int, list[int]] = {}

    def _contact_fits(self, idx, a, b):
        """Least-squares planes of each side's points within ``4 r_conn`` of the contact
        points ``idx``: (normals, centroids, summed squared standard error of the angle)
        or None when a side has too few points."""
        tree = cKDTree(self.w[np.unique(idx)])
        fits, cens, se2 = [], [], 0.0
        for lb in (a, b):
            pts = self.order[self.starts[lb] : self.ends[lb]]
            d, _ = tree.query(self.w[pts], distance_upper_bound=self.near_m)
            q = self.w[pts[np.isfinite(d)]]
            if len(q) < 10:
                return None
            ev, vec = np.linalg.eigh(np.cov(q.T, bias=True))
            if not ev[1] > 0:
                return None
            fits.append(vec[:, 0])
            cens.append(q.mean(axis=0))
            se2 += self.sigma_w**2 / (ev[1] * len(q))
        return fits, cens, se2

    def _sharp(self, idx, a, b, na, nb, nm, *, curved=False) -> bool:
        """Kink test: least-squares planes of each side's points within ``4 r_conn`` of the
        contact keep more than half the two planes' angle (beyond twice their standard
        errors), as where two joints meet; a wavy surface bends smoothly, so both sides are
        tangent to one surface at the contact.

        ``curved``: stricter, for pairs beyond the coplanar gate. A surface bending with
        one curvature turns by an angle proportional to the distance along the bend
        (the in-plane direction normal to the axis ``na x nb``), so the contact planes keep
        the share d / D of the pieces' angle, d and D the distances along the bend of the
        two contact strips' and of the two pieces' centroids; at a kink the share is 1. The
        pair is sharp when the share exceeds their geometric mean sqrt(d / D) (the midpoint
        of the two models on a log scale), and at most 1 / 2 as above.
        """
        got = self._contact_fits(idx, a, b)
        if got is None:
            return curved
        fits, cens, se2 = got
        loc = np.arccos(min(abs(float(fits[0] @ fits[1])), 1.0))
        glob = np.arccos(min(abs(float(na @ nb)), 1.0))
        share = 0.5
        if curved:
            t = np.cross(nm, np.cross(na, nb if na @ nb >= 0 else -nb))
            if not np.linalg.norm(t) > 0:
                return True
            t /= np.linalg.norm(t)
            pc = [self.w[self.order[self.starts[i] : self.ends[i]]].mean(axis=0) for i in (a, b)]
            big_d = abs(float((pc[1] - pc[0]) @ t))
            small_d = abs(float((cens[1] - cens[0]) @ t))
            share = min(share, np.sqrt(small_d / big_d)) if big_d > 0 else share
        return bool(loc > share * glob + 2.0 * np.sqrt(se2))

    def join(self, ra: int, rb: int) -> None:
        """Record the union of merge groups ``ra`` and ``rb`` (roots; the new root is the
        smaller, as in :class:`_UnionFind`)."""
        if ra != rb:
            self.groups[min(ra, rb)] = self.groups.pop(ra, [ra]) + self.groups.pop(rb, [rb])

    def _members(self, root):
        labs = self.groups.get(root, [root])
        idx = np.concatenate([self.order[self.starts[i] : self.ends[i]] for i in labs])
        return idx[:: max(1, len(idx) // 20000)]

    def accept(self, a, b, na, nb, offset, uf, *, curved=False) -> bool:
        k = a * self.n_pl + b
        s, e = np.searchsorted(self.key, k), np.searchsorted(self.key, k, side="right")
        if e - s < 3:
            return False
        nm = na + (nb if na @ nb >= 0 else -nb)
        nm = nm / np.linalg.norm(nm)
        step = np.abs((self.w[self.ej[s:e]] - self.w[self.ei[s:e]]) @ nm)
        if np.median(step) > offset:
            return False
        idx = np.concatenate([self.ei[s:e], self.ej[s:e]])
        if self._sharp(idx, a, b, na, nb, nm, curved=curved):
            return False
        q = self.w[np.concatenate([self._members(uf.find(a)), self._members(uf.find(b))])]
        if curved:
            if self.normals is not None:
                # the union bends at most max_bend_deg: its pieces' normals
                labs = self.groups.get(uf.find(a), [uf.find(a)])
                labs = labs + self.groups.get(uf.find(b), [uf.find(b)])
                nl = self.normals[labs]
                if np.abs(nl @ nl.T).min() < self.cos_bend:
                    return False
            # relief about the union's quadratic surface: a curved sheet's relief is its
            # roughness, not its bend (broken rock has no smooth second-order shape)
            r2, e2 = _quadric_residual_var(q)
            relief = np.sqrt(max(r2 - self.sigma_w**2, 0.0))
            return bool(e2 > 0 and relief / (2.0 * np.sqrt(e2)) <= self.max_ratio)
        ev = np.linalg.eigvalsh(np.cov(q.T, bias=True))
        relief = np.sqrt(max(ev[0] - self.sigma_w**2, 0.0))
        return bool(ev[2] > 0 and relief / (2.0 * np.sqrt(ev[2])) <= self.max_ratio)


def _union_coplanar(xyz, ia, ib, tol) -> bool:
    """True when the least-squares plane of two point groups (each thinned to about 5000
    points) keeps more than 90 % of each group within ``tol``: the merge test of touching
    coplanar pieces."""
    ia = ia[:: max(1, len(ia) // 5000)]
    ib = ib[:: max(1, len(ib) // 5000)]
    f = fit_plane_lsq(xyz[np.concatenate([ia, ib])])
    if f is None:
        return False
    ra = np.abs(xyz[ia] @ f.normal + f.d)
    rb = np.abs(xyz[ib] @ f.normal + f.d)
    return bool(np.mean(ra <= tol) > 0.9 and np.mean(rb <= tol) > 0.9)


def _curvature_threshold(curvature, finite, cfg) -> float:
    """Planarity threshold on the change of curvature: max(curvature_max, 2 x the median),
    at most 0.1."""
    med = 2.0 * np.nanmedian(curvature[finite]) if finite.any() else 0.0
    return float(min(max(cfg.curvature_max, med), 0.1))


def _merge_coplanar_pairs(p, lab, pn, pd_, band, pairs, max_angle_deg):
    """Merge plane pairs within ``max_angle_deg`` whose union's least-squares plane keeps
    90 % of each side's points within the wider band; returns (labels, merges)."""
    if len(pairs) == 0:
        return lab, 0
    uf = _UnionFind(len(pn))
    cos_m = np.cos(np.radians(max_angle_deg))
    order = np.argsort(lab, kind="stable")
    ls = lab[order]
    n_m = 0
    for a, b in pairs:
        a, b = int(a), int(b)
        if uf.find(a) == uf.find(b) or not (np.isfinite(pn[a, 0]) and np.isfinite(pn[b, 0])):
            continue
        if abs(pn[a] @ pn[b]) < cos_m:
            continue
        ia = order[np.searchsorted(ls, a) : np.searchsorted(ls, a, side="right")]
        ib = order[np.searchsorted(ls, b) : np.searchsorted(ls, b, side="right")]
        if _union_coplanar(p, ia, ib, max(band[a], band[b])):
            uf.union(a, b)
            n_m += 1
    if n_m:
        root = np.array([uf.find(i) for i in range(len(pn))])
        lab = np.where(lab >= 0, root[np.maximum(lab, 0)], -1)
    return lab, n_m


def _scatter_cos(nq: np.ndarray, nrm: np.ndarray, cfg) -> float:
    """Cosine of the normal-agreement angle that a plane's own normal scatter asks for:
    ``plane_normal_scatter_factor`` x the median angle between the normals ``nq`` (of the
    plane's MSAC inliers) and ``nrm``, at most ``plane_normal_adaptive_max_deg`` (1.0,
    no widening, when disabled or with fewer than 3 normals)."""
    if not cfg.plane_normal_scatter_factor > 0 or len(nq) < 3:
        return 1.0
    c = np.clip(np.abs(np.nan_to_num(nq) @ nrm), 0.0, 1.0)
    q25, med_deg, q75 = np.degrees(np.arccos(np.percentile(c, [75.0, 50.0, 25.0])))
    # scatter, not a second surface: the angles of noisy normals about the plane's follow
    # a Rayleigh law (quartile ratio 0.455); points of another surface inside the band (an
    # edge, a groove's flanks) add a separate mode and the ratio falls
    if not q25 >= 0.3 * q75:
        return 1.0
    deg = min(cfg.plane_normal_scatter_factor * med_deg, cfg.plane_normal_adaptive_max_deg)
    return float(np.cos(np.radians(deg)))


def _extract_plane(w, normals, rest, *, thr, band_max, cos_agree, cfg, rng):
    """Dominant plane of the working points ``rest``: MSAC, then least squares on points
    within a band that adapts to the plane's own scatter (waviness, noise).

    The band is ``band_sigma`` x 1.4826 MAD of the residuals of the points inside a window
    of twice the current band whose local normal agrees with the plane, so that points of
    other surfaces in the exposure do not inflate it; the agreement angle is
    ``plane_normal_max_deg``, widened to the plane's own normal scatter
    (:func:`_scatter_cos`). Returns (normal, d, band, inlier indices) or None.
    """
    q = w[rest]
    fit = fit_plane_msac(q, threshold_m=thr, n_trials=cfg.ransac_trials, rng=rng)
    if fit is None:
        return None
    nrm, dd = fit.normal, fit.d
    nq = normals[rest]
    band = thr
    cos_agree = min(cos_agree, _scatter_cos(nq[np.abs(q @ nrm + dd) <= thr], nrm, cfg))
    for _ in range(6):
        res = np.abs(q @ nrm + dd)
        agree = ~(np.abs(np.nan_to_num(nq) @ nrm) < cos_agree)
        win = agree & (res <= 2.0 * band)
        if win.sum() < 3:
            break
        new = float(np.clip(cfg.band_sigma * 1.4826 * np.median(res[win]), thr, band_max))
        f2 = fit_plane_lsq(q[agree & (res <= new)])
        if f2 is None:
            break
        nrm, dd = f2.normal, f2.d
        if abs(new - band) < 0.02 * band:
            band = new
            break
        band = new
    res = np.abs(q @ nrm + dd)
    agree = ~(np.abs(np.nan_to_num(nq) @ nrm) < cos_agree)
    inl = rest[agree & (res <= band)]
    if len(inl) < 3:
        return None
    return nrm, float(dd), band, inl


def density_scale(knn_dist_m: np.ndarray, n_ref: int = 4) -> np.ndarray:
    """Local sparsity of each point, max(1, l_i / median l), with l_i the mean distance to
    its ``n_ref`` nearest neighbours: 1 where the points are at least as dense as the
    median, l_i / median l where they are sparser. Distances divided by it are in local
    point spacings there, so one connection radius serves a cloud whose density varies
    with range and incidence (TLS: as 1 / (r^2 cos i))."""
    d = np.asarray(knn_dist_m)
    m = min(n_ref, d.shape[1] - 1) if d.ndim == 2 else 0
    out = np.ones(len(d))
    if m < 1 or len(d) == 0:
        return out
    loc = d[:, 1 : m + 1].astype(np.float64).mean(axis=1)
    ok = np.isfinite(loc) & (loc > 0)
    if not ok.any():
        return out
    return np.maximum(1.0, np.where(ok, loc, 0.0) / float(np.median(loc[ok])))


def _connected_parts(idx, knn_idx, knn_dist, radius_m, m):
    """Split working points ``idx`` into connected parts of the k-NN graph (edges <= radius)."""
    if len(idx) == 0:
        return []
    loc = np.full(m, -1, np.int64)
    loc[idx] = np.arange(len(idx))
    nb = knn_idx[idx, 1:]
    ok = (loc[nb] >= 0) & (knn_dist[idx, 1:] <= radius_m)
    r = np.repeat(np.arange(len(idx)), nb.shape[1])[ok.ravel()]
    c = loc[nb][ok]
    g = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(len(idx), len(idx)))
    nc, lab = connected_components(g, directed=False)
    if nc == 1:
        return [idx]
    o = np.argsort(lab, kind="stable")
    cuts = np.flatnonzero(np.diff(lab[o])) + 1
    return [idx[part] for part in np.split(o, cuts)]


def joint_pole_weights(
    normals: np.ndarray,
    centroids_m: np.ndarray,
    rms_m: np.ndarray,
    extent_m: np.ndarray,
    *,
    max_angle_deg: float,
) -> np.ndarray:
    """Pole weights that count each joint once: 1 / (number of planes of its joint).

    Coplanar planes (:func:`jointmap.params.spacing.joint_groups`, tolerances from each
    plane's fit RMS and extent) are exposures of one discontinuity; on a field stereonet a
    persistent joint seen in several places is one measurement, not several, so its
    exposures share one unit of weight and a joint with many exposures does not form a
    spurious density peak of its own.
    """
    from jointmap.params.spacing import joint_groups

    n = np.asarray(normals, float)
    w = np.ones(len(n))
    ok = np.isfinite(n[:, 0]) if len(n) else np.zeros(0, bool)
    if ok.sum() < 2:
        return w
    lab = joint_groups(
        np.asarray(centroids_m, float)[ok],
        n[ok],
        np.asarray(rms_m, float)[ok],
        np.asarray(extent_m, float)[ok],
        max_angle_deg=max_angle_deg,
    )
    w[ok] = 1.0 / np.bincount(lab)[lab]
    return w


def plane_level_sets(
    normals: np.ndarray,
    counts: np.ndarray,
    cfg: SegmentConfig,
    *,
    joint_weights: np.ndarray | None = None,
) -> np.ndarray:
    """Sets of planes from the plane poles (weights ``cfg.plane_pole_weight``, times
    ``joint_weights`` where given: :func:`joint_pole_weights`).

    With ``cfg.plane_set_mixture`` (default) every density mode
    (:func:`jointmap.segment.sets.find_sets`) seeds a mixture of axial Fisher
    distributions with a uniform background; modes are merged by the Bayesian information
    criterion (:func:`jointmap.segment.sets.merge_set_mixture`); each plane joins its most
    probable component, unset only where the background is more probable and it lies
    beyond ``plane_assign_max_deg`` of that component's mean; the planes of a component
    under ``plane_min_set_share`` or ``plane_min_set_planes`` are unset (too few joints
    for a set; the component stays in the mixture, so the other sets do not widen to
    take them in). Otherwise each plane joins the nearest mode within
    ``plane_assign_max_deg``, the means refined to the weighted axial means of their
    members (:func:`jointmap.segment.sets.refine_sets`).

    Returns
    -------
    (P,) int64 ndarray
        Set per plane (0 = largest set), -1 none.
    """
    normals = np.asarray(normals, float)
    out = np.full(len(normals), -1, np.int64)
    ok = np.isfinite(normals[:, 0]) if len(normals) else np.zeros(0, bool)
    if not ok.any():
        return out
    wts = (
        np.sqrt(np.asarray(counts, float)[ok])
        if cfg.plane_pole_weight == "sqrt"
        else np.ones(int(ok.sum()))
    )
    if joint_weights is not None:
        joint_weights = np.asarray(joint_weights, float)
        wts = wts * joint_weights[ok]
    mixture = cfg.plane_set_mixture
    # with the mixture every density mode is a candidate (it merges the modes of one broad
    # set and applies the share and plane-count tests itself)
    model = find_sets(
        normals[ok],
        kde_cone_deg=cfg.plane_kde_cone_deg,
        peak_separation_deg=cfg.plane_peak_separation_deg,
        min_set_share=1e-9 if mixture else cfg.plane_min_set_share,
        assign_max_deg=cfg.plane_assign_max_deg,
        max_sets=cfg.max_sets,
        rng=cfg.seed,
        weights=wts,
        min_peak_share=cfg.plane_min_peak_share,
        min_set_count=0.0 if mixture else cfg.plane_min_set_planes,
    )
    if not mixture:
        if len(model.means):
            lab, _means = refine_sets(
                normals[ok], model.means, assign_max_deg=cfg.plane_assign_max_deg, weights=wts
            )
            out[ok] = lab.astype(np.int64)
        return out
    seeds = model.means
    if not len(seeds):
        return out
    n_ok = normals[ok] / np.linalg.norm(normals[ok], axis=1, keepdims=True)
    # the mixture's sample size (BIC) and the plane count test are in joints (planes where
    # no joint weights are given), whatever the pole weighting
    units = float(np.sum(joint_weights[ok])) if joint_weights is not None else float(ok.sum())
    wts = wts / wts.sum() * units
    kw = {
        "kappa_max": cfg.plane_set_kappa_max,
        "background_min": cfg.plane_set_background_min,
        "background_max": cfg.plane_set_background_max,
    }
    mix = merge_set_mixture(n_ok, seeds, weights=wts, **kw)
    lab = mixture_labels(n_ok, mix, min_radius_deg=cfg.plane_assign_max_deg)
    count = np.bincount(lab[lab >= 0], weights=wts[lab >= 0], minlength=len(mix.means))
    share = count / wts.sum()
    keep = (share >= cfg.plane_min_set_share - 1e-9) & (count >= cfg.plane_min_set_planes - 1e-9)
    if not keep.any():
        return out
    # a component too small to be a set stays in the mixture, its planes unset: refitted
    # without it, a neighbouring set would widen to take them in, tens of degrees off
    lab = np.where((lab >= 0) & keep[np.maximum(lab, 0)], lab, -1)
    count = np.where(keep, count, 0.0)
    order = np.argsort(-count, kind="stable")
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    out[ok] = np.where(lab >= 0, rank[np.maximum(lab, 0)], -1)
    return out


def sets_in_plane_order(
    pn, cntp, cfg, flags: dict, warn: list, *, cen=None, rms=None, spacing_m=None
):
    """Sets from the planes' poles (:func:`plane_level_sets`) and the plane order used in
    the outputs: by set (unset last), then by size. Returns ``(set per plane in the new
    order, srt, re)`` with ``new = old[srt]`` and ``re[old_id] = new_id``; records
    ``n_sets`` (and a ``no_sets`` reason and warning) in ``flags`` / ``warn``. With the
    planes' centroids ``cen``, fit RMS ``rms`` and the point spacing, each joint (coplanar
    planes) weighs once (:func:`joint_pole_weights`, extent ~ sqrt(points) x spacing)."""
    jw = None
    if (
        not cfg.set_windows
        and cen is not None
        and rms is not None
        and spacing_m is not None
        and len(pn) > 1
    ):
        ext = np.sqrt(np.maximum(np.asarray(cntp, float), 1.0)) * float(spacing_m)
        jw = joint_pole_weights(pn, cen, rms, ext, max_angle_deg=cfg.merge_angle_deg)
        flags["n_joints_for_sets"] = int(round(float(jw[np.isfinite(jw)].sum())))
    if cfg.set_windows:
        # the user's set windows replace the automatic grouping (set i = window i)
        psets = window_sets(pn, cfg.set_windows)
        counts = np.bincount(psets[psets >= 0], minlength=len(cfg.set_windows))
        flags["set_source"] = "windows"
        flags["n_sets"] = int((counts > 0).sum())
        for i in np.flatnonzero(counts == 0):
            dip, dd, cone = cfg.set_windows[i]
            msg = f"set window {i} ({dip:g}/{dd:g}, cone {cone:g} deg) holds no plane"
            logger.warning(msg)
            warn.append(msg)
    else:
        psets = plane_level_sets(pn, cntp, cfg, joint_weights=jw)
        flags["set_source"] = "automatic"
        flags["n_sets"] = int(psets.max()) + 1 if len(psets) and psets.max() >= 0 else 0
    if flags["n_sets"] == 0:
        flags["reasons"].append("no_sets")
        warn.append("no orientation set found among the plane normals")
    srt = np.lexsort((-cntp, np.where(psets < 0, 10**6, psets)))
    re = np.empty(len(srt), np.int64)
    re[srt] = np.arange(len(srt))
    return psets[srt], srt, re


def segment_cloud(
    xyz: np.ndarray,
    *,
    rois: Sequence[np.ndarray] | None = None,
    config: SegmentConfig | None = None,
    spacing_m: float | None = None,
    points_per_voxel: float | None = None,
) -> SegmentResult:
    """Segment discontinuity planes and measure their parameters.

    Parameters
    ----------
    xyz : (N, 3) float64 ndarray
        Input points in the world frame (x = E, y = N, z = up, metres; UTM offsets are
        fine). Non-finite rows are ignored (flagged) and get -1.
    rois : sequence of (n_i,) int ndarrays, optional
        ROI-guided mode: indices into ``xyz`` of each ROI's points. Only points in at least
        one ROI are segmented (the union, so overlapping ROIs do not duplicate planes);
        every plane gets the ROI holding most of its points. None: unguided, whole cloud
        (same code path with one ROI of all points, roi_id -1).
    config : SegmentConfig, optional
    spacing_m : float, optional
        Median point spacing, metres; estimated when None.
    points_per_voxel : float, optional
        Input points per working point at the unenlarged voxel
        (:attr:`jointmap.segment.normals.WorkingSet.points_per_voxel`), which sizes the
        smallest exposure; measured when None. A tile of a larger cloud passes the whole
        cloud's, so that tiles and the untiled run admit the same smallest plane.

    Returns
    -------
    SegmentResult
        Never raises for bad data (too few points, collinear or duplicated points, empty
        ROIs, no planar surfaces): the result is then empty, ``flags["status"] ==
        "empty"``, with the reason in ``flags["reasons"]`` and ``warnings``.

    Raises
    ------
    ValueError
        If ``xyz`` is not (N, 3), an ROI index is out of range, or ``spacing_m`` or
        ``points_per_voxel`` <= 0.
    """
    cfg = config or SegmentConfig()
    t0 = time.perf_counter()
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must have shape (N, 3), got {xyz.shape}")
    if points_per_voxel is not None and not points_per_voxel > 0:
        raise ValueError(f"points_per_voxel must be > 0, got {points_per_voxel}")
    if spacing_m is not None and not spacing_m > 0:
        raise ValueError(f"spacing_m must be > 0, got {spacing_m}")
    xyz = xyz.astype(np.float64, copy=False)
    n_all = len(xyz)
    plane_id = np.full(n_all, -1, np.int32)
    set_id = np.full(n_all, -1, np.int16)
    roi_id = np.full(n_all, -1, np.int32)
    normals_out = np.full((n_all, 3), np.nan, np.float32)
    warn: list[str] = []
    flags: dict = {"status": "ok", "reasons": [], "config": asdict(cfg), "n_input": n_all}

    def finish(planes=None, sets=None) -> SegmentResult:
        planes = _empty_frame(PLANE_COLUMNS) if planes is None else planes
        sets = _empty_frame(SET_COLUMNS) if sets is None else sets
        if len(planes) == 0:
            flags["status"] = "empty"
            if not flags["reasons"]:
                flags["reasons"].append("no_planes")
                warn.append("no plane passed the size and fit criteria")
        flags["wall_s"] = time.perf_counter() - t0
        for w_ in warn:
            logger.warning(w_)
        logger.info(
            "segment_cloud: %d points -> %d planes, %d sets in %.1f s (status %s)",
            n_all,
            len(planes),
            len(sets),
            flags["wall_s"],
            flags["status"],
        )
        return SegmentResult(plane_id, set_id, roi_id, normals_out, planes, sets, warn, flags)

    def fail(code: str, msg: str) -> SegmentResult:
        flags["reasons"].append(code)
        warn.append(msg)
        return finish()

    # ---- active points (ROI union), finite coordinates -------------------------------
    active, roi_id, empty_rois = roi_union(rois, n_all)
    if empty_rois:
        flags["reasons"].append("empty_rois")
        flags["empty_rois"] = empty_rois
        warn.append(f"{len(empty_rois)} ROI(s) without points: {empty_rois[:20]}")
    finite = np.isfinite(xyz).all(axis=1)
    if (~finite).any():
        flags["reasons"].append("nonfinite_points")
        warn.append(f"{int((~finite).sum())} points with non-finite coordinates ignored")
    act = np.flatnonzero(active & finite)
    flags["n_active"] = len(act)
    if len(act) < cfg.min_points:
        return fail(
            "too_few_points",
            f"{len(act)} valid points to segment, need at least min_points={cfg.min_points}",
        )
    origin = np.array([np.median(xyz[act, a]) for a in range(3)])  # per column: faster
    flags["origin"] = origin.tolist()
    p = xyz[act] - origin
    # ---- degenerate geometry ---------------------------------------------------------
    ev = np.linalg.eigvalsh(np.cov(p[:: max(1, len(p) // 200_000)].T))
    if not ev[2] > 0:
        return fail("duplicated", "all points coincide (duplicated)")
    if ev[1] < 1e-10 * ev[2]:
        return fail("collinear", "all points are collinear: no plane can be defined")
    sp = spacing_m if spacing_m is not None else median_spacing_m(p, rng=cfg.seed)
    if not (np.isfinite(sp) and sp > 0):
        return fail("duplicated", "point spacing is zero or undefined (duplicated points)")
    flags["spacing_m"] = sp
    # ---- 1. working set --------------------------------------------------------------
    ws = working_set(p, sp, voxel_spacings=cfg.voxel_spacings, max_points=cfg.max_working_points)
    w, inv, voxel = ws.xyz, ws.inverse, ws.voxel_m
    s_w = max(voxel, sp)
    k = int(np.clip(round(np.pi * (cfg.normal_radius_spacings * sp / s_w) ** 2), 10, 48))
    flags.update(voxel_m=voxel, n_working=len(w), k=k)
    logger.info(
        "working set: %d -> %d points (voxel %.4f m, spacing %.4f m), k=%d",
        len(p),
        len(w),
        voxel,
        sp,
        k,
    )
    if len(w) < 30:
        return fail("too_few_points", f"only {len(w)} working points after thinning")
    # ---- 2. normals ------------------------------------------------------------------
    geo = local_geometry(w, k=k)
    n_shift = int(round(cfg.normal_shift_share * k))
    # non-planar points before any shift: they mark crossing surfaces (split_at_barriers)
    fin0 = np.isfinite(geo.normals[:, 0])
    c0 = _curvature_threshold(geo.curvature, fin0, cfg)
    flat0 = fin0 & (geo.curvature <= c0)
    if n_shift > 1:
        # points next to an edge: the normal of a less curved neighbourhood that holds them
        geo = shift_neighbourhoods(w, geo, n_shift=n_shift, only=~flat0, max_curvature=c0)
        flags["n_shifted_normals"] = int((~flat0).sum())
    normals_out[act] = geo.normals[inv].astype(np.float32)
    fin_n = np.isfinite(geo.normals[:, 0])
    curv = geo.curvature
    cthr = _curvature_threshold(curv, fin_n, cfg)
    planar = fin_n & (curv <= cthr)
    flags.update(curvature_threshold=cthr, n_planar_working=int(planar.sum()))
    if planar.sum() < max(30, 0.01 * len(w)):
        return fail(
            "no_planar_surfaces",
            f"only {int(planar.sum())} of {len(w)} working points lie on locally planar surfaces",
        )
    sigma_w = float(np.nanmedian(geo.sigma_m[planar]))
    # neighbour-graph distances in units of the local point spacing: where the working
    # set is sparser than its median (far from the scanner, grazing incidence), edges
    # are measured against the local spacing, so that the connection radii (r_conn,
    # r_part) keep the same meaning in neighbourhoods of 1 and of 3 x the median spacing
    sparsity_w = density_scale(geo.knn_dist_m)
    knn_conn = (geo.knn_dist_m / sparsity_w[:, None]).astype(geo.knn_dist_m.dtype)
    flags["sigma_working_m"] = sigma_w
    # ---- 3. exposures on the working set (set-agnostic) -------------------------------
    # Planes are found without set labels, so recall does not depend on set detection;
    # sets are found afterwards on the planes' normals (step 5).
    r_conn = cfg.connect_spacings * s_w
    offset = max(4.0 * sigma_w, 0.25 * s_w)
    glab = np.where(planar, 0, -2).astype(np.int64)
    comp = connected_exposures(
        w,
        geo.normals,
        glab,
        geo.knn_idx,
        knn_conn,
        radius_m=r_conn,
        max_angle_deg=cfg.edge_angle_deg,
        max_offset_m=offset,
    )
    # smallest exposure in working points: half of min_plane_points at the thinning of
    # an unenlarged voxel, so that where max_working_points thinned a dense cloud harder,
    # the working set does not admit smaller (noisier, more often broken-rock) planes
    min_work = max(10, int(0.5 * cfg.min_plane_points / (points_per_voxel or ws.points_per_voxel)))
    sizes = np.bincount(comp[comp >= 0]) if (comp >= 0).any() else np.zeros(0, int)
    big = np.flatnonzero(sizes >= min_work)
    thr = cfg.ransac_distance_m or max(3.0 * sigma_w, 0.25 * sp)
    band_max = cfg.band_max_spacings * sp
    flags.update(
        ransac_distance_m=thr, n_components=int(len(sizes)), n_candidate_components=int(len(big))
    )
    logger.info(
        "%d exposures, %d with >= %d working points; MSAC distance %.4f m",
        len(sizes),
        len(big),
        min_work,
        thr,
    )
    # ---- 4. planes: sequential robust extraction inside each exposure ------------------
    rng = np.random.default_rng(cfg.seed)
    order = np.argsort(comp, kind="stable")
    cs = comp[order]
    starts = np.searchsorted(cs, big)
    ends = np.searchsorted(cs, big, side="right")
    wl = np.full(len(w), -1, np.int64)
    pn, pd_, pband = [], [], []
    cos_agree = np.cos(np.radians(cfg.plane_normal_max_deg))
    r_part = cfg.part_connect_spacings * s_w
    for j in range(len(big)):
        if j and j % 200 == 0:
            logger.info("fitting exposure %d / %d", j, len(big))
        rest = order[starts[j] : ends[j]]
        misses = 0
        for _ in range(cfg.max_planes_per_exposure):
            if len(rest) < min_work or misses >= 3:
                break
            got = _extract_plane(
                w,
                geo.normals,
                rest,
                thr=thr,
                band_max=band_max,
                cos_agree=cos_agree,
                cfg=cfg,
                rng=rng,
            )
            if got is None:
                misses += 1
                continue
            nrm, dd, band, inl = got
            parts = _connected_parts(inl, geo.knn_idx, knn_conn, r_part, len(w))
            n_new = 0
            for part in parts:
                if len(part) < min_work:
                    continue
                wl[part] = len(pn)
                pn.append(nrm)
                pd_.append(dd)
                pband.append(band)
                n_new += 1
            misses = 0 if n_new else misses + 1
            rest = np.setdiff1d(rest, inl, assume_unique=True)
    if not pn:
        return fail("no_planes", "no planar exposure large enough was found")
    pn, pd_, pband = np.array(pn), np.array(pd_), np.array(pband)
    nrm_planar = np.where(planar[:, None], geo.normals, np.nan)
    n_iter = int(np.ceil(cfg.normal_radius_spacings * sp / s_w)) + 2
    wl = grow_labels(
        w,
        wl,
        pn,
        pd_,
        pband,
        geo.knn_idx,
        knn_conn,
        radius_m=r_conn,
        n_iter=n_iter,
        normals=nrm_planar,
        max_angle_deg=cfg.plane_normal_max_deg,
    )
    # ---- merge touching coplanar exposures --------------------------------------------
    n_pl = len(pn)
    pn, pd_, cen, rms, cntp = moments_fit(w, wl, n_pl)
    edges = contact_edges(wl, geo.knn_idx, knn_conn, radius_m=r_conn)
    pairs = touching_pairs(wl, *edges)
    uf = _UnionFind(n_pl)
    cos_m = np.cos(np.radians(cfg.merge_angle_deg))
    n_merged = n_wavy = 0
    wavy = (
        _WavyContinuation(
            w,
            wl,
            n_pl,
            edges,
            r_conn,
            sigma_w,
            max_ratio=cfg.plane_max_relief_ratio,
            normals=pn.copy(),
            max_bend_deg=cfg.curved_merge_max_deg,
        )
        if cfg.plane_max_relief_ratio > 0 and len(pairs)
        else None
    )
    for a, b in pairs:
        if not (np.isfinite(pn[a, 0]) and np.isfinite(pn[b, 0])):
            continue
        if abs(pn[a] @ pn[b]) < cos_m:
            continue
        tol = max(pband[a], pband[b])
        near = not (
            abs(pn[a] @ cen[b] + pd_[a]) > 2 * tol and abs(pn[b] @ cen[a] + pd_[b]) > 2 * tol
        )
        ok = near and _union_coplanar(w, np.flatnonzero(wl == a), np.flatnonzero(wl == b), tol)
        if not ok and wavy is not None and uf.find(int(a)) != uf.find(int(b)):
            # a wavy joint's touching pieces: continuous across the contact, and the
            # union is still planar for its extent (relief ratio)
            ok = wavy.accept(int(a), int(b), pn[a], pn[b], offset, uf)
            n_wavy += int(ok)
        if ok:
            if wavy is not None:
                wavy.join(uf.find(int(a)), uf.find(int(b)))
            uf.union(int(a), int(b))
            n_merged += 1
    cos_c = np.cos(np.radians(cfg.curved_merge_max_deg))
    n_curved = 0
    curved_src = np.zeros(n_pl, bool)
    if wavy is not None and cfg.curved_merge_max_deg > cfg.merge_angle_deg:
        # a curved joint's touching pieces, beyond the coplanar gate: after all coplanar
        # merges, so that each test sees the whole groups
        for a, b in pairs:
            a, b = int(a), int(b)
            if not (np.isfinite(pn[a, 0]) and np.isfinite(pn[b, 0])):
                continue
            c = abs(pn[a] @ pn[b])
            if not cos_c <= c < cos_m or uf.find(a) == uf.find(b):
                continue
            if wavy.accept(a, b, pn[a], pn[b], offset, uf, curved=True):
                wavy.join(uf.find(a), uf.find(b))
                uf.union(a, b)
                curved_src[[a, b]] = True
                n_merged += 1
                n_curved += 1
    flags["n_merged_wavy"] = n_wavy
    flags["n_merged_curved"] = n_curved
    root = np.array([uf.find(i) for i in range(n_pl)])
    _, remap = np.unique(root, return_inverse=True)
    remap = remap.ravel()
    wl = np.where(wl >= 0, remap[np.maximum(wl, 0)], -1)
    n_pl = int(remap.max()) + 1
    pband = np.array([pband[remap == i].max() for i in range(n_pl)])
    curved_pl = np.zeros(n_pl, bool)  # merged from the pieces of one curved joint
    curved_pl[remap[curved_src]] = True
    pn, pd_, cen, rms, cntp = moments_fit(w, wl, n_pl)
    flags["n_merged"] = n_merged
    logger.info("merged %d touching coplanar pairs -> %d planes", n_merged, n_pl)
    if cfg.split_at_crossings:
        # separate exposures of one joint plane that a crossing surface divides
        wl, parent = split_at_barriers(
            w,
            wl,
            n_pl,
            geo.knn_idx,
            knn_conn,
            (wl >= 0) | ~flat0,
            radius_m=r_conn,
            min_size=min_work,
        )
        flags["n_split_at_crossings"] = len(parent)
        if len(parent):
            n_pl += len(parent)
            pband, curved_pl = _with_parents(parent, pband, curved_pl)
            pn, pd_, cen, rms, cntp = moments_fit(w, wl, n_pl)
    # ---- carry back to all points ------------------------------------------------------
    lab = wl[inv]
    p_sparsity = sparsity_w[inv]
    ok_pl = np.isfinite(pn[:, 0])
    pn = np.where(ok_pl[:, None], pn, 0.0)
    pd_ = np.where(ok_pl, pd_, np.inf)
    band_f = np.full(n_pl, thr)
    # a curved joint's plane: offsets from its quadratic surface (fitted on its working
    # points), so that the band test keeps the ends that bend away from the plane
    quad = {}
    for i in np.flatnonzero(curved_pl):
        qi = w[wl == i]
        if len(qi) >= 12:
            quad[int(i)] = _quadric_fit(qi)

    def carry_res():
        r = _point_plane_res(p, lab, pn, pd_)
        if quad:
            on = np.flatnonzero(np.isin(lab, list(quad)))  # one pass over the points
            for i, fit in quad.items():
                sel = on[lab[on] == i]
                r[sel] = np.abs(_quadric_res(p[sel], fit))
        return r

    for _ in range(2):
        res = carry_res()
        sig = _robust_sigma(np.where(np.isfinite(res), res, 0.0), lab, n_pl)
        band_f = np.clip(cfg.band_sigma * np.nan_to_num(sig, nan=thr), thr, band_max)
        res = carry_res()
        lab = np.where(res <= band_f[np.maximum(lab, 0)], lab, -1)
        # points that failed (or had no plane): try the planes of neighbouring voxels
        fail_idx = np.flatnonzero(lab < 0)
        kk = min(8, geo.knn_idx.shape[1])
        for s in range(0, len(fail_idx), 1_000_000):
            fi = fail_idx[s : s + 1_000_000]
            nb = geo.knn_idx[inv[fi], :kk]
            cand = wl[nb]
            csafe = np.maximum(cand, 0)
            near = np.linalg.norm(w[nb] - p[fi][:, None, :], axis=2) <= r_conn
            dist = np.abs(np.einsum("nkj,nj->nk", pn[csafe], p[fi]) + pd_[csafe])
            dist = np.where((cand >= 0) & near & (dist <= band_f[csafe]), dist, np.inf)
            best = np.argmin(dist, axis=1)
            okb = np.isfinite(dist[np.arange(len(fi)), best])
            lab[fi[okb]] = cand[np.arange(len(fi)), best][okb]
        pn2, pd2, cen, rms, cntp = moments_fit(p, lab, n_pl)
        good = np.isfinite(pn2[:, 0])
        pn[good], pd_[good] = pn2[good], pd2[good]
    if rois is not None and cfg.roi_grow:
        # ---- guided: continue the planes beyond the ROIs ------------------------------
        out_idx = np.flatnonzero(~active & finite)
        if len(out_idx):
            t_g = time.perf_counter()
            g_lab, g_nrm, g_pairs, g_cnt = grow_beyond(
                w,
                wl,
                xyz[out_idx] - origin,
                pn,
                pd_,
                band_f,
                voxel_m=s_w,
                radius_m=r_conn,
                max_angle_deg=cfg.plane_normal_max_deg,
                k=k,
            )
            took = g_lab >= 0
            ext = out_idx[took]
            act = np.r_[act, ext]
            p = np.r_[p, xyz[ext] - origin]
            p_sparsity = np.r_[p_sparsity, np.ones(len(ext))]
            lab = np.r_[lab, g_lab[took]]
            normals_out[ext] = g_nrm[took].astype(np.float32)
            pn2, pd2, cen, rms, cntp = moments_fit(p, lab, n_pl)
            good = np.isfinite(pn2[:, 0])
            pn[good], pd_[good] = pn2[good], pd2[good]
            flags["n_grown_beyond_rois"] = int(len(ext))
            # pieces of one exposure that two ROIs cut apart meet where they grew
            lab, n_gm = _merge_coplanar_pairs(
                p, lab, pn, pd_, band_f, g_pairs[g_cnt >= 3], cfg.merge_angle_deg
            )
            flags["n_merged_grown"] = n_gm
            if n_gm:
                pn2, pd2, cen, rms, cntp = moments_fit(p, lab, n_pl)
                good = np.isfinite(pn2[:, 0])
                pn[good], pd_[good] = pn2[good], pd2[good]
            logger.info(
                "guided: planes grown by %d points outside the ROIs (%.1f s)",
                len(ext),
                time.perf_counter() - t_g,
            )
    lab = drop_stray_parts(p, lab, n_pl, cell_m=r_conn, cell_scale=p_sparsity)
    if cfg.split_disconnected:
        # one plane = one connected exposure, checked on the final (full-resolution) labels
        lab, parent = split_disconnected(
            p,
            lab,
            n_pl,
            radius_m=r_conn,
            cell_m=s_w,
            min_size=cfg.min_plane_points,
            scale=p_sparsity,
            connector=_normal_agrees(normals_out[act], lab, pn, cfg.split_normal_max_deg),
        )
        flags["n_split_disconnected"] = len(parent)
        if len(parent):
            n_pl += len(parent)
            band_f, curved_pl = _with_parents(parent, band_f, curved_pl)
            pn2, pd2, cen, rms, cntp = moments_fit(p, lab, n_pl)
    # ---- drop fragments and the scanned ground, renumber -------------------------------
    cntp = np.bincount(lab[lab >= 0], minlength=n_pl)
    keep = (cntp >= cfg.min_plane_points) & np.isfinite(pn2[:, 0])
    if cfg.plane_max_relief_ratio > 0:
        # non-planar patches (broken rock, rubble): relief too large for their extent. The
        # cloud's noise is the point-weighted median of the planes' in-cell scatter (rough
        # rock also scatters inside a cell; that part is relief, not noise).
        terms = relief_terms(p, lab, n_pl, cell_m=s_w)
        sig_n = cloud_noise_m(np.where(keep, terms.noise_m, np.nan), cntp)
        ratio = relief_from_terms(terms, max_noise_m=sig_n)[0]
        # a plane merged from a curved joint's pieces: relief about its quadratic surface,
        # as the curved merge measured it
        for i in np.flatnonzero(keep & curved_pl & (ratio > cfg.plane_max_relief_ratio)):
            qi = p[np.flatnonzero(lab == i)]
            r2, e2 = _quadric_residual_var(qi[:: max(1, len(qi) // 20000)])
            if e2 > 0:
                ratio[i] = np.sqrt(max(r2 - sig_n**2, 0.0)) / (2.0 * np.sqrt(e2))
        flags["noise_m"] = sig_n
        keep = _unassign(
            keep,
            keep & (ratio > cfg.plane_max_relief_ratio),
            cntp,
            flags,
            "nonplanar",
            "%d non-planar patches (relief / extent > %.3f, %d points) left unassigned",
            cfg.plane_max_relief_ratio,
        )
    if cfg.plane_max_scatter_ratio > 0 and keep.any():
        # broken rock planar on the whole but rough between neighbours: scatter within the
        # plane's own points on the working set (one full-resolution point per voxel
        # gives the voxel's label) against the cloud's, the planes' point-weighted median
        # (points grown beyond the ROIs are appended after the len(inv) working-set ones)
        lab0 = lab[: len(inv)]
        lab_w = np.full(len(w), -1, np.int64)
        lab_w[inv] = np.where((lab0 >= 0) & keep[np.maximum(lab0, 0)], lab0, -1)
        scat_w = same_label_scatter_m(w, geo.knn_idx, lab_w)
        okw = np.isfinite(scat_w)
        scatter = group_median(scat_w[okw], lab_w[okw], n_pl)
        ref = cloud_noise_m(np.where(keep, scatter, np.nan), cntp)
        flags["plane_scatter_m"] = ref
        keep = _unassign(
            keep,
            keep & (scatter > cfg.plane_max_scatter_ratio * ref),
            cntp,
            flags,
            "rough",
            "%d rough planes (scatter > %.1f x the planes' median %.4f m, %d points) left "
            "unassigned",
            cfg.plane_max_scatter_ratio,
            ref,
        )
    if cfg.plane_max_local_relief_ratio > 0 and keep.sum() >= 3:
        # broken rock smooth between neighbours and planar on the whole (a long strip of
        # blast-damaged rock): relief about local planes in windows of a few working
        # spacings, shorter than a joint's waviness, against the kept planes' median
        lrel = local_relief_m(
            p,
            lab,
            np.flatnonzero(keep),
            window_m=cfg.local_relief_window_spacings * s_w,
            n_labels=n_pl,
        )
        ref_l = float(np.nanmedian(lrel[keep])) if np.isfinite(lrel[keep]).any() else np.nan
        flags["plane_local_relief_m"] = ref_l
        keep = _unassign(
            keep,
            keep & (lrel > cfg.plane_max_local_relief_ratio * ref_l),
            cntp,
            flags,
            "bumpy",
            "%d bumpy planes (relief in %.2f m windows > %.1f x the planes' median %.4f m, "
            "%d points) left unassigned",
            cfg.local_relief_window_spacings * s_w,
            cfg.plane_max_local_relief_ratio,
            ref_l,
        )
    z_low, z_high = np.percentile(p[:: max(1, len(p) // 1_000_000), 2], [1.0, 99.0])
    if cfg.ground_max_dip_deg > 0 and z_high - z_low >= 10.0 * cfg.ground_band_m:
        ground = (
            keep
            & (np.abs(np.nan_to_num(pn2[:, 2])) >= np.cos(np.radians(cfg.ground_max_dip_deg)))
            & (cen[:, 2] <= z_low + cfg.ground_band_m)
        )
        flags["n_ground_planes"] = int(ground.sum())
        keep &= ~ground
    if not keep.any():
        return fail(
            "no_planes", f"no plane with at least min_plane_points={cfg.min_plane_points} points"
        )
    kept = np.flatnonzero(keep)
    new_id = np.full(n_pl, -1, np.int64)
    new_id[kept] = np.arange(len(kept))
    lab = np.where(lab >= 0, new_id[np.maximum(lab, 0)], -1)
    pn, pd_, cen, rms, cntp = moments_fit(p, lab, len(kept))
    # ---- 5. sets from the planes' poles ------------------------------------------------
    psets, srt, re = sets_in_plane_order(pn, cntp, cfg, flags, warn, cen=cen, rms=rms, spacing_m=sp)
    lab = np.where(lab >= 0, re[np.maximum(lab, 0)], -1)
    pn, pd_, cen, rms, cntp = pn[srt], pd_[srt], cen[srt], rms[srt], cntp[srt]
    band_f = band_f[kept]
    plane_id[act] = lab.astype(np.int32)
    set_id[act] = np.where(lab >= 0, psets[np.maximum(lab, 0)], -1).astype(np.int16)
    flags["n_points_in_planes"] = int((lab >= 0).sum())
    logger.info(
        "%d planes hold %d of %d points (%.1f %%)",
        len(kept),
        int((lab >= 0).sum()),
        len(p),
        100.0 * (lab >= 0).sum() / len(p),
    )
    # ---- 6. per-plane parameters ----------------------------------------------------------
    planes = _plane_table(p, lab, pn, pd_, cen, rms, cntp, psets, roi_id[act], origin, sp, cfg)
    merge_dist = (
        max(2.0 * float(np.median(band_f)), 2.0 * sp)
        if cfg.merge_distance_m is None
        else cfg.merge_distance_m
    )
    flags["merge_distance_m"] = float(merge_dist)
    sets = set_table(planes, min_gap_m=merge_dist, joint_angle_deg=cfg.merge_angle_deg)
    flags["total_frequency_per_m"] = (
        float(np.nansum(sets["frequency_per_m"])) if len(sets) else float("nan")
    )
    flags["rqd_total_pct"] = float(sets["rqd_pct"].iloc[0]) if len(sets) else float("nan")
    return finish(planes, sets)


def _unassign(keep, drop, cntp, flags, name, msg, *args):
    """``keep`` without the planes ``drop``: their counts go to ``flags`` as
    ``n_{name}_planes`` / ``n_{name}_points`` and ``msg`` is logged with (planes, *args,
    points)."""
    flags[f"n_{name}_planes"] = int(drop.sum())
    flags[f"n_{name}_points"] = int(cntp[drop].sum())
    logger.info(msg, int(drop.sum()), *args, int(cntp[drop].sum()))
    return keep & ~drop


def _normal_agrees(normals, lab, pn, max_deg):
    """Points whose (unsigned) normal lies within ``max_deg`` of their plane's normal
    ``pn[lab]``; None (no test) where ``max_deg`` is 0. NaN normals do not agree."""
    if not max_deg > 0:
        return None
    dot = np.einsum("ij,ij->i", np.asarray(normals, np.float64), pn[np.maximum(lab, 0)])
    return (lab >= 0) & (np.abs(np.nan_to_num(dot)) >= np.cos(np.radians(max_deg)))


def _with_parents(parent, *per_plane):
    """Per-plane arrays extended by the planes split off ``parent`` (each new plane takes
    its parent's value)."""
    return tuple(np.r_[a, a[parent]] for a in per_plane)


def _points_of_planes(p, lab, roi_act, n_pl):
    """(points, roi ids) of planes 0 .. n_pl - 1 in turn, each plane's rows in input order."""
    order, starts = groups.label_order(lab, n_pl)
    for s, e in zip(starts[:-1], starts[1:], strict=True):
        idx = order[s:e]
        yield p[idx], roi_act[idx]


def _plane_table(
    p, lab, pn, pd_, cen, rms, cntp, psets, roi_act, origin, sp, cfg, *, plane_points=None
):
    """Plane table; ``plane_points`` (optional) yields (points, roi ids) per plane in
    plane-id order instead of gathering them from ``p`` / ``lab`` / ``roi_act`` (the tiled
    path streams them, :mod:`jointmap.segment.tiling`)."""
    n_pl = len(pn)
    if plane_points is None:
        plane_points = _points_of_planes(p, lab, roi_act, n_pl)
    dip, dd = normal2dip_dipdir(pn)
    slope_n = None
    if cfg.slope_dip_deg is not None and cfg.slope_dip_direction_deg is not None:
        slope_n = dip_dipdir2normal(cfg.slope_dip_deg, cfg.slope_dip_direction_deg)[0]
    cols = {
        c: np.full(n_pl, np.nan)
        for c in (
            "trace_length_m",
            "trace_face_length_m",
            "area_m2",
            "persistence",
            "roughness_rms_mm",
            "z2",
        )
    }
    roi_pl = np.full(n_pl, -1, np.int64)
    xyz_list = []
    for i, (q, r) in enumerate(plane_points):
        if i and i % 200 == 0:
            logger.info("parameters of plane %d / %d", i, n_pl)
        xyz_list.append(q if len(q) <= 20000 else q[:: len(q) // 20000 + 1])
        uv, wres = project_to_plane(q, pn[i], cen[i])
        cols["trace_length_m"][i], ha = trace_and_hull_area(uv)
        if slope_n is not None:
            cols["trace_face_length_m"][i] = face_trace_length_m(q, pn[i], slope_n)
        area = footprint_area_m2(uv, cell_m=cfg.area_cell_spacings * sp)
        cols["area_m2"][i] = area
        cols["persistence"][i] = min(area / ha, 1.0) if ha > 0 else np.nan
        cols["roughness_rms_mm"][i] = 1000.0 * local_rms_m(
            uv, wres, window_m=cfg.roughness_window_m
        )
        cols["z2"][i] = plane_z2(
            uv,
            wres,
            dx_m=cfg.roughness_step_spacings * sp,
            window_m=cfg.roughness_window_m,
            min_snr=cfg.roughness_min_snr,
        )
        r = r[r >= 0]
        if len(r):
            roi_pl[i] = np.bincount(r).argmax()
    ap = pair_apertures_m(
        xyz_list, pn, psets, max_angle_deg=cfg.aperture_angle_deg, max_gap_m=cfg.aperture_max_m
    )
    curved = rms > np.maximum(3.0 * cols["roughness_rms_mm"] / 1000.0, 0.005)
    df = pd.DataFrame(
        {
            "plane_id": np.arange(n_pl, dtype=np.int32),
            "set_id": psets.astype(np.int16),
            "roi_id": roi_pl.astype(np.int32),
            "n_points": cntp.astype(np.int64),
            "nx": pn[:, 0],
            "ny": pn[:, 1],
            "nz": pn[:, 2],
            # d refers to world coordinates: n . x_world + d = 0
            "d": pd_ - pn @ origin,
            "dip_direction": dd,
            "dip": dip,
            "centroid_x": cen[:, 0] + origin[0],
            "centroid_y": cen[:, 1] + origin[1],
            "centroid_z": cen[:, 2] + origin[2],
            "rms_m": rms,
            **cols,
            "jrc": _jrc_scaled(cols["z2"], cfg.roughness_step_spacings * sp, cfg),
            "aperture_mm": ap * 1000.0,
            "flag_small": cntp < 2 * cfg.min_plane_points,
            "flag_curved": curved,
            "flag_unset": psets < 0,
        }
    )
    return df.astype(PLANE_COLUMNS)[list(PLANE_COLUMNS)]


def _jrc_scaled(z2: np.ndarray, dx_m: float, cfg: SegmentConfig) -> np.ndarray:
    """JRC (Tse & Cruden 1979) from Z2 measured at step ``dx_m``, scale-corrected to the
    1.27 mm calibration interval; NaN where the step exceeds ``roughness_max_step_m``."""
    z2 = np.asarray(z2, float)
    if not dx_m <= cfg.roughness_max_step_m:
        return np.full(z2.shape, np.nan)
    scale = max(dx_m / 1.27e-3, 1.0) ** (1.0 - cfg.roughness_hurst)
    return jrc_from_z2(z2 * scale)


def plane_set_spacing(
    planes: pd.DataFrame,
    set_id: int,
    set_normal: np.ndarray,
    *,
    min_gap_m: float,
    joint_angle_deg: float = 8.0,
) -> SetSpacing:
    """ISRM normal set spacing of set ``set_id`` from a plane table.

    :func:`jointmap.params.spacing.normal_set_spacing` over the set's planes, with the
    site's reference point x0 = the point-weighted centroid of *all* planes of the table
    (:func:`jointmap.params.spacing.reference_point_m`); joints are coplanar planes within
    tolerances from each plane's fit RMS and extent (trace length, else sqrt(area)),
    ``min_gap_m`` the smallest offset tolerance and ``joint_angle_deg`` the largest angle;
    exposures of one joint may differ by the waviness allowance
    (:data:`jointmap.params.spacing.JOINT_WAVINESS_DEG`) whatever their fits' tilt
    uncertainty.
    """
    allc = planes[["centroid_x", "centroid_y", "centroid_z"]].to_numpy(float)
    x0 = reference_point_m(allc, planes["n_points"].to_numpy(float))
    sel = planes[planes["set_id"] == set_id]
    ext = sel["trace_length_m"].to_numpy(float)
    ext = np.where(np.isfinite(ext) & (ext > 0), ext, np.sqrt(sel["area_m2"].to_numpy(float)))
    cen = sel[["centroid_x", "centroid_y", "centroid_z"]].to_numpy(float) - x0
    return normal_set_spacing(
        cen,
        sel[["nx", "ny", "nz"]].to_numpy(float),
        sel["rms_m"].to_numpy(float),
        ext,
        set_normal,
        np.zeros(3),
        min_offset_m=min_gap_m,
        max_angle_deg=joint_angle_deg,
    )


def set_table(
    planes: pd.DataFrame, *, min_gap_m: float, joint_angle_deg: float = 8.0
) -> pd.DataFrame:
    """Per-set statistics from a plane table (DESIGN.md sets.parquet + frequency, RQD).

    Fisher mean, K and alpha95 of the set's plane normals (Fisher 1953); spacing = ISRM
    (1978) normal set spacing, the mean gap between consecutive joints along a scanline
    parallel to the set mean normal through the site's reference point
    (:func:`plane_set_spacing`); frequency = 1 / spacing;
    ``rqd_pct`` from the total frequency of all sets (Priest & Hudson 1976), the same on
    every row.
    """
    rows = []
    ids = sorted(s for s in planes["set_id"].unique() if s >= 0)
    for s in ids:
        sel = planes[planes["set_id"] == s]
        nrm = sel[["nx", "ny", "nz"]].to_numpy()
        fs = fisher_stats(nrm)
        mean = fs.mean_normal
        ss = plane_set_spacing(
            planes, s, mean, min_gap_m=min_gap_m, joint_angle_deg=joint_angle_deg
        )
        sm, sd = ss.mean_m, ss.std_m
        dip, dd = normal2dip_dipdir(mean)
        rows.append(
            {
                "set_id": s,
                "dip_direction": dd[0],
                "dip": dip[0],
                "fisher_k": fs.k,
                "alpha95_deg": fs.alpha95_deg,
                "n_planes": len(sel),
                "n_points": int(sel["n_points"].sum()),
                "spacing_mean_m": sm,
                "spacing_std_m": sd,
                "frequency_per_m": 1.0 / sm if sm > 0 else np.nan,
                "rqd_pct": np.nan,
            }
        )
    if not rows:
        return _empty_frame(SET_COLUMNS)
    out = pd.DataFrame(rows)
    total = float(np.nansum(out["frequency_per_m"]))
    out["rqd_pct"] = float(rqd_priest_hudson(total)[0]) if total > 0 else np.nan
    return out.astype(SET_COLUMNS)[list(SET_COLUMNS)]
