"""`jointmap synth-dataset --test-scenarios`: a scenario held out of training entirely."""

from __future__ import annotations

import pandas as pd
import pytest
import yaml

from jointmap.cli import held_out_split, main
from jointmap.errors import ConfigError


def test_held_out_split_assigns_sites():
    sp = held_out_split(["a", "b", "c"], [0, 1, 2], ["c"], [2])
    assert sp == {
        "train": [("a", 0), ("a", 1), ("b", 0), ("b", 1)],
        "val": [("a", 2), ("b", 2)],
        "test": ["c"],
    }
    for args, msg in (
        ((["a"], [0], ["z"], []), "not among --scenarios"),
        ((["a"], [0], ["a"], []), "no scenario for training"),
        ((["a", "b"], [0], ["b"], [0]), "no site for training"),
    ):
        with pytest.raises(ConfigError, match=msg):
            held_out_split(*args)


def test_held_out_scenario_dataset(tmp_path, capsys):
    out = tmp_path / "ds"
    args = ["synth-dataset", "--out", str(out), "--scenarios", "granite_steep", "sandstone_bedded"]
    args += ["--seeds", "0", "--images-per-site", "4", "--image-size", "160x120"]
    assert main([*args, "--test-scenarios", "granite_steep"]) == 0
    sites = pd.read_csv(out / "sites.csv").set_index(["scenario", "seed"])["split"].to_dict()
    assert sites == {("granite_steep", 0): "test", ("sandstone_bedded", 0): "train"}
    data = yaml.safe_load((out / "data.yaml").read_text())
    for split, prefix in (("train", "sandstone_bedded_s0"), ("test", "granite_steep_s0")):
        files = sorted((out / data[split]).glob("*.jpg"))
        assert len(files) == 4 and all(f.name.startswith(prefix) for f in files)
    assert main([*args, "--test-scenarios", "limestone_blocky"]) != 0
    err = capsys.readouterr().err
    assert "not among --scenarios" in err and "Traceback" not in err


def test_too_few_images_per_site_is_one_line(tmp_path, capsys):
    """One image cannot make a flight strip: a one-line config error, no traceback; two
    images make one strip of two."""
    args = ["synth-dataset", "--out", str(tmp_path / "ds"), "--scenarios", "granite_steep"]
    args += ["--seeds", "0", "--image-size", "160x120"]
    assert main([*args, "--images-per-site", "1"]) != 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("jointmap: config error: a flight plan needs")
    assert main([*args, "--images-per-site", "2"]) == 0
    assert len(list((tmp_path / "ds" / "images").rglob("*.jpg"))) == 2
