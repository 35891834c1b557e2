"""Scenario specifications for the synthetic site generator.

One YAML file per scenario lives in ``jointmap/synth/scenarios/``; :data:`SCENARIOS` maps
each scenario name to its validated :class:`Scenario`. A bad file raises
:class:`jointmap.errors.ConfigError` naming the file and the key.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from jointmap.errors import ConfigError

log = logging.getLogger(__name__)

SCENARIO_DIR = Path(__file__).with_name("scenarios")


@dataclass(frozen=True)
class SetSpec:
    """One joint set (all angles in degrees, lengths in metres unless named ``_mm``)."""

    name: str
    dip: float
    dip_direction: float
    fisher_k: float
    spacing_mean_m: float
    spacing_cv: float
    spacing_dist: str  # "lognormal" | "exponential"
    persistence: float  # probability (0, 1] that a joint plane is present at a location
    waviness_amplitude_m: tuple[float, float]
    waviness_wavelength_m: tuple[float, float]
    jrc: tuple[float, float]
    curvature_share: float
    curvature_radius_m: tuple[float, float]
    open_share: float
    aperture_mm: tuple[float, float]


@dataclass(frozen=True)
class ScannerSpec:
    """A TLS station: horizontal distance in front of the toe centre, lateral offset along
    strike, instrument height above the ground (m) and share of the points."""

    distance_m: float
    lateral_m: float
    height_m: float
    weight: float


@dataclass(frozen=True)
class CoverSpec:
    """Contiguous soil / vegetation mantle lying over the rock face (opt-in ``cover`` key).

    ``share``: fraction (0-0.9) of the face area (strike width x face height) hidden under
    the mantle; ``patch_size_m``: correlation length of the random field that is thresholded
    into patches (patches are a few times this across); ``thickness_m``: mantle thickness in
    the patch cores above a smooth envelope of the rock (it thins to nothing at the edges).
    """

    share: float
    patch_size_m: float
    thickness_m: float


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the YAML files for the meaning of each field)."""

    name: str
    description: str
    lithology: str
    origin: tuple[float, float, float]
    crs_epsg: int
    slope_dip: float
    slope_dip_direction: float
    height_m: float
    width_m: float
    friction_angle: float
    envelope_amplitude_m: float
    envelope_wavelength_m: float
    sets: tuple[SetSpec, ...]
    rubble_share: float
    rubble_size_m: tuple[float, float]
    rubble_toe_band_m: float
    vegetation_share: float
    tuft_radius_m: tuple[float, float]
    sigma0_mm: float
    range_coeff_per_m: float
    sigma_max_mm: float
    outlier_share: float
    scanners: tuple[ScannerSpec, ...]
    source: str
    cover: CoverSpec | None = None

    def as_dict(self) -> dict[str, Any]:
        """Plain-data view (for site.yaml)."""
        from dataclasses import asdict

        d = asdict(self)
        d.pop("source", None)
        return d


class _Reader:
    """Typed access to a YAML mapping with ConfigError messages naming file and key."""

    def __init__(self, data: Any, file: str, prefix: str = ""):
        if not isinstance(data, dict):
            raise ConfigError(f"{file}: {prefix or 'top level'} must be a mapping")
        self.data, self.file, self.prefix = data, file, prefix

    def _key(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def _get(self, key: str, default: Any = ...) -> Any:
        if key not in self.data:
            if default is ...:
                raise ConfigError(f"{self.file}: missing key {self._key(key)}")
            return default
        return self.data[key]

    def sub(self, key: str, default: Any = ...) -> _Reader:
        return _Reader(self._get(key, default), self.file, self._key(key))

    def str(self, key: str, default: Any = ...) -> str:
        v = self._get(key, default)
        if not isinstance(v, str) or not v.strip():
            raise ConfigError(f"{self.file}: {self._key(key)} must be a non-empty string")
        return v.strip()

    def num(self, key: str, lo: float, hi: float, default: Any = ...) -> float:
        v = self._get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ConfigError(f"{self.file}: {self._key(key)} must be a number, got {v!r}")
        v = float(v)
        if not lo <= v <= hi:
            raise ConfigError(f"{self.file}: {self._key(key)} = {v} outside [{lo}, {hi}]")
        return v

    def rng(self, key: str, lo: float, hi: float, default: Any = ...) -> tuple[float, float]:
        v = self._get(key, default)
        if not (isinstance(v, list | tuple) and len(v) == 2):
            raise ConfigError(f"{self.file}: {self._key(key)} must be a [min, max] pair")
        a, b = (float(x) for x in v)
        if not (lo <= a <= b <= hi):
            raise ConfigError(
                f"{self.file}: {self._key(key)} = {list(v)} must satisfy {lo} <= min <= max <= {hi}"
            )
        return a, b


def _parse_set(r: _Reader) -> SetSpec:
    sp = r.sub("spacing_m")
    dist = sp.str("dist", "lognormal")
    if dist not in ("lognormal", "exponential"):
        raise ConfigError(f"{r.file}: {sp.prefix}.dist must be lognormal or exponential")
    wav = r.sub("waviness")
    cur = r.sub("curvature", {"share": 0.0, "radius_m": [20.0, 60.0]})
    opn = r.sub("open", {"share": 0.0, "aperture_mm": [1.0, 10.0]})
    return SetSpec(
        name=r.str("name"),
        dip=r.num("dip", 0.0, 90.0),
        dip_direction=r.num("dip_direction", 0.0, 360.0) % 360.0,
        fisher_k=r.num("fisher_k", 5.0, 1e4),
        spacing_mean_m=sp.num("mean", 0.1, 20.0),
        spacing_cv=sp.num("cv", 0.0, 2.0, 0.4) if dist == "lognormal" else 1.0,
        spacing_dist=dist,
        persistence=r.num("persistence", 0.05, 1.0),
        waviness_amplitude_m=wav.rng("amplitude_m", 0.0, 0.2),
        waviness_wavelength_m=wav.rng("wavelength_m", 0.2, 20.0),
        jrc=r.rng("jrc", 0.5, 20.0),
        curvature_share=cur.num("share", 0.0, 1.0),
        curvature_radius_m=cur.rng("radius_m", 5.0, 1e4),
        open_share=opn.num("share", 0.0, 1.0),
        aperture_mm=opn.rng("aperture_mm", 0.1, 200.0),
    )


COVER_KEYS = ("share", "patch_size_m", "thickness_m")


def _parse_cover(r: _Reader) -> CoverSpec | None:
    """The optional ``cover`` block (absent or null: no mantle)."""
    if r.data.get("cover") is None:
        return None
    c = r.sub("cover")
    extra = sorted(set(c.data) - set(COVER_KEYS))
    if extra:
        raise ConfigError(
            f"{r.file}: unknown key(s) {', '.join('cover.' + k for k in extra)}; "
            f"cover takes {', '.join(COVER_KEYS)}"
        )
    return CoverSpec(
        share=c.num("share", 0.0, 0.9),
        patch_size_m=c.num("patch_size_m", 0.3, 50.0),
        thickness_m=c.num("thickness_m", 0.02, 3.0, 0.3),
    )


def parse_scenario(data: Any, file: str) -> Scenario:
    """Validate one scenario mapping; ``file`` names it in error messages."""
    r = _Reader(data, file)
    org = r.sub("origin")
    slope = r.sub("slope")
    env = r.sub("envelope", {"amplitude_m": 0.0, "wavelength_m": 20.0})
    sets_raw = r._get("sets")
    if not isinstance(sets_raw, list) or len(sets_raw) < 3:
        raise ConfigError(f"{file}: sets must be a list of at least 3 joint sets")
    sets = tuple(_parse_set(_Reader(s, file, f"sets[{i}]")) for i, s in enumerate(sets_raw))
    rub = r.sub("rubble")
    veg = r.sub("vegetation")
    noise = r.sub("noise")
    scans_raw = r._get("scanners")
    if not isinstance(scans_raw, list) or not scans_raw:
        raise ConfigError(f"{file}: scanners must be a non-empty list")
    scanners = []
    for i, s in enumerate(scans_raw):
        sr = _Reader(s, file, f"scanners[{i}]")
        scanners.append(
            ScannerSpec(
                distance_m=sr.num("distance_m", 5.0, 300.0),
                lateral_m=sr.num("lateral_m", -200.0, 200.0, 0.0),
                height_m=sr.num("height_m", 0.5, 50.0, 1.6),
                weight=sr.num("weight", 1e-3, 1e3, 1.0),
            )
        )
    epsg = r._get("crs_epsg")
    if isinstance(epsg, bool) or not isinstance(epsg, int) or epsg <= 0:
        raise ConfigError(f"{file}: crs_epsg must be a positive integer EPSG code")
    return Scenario(
        name=r.str("name"),
        description=" ".join(r.str("description").split()),
        lithology=r.str("lithology"),
        origin=(
            org.num("easting", -1e7, 1e7),
            org.num("northing", -1e7, 1e8),
            org.num("elevation", -500.0, 9000.0),
        ),
        crs_epsg=int(epsg),
        slope_dip=slope.num("dip", 30.0, 89.0),
        slope_dip_direction=slope.num("dip_direction", 0.0, 360.0) % 360.0,
        height_m=slope.num("height_m", 5.0, 100.0),
        width_m=slope.num("width_m", 5.0, 200.0),
        friction_angle=r.num("friction_angle_deg", 5.0, 60.0),
        envelope_amplitude_m=env.num("amplitude_m", 0.0, 5.0),
        envelope_wavelength_m=env.num("wavelength_m", 2.0, 500.0),
        sets=sets,
        rubble_share=rub.num("share", 0.0, 0.5),
        rubble_size_m=rub.rng("size_m", 0.02, 3.0),
        rubble_toe_band_m=rub.num("toe_band_m", 0.2, 20.0),
        vegetation_share=veg.num("share", 0.0, 0.5),
        tuft_radius_m=veg.rng("tuft_radius_m", 0.05, 3.0),
        sigma0_mm=noise.num("sigma0_mm", 0.0, 50.0),
        range_coeff_per_m=noise.num("range_coeff_per_m", 0.0, 1.0),
        sigma_max_mm=noise.num("max_mm", 0.0, 500.0),
        outlier_share=noise.num("outlier_share", 0.0, 0.2),
        scanners=tuple(scanners),
        source=file,
        cover=_parse_cover(r),
    )


def load_scenario_file(path: str | Path) -> Scenario:
    """Read and validate one scenario YAML file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path.name}: cannot read scenario: {exc}".splitlines()[0]) from exc
    sc = parse_scenario(data, path.name)
    if sc.name != path.stem:
        raise ConfigError(f"{path.name}: name {sc.name!r} must match the file name {path.stem!r}")
    return sc


def load_scenarios(directory: str | Path = SCENARIO_DIR) -> dict[str, Scenario]:
    """All scenarios in ``directory`` keyed by name, sorted by name."""
    out = {}
    for p in sorted(Path(directory).glob("*.yaml")):
        sc = load_scenario_file(p)
        out[sc.name] = sc
    return out


SCENARIOS: dict[str, Scenario] = load_scenarios()


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; ConfigError listing the valid names otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigError(
            f"unknown scenario {name!r}; choose one of: {', '.join(sorted(SCENARIOS))}"
        ) from None
