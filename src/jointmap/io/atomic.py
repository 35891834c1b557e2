"""Atomic outputs: write to a temporary name in the target folder, then rename.

Every jointmap output goes through :func:`atomic_output`, so an interrupted or failing run
never leaves a half-written file under its final name (DESIGN.md, "Every file is written to a
temporary name and renamed").
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_output", "fsync_path"]

logger = logging.getLogger(__name__)


def fsync_path(path: str | os.PathLike) -> None:
    """Flush a file (or a folder's entries) to disk; silently skip where unsupported.

    Parameters
    ----------
    path : path-like
        A regular file or a directory.
    """
    path = Path(path)
    flags = os.O_RDONLY
    if path.is_dir():
        flags |= getattr(os, "O_DIRECTORY", 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # e.g. directories on some file systems
        pass
    finally:
        os.close(fd)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def _temp_name(target: Path, suffix: str) -> Path:
    token = f"{os.getpid()}-{secrets.token_hex(4)}"
    return target.with_name(f".{target.name}.tmp-{token}{suffix}")


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, *, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to `path`; rename it to `path` when the block succeeds.

    Parameters
    ----------
    path : path-like
        Final output path (file or directory). Parent folders are created.
    suffix : str, optional
        Suffix of the temporary name. Defaults to the suffix of `path` (e.g. ``".laz"``), so
        writers that infer the format from the name still work.

    Yields
    ------
    tmp : Path
        Not yet existing path in the same folder as `path` (same file system, so the final
        :func:`os.replace` is atomic). The block must create it (as a file or a folder).

    Notes
    -----
    On success the temporary file is fsync'ed, renamed over `path` with :func:`os.replace`
    and the folder entry is fsync'ed. On any exception (including ``KeyboardInterrupt``) the
    temporary file or folder is removed and `path` is left as it was.
    A folder output replaces an existing folder of the same name: the old one is first moved
    to a temporary name, then removed.
    """
    target = Path(path)
    if target.name in ("", ".", ".."):
        raise ValueError(f"path must name a file or folder, got {str(path)!r}")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(target, target.suffix if suffix is None else suffix)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"{target}: writer did not create the temporary output {tmp}")
        if tmp.is_dir():
            for sub in sorted(tmp.rglob("*")):
                if sub.is_file():
                    fsync_path(sub)
            if target.is_dir() and not target.is_symlink():
                old = _temp_name(target, ".old")
                os.replace(target, old)
                os.replace(tmp, target)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, target)
        else:
            fsync_path(tmp)
            os.replace(tmp, target)
        fsync_path(target.parent)
        logger.debug("wrote %s", target)
    except BaseException:
        _remove(tmp)
        raise
