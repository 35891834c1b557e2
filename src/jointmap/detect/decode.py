"""Turning raw head outputs into boxes; letterbox pre-processing and the inverse mapping.

Raw output: a list of ``(B, 4*reg_max + nc, H_i, W_i)`` maps (strides 8/16/32). Anchor points
are cell centres ``(x + 0.5, y + 0.5)`` in grid units; the DFL branch predicts for each side
(left, top, right, bottom) a softmax distribution over ``0..reg_max-1`` whose expectation is the
distance from the anchor point in units of the stride.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from PIL import Image
from torch import Tensor

from .boxes import batched_nms


def make_anchors(feats: list[Tensor], strides, offset: float = 0.5) -> tuple[Tensor, Tensor]:
    """Anchor points ``(A, 2)`` in grid units and the per-anchor stride ``(A, 1)``."""
    pts, strd = [], []
    for f, s in zip(feats, strides, strict=True):
        h, w = f.shape[-2:]
        sy, sx = torch.meshgrid(
            torch.arange(h, dtype=f.dtype, device=f.device) + offset,
            torch.arange(w, dtype=f.dtype, device=f.device) + offset,
            indexing="ij",
        )
        pts.append(torch.stack([sx, sy], -1).reshape(-1, 2))
        strd.append(torch.full((h * w, 1), float(s), dtype=f.dtype, device=f.device))
    return torch.cat(pts), torch.cat(strd)


def split_outputs(outs: list[Tensor], reg_max: int, nc: int) -> tuple[Tensor, Tensor]:
    """Flatten levels: DFL logits ``(B, A, 4*reg_max)`` and class logits ``(B, A, nc)``."""
    b = outs[0].shape[0]
    x = torch.cat([o.reshape(b, 4 * reg_max + nc, -1) for o in outs], 2).permute(0, 2, 1)
    return x[..., : 4 * reg_max], x[..., 4 * reg_max :]


def dfl_expectation(logits: Tensor, reg_max: int = 16) -> Tensor:
    """``(..., 4*reg_max)`` logits -> ``(..., 4)`` expected distances (softmax-weighted bins)."""
    p = logits.reshape(*logits.shape[:-1], 4, reg_max).softmax(-1)
    bins = torch.arange(reg_max, dtype=p.dtype, device=p.device)
    return (p * bins).sum(-1)


def dist2bbox(dist: Tensor, anchors: Tensor) -> Tensor:
    """ltrb distances + anchor points -> xyxy."""
    lt, rb = dist[..., :2], dist[..., 2:]
    return torch.cat([anchors - lt, anchors + rb], -1)


def bbox2dist(anchors: Tensor, boxes: Tensor, max_dist: float) -> Tensor:
    """xyxy -> ltrb distances from the anchor points, clamped to ``[0, max_dist)``."""
    lt = anchors - boxes[..., :2]
    rb = boxes[..., 2:] - anchors
    return torch.cat([lt, rb], -1).clamp(0, max_dist - 0.01)


def decode_outputs(outs: list[Tensor], reg_max: int, nc: int, strides=(8, 16, 32)):
    """Boxes ``(B, A, 4)`` xyxy in input pixels and class probabilities ``(B, A, nc)``."""
    dfl, cls = split_outputs(outs, reg_max, nc)
    anchors, stride = make_anchors(outs, strides)
    boxes = dist2bbox(dfl_expectation(dfl, reg_max), anchors) * stride
    return boxes, cls.sigmoid()


def postprocess(
    boxes: Tensor,
    scores: Tensor,
    conf_thres: float = 0.25,
    iou_thres: float = 0.5,
    max_det: int = 300,
    max_nms: int = 3000,
) -> list[Tensor]:
    """Per image an ``(N, 6)`` tensor ``x1, y1, x2, y2, score, class`` after threshold + NMS."""
    out = []
    for bx, sc in zip(boxes, scores, strict=True):
        conf, cls = sc.max(-1)
        m = conf > conf_thres
        bx, conf, cls = bx[m], conf[m], cls[m]
        if conf.numel() > max_nms:
            top = conf.topk(max_nms).indices
            bx, conf, cls = bx[top], conf[top], cls[top]
        keep = batched_nms(bx, conf, cls, iou_thres)[:max_det]
        out.append(torch.cat([bx[keep], conf[keep, None], cls[keep, None].to(bx.dtype)], 1))
    return out


@torch.no_grad()
def detect(model, images: Tensor, conf_thres: float = 0.25, iou_thres: float = 0.5, max_det=300):
    """Run ``model`` (eval mode) on a ``(B, 3, H, W)`` batch in [0, 1]; detections per image."""
    was_training = model.training
    model.eval()
    try:
        outs = model(images)
    finally:
        model.train(was_training)
    boxes, scores = decode_outputs(outs, model.reg_max, model.nc, model.strides)
    return postprocess(boxes, scores, conf_thres, iou_thres, max_det)


@dataclass(frozen=True)
class Letterbox:
    """How an image was letterboxed: ``new = old * ratio + (pad_x, pad_y)``."""

    ratio: float
    pad_x: int
    pad_y: int
    orig_w: int
    orig_h: int


def letterbox(
    img: Image.Image | np.ndarray,
    size: int = 640,
    stride: int = 32,
    square: bool = False,
    fill: int = 114,
) -> tuple[np.ndarray, Letterbox]:
    """Resize keeping aspect (longer side -> ``size``), pad (centred) to a multiple of ``stride``.

    ``square=True`` pads to ``size x size`` (fixed-shape batches). Returns an ``(H, W, 3)`` uint8
    array and the :class:`Letterbox` needed by :func:`unletterbox_boxes`.
    """
    if isinstance(img, np.ndarray):
        img = Image.fromarray(img)
    img = img.convert("RGB")
    w0, h0 = img.size
    r = size / max(w0, h0)
    w1, h1 = max(1, round(w0 * r)), max(1, round(h0 * r))
    if (w1, h1) != (w0, h0):
        img = img.resize((w1, h1), Image.BILINEAR)
    if square:
        tw = th = size
    else:
        tw, th = -(-w1 // stride) * stride, -(-h1 // stride) * stride
    px, py = (tw - w1) // 2, (th - h1) // 2
    canvas = np.full((th, tw, 3), fill, dtype=np.uint8)
    canvas[py : py + h1, px : px + w1] = np.asarray(img)
    return canvas, Letterbox(r, px, py, w0, h0)


def unletterbox_boxes(boxes: Tensor | np.ndarray, lb: Letterbox):
    """Map xyxy boxes from the letterboxed image back to the original, clipped to its bounds."""
    b = boxes.clone() if isinstance(boxes, Tensor) else np.array(boxes, dtype=np.float64)
    b[..., [0, 2]] = (b[..., [0, 2]] - lb.pad_x) / lb.ratio
    b[..., [1, 3]] = (b[..., [1, 3]] - lb.pad_y) / lb.ratio
    if isinstance(b, Tensor):
        b[..., [0, 2]] = b[..., [0, 2]].clamp(0, lb.orig_w)
        b[..., [1, 3]] = b[..., [1, 3]].clamp(0, lb.orig_h)
    else:
        b[..., [0, 2]] = b[..., [0, 2]].clip(0, lb.orig_w)
        b[..., [1, 3]] = b[..., [1, 3]].clip(0, lb.orig_h)
    return b


def to_tensor(arr: np.ndarray) -> Tensor:
    """``(H, W, 3)`` uint8 -> ``(3, H, W)`` float in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(arr.transpose(2, 0, 1))).float() / 255.0


def predict_image(model, img, size: int = 640, conf_thres: float = 0.25, iou_thres: float = 0.5):
    """Letterbox one PIL/numpy image, detect, map boxes back: ``(N, 6)`` tensor in original px."""
    arr, lb = letterbox(img, size)
    det = detect(model, to_tensor(arr)[None], conf_thres, iou_thres)[0]
    det[:, :4] = unletterbox_boxes(det[:, :4], lb)
    return det
