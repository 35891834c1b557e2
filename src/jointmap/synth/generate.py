"""``generate_site``: write a synthetic site folder (cloud, truth, site.yaml)."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import yaml
from scipy.spatial import cKDTree

from jointmap.errors import ConfigError
from jointmap.io import atomic_output, write_cloud, write_table

from .model import SlopeModel
from .scanner import scan
from .scenarios import get_scenario
from .truth import facet_table, point_kinds, reference_point, set_table

log = logging.getLogger(__name__)

MIN_POINTS = 1000


@dataclass(frozen=True)
class SiteInfo:
    """What :func:`generate_site` wrote (angles in degrees)."""

    out_dir: Path
    cloud: Path
    truth_dir: Path
    site_yaml: Path
    scenario: str
    seed: int
    slope_dip: float
    slope_dip_direction: float
    friction_angle: float
    n_points: int
    median_spacing_m: float
    n_facets: int


def _crs_wkt(epsg: int) -> str | None:
    try:
        from pyproj import CRS

        return CRS.from_epsg(epsg).to_wkt()
    except Exception:  # pyproj missing or unknown code: the EPSG stays in site.yaml
        return None


def _median_spacing(xyz: np.ndarray, seed: int) -> float:
    rng = np.random.default_rng([seed, 0xD15])
    n = len(xyz)
    sample = rng.choice(n, size=min(n, 20000), replace=False)
    tree = cKDTree(xyz - xyz.mean(axis=0))
    d, _ = tree.query(xyz[sample] - xyz.mean(axis=0), k=2)
    return float(np.median(d[:, 1]))


def generate_site(
    scenario: str, *, n_points: int, seed: int, out_dir: str | Path, res: float = 0.03
) -> SiteInfo:
    """Generate the synthetic site ``scenario`` with exactly ``n_points`` points.

    Parameters
    ----------
    scenario : str
        A key of :data:`jointmap.synth.SCENARIOS`.
    n_points : int
        Points in the cloud (>= 1000), exactly.
    seed : int
        Seed: the same (scenario, n_points, seed) gives identical files; the slope itself
        (and so the facet / set truth geometry) depends only on (scenario, seed).
    out_dir : path
        Site folder (created).
    res : float
        Raster resolution (m) of the model's facet map.
    """
    sc = get_scenario(scenario)
    if (
        isinstance(n_points, bool)
        or not isinstance(n_points, int | np.integer)
        or n_points < MIN_POINTS
    ):
        raise ConfigError(f"n_points must be an integer >= {MIN_POINTS}, got {n_points!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    n_points, seed = int(n_points), int(seed)
    t0 = time.perf_counter()
    out = Path(out_dir)
    truth_dir = out / "truth"
    truth_dir.mkdir(parents=True, exist_ok=True)
    model = SlopeModel.build(sc, seed, res=res)
    t1 = time.perf_counter()
    sim = scan(model, n_points, seed)
    t2 = time.perf_counter()
    xyz = sim.xyz + model.origin
    wkt = _crs_wkt(sc.crs_epsg)
    cloud = write_cloud(
        out / "cloud.las",
        xyz,
        {"intensity": sim.intensity, "point_source_id": sim.station},
        crs_wkt=wkt,
    )
    facets = facet_table(model, sim.facet_id, sim.xyz, sim.xyz_true)
    # hits on exposures too small to sample on the raster stay unlabelled slivers
    listed = np.isin(sim.facet_id, facets["facet_id"].to_numpy())
    sim.facet_id[~listed & (sim.facet_id >= 0)] = -1
    kinds = point_kinds(sim.kind, sim.facet_id, cover=model.cover is not None)
    pts = pd.DataFrame(
        {
            "point_index": np.arange(n_points, dtype=np.uint64),
            "facet_id": sim.facet_id.astype(np.int32),
            "set_id": sim.set_id.astype(np.int16),
            "kind": kinds,
            "noise_m": sim.noise_m.astype(np.float32),
        }
    )
    cfg = {"scenario": sc.name, "seed": seed, "n_points": n_points, "res": res}
    write_table(pts, truth_dir / "points.parquet", stage="synth", config=cfg)
    write_table(facets, truth_dir / "facets.parquet", stage="synth", config=cfg)
    sets = set_table(model, facets, reference_point(xyz, sim.facet_id))
    write_table(sets, truth_dir / "sets.parquet", stage="synth", config=cfg)
    med = _median_spacing(sim.xyz, seed)
    site = {
        "scenario": sc.name,
        "description": sc.description,
        "lithology": sc.lithology,
        "seed": seed,
        "n_points": n_points,
        "origin": {
            "easting": float(model.origin[0]),
            "northing": float(model.origin[1]),
            "elevation": float(model.origin[2]),
        },
        "crs": f"EPSG:{sc.crs_epsg}",
        "crs_wkt_in_las": wkt is not None,
        "slope": {
            "dip": sc.slope_dip,
            "dip_direction": sc.slope_dip_direction,
            "height_m": sc.height_m,
            "width_m": sc.width_m,
        },
        "friction_angle": sc.friction_angle,
        "scanners": [
            {
                "station": i + 1,
                "x": float(p[0] + model.origin[0]),
                "y": float(p[1] + model.origin[1]),
                "z": float(p[2] + model.origin[2]),
                "n_points": int((sim.station == i + 1).sum()),
            }
            for i, p in enumerate(sim.stations)
        ],
        "noise": {
            "sigma0_mm": sc.sigma0_mm,
            "range_coeff_per_m": sc.range_coeff_per_m,
            "sigma_max_mm": sc.sigma_max_mm,
            "outlier_share": sc.outlier_share,
            "model": "sigma = sigma0 (1 + a R) / cos(incidence), clipped",
        },
        "median_spacing_m": med,
        "model": {
            "raster_res_m": res,
            "n_facets": int(len(facets)),
            "n_open_joints": int(len(model.arrays["SD"])),
            **(
                {"cover_share": round(float(model.cover["share"]), 4)}
                if model.cover is not None
                else {}
            ),
        },
        "sets": [
            {
                "name": s.name,
                "dip": s.dip,
                "dip_direction": s.dip_direction,
                "fisher_k": s.fisher_k,
                "spacing_mean_m": s.spacing_mean_m,
                "spacing_cv": s.spacing_cv,
                "spacing_dist": s.spacing_dist,
                "persistence": s.persistence,
                "jrc": list(s.jrc),
                "waviness_amplitude_m": list(s.waviness_amplitude_m),
                "curvature_share": s.curvature_share,
                "open_share": s.open_share,
                "aperture_mm": list(s.aperture_mm),
            }
            for s in sc.sets
        ],
        "files": {
            "cloud": "cloud.las",
            "points": "truth/points.parquet",
            "facets": "truth/facets.parquet",
            "sets": "truth/sets.parquet",
        },
        "kinds": list(kinds.categories),
        "timing_s": {
            "model": round(t1 - t0, 3),
            "scan": round(t2 - t1, 3),
            "total": round(time.perf_counter() - t0, 3),
        },
    }
    site_yaml = out / "site.yaml"
    with atomic_output(site_yaml) as tmp:
        Path(tmp).write_text(yaml.safe_dump(site, sort_keys=False), encoding="utf-8")
    log.info(
        "synth %s seed %d: %d points, %d facets in %.1f s",
        sc.name,
        seed,
        n_points,
        len(facets),
        time.perf_counter() - t0,
    )
    return SiteInfo(
        out_dir=out,
        cloud=Path(cloud),
        truth_dir=truth_dir,
        site_yaml=site_yaml,
        scenario=sc.name,
        seed=seed,
        slope_dip=sc.slope_dip,
        slope_dip_direction=sc.slope_dip_direction,
        friction_angle=sc.friction_angle,
        n_points=n_points,
        median_spacing_m=med,
        n_facets=int(len(facets)),
    )
