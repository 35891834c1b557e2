"""The shipped detector weights (resources/detector/): integrity, sidecar, and that they find
discontinuities in freshly rendered photographs of a scenario held out of their training."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from jointmap.detect.boxes import box_iou_matrix
from jointmap.detect.infer import DEFAULT_WEIGHTS, InferenceConfig, detect_images, load_detector
from jointmap.synth.model import SlopeModel
from jointmap.synth.scenarios import get_scenario

SIDECAR = DEFAULT_WEIGHTS.with_suffix(".json")


def test_weights_match_sidecar():
    side = json.loads(SIDECAR.read_text())
    assert DEFAULT_WEIGHTS.stat().st_size <= 25 * 2**20
    # checks the sidecar's sha256, weights_only=True; unfused: the trained parameters
    model = load_detector(DEFAULT_WEIGHTS, fuse=False)
    assert model.config.to_dict() == side["model"]
    assert sum(p.numel() for p in model.parameters()) == side["parameters"]
    assert side["metrics"]["test"]["map50"] > 0.3  # held-out scenario, pycocotools


def test_finds_large_facets_in_an_unseen_site(tmp_path):
    """granite_steep is not in the training split and seed 21 not in the dataset at all: at
    least half of the truth boxes covering >= 1 % of the frame are found (IoU >= 0.5)."""
    from jointmap.synth.imagery import render_site_images

    torch.set_num_threads(1)
    model = SlopeModel.build(get_scenario("granite_steep"), 21)
    render_site_images(model, tmp_path, n_images=2, width=640, height=480, seed=5, n_strips=1)
    images = sorted((tmp_path / "images").glob("*.jpg"))
    cfg = InferenceConfig.from_mapping({"img_size_px": 416, "conf_thres": 0.2, "tile": "never"})
    det = detect_images(load_detector(DEFAULT_WEIGHTS), images, cfg)
    found = total = 0
    for img in images:
        lab = np.loadtxt(tmp_path / "labels" / f"{img.stem}.txt", ndmin=2)
        cx, cy, w, h = (lab[:, k] for k in (1, 2, 3, 4))
        big = w * h >= 0.01
        gt = np.stack(
            [(cx - w / 2) * 640, (cy - h / 2) * 480, (cx + w / 2) * 640, (cy + h / 2) * 480], 1
        )[big]
        d = det[det["image"] == img.name][["x1", "y1", "x2", "y2"]].to_numpy()
        total += len(gt)
        if len(d) and len(gt):
            iou = box_iou_matrix(torch.from_numpy(gt).double(), torch.from_numpy(d).double())
            found += int((iou.max(1).values >= 0.5).sum())
    assert total >= 10
    recall = found / total
    print(f"large-facet recall {recall:.2f} ({found}/{total})")
    assert recall >= 0.5


@pytest.mark.parametrize("bad", ["truncated", "other_hash"])
def test_tampered_weights_are_refused(tmp_path, bad):
    w = tmp_path / "jointmap-n.pt"
    data = DEFAULT_WEIGHTS.read_bytes()
    w.write_bytes(data[: len(data) // 2] if bad == "truncated" else data)
    side = json.loads(SIDECAR.read_text())
    if bad == "other_hash":
        side["weights_sha256"] = "0" * 64
    w.with_suffix(".json").write_text(json.dumps(side))
    with pytest.raises(Exception, match=str(w)):
        load_detector(w)
