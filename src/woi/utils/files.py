"""Writing files so that a run killed mid-write leaves the previous file whole (checkpoints, results,
speed bands): write a temporary file beside the target, flush it to disk, then rename it over."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike) -> Iterator[BinaryIO]:
    """A binary file to write `path` through; it replaces `path` only when the block ends without error."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    # mkstemp makes the file owner-only (0600); the result should carry the usual mode, as open() gives.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def refuse_existing(*paths: str | os.PathLike, force: bool = False) -> None:
    """Keep what earlier runs wrote: refuse (before any work) to write over an existing output unless
    `force` (the command's --force)."""
    if force:
        return
    for path in paths:
        if Path(path).exists():
            raise FileExistsError(f"{path} exists: pass --force to replace it, or choose another output")


def tee_log(path: str | os.PathLike | None):
    """A `log(msg)` that prints and appends each line to `path` at once (None: print only), so a long job's log
    survives its being stopped."""
    handle = Path(path).open("a") if path else None

    def log(msg: str) -> None:
        print(msg, flush=True)
        if handle:
            handle.write(msg + "\n")
            handle.flush()

    return log
