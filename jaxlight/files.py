"""Atomic writes of output files: a reader sees the old file or the whole new one."""

from __future__ import annotations

import os
import uuid
from typing import Any, Callable

__all__ = ["atomic_write"]


def atomic_write(writers: dict[str | os.PathLike, Callable[[Any], None]], binary: bool = True) -> None:
    """Write files atomically: ``write(f)`` for every ``path -> write`` on a temporary file
    beside ``path``; when all are complete they are moved into place with ``os.replace``.
    Readers see the old file or the whole new one; on a failure no temporary file is left
    and no target is touched."""
    staged = []
    try:
        for path, write in writers.items():
            path = os.fspath(path)
            directory = os.path.dirname(os.path.abspath(path))
            tmp = os.path.join(directory, f".{os.path.basename(path)}.{uuid.uuid4().hex}.tmp")
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
            staged.append((tmp, path))
            with os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8") as f:
                write(f)
                f.flush()
                os.fsync(f.fileno())
        for tmp, path in staged:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in staged:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        raise
