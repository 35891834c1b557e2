"""Detector inference on image files: weights -> detections table (DESIGN.md ``detect`` stage).

Frames and coordinates
----------------------
Boxes are ``x1, y1, x2, y2`` in pixels of the *original* image as stored (top-left origin,
x right, y down; EXIF orientation tags are ignored, as COLMAP does, so boxes and SfM cameras
use the same pixel grid). ``score`` is the class confidence in [0, 1], ``class`` the class id.

Image input
-----------
:func:`read_image` returns RGB uint8 for every input the detector can use, and raises a
one-line :class:`~jointmap.errors.InputError` naming the file otherwise:

* grayscale (``L``, ``LA``, ``1``, palette) and ``RGBA``/``CMYK`` images are converted to RGB;
* 16-bit (``I;16*``) and 32-bit integer (``I``) images are scaled linearly from the full
  16-bit range, ``v8 = round(v16 / 257)`` (0 -> 0, 65535 -> 255), so exposure is kept as
  recorded; float (``F``) images must lie in [0, 1] and are scaled by 255;
* a missing, empty, truncated or undecodable file is an error (never silently skipped:
  a guided run with a missing photograph would silently lose its ROIs).

Tiled inference
---------------
Large frames (e.g. 4000 x 3000 UAV photographs) are covered by overlapping square windows of
``tile_size_px`` original pixels (each letterboxed to the model size ``img_size_px``), plus a
downscaled pass over the whole frame for objects larger than a tile. Whole-frame boxes lying
inside a tile window are dropped (that tile saw the object whole, at full resolution). All
boxes are mapped to original pixels and merged by :func:`merge_tiled_boxes`:

1. Two boxes from different windows *match* when they have the same class and their IoU,
   computed after clipping both to the intersection of their two windows ("IoU in the common
   field of view", eq. 1), is at least ``merge_iou``. A box cut by a tile border is then
   compared only on the part both windows see, so the two halves of a cut joint match.
2. Clusters grow greedily from the highest score, transitively through matches (a joint cut
   by three tiles is one cluster), but hold at most one box per window (boxes kept apart by
   NMS inside one window stay apart).
3. Each side of the merged box is the score-weighted mean of that side over the members whose
   side is not on an interior tile border (within ``edge_px`` model pixels); where every
   member is cut on a side,
   the outermost value is used. The merged score is the members' maximum. A final class-aware
   NMS at ``iou_thres`` removes what is left of duplicates.

``IoU_w(a, b) = |a∩W ∩ b∩W| / |a∩W ∪ b∩W|`` with ``W = W_a ∩ W_b`` (1)
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from PIL import Image, UnidentifiedImageError

from jointmap.errors import InputError

from .boxes import batched_nms, box_area
from .decode import decode_outputs, letterbox, postprocess, to_tensor, unletterbox_boxes
from .model import JointDetector
from .yolo_labels import DETECTION_COLUMNS, IMAGE_SUFFIXES

logger = logging.getLogger(__name__)

__all__ = [
    "InferenceConfig",
    "detect_images",
    "list_images",
    "load_detector",
    "merge_tiled_boxes",
    "read_image",
    "tile_windows",
]

#: Shipped weights (resources/detector/; rules/common.smk names the same file).
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[3] / "resources" / "detector" / "jointmap-n.pt"

#: ``tile`` values of :class:`InferenceConfig`.
TILE_MODES = ("auto", "always", "never")


@dataclass(frozen=True)
class InferenceConfig:
    """Inference settings (the ``detect`` section of config.yaml, model mode).

    Parameters
    ----------
    img_size_px : int
        Model input size (longer side after letterboxing, px; a multiple of 32).
    conf_thres : float
        Detections with a lower class confidence are dropped (0-1).
    iou_thres : float
        NMS IoU threshold inside one window and for the final clean-up (0-1).
    max_det : int
        Most detections kept per window (and per image after merging).
    tile : {"auto", "always", "never"}
        ``auto`` tiles frames whose longer side exceeds ``tile_min_side_px``.
    tile_size_px : int
        Window edge in original pixels (letterboxed to ``img_size_px``).
    tile_overlap : float
        Overlap of neighbouring windows as a share of ``tile_size_px`` (0-0.9). Set it above
        the size of most joints / tile size so each joint is whole in at least one window.
    tile_min_side_px : int
        ``tile="auto"``: frames with a longer side above this are tiled.
    full_frame : bool
        Also run a downscaled pass over the whole frame when tiling.
    merge_iou : float
        Windowed IoU (eq. 1 of the module docstring) from which boxes of two windows merge.
    edge_px : float
        A box side within this many *model-input* pixels of an interior window border is
        "cut" (``edge_px / ratio`` original pixels for a tile letterboxed by ``ratio``).
    batch_size : int
        Letterboxed images or tiles per forward pass.
    """

    img_size_px: int = 640
    conf_thres: float = 0.25
    iou_thres: float = 0.5
    max_det: int = 300
    tile: str = "auto"
    tile_size_px: int = 640
    tile_overlap: float = 0.2
    tile_min_side_px: int = 1280
    full_frame: bool = True
    merge_iou: float = 0.5
    edge_px: float = 4.0
    batch_size: int = 4

    def __post_init__(self):
        if self.tile not in TILE_MODES:
            raise ValueError(f"tile must be one of {TILE_MODES}, got {self.tile!r}")
        if self.img_size_px < 32 or self.img_size_px % 32:
            raise ValueError(
                f"img_size_px must be a positive multiple of 32, got {self.img_size_px}"
            )
        if not 0 <= self.tile_overlap < 0.9:
            raise ValueError(f"tile_overlap must be in [0, 0.9), got {self.tile_overlap}")
        if self.tile_size_px < 32:
            raise ValueError(f"tile_size_px must be >= 32, got {self.tile_size_px}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")

    @classmethod
    def from_mapping(cls, cfg: dict | None) -> InferenceConfig:
        """Build from a config mapping; keys that are not inference settings are ignored."""
        names = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in (cfg or {}).items() if k in names})

    def to_dict(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------------------------ images
def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as an ``(H, W, 3)`` uint8 RGB array (conversions: module docstring).

    Raises
    ------
    InputError
        Missing, empty, truncated or undecodable file, or a float image outside [0, 1].
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: image not found")
    try:
        with Image.open(path) as im:
            im.load()  # decode now: truncated files fail here, not later
            return _to_rgb8(im, path)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"{path}: cannot read image ({type(exc).__name__}: {exc})") from None


def _to_rgb8(im: Image.Image, path: Path) -> np.ndarray:
    mode = im.mode
    if mode.startswith("I;16") or mode == "I":
        a = np.asarray(im).astype(np.float64)
        a = np.clip(np.round(a / 257.0), 0, 255).astype(np.uint8)
        return np.repeat(a[..., None], 3, axis=2) if a.ndim == 2 else a[..., :3]
    if mode == "F":
        a = np.asarray(im, dtype=np.float64)
        if not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
            raise InputError(
                f"{path}: float image must hold values in [0, 1], "
                f"got [{np.nanmin(a):.3g}, {np.nanmax(a):.3g}]"
            )
        return np.repeat(np.round(a * 255).astype(np.uint8)[..., None], 3, axis=2)
    if mode != "RGB":
        im = im.convert("RGB")
    arr = np.asarray(im)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(f"{path}: unsupported image layout {arr.dtype} {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise InputError(f"{path}: empty image")
    return arr


def list_images(paths: str | Path | Iterable[str | Path]) -> list[Path]:
    """Image files of a folder (sorted, by suffix) or an explicit list (kept in order).

    Raises :class:`InputError` for a missing path or when no image is found.
    """
    if isinstance(paths, str | Path):
        paths = [paths]
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
        elif p.exists() or p.suffix.lower() in IMAGE_SUFFIXES:
            out.append(p)  # a missing file is reported by read_image, naming it
        else:
            raise InputError(f"{p}: no such image or folder")
    if not out:
        names = ", ".join(str(p) for p in paths) or "(none given)"
        raise InputError(f"{names}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return out


# ----------------------------------------------------------------------------------- weights
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_detector(
    path: str | Path,
    *,
    sha256: str | None = None,
    expected_config: dict | str | None = None,
    fuse: bool = True,
) -> JointDetector:
    """Load detector weights (``torch.load(weights_only=True)``) in eval mode, on the CPU.

    With ``fuse`` (default) every BatchNorm is folded into its convolution
    (:meth:`JointDetector.fuse`): same detections, faster inference, not trainable.

    The file's SHA-256 is checked against ``sha256`` when given, else against the ``sha256``
    (or ``weights_sha256``) key of a sidecar ``<weights>.json`` next to it, where one exists.
    With ``expected_config`` (a :class:`~jointmap.detect.model.DetectorConfig` dict or a
    name, "nano"/"small"), weights of any other configuration are refused.

    Raises
    ------
    InputError
        Missing, corrupt or foreign file, weights of another configuration, hash mismatch.
    """
    from .train import load_checkpoint  # train imports heavy bits lazily; keep infer light

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: detector weights not found")
    if sha256 is None:
        side = path.with_suffix(".json")
        if side.is_file():
            try:
                meta = json.loads(side.read_text())
                sha256 = meta.get("sha256") or meta.get("weights_sha256")
            except (json.JSONDecodeError, AttributeError) as exc:
                raise InputError(f"{side}: unreadable weights sidecar ({exc})") from None
    if sha256 is not None:
        got = _sha256(path)
        if got != sha256:
            raise InputError(f"{path}: SHA-256 {got[:12]}... does not match {sha256[:12]}...")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: empty weights file")
    if not zipfile.is_zipfile(path):
        raise InputError(f"{path}: not a torch checkpoint (no zip archive: corrupt or truncated?)")
    target = None
    if expected_config is not None:
        target = JointDetector.from_config(expected_config)
    try:
        model = load_checkpoint(path, target)
    except ValueError as exc:
        msg = str(exc).splitlines()[0]
        raise InputError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
    model = model.eval()
    return model.fuse() if fuse else model


# ------------------------------------------------------------------------------------ tiling
def _starts(length: int, tile: int, step: int) -> list[int]:
    if length <= tile:
        return [0]
    n = math.ceil((length - tile) / step) + 1
    last = length - tile
    return sorted({min(round(i * (length - tile) / (n - 1)), last) for i in range(n)})


def tile_windows(width: int, height: int, tile_px: int, overlap: float) -> np.ndarray:
    """Windows ``(K, 4)`` int ``x0, y0, x1, y1`` covering a ``width x height`` frame.

    Windows are ``tile_px`` square (clipped to the frame where it is smaller), evenly spread so
    that neighbours overlap by at least ``overlap * tile_px`` pixels; the first and last
    windows of a row/column touch the frame borders.
    """
    step = max(1, int(tile_px * (1 - overlap)))
    xs, ys = _starts(width, tile_px, step), _starts(height, tile_px, step)
    return np.array(
        [[x, y, min(x + tile_px, width), min(y + tile_px, height)] for y in ys for x in xs],
        dtype=np.int64,
    ).reshape(-1, 4)


def _windowed_iou(boxes: torch.Tensor, wins: torch.Tensor, i: torch.Tensor) -> torch.Tensor:
    """Eq. (1) of boxes[i] (R, 4) against every box (N, 4): ``(R, N)``."""
    w = torch.cat(
        [
            torch.maximum(wins[i, None, :2], wins[None, :, :2]),
            torch.minimum(wins[i, None, 2:], wins[None, :, 2:]),
        ],
        -1,
    )  # (R, N, 4) common window
    a = torch.cat(
        [
            torch.maximum(boxes[i, None, :2], w[..., :2]),
            torch.minimum(boxes[i, None, 2:], w[..., 2:]),
        ],
        -1,
    )
    b = torch.cat(
        [
            torch.maximum(boxes[None, :, :2], w[..., :2]),
            torch.minimum(boxes[None, :, 2:], w[..., 2:]),
        ],
        -1,
    )
    lt = torch.maximum(a[..., :2], b[..., :2])
    rb = torch.minimum(a[..., 2:], b[..., 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    union = box_area(a) + box_area(b) - inter
    return torch.where(union > 0, inter / union.clamp(min=1e-9), torch.zeros_like(union))


def merge_tiled_boxes(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    classes: torch.Tensor,
    windows: torch.Tensor,
    source: torch.Tensor,
    frame_wh: tuple[int, int],
    *,
    merge_iou: float = 0.5,
    edge_px: float | torch.Tensor = 4.0,
    iou_thres: float = 0.5,
    max_det: int = 300,
) -> torch.Tensor:
    """Merge per-window detections of one frame (method: module docstring).

    Parameters
    ----------
    boxes : (N, 4) float tensor
        xyxy in original-frame pixels.
    scores, classes : (N,) tensors
    windows : (N, 4) tensor
        The window (x0, y0, x1, y1, original px) each box was detected in.
    source : (N,) int tensor
        Window id of each box (one box per window and cluster).
    frame_wh : (width, height) of the frame.
    edge_px : float or (N,) tensor
        Cut tolerance in original pixels (per box: its window's model-pixel tolerance / ratio).

    Returns
    -------
    (M, 6) float tensor ``x1, y1, x2, y2, score, class``, sorted by decreasing score.
    """
    n = boxes.shape[0]
    if n == 0:
        return torch.zeros(0, 6)
    boxes, windows = boxes.double(), windows.double()
    fw, fh = frame_wh
    # a side is cut where it lies on a window border that is not a frame border
    frame = torch.tensor([0.0, 0.0, fw, fh], dtype=torch.float64)
    interior = (windows - frame).abs() > 0.5  # (N, 4) window side inside the frame
    tol = torch.as_tensor(edge_px, dtype=torch.float64).reshape(-1, 1)
    cut = interior & ((boxes - windows).abs() <= tol)
    match = torch.zeros(n, n, dtype=torch.bool)
    for s in range(0, n, 256):
        idx = torch.arange(s, min(s + 256, n))
        match[idx] = _windowed_iou(boxes, windows, idx) >= merge_iou
    match &= classes[:, None] == classes[None, :]
    match &= source[:, None] != source[None, :]
    order = torch.argsort(scores, descending=True, stable=True).tolist()
    assigned = torch.zeros(n, dtype=torch.bool)
    src = source.tolist()
    merged = []
    for seed in order:
        if assigned[seed]:
            continue
        members, used, frontier = [seed], {src[seed]}, [seed]
        assigned[seed] = True
        while frontier:
            k = frontier.pop()
            cand = torch.nonzero(match[k] & ~assigned).flatten().tolist()
            cand.sort(key=lambda j: -float(scores[j]))
            for j in cand:
                if src[j] in used:
                    continue
                used.add(src[j])
                assigned[j] = True
                members.append(j)
                frontier.append(j)
        m = torch.tensor(members)
        b, c, w = boxes[m], cut[m], scores[m].double()
        side = torch.empty(4, dtype=torch.float64)
        for t in range(4):
            ok = ~c[:, t]
            if ok.any():
                side[t] = (b[ok, t] * w[ok]).sum() / w[ok].sum()
            else:
                side[t] = b[:, t].min() if t < 2 else b[:, t].max()
        merged.append(
            torch.cat([side, scores[m].max().double()[None], classes[seed].double()[None]])
        )
    out = torch.stack(merged).float()
    keep = batched_nms(out[:, :4], out[:, 4], out[:, 5], iou_thres)[:max_det]
    return out[keep]


# --------------------------------------------------------------------------------- inference
@dataclass
class _Job:
    """One forward-pass input: a letterboxed crop of image ``img`` seen through ``window``."""

    img: int
    arr: np.ndarray
    lb: object
    window: tuple[int, int, int, int]
    source: int
    full: bool = False  # the downscaled whole-frame pass of a tiled frame


def _jobs_for(k: int, arr: np.ndarray, cfg: InferenceConfig) -> list[_Job]:
    h, w = arr.shape[:2]
    tiled = cfg.tile == "always" or (cfg.tile == "auto" and max(w, h) > cfg.tile_min_side_px)
    if not tiled:
        x, lb = letterbox(arr, cfg.img_size_px)
        return [_Job(k, x, lb, (0, 0, w, h), 0)]
    jobs = []
    wins = tile_windows(w, h, cfg.tile_size_px, cfg.tile_overlap)
    for s, (x0, y0, x1, y1) in enumerate(wins.tolist()):
        x, lb = letterbox(arr[y0:y1, x0:x1], cfg.img_size_px, square=True)
        jobs.append(_Job(k, x, lb, (x0, y0, x1, y1), s))
    if cfg.full_frame and len(wins) > 1:
        x, lb = letterbox(arr, cfg.img_size_px)  # no square padding: its own batch shape
        jobs.append(_Job(k, x, lb, (0, 0, w, h), len(wins), full=True))
    return jobs


@torch.no_grad()
def _run_batch(model: JointDetector, jobs: list[_Job], cfg: InferenceConfig) -> list[torch.Tensor]:
    x = torch.stack([to_tensor(j.arr) for j in jobs])
    outs = model(x)
    boxes, scores = decode_outputs(outs, model.reg_max, model.nc, model.strides)
    dets = postprocess(boxes, scores, cfg.conf_thres, cfg.iou_thres, cfg.max_det)
    res = []
    for j, d in zip(jobs, dets, strict=True):
        d = d.clone()
        d[:, :4] = unletterbox_boxes(d[:, :4], j.lb)
        d[:, [0, 2]] += j.window[0]
        d[:, [1, 3]] += j.window[1]
        res.append(d)
    return res


def _finish(jobs: list[_Job], dets: list[torch.Tensor], wh, cfg: InferenceConfig) -> torch.Tensor:
    if len(jobs) == 1:
        return dets[0]
    # Whole-frame boxes lying inside a tile are dropped: that tile saw the object whole, at
    # full resolution; the whole-frame pass only adds objects larger than any tile.
    tiles = torch.tensor([j.window for j in jobs if not j.full], dtype=torch.float32)
    out = []
    for j, d in zip(jobs, dets, strict=True):
        if j.full and len(d) and len(tiles):
            inside = (d[:, None, :2] >= tiles[None, :, :2] - 0.5).all(-1) & (
                d[:, None, 2:4] <= tiles[None, :, 2:] + 0.5
            ).all(-1)
            d = d[~inside.any(1)]
        out.append(d)
    dets = out
    b = torch.cat([d[:, :4] for d in dets])
    sc = torch.cat([d[:, 4] for d in dets])
    cl = torch.cat([d[:, 5] for d in dets])
    win = torch.cat(
        [
            torch.tensor([j.window] * len(d), dtype=torch.float64).reshape(-1, 4)
            for j, d in zip(jobs, dets, strict=True)
        ]
    )
    src = torch.cat(
        [torch.full((len(d),), j.source, dtype=torch.long) for j, d in zip(jobs, dets, strict=True)]
    )
    tol = torch.cat(
        [
            torch.full((len(d),), cfg.edge_px / j.lb.ratio, dtype=torch.float64)
            for j, d in zip(jobs, dets, strict=True)
        ]
    )
    return merge_tiled_boxes(
        b, sc, cl, win, src, wh,
        merge_iou=cfg.merge_iou, edge_px=tol, iou_thres=cfg.iou_thres,
        max_det=cfg.max_det,
    )  # fmt: skip


def detect_images(
    model: JointDetector,
    images: Sequence[str | Path],
    cfg: InferenceConfig | None = None,
    *,
    log_every_s: float = 10.0,
) -> pd.DataFrame:
    """Run ``model`` over image files; a detections table (DESIGN.md columns).

    Images are read (:func:`read_image`), letterboxed or tiled (``cfg.tile``), batched
    ``cfg.batch_size`` inputs per forward pass, and the boxes mapped back to original pixels.
    A progress line (images done, boxes, rate, ETA) is logged at most every ``log_every_s``
    seconds and at the end. The ``image`` column holds the file name (no folder), as in the
    labels mode and the SfM image table.
    """
    cfg = cfg or InferenceConfig()
    images = [Path(p) for p in images]
    if not images:
        raise InputError("detect: no images given")
    names = [p.name for p in images]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise InputError(f"{images[names.index(sorted(dup)[0])]}: image name given twice")
    model = model.eval()
    rows: list[pd.DataFrame] = []
    t0 = last = time.perf_counter()
    n_boxes, n_inputs = 0, 0
    queue: list[_Job] = []
    pending: dict[int, tuple[list[_Job], list]] = {}
    sizes: dict[int, tuple[int, int]] = {}

    def flush():
        nonlocal queue
        groups: dict[tuple, list[_Job]] = {}
        for j in queue:
            groups.setdefault(j.arr.shape, []).append(j)
        for grp in groups.values():
            for s in range(0, len(grp), cfg.batch_size):
                part = grp[s : s + cfg.batch_size]
                for j, d in zip(part, _run_batch(model, part, cfg), strict=True):
                    pending[j.img][1].append((j, d))
        queue = []

    def emit(k: int):
        nonlocal n_boxes
        jobs_dets = sorted(pending.pop(k)[1], key=lambda jd: jd[0].source)
        det = _finish([j for j, _ in jobs_dets], [d for _, d in jobs_dets], sizes[k], cfg)
        det = det[torch.argsort(det[:, 4], descending=True, stable=True)] if len(det) else det
        n_boxes += len(det)
        d = det.double().numpy()
        rows.append(
            pd.DataFrame(
                {
                    "image": names[k],
                    "x1": d[:, 0],
                    "y1": d[:, 1],
                    "x2": d[:, 2],
                    "y2": d[:, 3],
                    "score": d[:, 4],
                    "class": d[:, 5].round().astype(np.int32),
                }
            )  # fmt: skip
        )

    for k, path in enumerate(images):
        arr = read_image(path)
        sizes[k] = (arr.shape[1], arr.shape[0])
        jobs = _jobs_for(k, arr, cfg)
        n_inputs += len(jobs)
        pending[k] = (jobs, [])
        queue += jobs
        if len(queue) >= cfg.batch_size or k == len(images) - 1:
            flush()
            for kk in sorted(pending):
                if len(pending[kk][1]) == len(pending[kk][0]):
                    emit(kk)
        now = time.perf_counter()
        if now - last >= log_every_s or k == len(images) - 1:
            last = now
            done, rate = k + 1, (k + 1) / max(now - t0, 1e-9)
            logger.info(
                "detect: %d/%d images, %d model inputs, %d boxes, %.2f images/s, ETA %.0f s",
                done, len(images), n_inputs, n_boxes, rate, (len(images) - done) / rate,
            )  # fmt: skip
    table = pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()
    if table.empty:
        return pd.DataFrame({c: pd.Series([], dtype=t) for c, t in DETECTION_COLUMNS.items()})
    return table.astype(DETECTION_COLUMNS)[list(DETECTION_COLUMNS)]
