"""Atomic file writes: a reader sees the old file or the whole new one, never half of one.

The data goes to a temporary file in the target's folder (same filesystem, so the rename is atomic),
is fsynced, then `os.replace`d onto the target; the folder is fsynced so the rename survives a
crash too. A failed write removes its temporary, `.{name}.{random}.tmp` (hidden, and never matching
a reader's `*.json` glob).
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def fsync_dir(folder: str | os.PathLike) -> None:
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def commit(tmp: str | os.PathLike, path: str | os.PathLike, durable: bool = True) -> Path:
    """Move a finished `tmp` (in `path`'s folder) onto `path` atomically (fsynced when `durable`)."""
    if durable:
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
    os.replace(tmp, path)
    if durable:
        fsync_dir(Path(path).parent)
    return Path(path)


@contextmanager
def atomic_path(
    path: str | os.PathLike, durable: bool = True, keep_suffix: bool = False
) -> Iterator[Path]:
    """Yields a temporary path to write (by any library); on success it replaces `path`.

    `durable=False` skips the fsyncs (for caches: a lost entry is only a miss); `keep_suffix` ends
    the temporary with the target's suffix, for writers that pick the format by extension.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix if keep_suffix else ""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp{suffix}")
    try:
        yield tmp
        commit(tmp, path, durable)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write(path: str | os.PathLike, data: str | bytes, durable: bool = True) -> Path:
    """Write text (UTF-8) or bytes to `path` atomically."""
    # "x": created with the default permissions (umask), and never over another writer's file
    with atomic_path(path, durable=durable) as tmp, open(tmp, "xb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
    return Path(path)


def atomic_write_json(
    path: str | os.PathLike, obj: Any, durable: bool = True, **dumps: Any
) -> Path:
    """`json.dumps(obj, **dumps)` (default: indent=2) plus a final newline, written atomically."""
    dumps.setdefault("indent", 2)
    return atomic_write(path, json.dumps(obj, **dumps) + "\n", durable=durable)


def read_json(path: str | os.PathLike, missing: str = "", damaged: str = "") -> Any:
    """A JSON file's content; a missing or unreadable file is a one-line user error naming it
    (`missing` / `damaged` add what that means for the caller)."""
    from tracepolicy.errors import BadFileError, MissingFileError

    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise MissingFileError(f"{path}: no such file{missing}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BadFileError(f"{path}: not valid JSON ({exc}){damaged}") from None
