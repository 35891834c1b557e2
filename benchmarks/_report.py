"""Shared by the benchmark scripts: print a result table and write it atomically; parse
``FIELD=VALUE`` overrides of a dataclass's fields."""

from __future__ import annotations

import os
from pathlib import Path


def publish(text: str, out: Path) -> None:
    """Print ``text`` and write it to ``out`` through a temp file and rename."""
    print(text)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, out)


def parse_overrides(
    items: list[str], cls, *, flag: str, exclude=(), none_is_number: bool = False
) -> dict:
    """``FIELD=VALUE`` strings -> overrides of the dataclass ``cls``, each value converted
    to the type of the field's default (bool: true/false/1/0; with ``none_is_number`` a
    None default, "derive from the data", takes a number). Fields in ``exclude`` and fields
    of other defaults are refused. ValueError naming ``flag`` and the item for an unknown
    field or a bad value."""
    from dataclasses import fields

    ok_types = (int, float, bool, str) + ((type(None),) if none_is_number else ())
    types = {
        f.name: type(f.default)
        for f in fields(cls)
        if type(f.default) in ok_types and f.name not in exclude
    }
    out = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep or key not in types:
            raise ValueError(
                f"{flag} {item!r}: expected FIELD=VALUE with FIELD a {cls.__name__} "
                f"number or true/false field ({', '.join(types)})"
            )
        t = float if types[key] is type(None) else types[key]
        try:
            if t is bool:
                if val.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(val)
                out[key] = val.lower() in ("true", "1")
            else:
                out[key] = t(val)
        except ValueError:
            raise ValueError(f"{flag} {item!r}: {val!r} is not a valid {t.__name__}") from None
    return out
