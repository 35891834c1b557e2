"""The detector's pipeline stages on files: ``detect`` (model mode), ``train_detector`` and
``evaluate_detector`` (the library side of rules/detect.smk and of ``jointmap detect``).

The ``labels`` mode of ``detect`` (given YOLO boxes) is
:func:`jointmap.roi.stage.detect_labels_stage`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Mapping
from pathlib import Path

import pandas as pd

from jointmap.errors import InputError
from jointmap.io import write_table

from .infer import InferenceConfig, _sha256, detect_images, list_images, load_detector

logger = logging.getLogger(__name__)

__all__ = [
    "detect_model_stage",
    "detect_stage",
    "evaluate_detector_stage",
    "train_detector_stage",
]


def _set_threads(threads: int | None) -> None:
    if threads is not None:
        import torch

        torch.set_num_threads(max(1, int(threads)))


def detect_stage(
    mode: str,
    images: str | Path,
    out_detections: str | Path,
    *,
    labels: str | Path | None = None,
    weights: str | Path | None = None,
    cfg: Mapping | None = None,
    threads: int | None = None,
) -> pd.DataFrame:
    """The ``detect`` rule: ``mode`` "labels" (YOLO boxes of ``labels``) or "model"."""
    if mode == "labels":
        from jointmap.roi.stage import detect_labels_stage

        return detect_labels_stage(labels, images, out_detections)
    if mode == "model":
        _set_threads(threads)
        return detect_model_stage(images, weights, out_detections, cfg)
    raise ValueError(f"mode must be 'labels' or 'model', got {mode!r}")


def detect_model_stage(
    images: str | Path | Iterable[str | Path],
    weights: str | Path,
    out_detections: str | Path,
    cfg: Mapping | InferenceConfig | None = None,
) -> pd.DataFrame:
    """Run the detector on a folder (or list) of images; write ``detect/detections.parquet``.

    ``cfg``: the ``detect`` config section (keys of :class:`InferenceConfig`; others ignored).
    Provenance records the weights' SHA-256 and the inference settings.
    """
    t0 = time.perf_counter()
    icfg = cfg if isinstance(cfg, InferenceConfig) else InferenceConfig.from_mapping(cfg)
    files = list_images(images)
    model = load_detector(weights)
    logger.info(
        "detect: model mode, %d images, weights %s (%s, %d parameters), %s",
        len(files), weights, model.config.to_dict(), model.count_parameters(), icfg.to_dict(),
    )  # fmt: skip
    det = detect_images(model, files, icfg)
    if det.empty:
        logger.warning(
            "detect: no boxes above score %.2f: the site will be segmented unguided",
            icfg.conf_thres,
        )
    write_table(
        det,
        out_detections,
        stage="detect",
        config={"mode": "model", "weights_sha256": _sha256(Path(weights)), **icfg.to_dict()},
        inputs=[weights],
        wall_time_s=time.perf_counter() - t0,
    )
    logger.info(
        "detect: %d boxes in %d of %d images (model mode)",
        len(det),
        det["image"].nunique(),
        len(files),
    )
    return det


def train_detector_stage(
    data: str | Path,
    out_weights: str | Path,
    params: Mapping | None = None,
    *,
    threads: int | None = None,
) -> Path:
    """Validate a YOLO dataset, then train with :func:`jointmap.detect.train.main`.

    Every label line of the train and val splits is checked first
    (:func:`~jointmap.detect.evaluate.load_split`), so a bad line stops the run before training
    with ``file:line``. ``params`` map onto the training CLI: ``model``, ``epochs``, ``batch``,
    ``lr``, ``img_size_px``, ``seed``, ``eca``, ``bifpn``, ``box_loss``, ``mosaic``,
    ``close_mosaic``, ``device``, ``time_limit_s``, ``log_every``. The weights' sidecar
    ``<weights>.json`` is written next to them by the training CLI.
    """
    from . import train as train_mod
    from .evaluate import load_split

    data = Path(data)
    p = dict(params or {})
    for split in ("train", "val"):
        try:
            images, gt = load_split(data, split)
        except InputError:
            if split == "train":
                raise
            continue
        logger.info(
            "train_detector: %s split: %d images, %d boxes",
            split,
            len(images),
            sum(map(len, gt.values())),
        )
        if split == "train" and sum(map(len, gt.values())) == 0:
            raise InputError(f"{data}: the train split has no boxes")
    argv = [str(data), "--out", str(out_weights)]
    flags = {
        "model": "--model", "epochs": "--epochs", "batch": "--batch", "lr": "--lr",
        "img_size_px": "--img-size", "seed": "--seed", "box_loss": "--box-loss",
        "mosaic": "--mosaic", "close_mosaic": "--close-mosaic", "device": "--device",
        "time_limit_s": "--time-limit", "log_every": "--log-every",
    }  # fmt: skip
    for key, flag in flags.items():
        if p.get(key) is not None:
            argv += [flag, str(p[key])]
    if p.get("eca") is False:
        argv.append("--no-eca")
    if p.get("bifpn") is False:
        argv.append("--no-bifpn")
    if threads is not None:
        argv += ["--threads", str(int(threads))]
    logger.info("train_detector: python -m jointmap.detect.train %s", " ".join(argv))
    rc = train_mod.main(argv)
    if rc:
        raise InputError(f"{data}: training failed (exit status {rc})")
    return Path(out_weights)


def evaluate_detector_stage(
    weights: str | Path,
    data: str | Path,
    split: str,
    out_metrics: str | Path,
    out_figure: str | Path,
    cfg: Mapping | None = None,
    *,
    threads: int | None = None,
) -> dict:
    """``metrics.json`` (COCO mAP, P/R/F1, speed) and the PR-curve figure of one split."""
    from .evaluate import evaluate_detector

    _set_threads(threads)
    return evaluate_detector(weights, data, split, out_metrics, out_figure, cfg=cfg)
