"""Box operations in torch: format conversion, IoU / GIoU / CIoU / SIoU and greedy NMS.

All boxes are ``(..., 4)`` tensors; ``xyxy`` is (x1, y1, x2, y2), ``xywh`` is (cx, cy, w, h).
The pairwise IoU functions (:func:`bbox_iou`, :func:`siou`) broadcast over leading dimensions,
:func:`box_iou_matrix` returns the ``(N, M)`` IoU matrix.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

EPS = 1e-7


def xywh2xyxy(b: Tensor) -> Tensor:
    """(cx, cy, w, h) -> (x1, y1, x2, y2)."""
    c, wh = b[..., :2], b[..., 2:4] / 2
    return torch.cat([c - wh, c + wh], dim=-1)


def xyxy2xywh(b: Tensor) -> Tensor:
    """(x1, y1, x2, y2) -> (cx, cy, w, h)."""
    return torch.cat([(b[..., :2] + b[..., 2:4]) / 2, b[..., 2:4] - b[..., :2]], dim=-1)


def box_area(b: Tensor) -> Tensor:
    return (b[..., 2] - b[..., 0]).clamp(min=0) * (b[..., 3] - b[..., 1]).clamp(min=0)


def box_iou_matrix(a: Tensor, b: Tensor) -> Tensor:
    """IoU of every box in ``a`` (N, 4) with every box in ``b`` (M, 4), xyxy -> (N, M)."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    return inter / (box_area(a)[:, None] + box_area(b)[None, :] - inter + EPS)


def _parts(b1: Tensor, b2: Tensor, eps: float):
    x1, y1, x2, y2 = b1.unbind(-1)
    u1, v1, u2, v2 = b2.unbind(-1)
    w1, h1 = (x2 - x1).clamp(min=0), (y2 - y1).clamp(min=0)
    w2, h2 = (u2 - u1).clamp(min=0), (v2 - v1).clamp(min=0)
    iw = (torch.minimum(x2, u2) - torch.maximum(x1, u1)).clamp(min=0)
    ih = (torch.minimum(y2, v2) - torch.maximum(y1, v1)).clamp(min=0)
    inter = iw * ih
    union = w1 * h1 + w2 * h2 - inter + eps
    iou = inter / union
    cw = torch.maximum(x2, u2) - torch.minimum(x1, u1)  # enclosing box width
    ch = torch.maximum(y2, v2) - torch.minimum(y1, v1)
    return iou, union, (w1, h1, w2, h2), (cw, ch)


def bbox_iou(b1: Tensor, b2: Tensor, kind: str = "iou", eps: float = EPS) -> Tensor:
    """Element-wise (broadcast) IoU between xyxy boxes; ``kind`` in iou/giou/ciou/siou."""
    if kind == "siou":
        return siou(b1, b2, eps=eps)
    iou, union, (w1, h1, w2, h2), (cw, ch) = _parts(b1, b2, eps)
    if kind == "iou":
        return iou
    if kind == "giou":
        c_area = cw * ch + eps
        return iou - (c_area - union) / c_area
    if kind == "ciou":
        c2 = cw**2 + ch**2 + eps
        rho2 = (
            (b2[..., 0] + b2[..., 2] - b1[..., 0] - b1[..., 2]) ** 2
            + (b2[..., 1] + b2[..., 3] - b1[..., 1] - b1[..., 3]) ** 2
        ) / 4
        v = (4 / math.pi**2) * (torch.atan(w2 / (h2 + eps)) - torch.atan(w1 / (h1 + eps))) ** 2
        with torch.no_grad():
            alpha = v / (v - iou + (1 + eps))
        return iou - (rho2 / c2 + v * alpha)
    raise ValueError(f"unknown IoU kind {kind!r} (iou, giou, ciou, siou)")


def siou(pred: Tensor, target: Tensor, theta: float = 4.0, eps: float = EPS) -> Tensor:
    """SIoU (Gevorgyan 2022): ``IoU - (distance_cost + shape_cost) / 2``; loss is ``1 - SIoU``.

    Angle cost ``Λ = cos(2·arcsin(sin α) − π/2)`` with α the angle of the centre-to-centre
    vector to the x axis (the smaller of α and π/2 − α is used, i.e. β when α > π/4);
    distance cost ``Δ = Σ_{t∈x,y} (1 − exp(−γ ρ_t))`` with ``γ = 2 − Λ`` and ``ρ_t`` the centre
    offset normalised by the enclosing box side, squared; shape cost
    ``Ω = Σ_{t∈w,h} (1 − exp(−ω_t))^θ`` with ``ω_w = |w − w_gt| / max(w, w_gt)``.
    """
    iou, _, (w1, h1, w2, h2), (cw, ch) = _parts(pred, target, eps)
    s_cw = (target[..., 0] + target[..., 2] - pred[..., 0] - pred[..., 2]) * 0.5
    s_ch = (target[..., 1] + target[..., 3] - pred[..., 1] - pred[..., 3]) * 0.5
    sigma = torch.sqrt(s_cw**2 + s_ch**2 + eps)  # eps inside: finite gradient at zero offset
    sin_a1 = torch.abs(s_cw) / sigma
    sin_a2 = torch.abs(s_ch) / sigma
    thr = math.sqrt(2) / 2
    sin_a = torch.where(sin_a1 > thr, sin_a2, sin_a1)
    angle_cost = torch.cos(torch.arcsin(sin_a.clamp(-1, 1)) * 2 - math.pi / 2)
    rho_x = (s_cw / (cw + eps)) ** 2
    rho_y = (s_ch / (ch + eps)) ** 2
    gamma = angle_cost - 2  # = -(2 - Λ)
    distance_cost = 2 - torch.exp(gamma * rho_x) - torch.exp(gamma * rho_y)
    om_w = torch.abs(w1 - w2) / (torch.maximum(w1, w2) + eps)
    om_h = torch.abs(h1 - h2) / (torch.maximum(h1, h2) + eps)
    shape_cost = (1 - torch.exp(-om_w)) ** theta + (1 - torch.exp(-om_h)) ** theta
    return iou - 0.5 * (distance_cost + shape_cost)


def nms(boxes: Tensor, scores: Tensor, iou_thres: float = 0.5) -> Tensor:
    """Greedy NMS: indices of kept boxes (xyxy), sorted by decreasing score.

    The IoU matrix is computed once; the greedy sweep walks the score order and drops every
    later box whose IoU with a kept box exceeds ``iou_thres``.
    """
    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    order = torch.argsort(scores, descending=True)
    iou = box_iou_matrix(boxes[order], boxes[order])
    over = torch.triu(iou > iou_thres, diagonal=1)
    n = order.numel()
    removed = torch.zeros(n, dtype=torch.bool, device=boxes.device)
    over_l = over.cpu()
    rem = removed.cpu()
    for i in range(n):
        if rem[i]:
            continue
        rem |= over_l[i]
    keep = ~rem
    return order[keep.to(boxes.device)]


def batched_nms(boxes: Tensor, scores: Tensor, classes: Tensor, iou_thres: float = 0.5) -> Tensor:
    """Class-aware NMS: boxes of different classes never suppress each other (coordinate offset)."""
    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    offset = classes.to(boxes.dtype)[:, None] * (boxes.max() + 1)
    return nms(boxes + offset, scores, iou_thres)
