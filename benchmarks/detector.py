"""Peer benchmark: ultralytics YOLOv8-n trained on the ablation's data with the same budget.

ultralytics is AGPL: it is never imported by ``src/`` nor by this process. It lives in a
throwaway venv (``--peer-python``, default ``/tmp/peer/bin/python``)::

    python3.11 -m venv /tmp/peer
    /tmp/peer/bin/pip install torch==2.13.0
    /tmp/peer/bin/pip install --no-deps torchvision==0.28.0 ultralytics==8.4.190
    /tmp/peer/bin/pip install numpy matplotlib opencv-python-headless pillow pyyaml requests \
        scipy psutil polars ultralytics-thop

and this script runs itself there (``--worker``) without network access (``unshare -n``
when available; nothing is downloaded: the model is built from ``yolov8n.yaml``, no
pretrained weights, as the jointmap rows are trained from scratch).

torchvision: the only torchvision 0.28.0 (the release for torch 2.13.0) the registry offers is
linked against the CUDA build of torch (``libtorch_cuda.so``, ``libc10_cuda.so``), so beside
the CPU torch ``import torchvision`` fails with ``RuntimeError: operator torchvision::nms does
not exist``. ultralytics builds and trains without it, but imports it (for its NMS kernel)
before validation and prediction. The worker therefore puts a stand-in ``torchvision`` module
whose ``ops.nms`` is ultralytics' own pure-torch ``TorchNMS.nms`` (documented by ultralytics
to match torchvision's) in ``sys.modules`` when the real one cannot be imported; nothing else
of ultralytics is changed.

Budget (the same as ``benchmarks/detector_ablation.py``): epochs, image size, batch, mosaic
probability and close-mosaic epochs; optimiser and the rest are ultralytics' defaults
(``optimizer=auto``: AdamW, lr 0.002 for one class at this iteration count). One torch
thread, CPU. Each finished seed leaves ``<ablation cache>/<budget>/peer_s<seed>/run.json``
in the ablation's record format (the ablation table picks it up as the peer row).

Evaluation: the final (EMA) weights ``last.pt`` predict val and test with ultralytics'
predictor (``conf=0.001``, ``iou=0.6``, ``max_det=300``, at the training size); the boxes are
scored here by :func:`jointmap.detect.evaluate.coco_evaluate` (pycocotools), as the
jointmap rows. Speed: the fused model's forward + ultralytics ``non_max_suppression``
(conf 0.25, IoU 0.5) on square-letterboxed test images at ``--speed-px``, batch 1, 1 thread
(the jointmap rows time forward + decode + NMS the same way).

Usage::

    python benchmarks/detector.py --epochs 4 --img-size 320 --seeds 0 1
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parent
CACHE = ROOT / ".cache"


# ------------------------------------------------------------------ worker (peer venv only)
def _torchvision_or_standin() -> str:
    try:
        import torchvision  # noqa: F401

        return "torchvision " + torchvision.__version__
    except Exception as exc:  # noqa: BLE001 - CUDA-linked wheel beside a CPU torch
        import types

        from ultralytics.utils.nms import TorchNMS

        for k in [k for k in sys.modules if k == "torchvision" or k.startswith("torchvision.")]:
            del sys.modules[k]
        tv = types.ModuleType("torchvision")
        tv.ops = types.ModuleType("torchvision.ops")
        tv.ops.nms = TorchNMS.nms
        tv.__version__ = "stand-in"
        sys.modules["torchvision"] = tv
        sys.modules["torchvision.ops"] = tv.ops
        return f"stand-in (ultralytics TorchNMS); import torchvision failed: {exc}"


def peer_speed(yolo, images, px: int, warmup: int = 3) -> dict:
    """Fused model forward + ultralytics NMS (conf 0.25, IoU 0.5), square letterbox, batch 1."""
    import cv2
    import numpy as np
    import torch
    from ultralytics.data.augment import LetterBox
    from ultralytics.utils.nms import non_max_suppression

    net = yolo.model.fuse().eval()
    lb = LetterBox(new_shape=(px, px), auto=False)
    xs = []
    for p in images:
        im = lb(image=cv2.imread(str(p)))[..., ::-1].copy()
        xs.append(torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1)[None].float() / 255)
    load0 = os.getloadavg()[0]
    with torch.no_grad():
        for x in xs[:warmup]:
            non_max_suppression(net(x), 0.25, 0.5)
        t1 = time.perf_counter()
        for x in xs:
            non_max_suppression(net(x), 0.25, 0.5)
        dt = time.perf_counter() - t1
    return {
        "images_per_s": len(xs) / dt, "s_per_image": dt / len(xs), "img_size_px": px,
        "batch_size": 1, "threads": torch.get_num_threads(), "device": "cpu", "fused": True,
        "load_avg_1min": [load0, os.getloadavg()[0]],
    }  # fmt: skip


def speed_worker(a) -> int:
    """``--speed-only WEIGHTS``: one :func:`peer_speed` measurement, JSON on stdout."""
    import torch

    torch.set_num_threads(1)
    _torchvision_or_standin()
    from ultralytics import YOLO

    images = [Path(p) for p in a.images]
    print(json.dumps(peer_speed(YOLO(a.speed_only), images, a.speed_px)))
    return 0


def worker(a) -> int:
    import torch

    torch.set_num_threads(1)
    tv = _torchvision_or_standin()
    import ultralytics
    import ultralytics.utils.torch_utils as tu
    from ultralytics import YOLO

    tu.NUM_THREADS = 1  # select_device() resets torch's thread count to this
    run = Path(a.run_dir)
    run.mkdir(parents=True, exist_ok=True)
    model = YOLO("yolov8n.yaml")
    t0 = time.perf_counter()
    model.train(
        data=str(a.data), epochs=a.epochs, imgsz=a.img_size, batch=a.batch, workers=0,
        device="cpu", seed=a.seed, deterministic=True, mosaic=a.mosaic,
        close_mosaic=a.close_mosaic, plots=False, amp=False, val=False, pretrained=False,
        project=str(run), name="train", exist_ok=True, verbose=False,
    )  # fmt: skip
    train_s = time.perf_counter() - t0
    losses = []
    csv = run / "train" / "results.csv"
    if csv.is_file():
        import csv as _csv

        with open(csv) as f:
            for row in _csv.DictReader(f):
                row = {k.strip(): v for k, v in row.items()}
                losses.append(round(sum(float(row[k]) for k in row if k.startswith("train/")), 5))
    best = YOLO(str(run / "train" / "weights" / "last.pt"))
    params = int(sum(p.numel() for p in best.model.parameters()))  # 1 class, before fusing
    import yaml

    meta = yaml.safe_load(Path(a.data).read_text())
    base = Path(meta.get("path") or Path(a.data).parent)
    if not base.is_absolute():
        base = Path(a.data).parent / base
    dets = {}
    for sp in ("val", "test"):
        imgs = sorted((base / meta[sp]).glob("*.jpg"))
        rows = []
        for r in best.predict(
            [str(p) for p in imgs], imgsz=a.img_size, conf=0.001, iou=0.6, max_det=300,
            device="cpu", verbose=False, stream=True,
        ):  # fmt: skip
            b = r.boxes
            for xyxy, s, c in zip(b.xyxy.tolist(), b.conf.tolist(), b.cls.tolist(), strict=True):
                rows.append([Path(r.path).name, *xyxy, s, int(c)])
        dets[sp] = rows
    test_imgs = sorted((base / meta["test"]).glob("*.jpg"))[:20]
    speed = peer_speed(best, test_imgs, a.speed_px)
    out = {
        "versions": {"ultralytics": ultralytics.__version__, "torch": torch.__version__,
                     "torchvision": tv},
        "parameters": params, "train_seconds": round(train_s, 1), "losses": losses,
        "detections": dets,
        "speed": speed,
    }  # fmt: skip
    (run / "worker.json").write_text(json.dumps(out) + "\n")
    return 0


# -------------------------------------------------------------------- driver (project venv)
def evaluate(worker_json: Path, data: Path) -> dict:
    import pandas as pd
    from PIL import Image

    from jointmap.detect.evaluate import coco_evaluate, load_split

    w = json.loads(worker_json.read_text())
    res = {}
    for sp in ("val", "test"):
        images, gt = load_split(data, sp)
        sizes = {}
        for p in images:
            with Image.open(p) as im:
                sizes[p.name] = im.size
        det = pd.DataFrame(
            w["detections"][sp], columns=["image", "x1", "y1", "x2", "y2", "score", "class"]
        )
        m = coco_evaluate(gt, det, sizes, max_det=300)
        res[sp] = {
            k: getattr(m, k)
            for k in ("map50", "map50_95", "precision", "recall", "f1", "best_threshold",
                      "n_images", "n_gt", "n_det")
        }  # fmt: skip
    return {**res, "speed": w["speed"], "parameters": w["parameters"],
            "train_seconds": w["train_seconds"], "losses": w["losses"],
            "versions": w["versions"]}  # fmt: skip


def run_seed(a, seed: int, tag_dir: Path) -> dict:
    from detector_ablation import save_run  # benchmarks/ is on sys.path (main)

    run_dir = tag_dir / f"peer_s{seed}"
    done = run_dir / "run.json"
    if done.is_file():
        return json.loads(done.read_text())
    run_dir.mkdir(parents=True, exist_ok=True)
    cmd = [
        str(a.peer_python), str(Path(__file__).resolve()), "--worker", "--data", str(a.data),
        "--img-size", str(a.img_size), "--epochs", str(a.epochs), "--batch", str(a.batch),
        "--mosaic", f"{a.mosaic:g}", "--close-mosaic", str(a.close_mosaic),
        "--speed-px", str(a.speed_px), "--seed", str(seed), "--run-dir", str(run_dir),
    ]  # fmt: skip
    if shutil.which("unshare") and os.geteuid() == 0:
        cmd = ["unshare", "-n", *cmd]  # no network: nothing may be fetched
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", YOLO_OFFLINE="1",
               YOLO_CONFIG_DIR=str(run_dir / "cfg"))  # fmt: skip
    print(f"[peer seed {seed}] {shlex.join(cmd)}", flush=True)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    with open(run_dir / "train.log", "a") as log:
        subprocess.run(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, check=True)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    ev = evaluate(run_dir / "worker.json", a.data)
    rec = {
        "row": "peer", "label": "ultralytics YOLOv8-n (peer)", "eca": False, "bifpn": False,
        "box_loss": "ciou", "seed": seed, "command": shlex.join(cmd),
        "train_wall_seconds": round(wall, 1), "load_avg_1min": [load0, load1],
        "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"), **ev,
    }  # fmt: skip
    save_run(done, rec, f"peer seed {seed}")
    return rec


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--run-dir", help=argparse.SUPPRESS)
    p.add_argument("--speed-only", help=argparse.SUPPRESS)
    p.add_argument("--images", nargs="*", help=argparse.SUPPRESS)
    p.add_argument("--peer-python", type=Path, default=Path("/tmp/peer/bin/python"))
    p.add_argument("--data", type=Path, default=None,
                   help="data.yaml (default: the ablation's benchmarks/.cache/det_*/)")  # fmt: skip
    p.add_argument("--img-size", type=int, default=320)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--lr", type=float, default=0.002, help="only names the budget folder")
    p.add_argument("--mosaic", type=float, default=0.5)
    p.add_argument("--close-mosaic", type=int, default=1)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--speed-px", type=int, default=416)
    a = p.parse_args(argv)
    if a.worker:
        return speed_worker(a) if a.speed_only else worker(a)
    if a.data is None:
        found = sorted(CACHE.glob("det_*/data.yaml"))
        if not found:
            p.error("no dataset in benchmarks/.cache/: run benchmarks/detector_ablation.py first")
        a.data = found[-1]
    sys.path.insert(0, str(ROOT))
    from detector_ablation import budget_tag

    tag_dir = CACHE / "ablation" / budget_tag(a)
    for s in a.seeds:
        run_seed(a, s, tag_dir)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
