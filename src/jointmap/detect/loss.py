"""Training loss: task-aligned assigner (TOOD, Feng et al. 2021) + BCE + SIoU/CIoU + DFL.

``L = λ_box · L_box + λ_cls · L_cls + λ_dfl · L_dfl`` (defaults 7.5 / 0.5 / 1.5, YOLOv8's gains).
``L_cls`` is BCE against IoU-aware soft targets (normalised alignment metric), ``L_box`` is
``1 − SIoU`` (or ``1 − CIoU`` for the ablation) weighted by the soft target, ``L_dfl`` is the
distribution focal loss (Li et al. 2020) on the two bins that bracket the target distance.
All three are normalised by the sum of soft targets.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .boxes import bbox_iou
from .decode import bbox2dist, dfl_expectation, dist2bbox, make_anchors, split_outputs


class TaskAlignedAssigner(nn.Module):
    """Assign each GT the ``topk`` anchors (centre inside the GT) with largest ``s^α · u^β``.

    ``s`` is the predicted probability of the GT's class, ``u`` the IoU of the predicted box
    with the GT. An anchor claimed by several GTs keeps the one with the highest IoU.
    Soft targets: ``t / max_t · max_u`` per GT (``t`` the alignment metric).
    """

    def __init__(self, topk: int = 10, alpha: float = 0.5, beta: float = 6.0, eps: float = 1e-9):
        super().__init__()
        self.topk, self.alpha, self.beta, self.eps = topk, alpha, beta, eps

    @torch.no_grad()
    def forward(self, pd_scores, pd_bboxes, anc_points, gt_labels, gt_bboxes, mask_gt):
        """Shapes: pd_scores (B,A,C) probs, pd_bboxes (B,A,4) xyxy px, anc_points (A,2) px,
        gt_labels (B,M,1) long, gt_bboxes (B,M,4) px, mask_gt (B,M,1) bool.

        Returns target_labels (B,A), target_bboxes (B,A,4), target_scores (B,A,C),
        fg_mask (B,A) bool, target_gt_idx (B,A).
        """
        b, a, c = pd_scores.shape
        m = gt_bboxes.shape[1]
        dev = pd_scores.device
        if m == 0:
            return (
                torch.zeros(b, a, dtype=torch.long, device=dev),
                torch.zeros(b, a, 4, device=dev),
                torch.zeros_like(pd_scores),
                torch.zeros(b, a, dtype=torch.bool, device=dev),
                torch.zeros(b, a, dtype=torch.long, device=dev),
            )
        lt = anc_points[None, None] - gt_bboxes[:, :, None, :2]
        rb = gt_bboxes[:, :, None, 2:] - anc_points[None, None]
        mask_in = torch.cat([lt, rb], -1).amin(-1) > self.eps  # (B,M,A)
        mask_in = mask_in & mask_gt.bool()
        overlaps = bbox_iou(gt_bboxes[:, :, None, :], pd_bboxes[:, None, :, :], "iou")
        overlaps = (overlaps.clamp(min=0) * mask_in).to(pd_scores.dtype)
        labels = gt_labels.long().squeeze(-1).clamp(0, c - 1)  # (B,M)
        scores = torch.gather(pd_scores.permute(0, 2, 1), 1, labels[..., None].expand(b, m, a))
        align = scores.pow(self.alpha) * overlaps.pow(self.beta) * mask_in
        k = min(self.topk, a)
        topk_idx = align.topk(k, dim=-1).indices  # (B,M,k)
        topk_mask = torch.zeros_like(mask_in)
        topk_mask.scatter_(-1, topk_idx, True)
        mask_pos = topk_mask & mask_in  # (B,M,A)
        # an anchor assigned to several GTs keeps the GT it overlaps most
        multi = mask_pos.sum(1) > 1  # (B,A)
        if multi.any():
            best = overlaps.argmax(1)  # (B,A)
            best_mask = F.one_hot(best, m).permute(0, 2, 1).bool()
            mask_pos = torch.where(multi[:, None], best_mask & mask_in, mask_pos)
        fg = mask_pos.any(1)
        gt_idx = mask_pos.float().argmax(1)  # (B,A)
        bi = torch.arange(b, device=dev)[:, None]
        t_labels = labels[bi, gt_idx]
        t_boxes = gt_bboxes[bi, gt_idx]
        t_scores = F.one_hot(t_labels, c).to(pd_scores.dtype) * fg[..., None]
        align = align * mask_pos
        pos_align_max = align.amax(-1, keepdim=True)
        pos_ov_max = (overlaps * mask_pos).amax(-1, keepdim=True)
        norm = (align * pos_ov_max / (pos_align_max + self.eps)).amax(1)  # (B,A)
        t_scores = t_scores * norm[..., None]
        return t_labels, t_boxes, t_scores, fg, gt_idx


def dfl_loss(pred: Tensor, target: Tensor, reg_max: int) -> Tensor:
    """Distribution focal loss: pred ``(N, 4*reg_max)`` logits, target ``(N, 4)`` distances."""
    pred = pred.reshape(-1, reg_max)
    t = target.reshape(-1)
    tl = t.floor().long()
    tr = (tl + 1).clamp(max=reg_max - 1)
    wl = tr.to(t.dtype) - t
    wr = 1 - wl
    loss = F.cross_entropy(pred, tl, reduction="none") * wl
    loss = loss + F.cross_entropy(pred, tr, reduction="none") * wr
    return loss.reshape(-1, 4).mean(-1)


class DetectionLoss:
    """Loss for :class:`~jointmap.detect.model.JointDetector` outputs.

    ``loss(outs, targets)`` with ``targets`` an ``(N, 6)`` tensor
    ``[batch_index, class, x1, y1, x2, y2]`` in input-image pixels. Returns ``(total, parts)``
    where ``parts`` holds the detached ``box``, ``cls``, ``dfl`` terms (already weighted).
    """

    def __init__(
        self,
        model,
        box_loss: str = "siou",
        box_gain: float = 7.5,
        cls_gain: float = 0.5,
        dfl_gain: float = 1.5,
        topk: int = 10,
        alpha: float = 0.5,
        beta: float = 6.0,
    ):
        if box_loss not in ("siou", "ciou", "giou", "iou"):
            raise ValueError(f"box_loss must be siou, ciou, giou or iou, not {box_loss!r}")
        self.nc, self.reg_max, self.strides = model.nc, model.reg_max, model.strides
        self.box_loss = box_loss
        self.gains = (box_gain, cls_gain, dfl_gain)
        self.assigner = TaskAlignedAssigner(topk, alpha, beta)

    @staticmethod
    def _pad_targets(targets: Tensor, batch: int) -> tuple[Tensor, Tensor, Tensor]:
        if targets.numel() == 0:
            z = targets.new_zeros(batch, 0, 1)
            return z, targets.new_zeros(batch, 0, 4), z.bool()
        idx = targets[:, 0].long()
        counts = torch.bincount(idx, minlength=batch)
        m = int(counts.max())
        labels = targets.new_zeros(batch, m, 1)
        boxes = targets.new_zeros(batch, m, 4)
        mask = torch.zeros(batch, m, 1, dtype=torch.bool, device=targets.device)
        for i in range(batch):
            sel = targets[idx == i]
            n = sel.shape[0]
            labels[i, :n, 0] = sel[:, 1]
            boxes[i, :n] = sel[:, 2:6]
            mask[i, :n] = True
        return labels, boxes, mask

    def __call__(self, outs: list[Tensor], targets: Tensor) -> tuple[Tensor, dict[str, float]]:
        pred_dist, pred_cls = split_outputs(outs, self.reg_max, self.nc)
        b = pred_cls.shape[0]
        anchors, stride = make_anchors(outs, self.strides)
        pred_boxes = dist2bbox(dfl_expectation(pred_dist, self.reg_max), anchors)  # grid units
        gt_labels, gt_boxes, mask_gt = self._pad_targets(targets.to(pred_cls.dtype), b)
        _, t_boxes, t_scores, fg, _ = self.assigner(
            pred_cls.detach().sigmoid(),
            (pred_boxes.detach() * stride).to(gt_boxes.dtype),
            anchors * stride,
            gt_labels,
            gt_boxes,
            mask_gt,
        )
        ts_sum = t_scores.sum().clamp(min=1.0)
        l_cls = F.binary_cross_entropy_with_logits(pred_cls, t_scores, reduction="none").sum()
        l_cls = l_cls / ts_sum
        l_box = pred_cls.new_zeros(())
        l_dfl = pred_cls.new_zeros(())
        if fg.any():
            w = t_scores.sum(-1)[fg]
            t_boxes_g = t_boxes / stride  # grid units
            iou = bbox_iou(pred_boxes[fg], t_boxes_g[fg], self.box_loss)
            l_box = ((1.0 - iou) * w).sum() / ts_sum
            t_dist = bbox2dist(anchors, t_boxes_g, self.reg_max - 1)
            l_dfl = (dfl_loss(pred_dist[fg], t_dist[fg], self.reg_max) * w).sum() / ts_sum
        g_box, g_cls, g_dfl = self.gains
        parts = {"box": g_box * l_box, "cls": g_cls * l_cls, "dfl": g_dfl * l_dfl}
        total = parts["box"] + parts["cls"] + parts["dfl"]
        return total, {k: float(v.detach()) for k, v in parts.items()}
