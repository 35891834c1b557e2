"""Detector ablation like the paper's Table 5: base YOLOv8-n, +ECA, +BiFPN, +SIoU, all three.

Every row is the nano detector of :mod:`jointmap.detect.model` trained by
``python -m jointmap.detect.train`` on the same split with the same budget (image size,
epochs, batch, learning rate, augmentation), once per seed:

======  =====  =====  ========
row     ECA    BiFPN  box loss
======  =====  =====  ========
base    no     no     CIoU
+ECA    yes    no     CIoU
+BiFPN  no     yes    CIoU
+SIoU   no     no     SIoU
all     yes    yes    SIoU
======  =====  =====  ========

Data: the README's detector recipe (``jointmap synth-dataset ... --test-scenarios
granite_steep --val-seeds 7``), generated once into ``benchmarks/.cache/`` (git-ignored)
with the code of ``--src`` (a frozen checkout, e.g. ``git worktree add /tmp/wt_abl HEAD``,
so concurrent changes of the generator do not change the data); train: limestone_blocky and
sandstone_bedded seeds 0-6, val: their seed 7 (unseen sites), test: granite_steep (a
scenario not seen in training).

Each run trains on one torch thread, on the CPU, one run at a time. A finished run leaves
``benchmarks/.cache/ablation/<budget>/<row>_s<seed>/run.json`` (written last, atomically);
started again, the script skips finished runs and an interrupted training resumes after its
last finished epoch (the trainer's ``.state.pt``). Evaluation:
:func:`jointmap.detect.evaluate.evaluate_detector` (pycocotools; ``conf_thres=0.001``,
``iou_thres=0.6``, no tiling, at the training image size) on val and test, P/R/F1 at the
best-F1 score threshold (IoU 0.5); speed: :func:`jointmap.detect.evaluate.inference_speed`
(forward + decode + NMS, batch 1, 1 thread) at ``--speed-px`` on the first test images.

Usage::

    git -C . worktree add /tmp/wt_abl HEAD
    python benchmarks/detector_ablation.py --src /tmp/wt_abl/src --probe   # 1-epoch probe
    python benchmarks/detector_ablation.py --src /tmp/wt_abl/src --seeds 0 1  # 320 px, 4 ep.
    python benchmarks/detector_ablation.py --src /tmp/wt_abl/src --report-only --speed-rounds 10
    python benchmarks/detector_ablation.py --data benchmarks/.cache/det_8a4f208 --report-only

Writes ``benchmarks/results/detector_ablation.md`` (tables, command, date, budget, dataset
hash, machine load) and ``benchmarks/results/detector_ablation.json`` (every run's numbers).
A peer row (ultralytics YOLOv8-n, ``benchmarks/detector.py``) is added when its result
files are found in the cache folder of the same budget.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import platform
import shlex
import shutil
import statistics
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parent
REPO = ROOT.parent
CACHE = ROOT / ".cache"
RESULTS = ROOT / "results"

#: (key, label, ECA, BiFPN, box loss) in table order.
ROWS = [
    ("base", "base YOLOv8-n", False, False, "ciou"),
    ("eca", "+ECA", True, False, "ciou"),
    ("bifpn", "+BiFPN", False, True, "ciou"),
    ("siou", "+SIoU", False, False, "siou"),
    ("all", "+ECA +BiFPN +SIoU", True, True, "siou"),
]
RECIPE = [
    "--seeds", "0", "1", "2", "3", "4", "5", "6", "7", "--images-per-site", "12",
    "--image-size", "640x480", "--test-scenarios", "granite_steep", "--val-seeds", "7",
]  # fmt: skip
SPLITS = ("train", "val", "test")
LOSS_NAME = {"ciou": "CIoU", "siou": "SIoU"}
#: the peer row (benchmarks/detector.py, ultralytics; run records in the same folder)
PEER = ("peer", "ultralytics YOLOv8-n (peer)", False, False, "ciou")
UNFUSED = "all_unfused"  # speed-only row: the full model without the Conv+BN fold


# ------------------------------------------------------------------------------------ setup
def _git_commit(src: Path) -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(src), "status", "--porcelain", "--", "."],
            capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return out + (" (with uncommitted changes)" if dirty else "")


def _env(src: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(src) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env[k] = "1"
    return env


def ensure_dataset(data_dir: Path, src: Path, commit: str) -> Path:
    """The README recipe rendered with the code under ``src`` (skipped when present); the
    commit is kept in ``source.json`` beside ``data.yaml``."""
    yaml_path = data_dir / "data.yaml"
    if yaml_path.is_file():
        return yaml_path
    data_dir.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "jointmap.cli", "synth-dataset", "--out", str(data_dir), *RECIPE]
    print("dataset:", shlex.join(cmd), flush=True)
    subprocess.run(cmd, env=_env(src), check=True)
    (data_dir / "source.json").write_text(json.dumps({"commit": commit}) + "\n")
    return yaml_path


def dataset_hashes(yaml_path: Path) -> dict:
    """sha256 per split (:func:`jointmap.detect.train.dataset_hash`) and over all three."""
    from jointmap.detect.train import YoloDataset, dataset_hash

    out = {}
    for sp in SPLITS:
        ds = YoloDataset(yaml_path, split=sp, cache=False)
        out[sp] = {"sha256": dataset_hash(ds), "images": len(ds)}
    out["all"] = hashlib.sha256("".join(out[s]["sha256"] for s in SPLITS).encode()).hexdigest()
    return out


# -------------------------------------------------------------------------------------- runs
def save_run(done: Path, rec: dict, label: str) -> None:
    """Write a finished run's record (atomically: its presence marks the run done) and
    print its one-line summary."""
    from jointmap.io import atomic_output

    with atomic_output(done) as tmp:
        tmp.write_text(json.dumps(rec, indent=2) + "\n")
    print(
        f"[{label}] train {rec['train_seconds']:.0f} s; val mAP@0.5 "
        f"{rec['val']['map50']:.3f}, test mAP@0.5 {rec['test']['map50']:.3f}, "
        f"{rec['speed']['images_per_s']:.2f} images/s",
        flush=True,
    )


def budget_tag(a) -> str:
    return f"img{a.img_size}_e{a.epochs}_b{a.batch}_lr{a.lr:g}_m{a.mosaic:g}_cm{a.close_mosaic}"


def train_cmd(a, yaml_path: Path, row, seed: int, weights: Path) -> list[str]:
    key, _, eca, bifpn, loss = row
    cmd = [
        sys.executable, "-m", "jointmap.detect.train", str(yaml_path), "--model", "nano",
        "--box-loss", loss, "--img-size", str(a.img_size), "--epochs", str(a.epochs),
        "--batch", str(a.batch), "--lr", f"{a.lr:g}", "--mosaic", f"{a.mosaic:g}",
        "--close-mosaic", str(a.close_mosaic), "--threads", "1", "--device", "cpu",
        "--seed", str(seed), "--log-every", "5", "--out", str(weights),
    ]  # fmt: skip
    if not eca:
        cmd.append("--no-eca")
    if not bifpn:
        cmd.append("--no-bifpn")
    return cmd


def evaluate_run(weights: Path, yaml_path: Path, img_size: int, speed_px: int, out_dir: Path):
    """Val and test metrics (pycocotools) and CPU images/s; one torch thread."""
    import torch

    from jointmap.detect.evaluate import evaluate_detector, inference_speed, load_split
    from jointmap.detect.infer import load_detector

    torch.set_num_threads(1)
    res = {}
    for sp in ("val", "test"):
        m = evaluate_detector(
            weights, yaml_path, sp, out_dir / f"{sp}_metrics.json",
            cfg={"img_size_px": img_size}, speed_images=4,
        )  # fmt: skip
        res[sp] = {
            k: m[k]
            for k in ("map50", "map50_95", "precision", "recall", "f1", "best_threshold",
                      "n_images", "n_gt", "n_det")
        }  # fmt: skip
    model = load_detector(weights)
    images, _ = load_split(yaml_path, "test")
    load0 = os.getloadavg()[0]
    res["speed"] = inference_speed(model, images, img_size_px=speed_px, n_images=20, warmup=3)
    res["speed"]["load_avg_1min"] = [load0, os.getloadavg()[0]]
    res["parameters"] = load_detector(weights, fuse=False).count_parameters(False)
    return res


def run_one(a, yaml_path: Path, src: Path, row, seed: int, run_dir: Path) -> dict:

    done = run_dir / "run.json"
    if done.is_file():
        return json.loads(done.read_text())
    run_dir.mkdir(parents=True, exist_ok=True)
    weights = run_dir / "weights.pt"
    cmd = train_cmd(a, yaml_path, row, seed, weights)
    print(f"[{row[0]} seed {seed}] {shlex.join(cmd)}", flush=True)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    with open(run_dir / "train.log", "a") as log:
        subprocess.run(cmd, env=_env(src), stdout=log, stderr=subprocess.STDOUT, check=True)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    side = json.loads(weights.with_suffix(".json").read_text())
    t1 = time.perf_counter()
    ev = evaluate_run(weights, yaml_path, a.img_size, a.speed_px, run_dir)
    rec = {
        "row": row[0], "label": row[1], "eca": row[2], "bifpn": row[3], "box_loss": row[4],
        "seed": seed, "command": shlex.join(cmd[1:]),
        "train_seconds": side["training"]["seconds"], "train_wall_seconds": round(wall, 1),
        "epochs_run": side["training"]["epochs_run"], "losses": side["training"]["losses"],
        "train_data_sha256": side["training"]["data_sha256"],
        "load_avg_1min": [load0, load1], "eval_seconds": round(time.perf_counter() - t1, 1),
        "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"), **ev,
    }  # fmt: skip
    save_run(done, rec, f"{row[0]} seed {seed}")
    return rec


# ------------------------------------------------------------------------------------ table
def _ms(vals: list[float], digits: int = 3) -> str:
    vals = [v for v in vals if v == v]
    if not vals:
        return "–"
    m = statistics.fmean(vals)
    if len(vals) == 1:
        return f"{m:.{digits}f} (n=1)"
    return f"{m:.{digits}f} ± {statistics.stdev(vals):.{digits}f}"


def _yn(v: bool) -> str:
    return "✓" if v else "—"


def render(a, runs: dict, meta: dict) -> str:
    n_seeds = len(a.seeds)
    table_rows = ROWS + ([PEER] if any(k[0] == "peer" for k in runs) else [])
    lines = [
        "# Detector ablation (the paper's Table 5 on synthetic imagery)",
        "",
        f"**Budget (the same for every row):** {a.epochs} epochs at {a.img_size} px, batch "
        f"{a.batch}, lr {a.lr:g} (the trainer's AdamW, 50-iteration linear warm-up, cosine, EMA), "
        f"mosaic {a.mosaic:g} (off for the last {a.close_mosaic} "
        f"epoch{'s' if a.close_mosaic != 1 else ''}), on "
        f"{meta['hashes']['train']['images']} training images; CPU, 1 torch thread, one run at a "
        f"time; seeds {', '.join(map(str, a.seeds))} per row. This is a small budget (the "
        "shipped weights had 20 epochs at 416 px): absolute mAP is low and differences between "
        "rows are to be read against the seed spread.",
        "",
        f"- command: `{meta['command']}`",
        f"- date: {meta['date']} (UTC); runs finished {meta['first_finished']} … "
        f"{meta['last_finished']}",
        f"- code: commit {meta['commit']} (data generation and training, a frozen worktree)",
        f"- data: `jointmap synth-dataset --out det {' '.join(RECIPE)}`; train "
        f"{meta['hashes']['train']['images']} images (limestone_blocky + sandstone_bedded seeds "
        f"0-6), val {meta['hashes']['val']['images']} (their seed 7: unseen sites), test "
        f"{meta['hashes']['test']['images']} (granite_steep seeds 0-7: a scenario not seen in "
        "training)",
        f"- dataset sha256 (train/val/test, `jointmap.detect.train.dataset_hash`): train "
        f"`{meta['hashes']['train']['sha256'][:16]}…`, val "
        f"`{meta['hashes']['val']['sha256'][:16]}…`, test "
        f"`{meta['hashes']['test']['sha256'][:16]}…`; all three `{meta['hashes']['all'][:16]}…`",
        f"- shipped weights' training data (`resources/detector/jointmap-n.json`, same recipe): "
        f"train sha256 `{meta['shipped_sha'][:16]}…` "
        f"({'the same' if meta['shipped_sha'] == meta['hashes']['train']['sha256'] else 'differs'}"
        ")",
        f"- machine: {meta['machine']}; 1-min load average during the runs "
        f"{meta['load_min']:.1f}–{meta['load_max']:.1f} (other jobs shared the 2 cores, so "
        "seconds and images/s are noisy)",
        "- evaluation: pycocotools via `jointmap.detect.evaluate.evaluate_detector` "
        f"(conf 0.001, NMS IoU 0.6, {a.img_size} px, no tiling); P, R, F1 at the best-F1 "
        f"score threshold, IoU 0.5; images/s: forward + decode + NMS at {a.speed_px} px, "
        "batch 1, 1 thread (`inference_speed`, 20 test images)",
        "",
    ]
    missing = [f"{r[1]} seed {s}" for r in ROWS for s in a.seeds if (r[0], s) not in runs]
    if missing:
        lines += [f"**Missing runs (not finished):** {', '.join(missing)}.", ""]
    base50 = [runs[("base", s)]["test"]["map50"] for s in a.seeds if ("base", s) in runs]
    base_m = statistics.fmean(base50) if base50 else float("nan")

    lines += [
        f"## Mean ± std over seeds (sample std, n = {n_seeds} where complete)",
        "",
        "| row | ECA | BiFPN | box loss | parameters | val mAP@0.5 | val mAP@0.5:0.95 | val F1 "
        "| test mAP@0.5 | Δ test mAP@0.5 vs base | test mAP@0.5:0.95 | test P | test R "
        "| test F1 | images/s | train min |",
        "|---|:-:|:-:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in table_rows:
        rs = [runs[(r[0], s)] for s in a.seeds if (r[0], s) in runs]
        if not rs:
            lines.append(f"| {r[1]} | {_yn(r[2])} | {_yn(r[3])} | {LOSS_NAME[r[4]]} |"
                         + " – |" * 12)  # fmt: skip
            continue
        t50 = [x["test"]["map50"] for x in rs]
        delta = statistics.fmean(t50) - base_m
        lines.append(
            f"| {r[1]} | {_yn(r[2])} | {_yn(r[3])} | {LOSS_NAME[r[4]]} "
            f"| {rs[0]['parameters']:,} "
            f"| {_ms([x['val']['map50'] for x in rs])} "
            f"| {_ms([x['val']['map50_95'] for x in rs])} "
            f"| {_ms([x['val']['f1'] for x in rs], 2)} "
            f"| {_ms(t50)} | {'' if r[0] == 'base' else f'{delta:+.3f}'} "
            f"| {_ms([x['test']['map50_95'] for x in rs])} "
            f"| {_ms([x['test']['precision'] for x in rs], 2)} "
            f"| {_ms([x['test']['recall'] for x in rs], 2)} "
            f"| {_ms([x['test']['f1'] for x in rs], 2)} "
            f"| {_ms([x['speed']['images_per_s'] for x in rs], 2)} "
            f"| {_ms([x['train_seconds'] / 60 for x in rs], 1)} |"
        )
    lines += [
        "",
        "## Per run",
        "",
        "| row | seed | val mAP@0.5 | val mAP@0.5:0.95 | val P | val R | val F1 | test mAP@0.5 "
        "| test mAP@0.5:0.95 | test P | test R | test F1 | images/s | train s | final loss "
        "| load |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in table_rows:
        for s in a.seeds:
            x = runs.get((r[0], s))
            if x is None:
                lines.append(f"| {r[1]} | {s} |" + " not run |" + " |" * 13)
                continue
            v, t = x["val"], x["test"]
            lines.append(
                f"| {r[1]} | {s} | {v['map50']:.3f} | {v['map50_95']:.3f} | {v['precision']:.2f} "
                f"| {v['recall']:.2f} | {v['f1']:.2f} | {t['map50']:.3f} | {t['map50_95']:.3f} "
                f"| {t['precision']:.2f} | {t['recall']:.2f} | {t['f1']:.2f} "
                f"| {x['speed']['images_per_s']:.2f} | {x['train_seconds']:.0f} "
                f"| {x['losses'][-1]:.3f} | {x['load_avg_1min'][0]:.1f} |"
            )
    sp = meta.get("speed")
    if sp:
        lines += [
            "",
            f"## CPU inference speed, interleaved ({sp['rounds']} rounds, {sp['finished_utc']})",
            "",
            f"`--report-only --speed-rounds {sp['rounds']}` after the runs (any other arguments "
            "as in the command above).",
            "",
            f"Seed-{sp['seed']} weights of every row, {sp['img_size_px']} px, batch 1, 1 thread, "
            "20 test images per measurement; each round times every row once, in table order "
            "(the peer in its own venv; both the peer and jointmap fold BatchNorm into the "
            "convolutions for inference, the 'unfused' row is the full model without the fold), "
            "so load changes of the shared machine fall alike on all rows. The "
            "per-run images/s above were measured right after each run, under whatever load "
            "there was then. Best: the fastest round (as `timeit` advises: the least "
            "disturbed by other jobs); on this machine differences under ~10 % are noise.",
            "",
            "| row | images/s best | median | min – max | best vs peer |",
            "|---|---:|---:|---:|---:|",
        ]
        ips = sp["images_per_s"]
        ref = max(ips["peer"]) if "peer" in ips else None
        speed_rows = list(table_rows)
        if UNFUSED in ips:
            at = next(i for i, r in enumerate(speed_rows) if r[0] == "all") + 1
            speed_rows.insert(at, (UNFUSED, "+ECA +BiFPN +SIoU, BN not folded"))
        for r in speed_rows:
            if r[0] not in ips:
                continue
            v = ips[r[0]]
            rel = f"{max(v) / ref:.2f}×" if ref else ""
            lines.append(
                f"| {r[1]} | {max(v):.2f} | {statistics.median(v):.2f} "
                f"| {min(v):.2f} – {max(v):.2f} | {rel} |"
            )
    lines += ["", "## Peer (ultralytics)", "", meta.get("peer_note", "not run"), ""]
    return "\n".join(lines)


def speed_pass(a, yaml_path: Path, tag_dir: Path, runs: dict, peer_python: Path) -> dict:
    """Images/s of every row's seed-0 weights, measured in ``a.speed_rounds`` interleaved
    rounds (each round times every row once, the peer in its own venv), so that the load
    of the shared machine falls alike on all rows; median and range over rounds."""
    import torch

    from jointmap.detect.evaluate import inference_speed, load_split
    from jointmap.detect.infer import load_detector

    torch.set_num_threads(1)
    images, _ = load_split(yaml_path, "test")
    images = images[:20]
    keys = [r[0] for r in [*ROWS, PEER] if (r[0], a.seeds[0]) in runs]
    per = {k: [] for k in keys}
    models = {k: load_detector(tag_dir / f"{k}_s{a.seeds[0]}" / "weights.pt") for k in keys
              if k != "peer"}  # fmt: skip
    if "all" in models:  # the same weights with BatchNorm left unfolded, as a baseline
        models[UNFUSED] = load_detector(tag_dir / f"all_s{a.seeds[0]}" / "weights.pt", fuse=False)
        keys.insert(keys.index("all") + 1, UNFUSED)
        per[UNFUSED] = []
    for _ in range(a.speed_rounds):
        for k in keys:
            if k == "peer":
                w = tag_dir / f"peer_s{a.seeds[0]}" / "train" / "weights" / "last.pt"
                cmd = [
                    str(peer_python), str(ROOT / "detector.py"), "--worker", "--speed-only",
                    str(w), "--speed-px", str(a.speed_px), "--images", *map(str, images),
                ]  # fmt: skip
                if shutil.which("unshare") and os.geteuid() == 0:
                    cmd = ["unshare", "-n", *cmd]  # no network, as in benchmarks/detector.py
                env = {
                    k2: v for k2, v in _env(Path("/nonexistent")).items()
                    if k2 not in ("PYTHONPATH", "VIRTUAL_ENV")
                }  # fmt: skip
                env["YOLO_CONFIG_DIR"] = str(tag_dir / "peer_cfg")
                out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
                per[k].append(json.loads(out.stdout.strip().splitlines()[-1])["images_per_s"])
            else:
                sp = inference_speed(models[k], images, img_size_px=a.speed_px, n_images=20)
                per[k].append(sp["images_per_s"])
    return {
        "rounds": a.speed_rounds, "img_size_px": a.speed_px, "seed": a.seeds[0],
        "images_per_s": per, "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"),
    }  # fmt: skip


def _shipped_train_sha() -> str:
    f = REPO / "resources" / "detector" / "jointmap-n.json"
    try:
        return json.loads(f.read_text())["training"]["data_sha256"]
    except (OSError, KeyError, ValueError):
        return "unknown"


def collect(a, tag_dir: Path) -> dict:
    runs = {}
    for r in [*ROWS, PEER]:
        for s in a.seeds:
            f = tag_dir / f"{r[0]}_s{s}" / "run.json"
            if f.is_file():
                runs[(r[0], s)] = json.loads(f.read_text())
    return runs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--src", type=Path, default=REPO / "src",
                   help="jointmap source folder used for data generation and training "
                        "(a frozen worktree's src/)")  # fmt: skip
    p.add_argument("--data", type=Path, default=None,
                   help="dataset folder (default: benchmarks/.cache/det_<commit>)")  # fmt: skip
    p.add_argument("--img-size", type=int, default=320)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--lr", type=float, default=0.002)
    p.add_argument("--mosaic", type=float, default=0.5)
    p.add_argument("--close-mosaic", type=int, default=1)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--speed-px", type=int, default=416)
    p.add_argument("--rows", nargs="+", default=[r[0] for r in ROWS], help="subset of rows")
    p.add_argument(
        "--probe", action="store_true", help="1 epoch of the 'all' row (seed 0): throughput"
    )
    p.add_argument("--report-only", action="store_true", help="table from finished runs only")
    p.add_argument("--speed-rounds", type=int, default=0,
                   help="re-measure images/s of all rows in N interleaved rounds")  # fmt: skip
    p.add_argument("--peer-python", type=Path, default=Path("/tmp/peer/bin/python"))
    p.add_argument("--out", type=Path, default=RESULTS / "detector_ablation.md")
    a = p.parse_args(argv)

    src = a.src.resolve()
    sys.path.insert(0, str(src))
    commit = _git_commit(src)
    data_dir = a.data or CACHE / f"det_{commit[:7]}"
    if a.report_only and not (data_dir / "data.yaml").is_file():
        p.error(f"{data_dir}: no dataset (give --data, or the --src of the runs)")
    yaml_path = ensure_dataset(data_dir, src, commit)
    hashes_file = data_dir / "hashes.json"
    if not hashes_file.is_file():
        hashes_file.write_text(json.dumps(dataset_hashes(yaml_path), indent=2) + "\n")
    hashes = json.loads(hashes_file.read_text())

    if a.probe:
        a.epochs, a.close_mosaic = 1, 0
        row = next(r for r in ROWS if r[0] == "all")
        rec = run_one(a, yaml_path, src, row, 0, CACHE / "ablation" / f"probe_{budget_tag(a)}")
        n = hashes["train"]["images"]
        print(
            f"probe: 1 epoch, {n} images at {a.img_size} px: {rec['train_seconds']:.0f} s "
            f"({rec['train_seconds'] / n:.2f} s/image), evaluation {rec['eval_seconds']:.0f} s",
            flush=True,
        )
        return 0

    tag_dir = CACHE / "ablation" / budget_tag(a)
    if not a.report_only:
        # seed-major order: every row gets its first seed before any row gets a second
        for s in a.seeds:
            for r in ROWS:
                if r[0] in a.rows:
                    run_one(a, yaml_path, src, r, s, tag_dir / f"{r[0]}_s{s}")
    runs = collect(a, tag_dir)
    speed_file = tag_dir / "speed.json"
    if a.speed_rounds:
        sp = speed_pass(a, yaml_path, tag_dir, runs, a.peer_python)
        speed_file.write_text(json.dumps(sp, indent=2) + "\n")
    speed = json.loads(speed_file.read_text()) if speed_file.is_file() else None
    peer_runs = [x for k, x in runs.items() if k[0] == "peer"]
    peer_note = "not run (`benchmarks/detector.py` leaves `peer_s<seed>/run.json` records)"
    if peer_runs:
        v = peer_runs[0]["versions"]
        peer_note = (
            f"`benchmarks/detector.py`: ultralytics {v['ultralytics']}, torch {v['torch']}, "
            f"torchvision: {v['torchvision']}. Same data and budget (epochs, image size, "
            "batch, mosaic); ultralytics' own optimiser defaults; built from yolov8n.yaml "
            "(no pretrained weights), trained offline (`unshare -n`). Its final-loss column "
            "is ultralytics' box + cls + dfl sum (other gains: not comparable)."
        )
        args_yaml = tag_dir / f"peer_s{peer_runs[0]['seed']}" / "train" / "args.yaml"
        if args_yaml.is_file():
            import yaml

            ua = yaml.safe_load(args_yaml.read_text())
            nb = math.ceil(hashes["train"]["images"] / a.batch)
            w_ep = min(float(ua["warmup_epochs"]), max(a.epochs - 1, 0))
            acc = max(round(ua["nbs"] / a.batch), 1)
            peer_note += (
                f"\n\nAt this budget ultralytics' defaults weigh heavily: warm-up "
                f"min(warmup_epochs {ua['warmup_epochs']:g}, epochs - 1) = {w_ep:g} epochs = "
                f"{round(w_ep * nb)} of its {nb * a.epochs} batches, and gradients are "
                f"accumulated to its nominal batch {ua['nbs']} (1 → {acc} batches of {a.batch} "
                "per optimiser step, ramped over the warm-up), so it takes far fewer optimiser "
                f"steps than the jointmap trainer (one per batch; {nb * a.epochs} steps). Its low "
                "mAP here says little about ultralytics at a longer budget."
            )
        ours = [x for k, x in runs.items() if k[0] == "all"]
        if ours:
            m_ours = statistics.fmean(x["test"]["map50"] for x in ours)
            m_peer = statistics.fmean(x["test"]["map50"] for x in peer_runs)
            if speed and {"all", "peer"} <= speed["images_per_s"].keys():
                v_ours = max(speed["images_per_s"]["all"])
                v_peer = max(speed["images_per_s"]["peer"])
                how = (
                    f"speed: best of {speed['rounds']} interleaved rounds (medians "
                    f"{statistics.median(speed['images_per_s']['all']):.2f} vs "
                    f"{statistics.median(speed['images_per_s']['peer']):.2f})"
                )
            else:
                v_ours = statistics.fmean(x["speed"]["images_per_s"] for x in ours)
                v_peer = statistics.fmean(x["speed"]["images_per_s"] for x in peer_runs)
                how = "speed: per-run means"
            peer_note += (
                f"\n\nIssue goal (full model ≥ peer in mAP@0.5, ≥ 0.9× its CPU speed): test "
                f"mAP@0.5 {m_ours:.3f} vs {m_peer:.3f} "
                f"({'met at this budget' if m_ours >= m_peer else 'not met'}); images/s "
                f"{v_ours:.2f} vs {v_peer:.2f} = {v_ours / v_peer:.2f}× "
                f"({'met' if v_ours >= 0.9 * v_peer else 'not met'}); mAP: means over "
                f"{len(ours)} and {len(peer_runs)} seeds; {how}."
            )
    loads = [v for x in runs.values() for v in x["load_avg_1min"]] or [float("nan")]
    fin = sorted(x["finished_utc"] for x in runs.values()) or ["–"]
    argv_txt = shlex.join(
        x for x in (sys.argv[1:] if argv is None else argv) if x != "--report-only"
    )
    meta = {
        "command": f"python benchmarks/detector_ablation.py {argv_txt}".strip(),
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M"),
        "first_finished": fin[0],
        "last_finished": fin[-1],
        "commit": (
            json.loads((data_dir / "source.json").read_text())["commit"]
            if (data_dir / "source.json").is_file()
            else commit
        ),
        "hashes": hashes,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}",
        "load_min": min(loads),
        "load_max": max(loads),
        "peer_note": peer_note,
        "speed": speed,
        "shipped_sha": _shipped_train_sha(),
    }
    text = render(a, runs, meta)
    print(text)
    from jointmap.io import atomic_output

    with atomic_output(a.out) as tmp:
        tmp.write_text(text + "\n")
    with atomic_output(a.out.with_suffix(".json")) as tmp:
        tmp.write_text(
            json.dumps(
                {"budget": budget_tag(a), "meta": meta, "runs": list(runs.values())},
                indent=2,
            )  # fmt: skip
            + "\n"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
