"""The bad-input catalogue (docs/errors.md): one line, no traceback, nothing half-written.

Each case feeds one bad input to the CLI (``jointmap <stage>``, the same library function the
Snakemake rule calls) or to a stage function, and checks the one-line message of
docs/errors.md and that the output folder holds no file, complete or partial.
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import laspy
import numpy as np
import pandas as pd
import pytest
from conftest import EXAMPLE_SITE, site_row

from jointmap.cli import main, write_site_table
from jointmap.config import REPO_ROOT
from jointmap.errors import InputError

CLOUD = EXAMPLE_SITE / "cloud.laz"


def _cli(capsys, *args: str) -> tuple[int, list[str], str]:
    rc = main([str(a) for a in args])
    err = capsys.readouterr().err
    return rc, [ln for ln in err.splitlines() if ln.startswith("jointmap: ")], err


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def _one_line(capsys, args, expected: str, out: Path, kind: str = "error") -> str:
    """Run the CLI, expect exit 2 and exactly one ``jointmap: <kind>:`` line containing
    ``expected``, no traceback, and no file under ``out``."""
    rc, lines, err = _cli(capsys, *args)
    assert rc == 2, err[-2000:]
    assert len(lines) == 1, err[-2000:]
    assert lines[0].startswith(f"jointmap: {kind}: "), lines[0]
    assert expected in lines[0], lines[0]
    assert "Traceback" not in err
    assert _files(out) == [] if out.exists() else True
    return lines[0]


def _stage_one_line(tmp_path, stage: str, func, *args, expected: str, out: Path, **kw) -> str:
    """Run a stage as the Snakemake wrapper does (:func:`jointmap.workflow.run_stage`):
    exit status 1, one ``<stage>: error:`` line in the log, no traceback, no file under out."""
    from jointmap.workflow import run_stage

    log = tmp_path / f"{stage}.log"
    with pytest.raises(SystemExit) as info:
        run_stage(log, stage, func, *args, **kw)
    assert info.value.code == 1
    text = log.read_text()
    lines = [ln for ln in text.splitlines() if f"{stage}: error: " in ln]
    assert len(lines) == 1 and expected in lines[0], text[-2000:]
    assert "Traceback" not in text
    assert _files(out) == [] if out.exists() else True
    return lines[0]


def _analyse(tmp_path, planes: Path, out: Path, expected: str) -> str:
    from jointmap.analysis.stage import analyse_stage

    outs = {
        f"out_{k}": out / f
        for k, f in (
            ("kinematics", "kinematics.parquet"),
            ("wedges", "wedges.parquet"),
            ("stereonet_svg", "stereonet.svg"),
            ("stereonet_png", "stereonet.png"),
            ("rose_svg", "rose.svg"),
        )
    }
    return _stage_one_line(
        tmp_path,
        "analyse",
        analyse_stage,
        planes,
        out / "sets.parquet",
        out / "spacing.parquet",
        **outs,
        slope_dip=60.0,
        slope_dip_direction=20.0,
        friction_angle=30.0,
        height_m=None,
        expected=expected,
        out=out,
    )


def _ingest(capsys, cloud: Path, out: Path, expected: str) -> str:
    return _one_line(
        capsys,
        ["ingest", cloud, "--out-cloud", out / "cloud.laz", "--out-stats", out / "stats.parquet"],
        expected,
        out,
    )


# ------------------------------------------------------------------------------ clouds
def test_missing_cloud(capsys, tmp_path):
    _ingest(capsys, tmp_path / "nope.laz", tmp_path / "out", "nope.laz: point cloud not found")


def test_empty_file(capsys, tmp_path):
    (tmp_path / "empty.las").write_bytes(b"")
    _ingest(capsys, tmp_path / "empty.las", tmp_path / "out", "empty.las: empty file (0 bytes)")


def test_cloud_is_a_directory(capsys, tmp_path):
    (tmp_path / "scan.las").mkdir()
    _ingest(capsys, tmp_path / "scan.las", tmp_path / "out", "is a directory")


def test_not_a_las_file(capsys, tmp_path):
    (tmp_path / "photo.las").write_bytes(b"\xff\xd8\xff\xe0 JFIF not a cloud" * 10)
    _ingest(capsys, tmp_path / "photo.las", tmp_path / "out", "no 'LASF' signature")


def test_corrupt_las_header(capsys, tmp_path):
    (tmp_path / "broken.las").write_bytes(b"LASF" + b"\0" * 50)
    _ingest(capsys, tmp_path / "broken.las", tmp_path / "out", "corrupt or truncated LAS/LAZ")


def test_truncated_laz(capsys, tmp_path):
    data = CLOUD.read_bytes()
    (tmp_path / "cut.laz").write_bytes(data[: len(data) // 2])
    line = _ingest(capsys, tmp_path / "cut.laz", tmp_path / "out", "cut.laz: ")
    assert "truncated" in line or "corrupt" in line


def test_cloud_with_zero_points(capsys, tmp_path):
    las = laspy.read(CLOUD)
    las.points = las.points[np.zeros(0, dtype=np.int64)]
    las.write(tmp_path / "none.las")
    _ingest(capsys, tmp_path / "none.las", tmp_path / "out", "empty point cloud (0 points)")


def test_text_cloud_with_nan_coordinates(capsys, tmp_path):
    rows = ["1.0 2.0 3.0", "4.0 nan 6.0", "7.0 8.0 9.0", "1.5 2.5 3.5"]
    (tmp_path / "nan.xyz").write_text("\n".join(rows) + "\n")
    _ingest(capsys, tmp_path / "nan.xyz", tmp_path / "out", "non-finite coordinates")


def test_text_cloud_with_two_columns(capsys, tmp_path):
    (tmp_path / "flat.txt").write_text("1.0 2.0\n3.0 4.0\n")
    _ingest(capsys, tmp_path / "flat.txt", tmp_path / "out", "fewer than 3 columns per line")


def test_empty_text_cloud(capsys, tmp_path):
    (tmp_path / "blank.xyz").write_text("# header only\n\n")
    _ingest(capsys, tmp_path / "blank.xyz", tmp_path / "out", "empty point cloud (no data lines)")


# ---------------------------------------------------------------- config and site table
def _check_config(capsys, tmp_path, rows=None, config_text=None, expected=""):
    args = ["check-config"]
    if rows is not None:
        write_site_table(tmp_path / "sites.tsv", rows)
        args += ["--sites", tmp_path / "sites.tsv"]
    if config_text is not None:
        (tmp_path / "config.yaml").write_text(config_text)
        args += ["--configfile", tmp_path / "config.yaml"]
    return _one_line(capsys, args, expected, tmp_path / "nothing", kind="config error")


def test_config_typo(capsys, tmp_path):
    text = (REPO_ROOT / "config" / "config.yaml").read_text().replace("segment:", "segmnt:", 1)
    text = text.replace("sites: config/sites.tsv", f"sites: {REPO_ROOT / 'config/sites.tsv'}")
    _check_config(capsys, tmp_path, config_text=text, expected="key 'segmnt': unknown key")


@pytest.mark.parametrize("name", ["north/face", "north face"])
def test_site_name_with_slash_or_space(capsys, tmp_path, name):
    _check_config(
        capsys,
        tmp_path,
        rows=[site_row(EXAMPLE_SITE, name)],
        expected=f"site '{name}': column 'site': bad value",
    )


def test_slope_dip_out_of_range(capsys, tmp_path):
    row = site_row(EXAMPLE_SITE, "a") | {"slope_dip": 120}
    _check_config(capsys, tmp_path, rows=[row], expected="column 'slope_dip': bad value 120.0")


def test_images_folder_missing(capsys, tmp_path):
    row = site_row(EXAMPLE_SITE, "a") | {"images": str(tmp_path / "photos")}
    _check_config(capsys, tmp_path, rows=[row], expected="column 'images': folder not found")


# ------------------------------------------------------------------- tables and ROIs
@pytest.fixture(scope="module")
def ingested(tmp_path_factory):
    d = tmp_path_factory.mktemp("ingested")
    assert main(["ingest", str(CLOUD), "--out-cloud", str(d / "cloud.laz"),
                 "--out-stats", str(d / "stats.parquet")]) == 0  # fmt: skip
    return d / "cloud.laz"


@pytest.fixture(scope="module")
def segmented(ingested):
    out = ingested.parent / "segment"
    args = ["segment", str(ingested), "--out-labels", str(out / "labels.laz")]
    assert main([*args, "--out-planes", str(out / "planes.parquet")]) == 0
    return out / "planes.parquet"


def test_corrupt_planes_table(tmp_path):
    (tmp_path / "planes.parquet").write_bytes(b"PAR1 garbage")
    _analyse(tmp_path, tmp_path / "planes.parquet", tmp_path / "out", "not a readable Parquet file")


def _segment_args(cloud, members, out):
    return [
        "segment",
        cloud,
        "--members",
        members,
        "--out-labels",
        out / "labels.laz",
        "--out-planes",
        out / "planes.parquet",
    ]


def test_roi_members_of_another_cloud(capsys, ingested, tmp_path):
    from jointmap.io import write_table

    members = pd.DataFrame({"roi_id": [0, 0], "point_id": [5, 10**9]})
    write_table(members, tmp_path / "members.parquet", stage="roi")
    out = tmp_path / "out"
    _one_line(
        capsys,
        _segment_args(ingested, tmp_path / "members.parquet", out),
        "point_id out of range 0..29999 (is it for another cloud?)",
        out,
    )


def test_roi_with_no_points_gives_flagged_empty_result(ingested, tmp_path):
    """Degraded, not an error: no ROI -> no planes, status flagged in the provenance."""
    from jointmap.io import read_provenance, write_table
    from jointmap.segment.stage import segment_stage

    members = pd.DataFrame({"roi_id": np.zeros(0, np.int64), "point_id": np.zeros(0, np.int64)})
    write_table(members, tmp_path / "members.parquet", stage="roi")
    out = tmp_path / "out"
    res = segment_stage(
        ingested,
        out / "labels.laz",
        out / "planes.parquet",
        members_path=tmp_path / "members.parquet",
    )
    assert len(res.planes) == 0
    flags = read_provenance(out / "planes.parquet")["flags"]
    assert flags["status"] != "ok", flags
    assert _files(out) == ["labels.laz", "planes.parquet"]


# ------------------------------------------------------------------- labels and images
def _labels_site(tmp_path, label_text: str) -> tuple[Path, Path]:
    from PIL import Image

    img, lab = tmp_path / "images", tmp_path / "labels"
    img.mkdir()
    lab.mkdir()
    Image.new("RGB", (64, 48), (120, 110, 100)).save(img / "a.jpg")
    (lab / "a.txt").write_text(label_text)
    return img, lab


def test_malformed_yolo_label(tmp_path):
    from jointmap.roi.stage import detect_labels_stage

    img, lab = _labels_site(tmp_path, "0 0.5 0.5\n")
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"a.txt:1: expected 'class cx cy w h'"):
        detect_labels_stage(lab, img, out / "detections.parquet")
    assert not out.exists() or _files(out) == []


def test_empty_labels_give_empty_detections(tmp_path, caplog):
    """Degraded: no boxes -> an empty detections table and a warning (the roi stage then
    falls back to unguided segmentation: test_register_global.py)."""
    from jointmap.roi.stage import detect_labels_stage

    img, lab = _labels_site(tmp_path, "")
    det = detect_labels_stage(lab, img, tmp_path / "out" / "detections.parquet")
    assert len(det) == 0 and (tmp_path / "out" / "detections.parquet").is_file()
    assert "no boxes" in caplog.text


def test_images_folder_without_images(tmp_path):
    from jointmap.sfm.colmap import check_images

    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "notes.txt").write_text("no pictures here")
    with pytest.raises(InputError, match=r"photos: no images \(.*\) in the folder"):
        check_images(tmp_path / "photos")


def test_all_images_corrupt(tmp_path):
    from jointmap.sfm.colmap import check_images

    (tmp_path / "photos").mkdir()
    for n in ("a.jpg", "b.jpg"):
        (tmp_path / "photos" / n).write_bytes(b"\xff\xd8\xff not really a jpeg")
    with pytest.raises(InputError, match="none of the 2 images can be decoded"):
        check_images(tmp_path / "photos")


# ---------------------------------------------------------------------- detector weights
def test_corrupt_detector_weights(tmp_path):
    from jointmap.detect.infer import load_detector

    (tmp_path / "w.pt").write_bytes(b"\x80\x02 not a zip")
    with pytest.raises(InputError, match=r"w.pt: not a torch checkpoint \(no zip archive"):
        load_detector(tmp_path / "w.pt")
    (tmp_path / "e.pt").write_bytes(b"")
    with pytest.raises(InputError, match="e.pt: empty weights file"):
        load_detector(tmp_path / "e.pt")


def test_weights_from_another_model(tmp_path):
    import torch

    from jointmap.detect.infer import load_detector

    torch.save({"model": {"conv.weight": torch.zeros(2, 2)}, "epoch": 3}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="other.pt: not a jointmap detector checkpoint"):
        load_detector(tmp_path / "other.pt")


# ------------------------------------------------------------------------------- disk full
@pytest.fixture
def tiny_fs(tmp_path):
    """A 64 KiB tmpfs (root on Linux only)."""
    if not sys.platform.startswith("linux") or os.geteuid() != 0 or not shutil.which("mount"):
        pytest.skip("mounting a tmpfs needs root on Linux")
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                         capture_output=True, text=True)  # fmt: skip
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_disk_full_during_ingest_leaves_nothing(tiny_fs):
    from jointmap.ingest import ingest_cloud

    out = tiny_fs / "out"
    with pytest.raises(Exception, match="write|No space left"):
        ingest_cloud(CLOUD, out / "cloud.laz", out / "stats.parquet", threads=1)
    assert _files(tiny_fs) == []  # no temporary or partial file left behind


def test_disk_full_during_ingest_is_one_line(capsys, tiny_fs):
    out = tiny_fs / "out"
    line = _ingest(capsys, CLOUD, out, "No space left on device")
    assert line == f"jointmap: error: {out / 'cloud.laz'}: cannot write (No space left on device)"


def test_disk_full_keeps_the_previous_table(tiny_fs):
    from jointmap.io import read_table, write_table

    target = tiny_fs / "sets.parquet"
    write_table(pd.DataFrame({"a": [1, 2, 3]}), target, stage="analyse")
    before = target.read_bytes()
    big = pd.DataFrame({"x": np.random.default_rng(0).random(200_000)})
    with pytest.raises(OSError) as info:
        write_table(big, target, stage="analyse")
    assert info.value.errno == errno.ENOSPC
    assert target.read_bytes() == before and len(read_table(target)) == 3
    assert _files(tiny_fs) == ["sets.parquet"]


def test_disk_full_during_analyse_is_one_line(segmented, tiny_fs, tmp_path):
    line = _analyse(tmp_path, segmented, tiny_fs / "analyse", "No space left on device")
    assert ": cannot write (No space left on device)" in line
    assert str(tiny_fs / "analyse") in line  # names the output file, not a temporary name
    assert ".tmp-" not in line


def _write_two_then_fail(out: Path) -> None:
    from jointmap.io import write_table

    write_table(pd.DataFrame({"a": [1]}), out / "a.parquet", stage="x")
    write_table(pd.DataFrame({"b": [2]}), out / "b.parquet", stage="x")
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(out / "c.bin"))


def test_write_error_outside_atomic_output_is_one_line_and_removes_outputs(tmp_path):
    """run_stage: an ENOSPC OSError from any write is one line; the stage's outputs go."""
    out = tmp_path / "out"
    line = _stage_one_line(
        tmp_path, "export", _write_two_then_fail, out, expected="No space left", out=out
    )
    assert line.endswith(f"export: error: {out / 'c.bin'}: cannot write (No space left on device)")


def test_training_keeps_its_checkpoints_on_error(tmp_path):
    from jointmap.workflow import run_stage

    out = tmp_path / "out"
    with pytest.raises(SystemExit):
        run_stage(tmp_path / "t.log", "train_detector", _write_two_then_fail, out)
    assert _files(out) == ["a.parquet", "b.parquet"]  # resume state survives


def test_set_windows_for_a_site_not_in_the_table(capsys, tmp_path):
    text = (REPO_ROOT / "config" / "config.yaml").read_text()
    text = text.replace("sites: config/sites.tsv", f"sites: {REPO_ROOT / 'config/sites.tsv'}")
    text = text.replace(
        "  set_windows: null",
        "  set_windows: {nrth: [{dip: 80, dip_direction: 225, cone_deg: 25}]}",
        1,
    )
    _check_config(
        capsys,
        tmp_path,
        config_text=text,
        expected="key 'segment.set_windows.nrth': no such site in the site table",
    )
