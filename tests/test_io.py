"""Tests for jointmap.io: cloud round trips, PDAL formats, provenance, atomic writes, bad input."""

from __future__ import annotations

import hashlib
import json
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import laspy
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import jointmap
from jointmap.errors import InputError
from jointmap.io import (
    PointCloud,
    atomic_output,
    config_hash,
    file_hash,
    read_cloud,
    read_provenance,
    read_table,
    write_cloud,
    write_table,
)

pdal = pytest.importorskip("pdal")

E0, N0 = 512_345.678, 4_123_456.789  # UTM-like offsets (metres)
WKT = (
    'PROJCS["WGS 84 / UTM zone 33N",GEOGCS["WGS 84",'
    'DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257223563]]]]'
)


def _utm_cloud(n=5000, seed=0):
    rng = np.random.default_rng(seed)
    xyz = np.column_stack(
        [
            E0 + rng.uniform(0, 80, n),
            N0 + rng.uniform(0, 60, n),
            350 + rng.uniform(0, 40, n),
        ]
    )
    dims = {
        "intensity": rng.integers(0, 65535, n).astype(np.uint16),
        "classification": rng.integers(0, 20, n).astype(np.uint8),
        "return_number": rng.integers(1, 4, n).astype(np.uint8),
        "gps_time": rng.uniform(0, 1e6, n),
        "point_id": np.arange(n, dtype=np.uint64),
        "plane_id": rng.integers(-1, 50, n).astype(np.int32),
        "set_id": rng.integers(-1, 5, n).astype(np.int16),
        "roi_id": rng.integers(-(2**31), 2**31 - 1, n).astype(np.int32),
        "nx": rng.normal(size=n).astype(np.float32),
        "ny": rng.normal(size=n).astype(np.float32),
        "nz": rng.normal(size=n).astype(np.float32),
        "curv": rng.normal(size=n),
        "flag": rng.integers(0, 2, n).astype(np.uint8),
        "big": rng.integers(0, 2**63, n, dtype=np.uint64),
    }
    return xyz, dims


# ------------------------------------------------------------------------- LAS/LAZ round trip


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_round_trip_utm_and_extra_dims(tmp_path, suffix):
    xyz, dims = _utm_cloud()
    out = write_cloud(tmp_path / f"c{suffix}", xyz, dims, crs_wkt=WKT)
    assert out == tmp_path / f"c{suffix}"
    cloud = read_cloud(out)
    assert isinstance(cloud, PointCloud)
    assert cloud.xyz.dtype == np.float64 and cloud.xyz.shape == xyz.shape
    assert np.abs(cloud.xyz - xyz).max() <= 0.5e-3  # contract: <= 0.5 mm
    assert np.abs(cloud.xyz - xyz).max() <= 0.05e-3 + 1e-9  # 0.1 mm scale: half a step
    for name, values in dims.items():
        assert cloud.dims[name].dtype == values.dtype, name
        np.testing.assert_array_equal(cloud.dims[name], values, err_msg=name)
    assert cloud.crs_wkt == WKT
    assert cloud.path == out
    las = laspy.read(out)
    assert (las.header.version.major, las.header.version.minor) == (1, 4)
    assert las.header.point_format.id == 6
    assert np.all(las.header.offsets == np.floor(xyz.min(axis=0)))
    assert list(tmp_path.iterdir()) == [out]  # no temp files left


def test_rgb_uses_point_format_7(tmp_path):
    xyz, _ = _utm_cloud(100)
    rgb = {c: np.arange(100, dtype=np.uint16) * 600 for c in ("red", "green", "blue")}
    write_cloud(tmp_path / "c.laz", xyz, rgb)
    assert laspy.read(tmp_path / "c.laz").header.point_format.id == 7
    cloud = read_cloud(tmp_path / "c.laz")
    np.testing.assert_array_equal(cloud.dims["green"], rgb["green"])


def test_array_valued_extra_bytes_are_split(tmp_path):
    xyz, _ = _utm_cloud(30)
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.add_extra_dims([laspy.ExtraBytesParams(name="vec", type="3f8")])
    las = laspy.LasData(header)
    las.points = laspy.ScaleAwarePointRecord.zeros(30, header=header)
    las.x, las.y, las.z = xyz.T
    vec = np.arange(90, dtype=np.float64).reshape(30, 3)
    las.vec = vec
    las.write(tmp_path / "v.las")
    cloud = read_cloud(tmp_path / "v.las")
    for j in range(3):
        np.testing.assert_array_equal(cloud.dims[f"vec_{j}"], vec[:, j])


def test_write_cloud_validates_arguments(tmp_path):
    xyz, _ = _utm_cloud(10)
    with pytest.raises(ValueError, match="xyz must have shape"):
        write_cloud(tmp_path / "a.las", xyz[:, :2])
    bad = xyz.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="xyz has 1 rows with non-finite"):
        write_cloud(tmp_path / "a.las", bad)
    with pytest.raises(ValueError, match=r"dims\['foo'\] must have shape"):
        write_cloud(tmp_path / "a.las", xyz, {"foo": np.zeros(9)})
    with pytest.raises(ValueError, match=r"dims\['classification'\]"):
        write_cloud(tmp_path / "a.las", xyz, {"classification": np.full(10, 300)})
    with pytest.raises(ValueError, match="path must end in .las or .laz"):
        write_cloud(tmp_path / "a.ply", xyz)
    with pytest.raises(ValueError, match="scale_m"):
        write_cloud(tmp_path / "a.las", xyz, scale_m=0)
    assert not list(tmp_path.iterdir())


def test_pdal_written_las_normals_map_back(tmp_path):
    """writers.las names normals NormalX/Y/Z; read_cloud returns them as nx, ny, nz."""
    n = 50
    arr = np.zeros(
        n,
        dtype=[
            ("X", "f8"),
            ("Y", "f8"),
            ("Z", "f8"),
            ("NormalX", "f8"),
            ("NormalY", "f8"),
            ("NormalZ", "f8"),
            ("Intensity", "u2"),
        ],
    )
    arr["X"] = E0 + np.arange(n)
    arr["Y"] = N0
    arr["Z"] = 100.0
    arr["NormalZ"] = 1.0
    arr["Intensity"] = np.arange(n)
    out = tmp_path / "pdal.las"
    pdal.Writer.las(
        filename=str(out),
        extra_dims="all",
        scale_x=1e-4,
        scale_y=1e-4,
        scale_z=1e-4,
        offset_x="auto",
        offset_y="auto",
        offset_z="auto",
    ).pipeline(arr).execute()
    cloud = read_cloud(out)
    assert {"nx", "ny", "nz"} <= set(cloud.dims)
    assert "NormalX" not in cloud.dims
    np.testing.assert_array_equal(cloud.dims["nz"], 1.0)
    np.testing.assert_array_equal(cloud.dims["intensity"], np.arange(n))
    assert np.abs(cloud.xyz[:, 0] - arr["X"]).max() <= 0.5e-3


# ------------------------------------------------------------------------- PDAL formats


def _structured(xyz, **cols):
    dt = [("X", "f8"), ("Y", "f8"), ("Z", "f8")] + [(k, v.dtype) for k, v in cols.items()]
    arr = np.zeros(len(xyz), dtype=dt)
    for j, c in enumerate("XYZ"):
        arr[c] = xyz[:, j]
    for k, v in cols.items():
        arr[k] = v
    return arr


def test_ply_read_through_pdal(tmp_path):
    xyz, dims = _utm_cloud(300)
    arr = _structured(xyz, Intensity=dims["intensity"], NormalX=dims["nx"])
    out = tmp_path / "c.ply"
    pdal.Writer.ply(filename=str(out), storage_mode="little endian").pipeline(arr).execute()
    cloud = read_cloud(out)
    np.testing.assert_array_equal(cloud.xyz, xyz)  # PLY stores float64 exactly
    np.testing.assert_array_equal(cloud.dims["intensity"], dims["intensity"])
    np.testing.assert_array_equal(cloud.dims["nx"], dims["nx"])


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("c.csv", "X,Y,Z,Intensity\n{rows_csv}"),
        ("c.txt", "x y z\n{rows_sp}"),
        ("c.xyz", "{rows_sp}"),  # no header line
    ],
)
def test_text_read_through_pdal(tmp_path, name, text):
    xyz, _ = _utm_cloud(20)
    xyz = np.round(xyz, 4)
    rows_csv = "".join(f"{x:.4f},{y:.4f},{z:.4f},{i}\n" for i, (x, y, z) in enumerate(xyz))
    rows_sp = "".join(f"{x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in xyz)
    path = tmp_path / name
    path.write_text(text.format(rows_csv=rows_csv, rows_sp=rows_sp))
    cloud = read_cloud(path)
    assert cloud.n_points == 20
    assert np.abs(cloud.xyz - xyz).max() < 1e-6
    if name.endswith(".csv"):
        np.testing.assert_array_equal(cloud.dims["intensity"], np.arange(20))


def test_pdal_translate_fixture(tmp_path):
    """A fixture made with the `pdal translate` CLI (LAS -> binary PLY) reads back identically.

    (PDAL's default ASCII PLY keeps only ~6 significant digits, useless at UTM magnitudes.)
    """
    if shutil.which("pdal") is None:
        pytest.skip("pdal CLI not on PATH")
    xyz, _ = _utm_cloud(200)
    src = write_cloud(tmp_path / "src.las", xyz)
    dst = tmp_path / "dst.ply"
    subprocess.run(
        ["pdal", "translate", str(src), str(dst), "--writers.ply.storage_mode=little endian"],
        check=True,
        capture_output=True,
    )
    a, b = read_cloud(src), read_cloud(dst)
    np.testing.assert_allclose(b.xyz, a.xyz, rtol=0, atol=1e-9)


def _write_e57(path, scans):
    """An E57 file of ``scans``: (raw fields dict, rotation quaternion wxyz, translation).
    pye57 writes coordinates as single-precision floats, so test scans keep their points
    within a few metres of the pose origin (scanners write doubles or scaled integers)."""
    import pye57

    e57 = pye57.E57(str(path), mode="w")
    for data, rot, trans in scans:
        e57.write_scan_raw(data, rotation=np.asarray(rot, float), translation=np.asarray(trans))
    e57.close()
    return path


def test_e57_scans_with_poses_intensity_and_colour(tmp_path):
    """Two stations: each scan's local points come back through its pose (hand-rotated
    here: 90 deg about z maps (x, y, z) to (-y, x, z)), invalid points dropped, station
    index as point_source_id, intensity and colour scaled to 16 bits."""
    rng = np.random.default_rng(3)
    a = rng.uniform(-5, 5, (300, 3))
    b = rng.uniform(-5, 5, (200, 3))
    t_a = np.array([500_000.0, 4_000_000.0, 250.0])
    t_b = np.array([500_010.0, 4_000_005.0, 251.0])
    half = np.sqrt(0.5)

    def raw(q, intensity, invalid=None):
        d = {
            "cartesianX": q[:, 0].copy(),
            "cartesianY": q[:, 1].copy(),
            "cartesianZ": q[:, 2].copy(),
            "intensity": intensity.astype(np.float32),
            "colorRed": np.full(len(q), 255, np.uint8),
            "colorGreen": np.zeros(len(q), np.uint8),
            "colorBlue": np.full(len(q), 51, np.uint8),
            "cartesianInvalidState": np.zeros(len(q), np.int8),
        }
        if invalid is not None:
            d["cartesianInvalidState"][invalid] = 1
        return d

    inten_a = np.linspace(0.0, 1.0, len(a))
    path = _write_e57(
        tmp_path / "two.e57",
        [
            (raw(a, inten_a, invalid=[0, 1]), [1, 0, 0, 0], t_a),
            (raw(b, np.linspace(0.0, 1.0, len(b))), [half, 0, 0, half], t_b),
        ],
    )
    c = read_cloud(path)
    want_b = np.column_stack([-b[:, 1], b[:, 0], b[:, 2]]) + t_b
    assert c.n_points == 298 + 200
    np.testing.assert_allclose(c.xyz[:298], a[2:] + t_a, rtol=0, atol=1e-6)
    np.testing.assert_allclose(c.xyz[298:], want_b, rtol=0, atol=1e-6)
    assert c.dims["point_source_id"].tolist() == [0] * 298 + [1] * 200
    assert c.dims["intensity"].dtype == np.uint16
    assert c.dims["intensity"].max() == 65535 and c.dims["intensity"].min() == 0
    assert set(c.dims["red"].tolist()) == {65535} and set(c.dims["blue"].tolist()) == {13107}
    assert set(c.dims["green"].tolist()) == {0}
    # and through the ingest stage: every point, its station, intensity and colour in the LAZ
    from jointmap.ingest import ingest_cloud

    ingest_cloud(path, tmp_path / "cloud.laz", tmp_path / "stats.parquet")
    out = read_cloud(tmp_path / "cloud.laz")
    np.testing.assert_allclose(out.xyz, c.xyz, rtol=0, atol=1e-4)
    for name in ("point_source_id", "intensity", "red", "green", "blue"):
        np.testing.assert_array_equal(out.dims[name], c.dims[name])


def test_ptx_scan_through_pdal(tmp_path):
    """Leica PTX: the scan's 4 x 4 matrix (row-vector convention, translation in the last
    row) maps each point; (0, 0, 0) marks a missing return and is dropped. Hand values:
    x' = y + 500 000, y' = -x + 4 000 000, z' = z + 250."""
    ptx = tmp_path / "scan.ptx"
    ptx.write_text(
        "2\n2\n10.0 20.0 30.0\n1 0 0\n0 1 0\n0 0 1\n"
        "0 -1 0 0\n1 0 0 0\n0 0 1 0\n500000 4000000 250 1\n"
        "1.0 2.0 3.0 0.5\n0 0 0 0.5\n4.0 5.0 6.0 0.25\n7.0 8.0 9.0 1.0\n"
    )
    c = read_cloud(ptx)
    want = [[500002.0, 3999999.0, 253.0], [500005.0, 3999996.0, 256.0]]
    want.append([500008.0, 3999993.0, 259.0])
    np.testing.assert_allclose(c.xyz, want, rtol=0, atol=1e-6)
    assert c.dims["intensity"][2] > c.dims["intensity"][0] > c.dims["intensity"][1]


def test_bad_e57_files_are_one_line(tmp_path):
    fake = tmp_path / "fake.e57"
    fake.write_bytes(b"ASTM-E57 but nothing else")
    with pytest.raises(InputError) as e:
        read_cloud(fake)
    assert "not a readable E57 file" in _assert_one_line(e, fake)


# ------------------------------------------------------------------------- bad input


def _assert_one_line(excinfo, path):
    msg = str(excinfo.value)
    assert "\n" not in msg
    assert Path(path).name in msg
    assert "Traceback" not in msg
    return msg


def _png_bytes():
    raw = b"\x00\xff\x00\x00"
    ihdr = struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0)

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


def test_missing_file(tmp_path):
    with pytest.raises(InputError) as ei:
        read_cloud(tmp_path / "nope.laz")
    assert "not found" in _assert_one_line(ei, "nope.laz")


def test_directory(tmp_path):
    (tmp_path / "dir.las").mkdir()
    with pytest.raises(InputError) as ei:
        read_cloud(tmp_path / "dir.las")
    assert "directory" in _assert_one_line(ei, "dir.las")


@pytest.mark.parametrize("name", ["prose.txt", "prose.las", "prose.ply"])
def test_prose_is_not_a_point_cloud(tmp_path, name):
    path = tmp_path / name
    path.write_text("It was a dark and stormy night.\nThe rock slope, alas, was not scanned.\n")
    with pytest.raises(InputError) as ei:
        read_cloud(path)
    _assert_one_line(ei, name)


def test_png_renamed_las(tmp_path):
    path = tmp_path / "photo.las"
    path.write_bytes(_png_bytes())
    with pytest.raises(InputError) as ei:
        read_cloud(path)
    assert "LASF" in _assert_one_line(ei, "photo.las")


def test_unknown_format(tmp_path):
    path = tmp_path / "cloud.foo"
    path.write_bytes(b"\x01\x02\x03\x04" * 10)
    with pytest.raises(InputError) as ei:
        read_cloud(path)
    _assert_one_line(ei, "cloud.foo")


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_empty_las(tmp_path, suffix):
    path = write_cloud(tmp_path / f"empty{suffix}", np.zeros((0, 3)))
    with pytest.raises(InputError) as ei:
        read_cloud(path)
    assert "0 points" in _assert_one_line(ei, f"empty{suffix}")


def test_empty_text(tmp_path):
    path = tmp_path / "empty.csv"
    path.write_text("X,Y,Z\n")
    with pytest.raises(InputError) as ei:
        read_cloud(path)
    assert "empty" in _assert_one_line(ei, "empty.csv")


def test_nan_coordinates_text(tmp_path):
    path = tmp_path / "nan.csv"
    path.write_text("X,Y,Z\n1,2,3\nnan,2,3\n1,2,nan\n4,nan,6\n7,8,9\n")
    with pytest.raises(InputError) as ei:
        read_cloud(path)
    assert "3 points have non-finite coordinates" in _assert_one_line(ei, "nan.csv")


def test_inf_coordinates_ply(tmp_path):
    xyz, _ = _utm_cloud(10)
    xyz[2, 0] = np.inf
    xyz[5, 2] = -np.inf
    xyz[7, 1] = np.nan
    path = tmp_path / "inf.ply"
    pdal.Writer.ply(filename=str(path), storage_mode="little endian").pipeline(
        _structured(xyz)
    ).execute()
    with pytest.raises(InputError) as ei:
        read_cloud(path)
    assert "3 points have non-finite coordinates" in _assert_one_line(ei, "inf.ply")


@pytest.mark.parametrize("suffix", [".laz", ".las"])
def test_truncated_las_laz(tmp_path, suffix):
    xyz, dims = _utm_cloud(20_000)
    path = write_cloud(tmp_path / f"full{suffix}", xyz, dims)
    data = path.read_bytes()
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as ei:
        read_cloud(cut)
    assert "truncated" in _assert_one_line(ei, f"cut{suffix}")


# ------------------------------------------------------------------------- provenance


def test_file_hash_matches_hashlib(tmp_path):
    path = tmp_path / "blob.bin"
    data = np.random.default_rng(1).bytes(3 * (1 << 20) + 17)  # spans several 1 MiB blocks
    path.write_bytes(data)
    assert file_hash(path) == hashlib.sha256(data).hexdigest()


def test_file_hash_directory(tmp_path):
    d = tmp_path / "model"
    (d / "sub").mkdir(parents=True)
    (d / "a.bin").write_bytes(b"aaa")
    (d / "sub" / "b.bin").write_bytes(b"bbb")
    h1 = file_hash(d)
    expected = hashlib.sha256(
        (
            f"a.bin\0{hashlib.sha256(b'aaa').hexdigest()}\n"
            f"sub/b.bin\0{hashlib.sha256(b'bbb').hexdigest()}\n"
        ).encode()
    ).hexdigest()
    assert h1 == expected
    (d / "sub" / "b.bin").write_bytes(b"bbc")
    assert file_hash(d) != h1
    with pytest.raises(InputError, match="not found"):
        file_hash(tmp_path / "missing")


def test_config_hash_stable_and_order_independent():
    a = {"outlier": {"k": 16, "std_ratio": 3.0}, "seed": 0, "sites": ["a", "b"]}
    b = {"sites": ["a", "b"], "seed": 0, "outlier": {"std_ratio": 3.0, "k": 16}}
    assert config_hash(a) == config_hash(b)
    canonical = json.dumps(a, sort_keys=True, separators=(",", ":"))
    assert config_hash(a) == hashlib.sha256(canonical.encode()).hexdigest()  # stable across runs
    assert config_hash(a) != config_hash({**a, "seed": 1})
    assert config_hash({"k": np.int64(16)}) == config_hash({"k": 16})


def test_write_table_provenance(tmp_path):
    inp = tmp_path / "in.bin"
    inp.write_bytes(b"input bytes")
    cfg = {"k": 16, "std_ratio": 3.0}
    df = pd.DataFrame({"a": [1, 2, 3], "b": [0.5, 1.5, 2.5]})
    out = write_table(
        df,
        tmp_path / "sub" / "t.parquet",
        stage="ingest",
        config=cfg,
        inputs=[inp],
        wall_time_s=1.25,
        extra={"site": "demo"},
    )
    pd.testing.assert_frame_equal(read_table(out), df)
    prov = read_provenance(out)
    assert {"version", "stage", "config_hash", "inputs", "wall_time_s", "created_utc"} <= set(prov)
    assert prov["version"] == jointmap.__version__
    assert prov["stage"] == "ingest"
    assert prov["config_hash"] == config_hash({"std_ratio": 3.0, "k": 16})
    assert prov["inputs"] == {str(inp): hashlib.sha256(b"input bytes").hexdigest()}
    assert prov["wall_time_s"] == 1.25
    assert prov["site"] == "demo"
    raw = pq.read_schema(out).metadata[b"jointmap"]
    assert json.loads(raw) == prov
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["t.parquet"]


def test_write_table_missing_input_writes_nothing(tmp_path):
    with pytest.raises(InputError, match="missing.bin"):
        write_table(
            pd.DataFrame({"a": [1]}),
            tmp_path / "t.parquet",
            stage="x",
            inputs=[tmp_path / "missing.bin"],
        )
    assert not (tmp_path / "t.parquet").exists()


def test_las_provenance_vlr(tmp_path):
    xyz, _ = _utm_cloud(100)
    record = {"version": "0.1.0", "stage": "ingest", "inputs": {"a": "b" * 64}}
    out = write_cloud(tmp_path / "c.laz", xyz, provenance=record)
    assert read_provenance(out) == record
    las = laspy.read(out)
    assert any(v.user_id == "jointmap" for v in las.header.vlrs)
    big = {"stage": "x", "inputs": {f"f{i}": "0" * 64 for i in range(2000)}}  # > 64 KiB: EVLR
    out2 = write_cloud(tmp_path / "big.las", xyz, provenance=big)
    assert read_provenance(out2) == big


def test_read_provenance_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_provenance(tmp_path / "none.parquet")
    plain = tmp_path / "plain.parquet"
    pd.DataFrame({"a": [1]}).to_parquet(plain)
    with pytest.raises(InputError, match="no jointmap provenance"):
        read_provenance(plain)
    xyz, _ = _utm_cloud(10)
    with pytest.raises(InputError, match="no jointmap provenance"):
        read_provenance(write_cloud(tmp_path / "c.las", xyz))


def test_read_table_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_table(tmp_path / "x.parquet")
    bad = tmp_path / "bad.parquet"
    bad.write_text("not parquet")
    with pytest.raises(InputError) as ei:
        read_table(bad)
    _assert_one_line(ei, "bad.parquet")


# ------------------------------------------------------------------------- atomic writes


class Boom(Exception):
    pass


def test_atomic_output_success(tmp_path):
    target = tmp_path / "a" / "b" / "out.laz"
    with atomic_output(target) as tmp:
        assert tmp.parent == target.parent and tmp.suffix == ".laz" and tmp != target
        assert not tmp.exists()
        tmp.write_bytes(b"data")
    assert target.read_bytes() == b"data"
    assert list(target.parent.iterdir()) == [target]


@pytest.mark.parametrize("exc", [Boom, KeyboardInterrupt])
def test_atomic_output_failure_leaves_nothing(tmp_path, exc):
    target = tmp_path / "out.parquet"
    with pytest.raises(exc), atomic_output(target) as tmp:
        tmp.write_bytes(b"half written")
        raise exc()
    assert not list(tmp_path.iterdir())


def test_atomic_output_failure_keeps_existing_target(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(Boom), atomic_output(target, suffix=".tmp") as tmp:
        assert tmp.suffix == ".tmp"
        tmp.write_bytes(b"new, partial")
        raise Boom()
    assert target.read_bytes() == b"old"
    assert list(tmp_path.iterdir()) == [target]


def test_atomic_output_directory(tmp_path):
    target = tmp_path / "model"
    target.mkdir()
    (target / "stale.bin").write_bytes(b"x")
    with atomic_output(target) as tmp:
        tmp.mkdir()
        (tmp / "cameras.bin").write_bytes(b"c")
    assert sorted(p.name for p in target.iterdir()) == ["cameras.bin"]
    assert list(tmp_path.iterdir()) == [target]
    with pytest.raises(Boom), atomic_output(target) as tmp:
        tmp.mkdir()
        (tmp / "partial.bin").write_bytes(b"p")
        raise Boom()
    assert sorted(p.name for p in target.iterdir()) == ["cameras.bin"]
    assert list(tmp_path.iterdir()) == [target]


def test_atomic_output_writer_creates_nothing(tmp_path):
    with pytest.raises(FileNotFoundError, match="did not create"), atomic_output(tmp_path / "x"):
        pass
    assert not list(tmp_path.iterdir())


def test_write_cloud_failure_leaves_nothing(tmp_path, monkeypatch):
    xyz, _ = _utm_cloud(100)
    old = write_cloud(tmp_path / "c.laz", xyz)
    before = old.read_bytes()

    def fail(*args, **kwargs):
        raise Boom("disk full")

    monkeypatch.setattr(laspy.LasData, "write", fail)
    with pytest.raises(Boom):
        write_cloud(tmp_path / "c.laz", xyz + 1)
    assert old.read_bytes() == before
    assert list(tmp_path.iterdir()) == [old]


def test_write_table_failure_leaves_nothing(tmp_path, monkeypatch):
    def fail(table, where, **kwargs):
        Path(where).write_bytes(b"PAR1 partial")
        raise Boom("interrupted")

    monkeypatch.setattr(pq, "write_table", fail)
    with pytest.raises(Boom):
        write_table(pd.DataFrame({"a": [1]}), tmp_path / "t.parquet", stage="x")
    assert not list(tmp_path.iterdir())


def _killed_writer(target: Path) -> Path:
    """Run a writer in a child process, SIGKILL it mid-write; return its leftover temp file."""
    import signal
    import sys

    code = (
        "import sys, time\n"
        "from jointmap.io import atomic_output\n"
        "with atomic_output(sys.argv[1]) as tmp:\n"
        "    tmp.write_bytes(b'half written')\n"
        "    print(tmp, flush=True)\n"
        "    time.sleep(600)\n"
    )
    child = subprocess.Popen(
        [sys.executable, "-c", code, str(target)], stdout=subprocess.PIPE, text=True
    )
    try:
        tmp = Path(child.stdout.readline().strip())
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=60)
    finally:
        child.kill()
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL
    assert tmp.parent == target.parent and tmp.name.startswith(f".{target.name}.tmp-")
    assert tmp.read_bytes() == b"half written"  # what SIGKILL leaves behind
    return tmp


def test_atomic_output_removes_temps_of_killed_writers(tmp_path):
    import os

    target = tmp_path / "cloud.laz"
    stale = _killed_writer(target)
    stale_dir = tmp_path / f".{target.name}.tmp-{stale.name.split('-')[1]}-0123abcd.old"
    stale_dir.mkdir()  # a folder output's old copy, same dead pid
    (stale_dir / "x.bin").write_bytes(b"x")
    live = tmp_path / f".{target.name}.tmp-{os.getppid()}-deadbeef.laz"  # a live pid
    live.write_bytes(b"still being written")
    other = tmp_path / f".other.laz.tmp-{stale.name.split('-')[1]}-0123abcd.laz"
    other.write_bytes(b"another target's temp file")
    with atomic_output(target) as tmp:
        tmp.write_bytes(b"complete")
    assert target.read_bytes() == b"complete"
    assert not stale.exists() and not stale_dir.exists()
    assert live.read_bytes() == b"still being written"  # never a live process's file
    assert other.exists()  # only temps of the same target are touched
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [target.name, live.name, other.name]
    )


def test_atomic_output_keeps_temp_of_a_running_writer(tmp_path):
    """A second writer of the same target leaves a concurrent, live writer's file alone."""
    import os

    target = tmp_path / "t.parquet"
    with atomic_output(target) as first:
        first.write_bytes(b"first")
        mine = tmp_path / f".{target.name}.tmp-{os.getpid()}-00000000.parquet"
        mine.write_bytes(b"same pid, still open")
        with atomic_output(target) as second:
            second.write_bytes(b"second")
        assert first.read_bytes() == b"first" and mine.exists()
    assert target.read_bytes() == b"first"
