"""Shared by the benchmark scripts: print a result table and write it atomically."""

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
