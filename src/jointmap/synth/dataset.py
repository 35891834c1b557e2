"""Detection dataset from synthetic sites (``jointmap synth-dataset``): YOLO layout.

:func:`make_dataset` renders ``images_per_site`` images of every (scenario, seed) site and
splits *by site* (no site appears in two splits, so validation measures generalisation to
unseen slopes)::

    out_dir/images/{train,val,test}/<scenario>_s<seed>_IMG_0001.jpg
    out_dir/labels/{train,val,test}/<scenario>_s<seed>_IMG_0001.txt   (YOLO, class 0)
    out_dir/labels/{split}_coco.json                                    (COCO, same boxes)
    out_dir/data.yaml       path, train, val, test, nc: 1, names: [discontinuity]
    out_dir/sites.csv       scenario, seed, split, n_images, n_boxes

Each site's flight varies (stand-off, strips, tilt, sun, exposure, blur, noise, JPEG).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from jointmap.io import atomic_output

from .imagery import render_site_images
from .labels import CLASS_NAME, coco_document, facet_boxes

SPLITS = ("train", "val", "test")


def _assign_splits(sites: list[tuple[str, int]], split) -> dict[tuple[str, int], str]:
    if isinstance(split, dict):
        out = {}
        for name, members in split.items():
            if name not in SPLITS:
                raise ValueError(f"split names must be among {SPLITS}, got {name!r}")
            for m in members:
                key = (m, None) if isinstance(m, str) else (str(m[0]), int(m[1]))
                for s in sites:
                    if key[1] is None and s[0] == key[0] or s == key:
                        out[s] = name
        missing = [s for s in sites if s not in out]
        if missing:
            raise ValueError(f"sites without a split: {missing}")
        return out
    fr = np.asarray(split, float)
    if fr.shape != (3,) or np.any(fr < 0) or fr.sum() <= 0:
        raise ValueError("split must be (train, val, test) fractions or a dict")
    fr = fr / fr.sum()
    n = len(sites)
    n_val = int(round(fr[1] * n)) if n >= 3 else 0
    n_test = int(round(fr[2] * n)) if n >= 3 else 0
    if n >= 3:
        n_val = max(n_val, 1 if fr[1] > 0 else 0)
        n_test = max(n_test, 1 if fr[2] > 0 else 0)
    order = np.random.default_rng(0x5B1).permutation(n)
    out = {}
    for r, i in enumerate(order):
        out[sites[i]] = "val" if r < n_val else ("test" if r < n_val + n_test else "train")
    return out


def make_dataset(
    out_dir: str | Path,
    *,
    scenarios: list[str],
    seeds: list[int],
    images_per_site: int = 20,
    image_size: int | tuple[int, int] = 1024,
    split=(0.7, 0.15, 0.15),
    gnss: str = "consumer",
    min_box_area_px: int | None = None,
) -> Path:
    """Render a detection dataset; returns the path of ``data.yaml``.

    Parameters
    ----------
    scenarios, seeds : lists
        Every (scenario, seed) pair is one site.
    images_per_site : int
        Images rendered per site (>= 4).
    image_size : int or (width, height)
        Long side (4:3 images) or explicit size; 640-1280 px is typical.
    split : (train, val, test) fractions, or dict
        Fractions of *sites* per split, or ``{"train": [...], "val": [...], "test": [...]}``
        listing scenario names or (scenario, seed) pairs.
    """
    from .model import SlopeModel
    from .scenarios import get_scenario

    out = Path(out_dir)
    if isinstance(image_size, int | np.integer):
        w, h = int(image_size), int(round(int(image_size) * 3 / 4))
    else:
        w, h = (int(v) for v in image_size)
    sites = [(get_scenario(s).name, int(sd)) for s in scenarios for sd in seeds]
    assign = _assign_splits(sites, split)
    rows = []
    coco_parts = {s: ([], []) for s in SPLITS}
    for k, (name, sd) in enumerate(sites):
        sp = assign[(name, sd)]
        model = SlopeModel.build(get_scenario(name), sd)
        rng = np.random.default_rng([sd, k, 0xDA7A])
        n = int(images_per_site)
        tmp = Path(
            tempfile.mkdtemp(prefix="jm_ds_", dir=out.parent if out.parent.exists() else None)
        )
        try:
            render_site_images(
                model, tmp, n_images=n, width=w, height=h, seed=int(rng.integers(1 << 30)),
                gnss=gnss, n_strips=int(rng.integers(2, 4)) if n >= 6 else 2 if n >= 4 else 1,
                standoff_m=float(rng.uniform(15.0, 40.0)), tilt_deg=float(rng.uniform(1, 5)),
                hfov_deg=float(rng.uniform(55.0, 80.0)), min_box_area_px=min_box_area_px,
            )  # fmt: skip
            n_boxes = 0
            for img in sorted((tmp / "images").glob("*.jpg")):
                stem = f"{name}_s{sd}_{img.stem}"
                dst = out / "images" / sp / f"{stem}.jpg"
                with atomic_output(dst) as t:
                    shutil.copyfile(img, t)
                lab = tmp / "labels" / f"{img.stem}.txt"
                with atomic_output(out / "labels" / sp / f"{stem}.txt") as t:
                    shutil.copyfile(lab, t)
                fac = np.load(tmp / "truth" / "images" / f"{img.stem}_facets.npy")
                meta = json.loads((tmp / "truth" / "imagery.json").read_text())
                boxes = facet_boxes(fac, meta["min_box_area_px"])
                n_boxes += len(boxes)
                coco_parts[sp][0].append({"file_name": f"{stem}.jpg", "width": w, "height": h})
                coco_parts[sp][1].append(boxes)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        rows.append({"scenario": name, "seed": sd, "split": sp, "n_images": n, "n_boxes": n_boxes})
    for sp in SPLITS:
        (out / "images" / sp).mkdir(parents=True, exist_ok=True)
        (out / "labels" / sp).mkdir(parents=True, exist_ok=True)
        with atomic_output(out / "labels" / f"{sp}_coco.json") as t:
            Path(t).write_text(json.dumps(coco_document(*coco_parts[sp])), encoding="utf-8")
    with atomic_output(out / "sites.csv") as t:
        pd.DataFrame(rows).to_csv(t, index=False)
    data = {
        "path": str(out.resolve()),
        "train": "images/train",
        "val": "images/val",
        "test": "images/test",
        "nc": 1,
        "names": [CLASS_NAME],
    }
    data_yaml = out / "data.yaml"
    with atomic_output(data_yaml) as t:
        Path(t).write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return data_yaml
