"""Tests of the image-side detector (jointmap.detect): boxes, SIoU, NMS, ECA, model, TAL, DFL,
decode/letterbox, training (overfit), checkpoints and mAP."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch
from PIL import Image

from jointmap.detect.boxes import (
    batched_nms,
    bbox_iou,
    box_iou_matrix,
    nms,
    siou,
    xywh2xyxy,
    xyxy2xywh,
)
from jointmap.detect.decode import (
    decode_outputs,
    dfl_expectation,
    letterbox,
    make_anchors,
    postprocess,
    predict_image,
    unletterbox_boxes,
)
from jointmap.detect.loss import DetectionLoss, TaskAlignedAssigner, dfl_loss
from jointmap.detect.model import ECA, JointDetector, eca_kernel_size
from jointmap.detect.train import (
    YoloDataset,
    average_precision,
    compute_ap,
    evaluate_map,
    load_checkpoint,
    match_detections,
    save_checkpoint,
    train,
)

T = torch.tensor


@pytest.fixture(autouse=True)
def _one_thread():
    """Tiny models run several times faster on one thread on a busy 2-core machine."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def tiny(**kw) -> JointDetector:
    torch.manual_seed(0)
    return JointDetector(width_mult=0.125, depth_mult=0.33, **kw)


# ------------------------------------------------------------------------------------ boxes
def test_xywh_roundtrip():
    b = T([[10.0, 20.0, 4.0, 6.0]])
    assert torch.allclose(xywh2xyxy(b), T([[8.0, 17.0, 12.0, 23.0]]))
    assert torch.allclose(xyxy2xywh(xywh2xyxy(b)), b)


def test_iou_family_hand_values():
    a = T([0.0, 0.0, 2.0, 2.0])
    b = T([1.0, 0.0, 3.0, 2.0])  # overlap 2, union 6
    assert bbox_iou(a, b, "iou").item() == pytest.approx(1 / 3, abs=1e-6)
    # enclosing 3x2 = 6 = union -> GIoU == IoU
    assert bbox_iou(a, b, "giou").item() == pytest.approx(1 / 3, abs=1e-6)
    # CIoU: same shape (v = 0), centre distance 1, enclosing diagonal^2 = 9 + 4 = 13
    assert bbox_iou(a, b, "ciou").item() == pytest.approx(1 / 3 - 1 / 13, abs=1e-6)
    far = T([10.0, 10.0, 11.0, 11.0])
    assert bbox_iou(a, far, "iou").item() == 0.0
    assert bbox_iou(a, far, "giou").item() < 0
    m = box_iou_matrix(torch.stack([a, b]), torch.stack([a, b, far]))
    assert m.shape == (2, 3)
    assert torch.allclose(m, T([[1, 1 / 3, 0], [1 / 3, 1, 0]]), atol=1e-6)


def test_siou_identical_disjoint_and_hand_value():
    a = T([0.0, 0.0, 2.0, 2.0])
    assert bbox_iou(a, a, "iou").item() == pytest.approx(1.0, abs=1e-6)
    assert 1 - siou(a, a).item() == pytest.approx(0.0, abs=1e-6)
    # horizontal shift by 1: α = 0 -> angle cost Λ = cos(-π/2) = 0, γ = 2 - Λ = 2
    # enclosing width 3, ρx = (1/3)^2, ρy = 0 -> Δ = 1 - exp(-2/9); same shape -> Ω = 0
    b = T([1.0, 0.0, 3.0, 2.0])
    expect = 1 / 3 - 0.5 * (1 - math.exp(-2 / 9))
    assert siou(b, a).item() == pytest.approx(expect, abs=1e-5)
    # 45° offset: Λ = 1, γ = 1. shift (1, 1) of a 2x2 box: IoU 1/7, enclosing 3x3, ρ = 1/9
    c = T([1.0, 1.0, 3.0, 3.0])
    expect = 1 / 7 - 0.5 * 2 * (1 - math.exp(-1 / 9))
    assert siou(c, a).item() == pytest.approx(expect, abs=1e-5)
    # shape cost: same centre, widths 2 vs 4 -> ω_w = 0.5, Ω = (1 - e^-0.5)^4
    d = T([-1.0, 0.0, 3.0, 2.0])
    expect = 0.5 - 0.5 * (1 - math.exp(-0.5)) ** 4
    assert siou(d, a).item() == pytest.approx(expect, abs=1e-5)
    # disjoint boxes: IoU 0, SIoU loss > 1 and grows with distance
    e1, e2 = T([4.0, 0.0, 6.0, 2.0]), T([20.0, 0.0, 22.0, 2.0])
    assert 1 - siou(e1, a).item() > 1.0
    assert siou(e2, a).item() < siou(e1, a).item()


def test_siou_gradient_finite_for_identical_boxes():
    p = T([[0.0, 0.0, 2.0, 2.0]], requires_grad=True)
    (1 - siou(p, T([[0.0, 0.0, 2.0, 2.0]]))).sum().backward()
    assert torch.isfinite(p.grad).all()


def test_nms_hand_example():
    boxes = T(
        [
            [0, 0, 10, 10],  # 0: score .9 kept
            [1, 1, 11, 11],  # 1: IoU with 0 = 81/119 = .68 -> suppressed at .5
            [20, 20, 30, 30],  # 2: separate -> kept
            [0, 0, 10, 5],  # 3: IoU with 0 = .5 exactly -> kept (not > .5)
            [21, 21, 31, 31],  # 4: suppressed by 2
        ],
        dtype=torch.float32,
    )
    scores = T([0.9, 0.8, 0.7, 0.6, 0.95])
    keep = nms(boxes, scores, 0.5)
    assert keep.tolist() == [4, 0, 3]  # 4 (.95) suppresses 2; 0 suppresses 1
    # classes: box 1 in another class survives
    keep = batched_nms(boxes, scores, T([0, 1, 0, 0, 0]), 0.5)
    assert sorted(keep.tolist()) == [0, 1, 3, 4]
    assert nms(torch.zeros(0, 4), torch.zeros(0)).numel() == 0


# ------------------------------------------------------------------------------------ model
def test_eca_kernel_size():
    assert eca_kernel_size(64) == 3
    assert eca_kernel_size(256) == 5
    assert eca_kernel_size(512) == 5
    assert eca_kernel_size(1024) == 5
    assert eca_kernel_size(16) == 3
    eca = ECA(256)
    assert eca.conv.kernel_size == (5,)
    assert sum(p.numel() for p in eca.parameters()) == 5
    x = torch.randn(2, 256, 4, 4)
    assert eca(x).shape == x.shape


@pytest.mark.parametrize("eca,bifpn", [(True, True), (False, False), (True, False)])
def test_output_shapes(eca, bifpn):
    m = tiny(eca=eca, bifpn=bifpn, num_classes=3).eval()
    with torch.no_grad():
        outs = m(torch.zeros(1, 3, 256, 256))
    assert [tuple(o.shape) for o in outs] == [(1, 64 + 3, s, s) for s in (32, 16, 8)]
    boxes, scores = decode_outputs(outs, m.reg_max, m.nc)
    assert boxes.shape == (1, 32 * 32 + 16 * 16 + 8 * 8, 4)
    assert scores.shape == (1, 1344, 3)


def test_configs_parameter_counts():
    nano = JointDetector.from_config("nano")
    small = JointDetector.from_config("small")
    base_s = JointDetector.from_config("small", eca=False, bifpn=False, num_classes=80)
    assert 2.5e6 < nano.count_parameters() < 3.5e6
    assert 11e6 < small.count_parameters() < 13e6
    # the plain YOLOv8s layout (80 classes) has 11.17 M parameters (paper Table 4: 11.17 M)
    assert base_s.count_parameters() == pytest.approx(11.17e6, rel=2e-3)
    with pytest.raises(ValueError, match="unknown detector config"):
        JointDetector.from_config("huge")


@pytest.mark.parametrize("eca, bifpn", [(True, True), (False, False)])
def test_fuse_conv_bn_same_outputs(eca, bifpn):
    """Folding BN into the convolutions keeps the eval-mode outputs (the unfused model is the
    reference) and leaves no BatchNorm; non-trivial running statistics so the fold matters."""
    torch.manual_seed(0)
    model = JointDetector(0.25, 0.33, eca=eca, bifpn=bifpn)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    model.eval()
    x = torch.rand(2, 3, 128, 160)
    with torch.no_grad():
        ref = model(x)
        got = model.fuse()(x)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    for r, g in zip(ref, got, strict=True):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-4)


def test_bifpn_weights_non_negative_and_learnable():
    m = tiny()
    ws = [mod.w for mod in m.neck.modules() if hasattr(mod, "eps") and hasattr(mod, "w")]
    assert ws and all(torch.all(w == 1) and w.requires_grad for w in ws)


# ----------------------------------------------------------------------------------- decode
def test_dfl_decode_known_distribution():
    reg_max = 16
    logits = torch.full((1, 4 * reg_max), -1e4)
    logits[0, 3] = 0.0  # left: all mass on bin 3
    logits[0, 16 + 5] = logits[0, 16 + 6] = 0.0  # top: half on 5 and 6 -> 5.5
    logits[0, 32 + 0] = 0.0  # right 0
    logits[0, 48 + 15] = 0.0  # bottom 15
    d = dfl_expectation(logits, reg_max)
    assert torch.allclose(d, T([[3.0, 5.5, 0.0, 15.0]]), atol=1e-5)
    # as a box at anchor (10.5, 10.5) on stride 8
    outs = [torch.zeros(1, 4 * reg_max + 1, 1, 1)]
    outs[0][0, : 4 * reg_max, 0, 0] = logits[0]
    boxes, _ = decode_outputs(outs, reg_max, 1, strides=(8,))
    assert torch.allclose(boxes[0, 0], T([0.5 - 3, 0.5 - 5.5, 0.5, 0.5 + 15]) * 8, atol=1e-4)


def test_anchors_and_postprocess():
    feats = [torch.zeros(1, 1, 2, 3)]
    pts, st = make_anchors(feats, (8,))
    assert pts.tolist()[:4] == [[0.5, 0.5], [1.5, 0.5], [2.5, 0.5], [0.5, 1.5]]
    assert st.shape == (6, 1)
    boxes = T([[[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60]]], dtype=torch.float32)
    scores = T([[[0.9], [0.8], [0.1]]])
    det = postprocess(boxes, scores, conf_thres=0.25, iou_thres=0.5)[0]
    assert det.shape == (1, 6) and det[0, 4].item() == pytest.approx(0.9)


def test_letterbox_roundtrip():
    img = Image.new("RGB", (200, 100), (255, 0, 0))
    arr, lb = letterbox(img, 128)
    assert arr.shape[0] % 32 == 0 and arr.shape[1] % 32 == 0
    assert arr.shape[:2] == (64, 128) and lb.ratio == pytest.approx(0.64)
    arr, lb = letterbox(img, 128, square=True)
    assert arr.shape == (128, 128, 3) and lb.pad_y == 32
    assert tuple(arr[64, 64]) == (255, 0, 0) and tuple(arr[5, 5]) == (114, 114, 114)
    box = T([[20.0, 10.0, 120.0, 90.0]])  # original px
    lbox = box.clone()
    lbox[:, [0, 2]] = lbox[:, [0, 2]] * lb.ratio + lb.pad_x
    lbox[:, [1, 3]] = lbox[:, [1, 3]] * lb.ratio + lb.pad_y
    assert torch.allclose(unletterbox_boxes(lbox, lb), box, atol=1e-4)


# ------------------------------------------------------------------------------------- loss
def test_tal_assigns_gt_to_anchors_inside():
    pts = torch.stack(torch.meshgrid(torch.arange(8.0), torch.arange(8.0), indexing="xy"), -1)
    pts = pts.reshape(-1, 2) * 8 + 4  # 64 anchors on stride 8, 64x64 image
    a = pts.shape[0]
    gt = T([[[16.0, 16.0, 40.0, 40.0]]])  # contains anchor centres 20, 28, 36 -> 9 anchors
    pd_boxes = gt.expand(1, a, 4).clone()  # perfect predictions everywhere
    pd_scores = torch.full((1, a, 1), 0.5)
    assigner = TaskAlignedAssigner(topk=10)
    labels, boxes, scores, fg, idx = assigner(
        pd_scores, pd_boxes, pts, T([[[0]]]), gt, torch.ones(1, 1, 1, dtype=torch.bool)
    )
    inside = (pts[:, 0] > 16) & (pts[:, 0] < 40) & (pts[:, 1] > 16) & (pts[:, 1] < 40)
    assert inside.sum() == 9
    assert torch.equal(fg[0], inside)
    assert torch.allclose(boxes[0, fg[0]], gt[0].expand(9, 4))
    assert torch.allclose(scores[0, fg[0], 0], torch.ones(9))  # IoU 1 -> soft target 1
    assert scores[0, ~fg[0]].abs().sum() == 0
    # top-k limits the positives
    _, _, _, fg3, _ = TaskAlignedAssigner(topk=3)(
        pd_scores, pd_boxes, pts, T([[[0]]]), gt, torch.ones(1, 1, 1, dtype=torch.bool)
    )
    assert fg3.sum() == 3 and bool((fg3[0] & ~inside).sum() == 0)


def test_dfl_loss_minimum_at_target():
    reg_max = 16
    tgt = T([[2.25, 0.0, 7.5, 14.99]])
    good = torch.full((1, 4, reg_max), -30.0)
    for j, t in enumerate(tgt[0].tolist()):
        lo = int(t)
        good[0, j, lo] = math.log(lo + 1 - t + 1e-9)
        good[0, j, min(lo + 1, 15)] = math.log(t - lo + 1e-9)
    bad = torch.zeros(1, 4 * reg_max)
    lg = dfl_loss(good.reshape(1, -1), tgt, reg_max)
    assert lg.item() < dfl_loss(bad, tgt, reg_max).item()


@pytest.mark.parametrize("box_loss", ["siou", "ciou"])
def test_detection_loss_runs_and_backprops(box_loss):
    m = tiny()
    crit = DetectionLoss(m, box_loss=box_loss)
    outs = m(torch.rand(2, 3, 64, 64))
    targets = T([[0, 0, 8.0, 8.0, 40.0, 30.0], [1, 0, 20.0, 20.0, 60.0, 60.0]])
    loss, parts = crit(outs, targets)
    assert torch.isfinite(loss) and all(v > 0 for v in parts.values())
    loss.backward()
    empty, parts = crit(m(torch.rand(1, 3, 64, 64)), torch.zeros(0, 6))
    assert parts["box"] == 0 and parts["cls"] > 0
    with pytest.raises(ValueError):
        DetectionLoss(m, box_loss="l1")


# -------------------------------------------------------------------------------------- mAP
def test_compute_ap_hand_example():
    # 2 GT, 3 detections by confidence: TP, FP, TP
    # recall .5 .5 1, precision 1 .5 .667 -> envelope: .5*1 + .5*(2/3) = 5/6
    assert average_precision(np.array([1, 0, 1]), np.array([0.9, 0.8, 0.7]), 2) == pytest.approx(
        5 / 6
    )
    assert compute_ap(np.array([0.5, 1.0]), np.array([1.0, 1.0])) == pytest.approx(1.0)
    assert average_precision(np.array([0, 0]), np.array([0.9, 0.8]), 2) == 0.0
    assert average_precision(np.array([]), np.array([]), 2) == 0.0


def test_match_detections_hand_example():
    gt = T([[0, 0, 0, 10, 10], [0, 20, 20, 30, 30]], dtype=torch.float32)
    det = T(
        [
            [0, 0, 10, 10, 0.9, 0],  # TP for gt 0
            [1, 1, 10, 10, 0.8, 0],  # duplicate of gt 0 -> FP
            [20, 20, 30, 29, 0.7, 0],  # TP for gt 1
        ],
        dtype=torch.float32,
    )
    tp = match_detections(det, gt)
    assert tp.tolist() == [True, False, True]
    assert average_precision(tp, det[:, 4].numpy(), 2) == pytest.approx(5 / 6)
    det[:, 5] = 1  # wrong class -> no TP
    assert not match_detections(det, gt).any()


# ------------------------------------------------------------------------- dataset/training
def make_rect_dataset(root, n=8, size=128, seed=0):
    """Noise images with 1-2 bright rectangles each, YOLO labels."""
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    for i in range(n):
        img = rng.integers(0, 90, (size, size, 3)).astype(np.uint8)
        lines = []
        for _ in range(int(rng.integers(1, 3))):
            w, h = (int(v) for v in rng.integers(size // 6, size // 2.3, 2))
            x, y = int(rng.integers(0, size - w)), int(rng.integers(0, size - h))
            img[y : y + h, x : x + w] = rng.integers(200, 256, (h, w, 3))
            lines.append(f"0 {(x + w / 2) / size} {(y + h / 2) / size} {w / size} {h / size}")
        Image.fromarray(img).save(root / "images" / f"{i:02d}.png")
        (root / "labels" / f"{i:02d}.txt").write_text("\n".join(lines) + "\n")
    return root


def test_dataset_loading_and_augmentation(tmp_path):
    ds = YoloDataset(make_rect_dataset(tmp_path / "ds", n=2, size=100), img_size=64)
    img, boxes = ds.load(0)
    assert img.shape == (3, 64, 64) and boxes.shape[1] == 5
    raw_img, raw_boxes = ds.raw(0)
    assert torch.allclose(
        boxes[:, 1:], torch.from_numpy(raw_boxes[:, 1:]).float() * 0.64, atol=1e-3
    )
    a1 = ds.load(0, np.random.default_rng(3))
    a2 = ds.load(0, np.random.default_rng(3))
    assert torch.equal(a1[0], a2[0]) and torch.equal(a1[1], a2[1])  # deterministic
    assert (a1[1][:, 1:] >= 0).all() and (a1[1][:, 1:] <= 64).all()
    with pytest.raises(FileNotFoundError):
        YoloDataset(tmp_path / "missing")


def test_split_dataset_from_data_yaml(tmp_path):
    root = tmp_path / "ds"
    make_rect_dataset(tmp_path / "tmp", n=3, size=64)
    for sub in ("images", "labels"):
        (root / sub).mkdir(parents=True)
        (tmp_path / "tmp" / sub).rename(root / sub / "train")
    (root / "data.yaml").write_text(f"path: {root}\ntrain: images/train\nval: images/val\n")
    ds = YoloDataset(root / "data.yaml", img_size=64)
    assert len(ds) == 3 and ds.load(0)[1].shape[0] >= 1
    assert len(YoloDataset(root, img_size=64, split="train")) == 3
    with pytest.raises(FileNotFoundError):
        YoloDataset(root, split="val")


def test_augmentation_keeps_boxes_on_rectangles(tmp_path):
    ds = YoloDataset(make_rect_dataset(tmp_path / "ds", n=4, size=96, seed=1), img_size=96)
    rng = np.random.default_rng(0)
    for i in range(4):
        for _ in range(3):
            img, boxes = ds.load(i, rng, scale=0.4, flip=0.5, hsv=(0, 0, 0))
            for _, x1, y1, x2, y2 in boxes.round().long().tolist():
                inner = img[:, y1 + 2 : y2 - 2, x1 + 2 : x2 - 2]
                if inner.numel():
                    assert inner.mean() > 0.6  # the bright rectangle is under its box


def test_training_is_deterministic(tmp_path):
    ds = YoloDataset(make_rect_dataset(tmp_path / "ds", n=4, size=64), img_size=64)
    runs = []
    for _ in range(2):
        m = tiny()
        res = train(m, ds, epochs=2, batch_size=2, warmup_iters=1, seed=3, num_threads=1)
        runs.append((res["losses"], [p.clone() for p in res["ema"].parameters()]))
    assert runs[0][0] == runs[1][0]
    assert all(torch.equal(a, b) for a, b in zip(runs[0][1], runs[1][1], strict=True))


def test_overfit_synthetic_rectangles(tmp_path):
    """A tiny model learns 8 noise images with bright rectangles: mAP@0.5 > 0.8."""
    ds = YoloDataset(make_rect_dataset(tmp_path / "ds", n=8, size=96), img_size=96)
    m = tiny()
    t0 = time.perf_counter()
    res = train(
        m,
        ds,
        epochs=100,
        batch_size=8,
        lr=0.01,
        warmup_iters=10,
        ema_tau=20,
        aug={"scale": 0.1},
        seed=0,
        checkpoint=tmp_path / "w.pt",
        num_threads=1,
    )
    assert res["losses"][-1] < 0.5 * res["losses"][0]
    result = evaluate_map(res["ema"], ds)
    print(f"overfit: {res['iterations']} it, {time.perf_counter() - t0:.1f} s, {result}")
    assert result["map50"] > 0.8
    assert 0 < result["map50_95"] <= result["map50"]
    # end-to-end on an original image with another size: letterbox, detect, map back
    raw, gt = ds.raw(0)
    big = Image.fromarray(raw).resize((192, 192), Image.NEAREST)
    det = predict_image(res["ema"], big, size=96, conf_thres=0.2)
    assert det.shape[0] >= 1
    iou = box_iou_matrix(det[:, :4], torch.from_numpy(gt[:, 1:] * 2).float())
    assert iou.max(0).values.min() > 0.5  # every GT found, in original-image pixels
    # checkpoint round trip reproduces the EMA model's outputs
    loaded = load_checkpoint(tmp_path / "w.pt")
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        for a, b in zip(res["ema"].eval()(x), loaded(x), strict=True):
            assert torch.allclose(a, b, atol=1e-5)


def test_checkpoint_roundtrip_and_wrong_config(tmp_path):
    m = tiny().eval()
    p = save_checkpoint(m, tmp_path / "a.pt")
    ck = torch.load(p, weights_only=True)
    assert ck["version"] == 1 and ck["config"]["width_mult"] == 0.125
    m2 = load_checkpoint(p, tiny())
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        assert all(torch.equal(a, b) for a, b in zip(m(x), m2(x), strict=True))
    with pytest.raises(ValueError, match="another detector config.*bifpn"):
        load_checkpoint(p, tiny(bifpn=False))
    with pytest.raises(ValueError, match="another detector config.*num_classes"):
        load_checkpoint(p, tiny(num_classes=2))
    bad = tmp_path / "bad.pt"
    torch.save({"weights": 1}, bad)
    with pytest.raises(ValueError, match="not a jointmap detector checkpoint"):
        load_checkpoint(bad)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="not a readable"):
        load_checkpoint(junk)
    ck["version"] = 2
    torch.save(ck, tmp_path / "v2.pt")
    with pytest.raises(ValueError, match="version 2"):
        load_checkpoint(tmp_path / "v2.pt")
