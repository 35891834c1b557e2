"""Synthetic UAV imagery of a synthetic site, with truth (``jointmap synth --images N``).

:func:`render_site_images` flies a facade survey (:func:`jointmap.synth.cameras.flight_plan`)
in front of a :class:`~jointmap.synth.model.SlopeModel`, renders every view
(:mod:`jointmap.synth.render`) and writes, under ``out_dir``::

    images/IMG_0001.jpg ...          JPEGs with EXIF GPS (noisy centres, WGS84) + focal length
    poses.csv                        image,x,y,z: GNSS-like (noisy) centres, world CRS, metres
    labels/IMG_0001.txt ...          YOLO boxes, class 0 "discontinuity" (see labels.py)
    labels/coco.json                 the same boxes as COCO
    truth/cameras.csv                true poses: image, qw,qx,qy,qz, tx,ty,tz (cam_from_world,
                                     world frame, COLMAP), x,y,z (centre, world), fx, fy, cx,
                                     cy, k1, width, height, model (COLMAP camera model)
    truth/images/IMG_0001_facets.npy facet id per pixel, int32 (H, W), -1 where the pixel
                                     sees no facet (sky, ground, rubble, break faces, ...);
                                     ``_facets.png`` instead with truth_format="png": 16-bit
                                     greyscale PNG of facet_id + 1 (0 = none)
    truth/images/IMG_0001_kind.png   surface kind per pixel (uint8 KIND_* codes, model.py)
    truth/imagery.json               sun direction, flight parameters, timings

All files are written through :func:`jointmap.io.atomic_output`.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import yaml
from PIL import Image

from jointmap.io import atomic_output

from ._kernels import KIND_COVER
from .cameras import Intrinsics, flight_plan, gnss_centres, rotmat_to_qvec
from .exif import gps_exif, to_lonlat
from .labels import facet_boxes, mantle_windows, write_coco, write_yolo
from .render import LightMap, cast_view, random_options, shade, sun_direction

log = logging.getLogger(__name__)

_MODEL_CACHE: dict = {}


@dataclass
class ImageryInfo:
    """What :func:`render_site_images` wrote."""

    out_dir: Path
    images: list[Path]
    poses_csv: Path
    cameras_csv: Path
    labels_dir: Path
    coco_json: Path
    truth_images: list[Path]
    n_boxes: int
    seconds_per_image: float
    extra: dict = field(default_factory=dict)


def load_model(site_dir_or_model):
    """A SlopeModel from a site folder (site.yaml: scenario, seed, model.raster_res_m) or as
    given; models built here are cached per (scenario, seed, res) within the process."""
    from .model import SlopeModel
    from .scenarios import get_scenario

    if isinstance(site_dir_or_model, SlopeModel):
        return site_dir_or_model
    site = Path(site_dir_or_model)
    doc = yaml.safe_load((site / "site.yaml").read_text(encoding="utf-8"))
    res = float((doc.get("model") or {}).get("raster_res_m", 0.03))
    key = (doc["scenario"], int(doc["seed"]), res)
    if key not in _MODEL_CACHE:
        _MODEL_CACHE.clear()
        _MODEL_CACHE[key] = SlopeModel.build(get_scenario(key[0]), key[1], res=res)
    return _MODEL_CACHE[key]


def _write_jpeg(path: Path, rgb: np.ndarray, quality: int, exif) -> None:
    with atomic_output(path) as tmp:
        Image.fromarray(rgb).save(tmp, format="JPEG", quality=int(quality), exif=exif)


def _write_npy(path: Path, a: np.ndarray) -> None:
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, a)


def _write_png(path: Path, a: np.ndarray) -> None:
    with atomic_output(path) as tmp:
        Image.fromarray(a).save(tmp, format="PNG")


def _write_csv(path: Path, df: pd.DataFrame) -> None:
    with atomic_output(path) as tmp:
        df.to_csv(tmp, index=False, float_format="%.15g")


def render_site_images(
    site_dir_or_model,
    out_dir: str | Path,
    *,
    n_images: int = 12,
    width: int = 1024,
    height: int = 768,
    seed: int = 0,
    gnss: str | tuple[float, float] = "consumer",
    hfov_deg: float = 70.0,
    k1: float = 0.0,
    n_strips: int | None = None,
    standoff_m: float | None = None,
    overlap: tuple[float, float] = (0.6, 0.6),
    tilt_deg: float = 2.0,
    coverage: tuple[float, float, float, float] | None = None,
    min_box_area_px: int | None = None,
    variation: bool = True,
    jpeg_quality: int | tuple[int, int] = (88, 96),
    truth_format: str = "npy",
    exact_edges: bool = False,
    name_prefix: str = "IMG_",
) -> ImageryInfo:
    """Render a UAV survey of a synthetic site with truth; see the module docstring.

    Parameters
    ----------
    site_dir_or_model : path or SlopeModel
        A folder written by :func:`jointmap.synth.generate_site` or a model.
    n_images, width, height : int
        Image count and size (up to 4000 x 3000 and beyond).
    seed : int
        Seeds the flight, sun, photographic variation and GNSS noise.
    gnss : "consumer" | "rtk" | "none" | (h, v)
        Noise of ``poses.csv`` and of the EXIF GPS tags (see cameras.gnss_centres).
    min_box_area_px : int, optional
        Smallest visible facet area labelled (default 0.1 % of the image, >= 64 px).
    variation : bool
        Random exposure, blur, noise, vignetting and JPEG quality per image.
    """
    t_start = time.perf_counter()
    model = load_model(site_dir_or_model)
    out = Path(out_dir)
    if truth_format not in ("npy", "png"):
        raise ValueError("truth_format must be 'npy' or 'png'")
    rng = np.random.default_rng([int(seed), 0x1A6E])
    intr = Intrinsics.from_hfov(int(width), int(height), hfov_deg, k1)
    poses = flight_plan(
        model,
        intr,
        n_images,
        seed=seed,
        n_strips=n_strips,
        standoff_m=standoff_m,
        overlap=overlap,
        tilt_deg=tilt_deg,
        coverage=coverage,
        name_fmt=name_prefix + "{:04d}",
    )
    sun = sun_direction(model, rng)
    light = LightMap.build(model, sun)
    if min_box_area_px is None:
        min_box_area_px = max(64, int(1e-3 * width * height))
    origin = np.asarray(model.origin, float)
    centres_w = np.array([p.centre for p in poses]) + origin
    noisy = gnss_centres(centres_w, gnss, seed=seed)
    crs = f"EPSG:{model.scenario.crs_epsg}"
    try:
        lon, lat = to_lonlat(noisy[:, 0], noisy[:, 1], crs)
    except Exception as exc:  # pyproj missing or CRS unknown: no EXIF GPS
        log.warning("no EXIF GPS: %s", exc)
        lon = lat = None
    sensor_w_mm = 13.2  # 1" sensor: focal length in mm for EXIF
    focal_mm = intr.fx / width * sensor_w_mm
    focal_35 = int(round(intr.fx / width * 36.0))
    images, truths, boxes_all, coco_imgs, cam_rows = [], [], [], [], []
    t_render = 0.0
    for i, pose in enumerate(poses):
        t0 = time.perf_counter()
        geo = cast_view(model, pose, intr, exact_edges=exact_edges)
        opts = random_options(rng, variation)
        rgb = shade(model, geo, intr, light, opts=opts, rng=rng)
        t_render += time.perf_counter() - t0
        name = pose.name
        q = (
            int(rng.integers(jpeg_quality[0], jpeg_quality[1] + 1))
            if not isinstance(jpeg_quality, int)
            else int(jpeg_quality)
        )
        if not variation:
            q = int(jpeg_quality if isinstance(jpeg_quality, int) else jpeg_quality[1])
        exif = None
        if lat is not None:
            exif = gps_exif(
                float(lat[i]), float(lon[i]), float(noisy[i, 2]),
                focal_mm=focal_mm, focal_35mm=focal_35,
            )  # fmt: skip
        img_path = out / "images" / f"{name}.jpg"
        _write_jpeg(img_path, rgb, q, exif)
        images.append(img_path)
        fac = geo.facet.astype(np.int32)
        if truth_format == "npy":
            tp = out / "truth" / "images" / f"{name}_facets.npy"
            _write_npy(tp, fac)
        else:
            tp = out / "truth" / "images" / f"{name}_facets.png"
            if fac.max() >= 65535:
                raise ValueError("facet ids exceed the 16-bit PNG range; use truth_format='npy'")
            _write_png(tp, (fac + 1).astype(np.uint16))
        _write_png(out / "truth" / "images" / f"{name}_kind.png", geo.kind.astype(np.uint8))
        truths.append(tp)
        # with a mantle: one box per facet and window in the mantle (labels.py)
        windows = mantle_windows(geo.kind, KIND_COVER) if model.cover is not None else None
        boxes = facet_boxes(fac, min_box_area_px, windows)
        write_yolo(out / "labels" / f"{name}.txt", boxes, width, height)
        boxes_all.append(boxes)
        coco_imgs.append({"file_name": f"{name}.jpg", "width": width, "height": height})
        Rw, tw = pose.world_pose(origin)
        qv = rotmat_to_qvec(Rw)
        C = centres_w[i]
        cam_rows.append(
            {
                "image": f"{name}.jpg",
                "qw": qv[0], "qx": qv[1], "qy": qv[2], "qz": qv[3],
                "tx": tw[0], "ty": tw[1], "tz": tw[2],
                "x": C[0], "y": C[1], "z": C[2],
                "fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy, "k1": intr.k1,
                "width": width, "height": height, "model": intr.colmap_model,
                "strip": pose.strip, "jpeg_quality": q,
            }
        )  # fmt: skip
    poses_csv = out / "poses.csv"
    _write_csv(
        poses_csv,
        pd.DataFrame(
            {"image": [p.name + ".jpg" for p in poses], "x": noisy[:, 0], "y": noisy[:, 1],
             "z": noisy[:, 2]}
        ),
    )  # fmt: skip
    cameras_csv = out / "truth" / "cameras.csv"
    _write_csv(cameras_csv, pd.DataFrame(cam_rows))
    coco = write_coco(out / "labels" / "coco.json", coco_imgs, boxes_all)
    spi = t_render / max(len(poses), 1)
    meta = {
        "sun_world": [float(v) for v in sun],
        "n_images": len(poses),
        "width": width,
        "height": height,
        "hfov_deg": hfov_deg,
        "k1": k1,
        "gnss": gnss if isinstance(gnss, str) else list(gnss),
        "seed": int(seed),
        "scenario": model.scenario.name,
        "model_seed": int(model.seed),
        "min_box_area_px": int(min_box_area_px),
        "truth_format": truth_format,
        "seconds_per_image": round(spi, 3),
        "seconds_total": round(time.perf_counter() - t_start, 3),
    }
    with atomic_output(out / "truth" / "imagery.json") as tmp:
        Path(tmp).write_text(json.dumps(meta, indent=1), encoding="utf-8")
    n_boxes = sum(len(b) for b in boxes_all)
    log.info("imagery: %d images, %d boxes, %.2f s/image", len(poses), n_boxes, spi)
    return ImageryInfo(
        out_dir=out,
        images=images,
        poses_csv=poses_csv,
        cameras_csv=cameras_csv,
        labels_dir=out / "labels",
        coco_json=coco,
        truth_images=truths,
        n_boxes=n_boxes,
        seconds_per_image=spi,
        extra=meta,
    )
