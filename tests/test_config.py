"""Config and site-table validation: each bad value is one line naming file, site, key, allowed."""

from __future__ import annotations

from pathlib import Path

import pytest

from jointmap.config import REPO_ROOT, load_config, load_sites, validate_config
from jointmap.errors import ConfigError

HEADER = (
    "site\tcloud\timages\tposes\tlabels\ttruth\tslope_dip_direction\tslope_dip\tfriction_angle\n"
)


def _table(tmp_path: Path, rows: list[str], header: str = HEADER) -> Path:
    (tmp_path / "a.las").write_bytes(b"x")
    (tmp_path / "imgs").mkdir(exist_ok=True)
    p = tmp_path / "sites.tsv"
    p.write_text(header + "".join(r + "\n" for r in rows), encoding="utf-8")
    return p


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def test_default_config_is_valid():
    cfg = load_config(REPO_ROOT / "config" / "config.yaml")
    assert cfg["ingest"]["outlier_k"] == 16
    assert cfg["results"] == "results"


def test_defaults_filled_for_missing_sections():
    cfg = validate_config({"sites": "s.tsv", "results": "r"})
    assert cfg["ingest"] == {
        "outlier_k": 16,
        "outlier_std_ratio": 3.0,
        "outlier_keep_surface": True,
    }
    assert cfg["seed"] == 0


@pytest.mark.parametrize(
    ("cfg", "needle"),
    [
        ({"sites": "s", "results": "r", "ingset": {}}, "key 'ingset': unknown key (allowed keys:"),
        (
            {"sites": "s", "results": "r", "ingest": {"outlier_kk": 3}},
            "key 'ingest.outlier_kk': unknown key",
        ),
        ({"sites": "s", "results": "r", "seed": "one"}, "key 'seed': bad value 'one'"),
        (
            {"sites": "s", "results": "r", "ingest": {"outlier_k": 1}},
            "key 'ingest.outlier_k': bad value 1 (allowed: >= 2 and <= 256)",
        ),
        (
            {"sites": "s", "results": "r", "ingest": {"outlier_std_ratio": 0}},
            "(allowed: > 0 and <= 100)",
        ),
        ({"sites": "s", "results": ""}, "key 'results': bad value ''"),
    ],
)
def test_bad_config_values(cfg, needle):
    with pytest.raises(ConfigError) as exc:
        validate_config(cfg, source="cfg.yaml")
    msg = _one_line(exc)
    assert msg.startswith("cfg.yaml: ")
    assert needle in msg


def test_config_file_bad_yaml(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("sites: [unclosed\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"c\.yaml: not valid YAML"):
        load_config(p)


def test_valid_site_table_with_empty_optional_columns(tmp_path):
    p = _table(tmp_path, ["s1\ta.las\t\t\t\t\t200\t65\t30", "s2\ta.las\timgs\t\t\t\t10.5\t80\t35"])
    sites = load_sites(p)
    assert [s.site for s in sites] == ["s1", "s2"]
    assert sites[0].cloud == (tmp_path / "a.las").resolve()
    assert sites[0].images is None and sites[0].mode == "unguided"
    assert sites[1].mode == "guided"
    assert sites[1].slope_dip_direction == 10.5


def test_site_table_minimal_columns(tmp_path):
    header = "site\tcloud\tslope_dip_direction\tslope_dip\tfriction_angle\n"
    p = _table(tmp_path, ["only\ta.las\t0\t90\t30"], header=header)
    assert load_sites(p)[0].site == "only"


@pytest.mark.parametrize(
    ("row", "needle"),
    [
        ("s1\tmissing.las\t\t\t\t\t200\t65\t30", "site 's1': column 'cloud': file not found"),
        ("s1\ta.las\tnope\t\t\t\t200\t65\t30", "site 's1': column 'images': folder not found"),
        ("s1\ta.las\t\t\t\t\t200\t95\t30", "site 's1': column 'slope_dip': bad value 95.0"),
        ("s1\ta.las\t\t\t\t\t360\t65\t30", "column 'slope_dip_direction': bad value 360.0"),
        ("s1\ta.las\t\t\t\t\t200\t65\tsteep", "column 'friction_angle': bad value 'steep'"),
        ("s1\ta.las\t\t\t\t\t200\t65\t", "column 'friction_angle': bad value ''"),
        ("bad/name\ta.las\t\t\t\t\t200\t65\t30", "site 'bad/name': column 'site': bad value"),
        ("bad name\ta.las\t\t\t\t\t200\t65\t30", "no '/' or spaces"),
    ],
)
def test_bad_site_rows(tmp_path, row, needle):
    p = _table(tmp_path, [row])
    with pytest.raises(ConfigError) as exc:
        load_sites(p)
    msg = _one_line(exc)
    assert msg.startswith(str(p))
    assert needle in msg


def test_duplicate_site(tmp_path):
    p = _table(tmp_path, ["s1\ta.las\t\t\t\t\t200\t65\t30", "s1\ta.las\t\t\t\t\t100\t65\t30"])
    with pytest.raises(ConfigError, match="site 's1': duplicate site name"):
        load_sites(p)


@pytest.mark.parametrize("name", ["summary", "detector"])
def test_reserved_site_names(tmp_path, name):
    # results/summary/ and results/detector/ are workflow folders, not sites
    p = _table(tmp_path, [f"{name}\ta.las\t\t\t\t\t200\t65\t30"])
    with pytest.raises(ConfigError, match=f"site '{name}': column 'site': reserved name"):
        load_sites(p)


def test_unknown_column(tmp_path):
    p = _table(tmp_path, ["s1\ta.las\t200\t65\t30\t1"], header=HEADER.strip() + "\tcolour\n")
    with pytest.raises(ConfigError, match="unknown column 'colour'"):
        load_sites(p)


def test_missing_and_empty_tables(tmp_path):
    with pytest.raises(ConfigError, match="site table not found"):
        load_sites(tmp_path / "none.tsv")
    p = tmp_path / "empty.tsv"
    p.write_text("# nothing\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="site table is empty"):
        load_sites(p)


def _leaves(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict) and v:
            yield from _leaves(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def test_config_yaml_and_schema_defaults_agree():
    """Every key of config.yaml has a schema default equal to its value (one truth)."""
    import yaml

    raw = yaml.safe_load((REPO_ROOT / "config" / "config.yaml").read_text())
    from_schema = validate_config({"sites": raw["sites"], "results": raw["results"]})
    assert dict(_leaves(from_schema)) == dict(_leaves(raw))


def test_segment_section_matches_segment_config():
    import dataclasses

    from jointmap.segment import SegmentConfig

    raw = load_config(REPO_ROOT / "config" / "config.yaml")["segment"]
    fields = {
        f.name: f.default
        for f in dataclasses.fields(SegmentConfig)
        if f.name not in ("slope_dip_deg", "slope_dip_direction_deg", "seed")
    }
    assert raw == fields


def test_set_windows_from_yaml_reach_the_segment_config(tmp_path):
    """A window list written in config.yaml passes the schema and becomes SegmentConfig's
    (dip, dip_direction, cone_deg) triples; a window without its cone stops the run naming
    the key."""
    import yaml

    from jointmap.segment.stage import segment_config

    raw = yaml.safe_load((REPO_ROOT / "config" / "config.yaml").read_text())
    raw["segment"]["set_windows"] = [
        {"dip": 80, "dip_direction": 225, "cone_deg": 25},
        {"dip": 20.5, "dip_direction": 310, "cone_deg": 15},
    ]
    p = tmp_path / "config.yaml"
    p.write_text(yaml.safe_dump(raw))
    cfg = segment_config(load_config(p)["segment"])
    assert cfg.set_windows == ((80.0, 225.0, 25.0), (20.5, 310.0, 15.0))
    del raw["segment"]["set_windows"][1]["cone_deg"]
    p.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=r"segment\.set_windows\.1.*cone_deg"):
        load_config(p)


def test_set_windows_per_site():
    """segment.set_windows may map site names to window lists: each site gets its own
    (a site not named keeps automatic sets), a name the site table lacks is a config error,
    and the command line must then name its site."""
    from jointmap.config import check_site_set_windows, site_set_windows

    base = {"sites": "x.tsv", "results": "r"}
    per_site = {
        "north": [{"dip": 80, "dip_direction": 225, "cone_deg": 25}],
        "south": None,
    }
    seg = validate_config({**base, "segment": {"set_windows": per_site}})["segment"]
    assert site_set_windows(seg, "north") == per_site["north"]
    assert site_set_windows(seg, "south") is None
    assert site_set_windows(seg, "east") is None
    check_site_set_windows(seg, ["north", "south", "east"])
    with pytest.raises(ConfigError, match=r"segment\.set_windows\.south': no such site"):
        check_site_set_windows(seg, ["north", "east"])
    with pytest.raises(ConfigError, match="name the site"):
        site_set_windows(seg, None)
    one = [{"dip": 20, "dip_direction": 310, "cone_deg": 15}]
    assert site_set_windows({"set_windows": one}, None) == one
    with pytest.raises(ConfigError, match=r"set_windows\.north\.0\.dip': bad value 95"):
        validate_config({**base, "segment": {"set_windows": {"north": [{**one[0], "dip": 95}]}}})
