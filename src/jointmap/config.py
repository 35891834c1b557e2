"""Workflow configuration and site table: loading and validation.

The workflow (``rules/common.smk``) and the CLI both call :func:`load_config` and
:func:`load_sites`, so a bad value stops the run before any rule starts, with one line that
names the file, the site, the key and the allowed values.
"""

from __future__ import annotations

import copy
import csv
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jsonschema
import yaml

from jointmap.errors import ConfigError

logger = logging.getLogger(__name__)

__all__ = [
    "Site",
    "SITE_COLUMNS",
    "load_yaml",
    "load_config",
    "validate_config",
    "load_sites",
    "config_schema",
    "sites_schema",
    "site_set_windows",
    "check_site_set_windows",
]

#: Columns of the site table, in DESIGN.md order.
SITE_COLUMNS = (
    "site",
    "cloud",
    "images",
    "poses",
    "labels",
    "truth",
    "slope_dip_direction",
    "slope_dip",
    "friction_angle",
)
_PATH_COLUMNS = ("cloud", "images", "poses", "labels", "truth")
_DIR_COLUMNS = ("images", "labels", "truth")
_NUMBER_COLUMNS = ("slope_dip_direction", "slope_dip", "friction_angle")


@dataclass(frozen=True)
class Site:
    """One row of the site table, paths resolved to absolute ``Path`` (None where empty)."""

    site: str
    cloud: Path
    images: Path | None
    poses: Path | None
    labels: Path | None
    truth: Path | None
    slope_dip_direction: float
    slope_dip: float
    friction_angle: float

    @property
    def mode(self) -> str:
        """``guided`` (images), ``labels`` (given boxes) or ``unguided`` (whole cloud)."""
        if self.labels is not None:
            return "labels"
        if self.images is not None:
            return "guided"
        return "unguided"


#: The repository root (the package is installed editable from ``src/``).
REPO_ROOT = Path(__file__).resolve().parents[2]


def _schema_file(name: str) -> Path:
    """Schemas live in ``config/`` of the repository (DESIGN.md layout)."""
    return REPO_ROOT / "config" / name


def config_schema() -> dict:
    return load_yaml(_schema_file("config.schema.yaml"))


def sites_schema() -> dict:
    return load_yaml(_schema_file("sites.schema.yaml"))


def load_yaml(path: str | Path) -> Any:
    """Safe-load a YAML file; ConfigError naming the file on a missing file or bad syntax."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as fh:
            return yaml.safe_load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML{where}") from None


def _allowed(error: jsonschema.ValidationError) -> str:
    """Human description of what the failing schema keyword allows."""
    s = error.schema if isinstance(error.schema, Mapping) else {}
    v = error.validator
    if v in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"):
        lo = (
            f"> {s['exclusiveMinimum']}"
            if "exclusiveMinimum" in s
            else (f">= {s['minimum']}" if "minimum" in s else "")
        )
        hi = (
            f"< {s['exclusiveMaximum']}"
            if "exclusiveMaximum" in s
            else (f"<= {s['maximum']}" if "maximum" in s else "")
        )
        return "allowed: " + " and ".join(p for p in (lo, hi) if p)
    if v == "type":
        return f"allowed: {s.get('type')}"
    if v == "enum":
        return "allowed: " + ", ".join(map(str, s.get("enum", [])))
    if v == "pattern":
        return "allowed: " + s.get("description", f"pattern {s.get('pattern')}")
    if v == "minLength":
        return "allowed: a non-empty string"
    if v == "additionalProperties":
        return "allowed keys: " + ", ".join(sorted(s.get("properties", {})))
    if v == "required":
        return "required keys: " + ", ".join(s.get("required", []))
    return f"schema rule {v!r}"


def _describe(error: jsonschema.ValidationError) -> tuple[str, str]:
    """(key path, one-line problem) for a jsonschema error."""
    key = ".".join(str(p) for p in error.absolute_path)
    if error.validator == "additionalProperties":
        known = set(error.schema.get("properties", {}))
        extra = sorted(set(error.instance) - known) if isinstance(error.instance, Mapping) else []
        name = ".".join([key, extra[0]]) if key and extra else (extra[0] if extra else key)
        return name, f"unknown key ({_allowed(error)})"
    if error.validator == "required":
        return key or "(top level)", f"{error.message} ({_allowed(error)})"
    return key or "(top level)", f"bad value {error.instance!r} ({_allowed(error)})"


def _set_defaults(schema: Mapping, instance: dict) -> None:
    """Fill schema ``default``s into ``instance`` (recursively for objects)."""
    for key, sub in schema.get("properties", {}).items():
        if key not in instance and "default" in sub:
            instance[key] = copy.deepcopy(sub["default"])
        if isinstance(instance.get(key), dict) and sub.get("type") == "object":
            _set_defaults(sub, instance[key])


def validate_config(config: Mapping, *, source: str = "config") -> dict:
    """Validate a config mapping against config.schema.yaml; return it with defaults filled.

    Raises
    ------
    ConfigError
        One line: ``<source>: key '<key>': <problem> (allowed: ...)``.
    """
    schema = config_schema()
    cfg = copy.deepcopy(dict(config))
    _set_defaults(schema, cfg)
    validator = jsonschema.Draft202012Validator(schema)
    errors = sorted(validator.iter_errors(cfg), key=lambda e: (list(e.absolute_path), e.message))
    if errors:
        key, problem = _describe(errors[0])
        raise ConfigError(f"{source}: key '{key}': {problem}")
    return cfg


def load_config(path: str | Path, overrides: Mapping | None = None) -> dict:
    """Load config.yaml, apply ``overrides`` (e.g. Snakemake --config) and validate."""
    cfg = load_yaml(path) or {}
    if not isinstance(cfg, dict):
        raise ConfigError(f"{path}: expected a mapping of keys, got {type(cfg).__name__}")
    for key, value in (overrides or {}).items():
        cfg[key] = value
    return validate_config(cfg, source=str(path))


def site_set_windows(segment: Mapping, site: str | None) -> list | None:
    """The set windows of one site from the ``segment`` section: ``set_windows`` itself
    where it is one list for every site, the site's entry where it maps site names to
    lists (a site not named there gets automatic sets: None).

    Raises
    ------
    ConfigError
        ``set_windows`` is per site and no site is named (the command line without
        ``--site``).
    """
    w = segment.get("set_windows")
    if isinstance(w, Mapping):
        if site is None:
            raise ConfigError(
                "key 'segment.set_windows': given per site; name the site (jointmap segment "
                "--site NAME)"
            )
        return w.get(site)
    return w


def check_site_set_windows(segment: Mapping, sites, *, source: str = "config") -> None:
    """ConfigError naming the first site of a per-site ``segment.set_windows`` that the
    site table does not have (a misspelt name would silently keep automatic sets)."""
    w = segment.get("set_windows")
    if isinstance(w, Mapping):
        unknown = sorted(set(w) - set(sites))
        if unknown:
            raise ConfigError(
                f"{source}: key 'segment.set_windows.{unknown[0]}': no such site in the site "
                f"table (sites: {', '.join(sorted(sites))})"
            )


#: Folders under results/ that belong to the workflow, not to a site.
RESERVED_SITE_NAMES = {
    "summary": "the batch summary",
    "detector": "the trained detector and its evaluation",
}


def _number(raw: str) -> float | str:
    try:
        value = float(raw)
    except ValueError:
        return raw
    return value if math.isfinite(value) else raw


def load_sites(path: str | Path) -> list[Site]:
    """Read and validate the site table (TSV, ``#`` comment lines allowed).

    Relative paths in the table are resolved against the table's folder. Checks: known
    columns only, safe and unique site names, numbers in range, files and folders present.

    Raises
    ------
    ConfigError
        One line naming the table, the site, the column and the allowed values.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: site table not found")
    with open(path, encoding="utf-8", newline="") as fh:
        lines = [ln for ln in fh if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ConfigError(f"{path}: site table is empty (needs a header and at least one site)")
    reader = csv.DictReader(lines, delimiter="\t")
    header = [h.strip() for h in (reader.fieldnames or [])]
    unknown = [h for h in header if h not in SITE_COLUMNS]
    if unknown:
        raise ConfigError(
            f"{path}: unknown column '{unknown[0]}' (allowed: {', '.join(SITE_COLUMNS)})"
        )
    schema = sites_schema()
    validator = jsonschema.Draft202012Validator(schema)
    base = path.parent.resolve()
    sites: list[Site] = []
    seen: set[str] = set()
    for lineno, row in enumerate(reader, start=2):
        if None in row:
            raise ConfigError(f"{path}: row {lineno} has more cells than the header")
        rec: dict[str, Any] = {}
        for key, raw in row.items():
            raw = (raw or "").strip()
            key = key.strip()
            if raw == "" and key not in ("site", "cloud", *_NUMBER_COLUMNS):
                continue
            rec[key] = _number(raw) if key in _NUMBER_COLUMNS else raw
        name = str(rec.get("site", f"row {lineno}"))
        errors = sorted(validator.iter_errors(rec), key=lambda e: list(e.absolute_path))
        if errors:
            key, problem = _describe(errors[0])
            raise ConfigError(f"{path}: site '{name}': column '{key}': {problem}")
        if name in RESERVED_SITE_NAMES:
            raise ConfigError(
                f"{path}: site '{name}': column 'site': reserved name "
                f"(results/{name}/ holds {RESERVED_SITE_NAMES[name]})"
            )
        if name in seen:
            raise ConfigError(f"{path}: site '{name}': duplicate site name (names must be unique)")
        seen.add(name)
        resolved: dict[str, Path | None] = {}
        for col in _PATH_COLUMNS:
            value = rec.get(col)
            if not value:
                resolved[col] = None
                continue
            p = Path(value).expanduser()
            p = (p if p.is_absolute() else base / p).resolve()
            if col in _DIR_COLUMNS:
                ok = p.is_dir()
                what = "folder"
            else:
                ok = p.is_file()
                what = "file"
            if not ok:
                raise ConfigError(f"{path}: site '{name}': column '{col}': {what} not found: {p}")
            resolved[col] = p
        sites.append(
            Site(
                site=name,
                cloud=resolved["cloud"],
                images=resolved["images"],
                poses=resolved["poses"],
                labels=resolved["labels"],
                truth=resolved["truth"],
                slope_dip_direction=float(rec["slope_dip_direction"]),
                slope_dip=float(rec["slope_dip"]),
                friction_angle=float(rec["friction_angle"]),
            )
        )
    if not sites:
        raise ConfigError(f"{path}: site table has a header but no sites")
    logger.debug("site table %s: %d sites", path, len(sites))
    return sites
