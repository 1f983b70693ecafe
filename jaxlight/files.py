"""Reading input files safely and writing output files atomically.

* :func:`read_regular_file`: the bytes of a regular file no larger than a cap. A folder, a
  FIFO, a device or a socket is refused before it is opened, the open does not block (a FIFO
  swapped in after the check), and the opened file is checked again, so ``/dev/zero`` or a
  named pipe given as a scene, mesh or image is an error naming it, never a hang.
* :func:`check_output_path`: an output may be a new file or a regular file to replace, not a
  folder, a device (``/dev/null``: replacing it would need a rename over it) or a FIFO.
* :func:`atomic_write`: a reader sees the old file or the whole new one; a failure or a
  signal (Ctrl-C, SIGTERM through the command line's handler) leaves no temporary file.
"""

from __future__ import annotations

import contextlib
import os
import stat
import uuid
from typing import Any, Callable

from .limits import show_bytes

__all__ = ["InputFileError", "atomic_write", "check_output_path", "file_kind", "read_regular_file", "writing"]


class InputFileError(ValueError):
    """An input file that is not a regular file, or larger than its cap: names the file."""


_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def file_kind(mode: int) -> str:
    """What ``st_mode`` is, for a message: "a regular file", "a folder", "a FIFO (named pipe)", ..."""
    if stat.S_ISREG(mode):
        return "a regular file"
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _opened_path(fd: int, path: str) -> str:
    """The real path of the file open as ``fd`` (Linux: /proc/self/fd), else of ``path``."""
    try:
        return os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        return os.path.realpath(path)


def read_regular_file(path, max_bytes: int, what: str | None = None, within: str | None = None) -> bytes:
    """The contents of the regular file ``path``, at most ``max_bytes`` long.

    ``what`` names the file in messages (default: the path as given). ``within``: a folder
    the file that was opened must lie in (its real path, read from the open descriptor, so a
    symlink swapped in after the caller's check cannot lead outside). Raises
    ``FileNotFoundError`` for a missing file, :class:`InputFileError` for anything that is not
    a regular file (checked with ``stat`` before opening and ``fstat`` after), is larger
    than ``max_bytes`` (checked before reading, and while reading for files whose size the
    system does not report) or lies outside ``within``, and ``OSError`` for the rest
    (permissions).
    """
    path = os.fspath(path)
    what = what or path
    st = os.stat(path)  # follows symlinks: the file that would be read
    if not stat.S_ISREG(st.st_mode):
        raise InputFileError(f"{what}: is {file_kind(st.st_mode)}; allowed: a regular file")
    if st.st_size > max_bytes:
        raise InputFileError(f"{what}: is {show_bytes(st.st_size)}; allowed: at most {show_bytes(max_bytes)} "
                             "(jaxlight.limits)")
    # O_NONBLOCK: a FIFO put in its place after the stat must not block the open
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_BINARY", 0)
    fd = os.open(path, flags)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputFileError(f"{what}: is {file_kind(st.st_mode)}; allowed: a regular file")
        if within is not None:
            real, folder = _opened_path(fd, path), os.path.realpath(within)
            if os.path.commonpath([real, folder]) != folder:
                raise InputFileError(f"{what}: opened {real}, outside {folder}")
        chunks, total = [], 0
        while True:
            chunk = os.read(fd, min(1 << 24, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:
                raise InputFileError(f"{what}: is larger than {show_bytes(max_bytes)}; allowed: at most that "
                                     "(jaxlight.limits)")
        return b"".join(chunks)
    finally:
        os.close(fd)


def check_output_path(path, option: str) -> None:
    """ValueError naming ``option`` and ``path`` unless ``path`` can be written atomically: a
    new file in an existing folder, or an existing regular file (a symlink counts as what it
    points to)."""
    path = os.fspath(path)
    if not path or path.endswith(os.sep) or os.path.basename(path) in ("", ".", ".."):
        raise ValueError(f"{option} {path!r}: not a file name; allowed: a path to a file")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise ValueError(f"{option} {path}: the folder {directory!r} does not exist")
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    except OSError as e:
        raise ValueError(f"{option} {path}: cannot be checked: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{option} {path}: is {file_kind(st.st_mode)}; allowed: a new file or a regular file "
                         "to replace")


_writing = 0  # atomic writes in progress (the command line's signal watchdog waits for them)


def writing() -> bool:
    """Whether an :func:`atomic_write` is in progress in this process."""
    return _writing > 0


@contextlib.contextmanager
def _counted():
    global _writing
    _writing += 1
    try:
        yield
    finally:
        _writing -= 1


def atomic_write(writers: dict[str | os.PathLike, Callable[[Any], None]], binary: bool = True) -> None:
    """Write files atomically: ``write(f)`` for every ``path -> write`` on a temporary file
    beside ``path``; when all are complete they are moved into place with ``os.replace``.
    Readers see the old file or the whole new one; on a failure (an exception, or
    ``KeyboardInterrupt``) no temporary file is left and no target is touched. An ``OSError``
    names the target, not the temporary file."""
    staged = []
    with _counted():
        try:
            for path, write in writers.items():
                path = os.fspath(path)
                directory = os.path.dirname(os.path.abspath(path))
                tmp = os.path.join(directory, f".{os.path.basename(path)}.{uuid.uuid4().hex}.tmp")
                try:
                    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
                except OSError as e:
                    raise type(e)(e.errno, f"cannot write into the folder {directory!r}: {e.strerror}",
                                  path) from None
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
