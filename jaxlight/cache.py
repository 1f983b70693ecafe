"""JAX's persistent compilation cache for jaxlight: a warm start in every new process.

A first render compiles jaxlight's kernels (seconds); with the cache on, the next process
that renders the same shapes loads the compiled programs from disk instead.

* The ``jaxlight`` command line turns the cache on by default; ``jaxlight --no-cache ...``
  (or ``JAXLIGHT_CACHE=0``) turns it off, ``jaxlight --cache-dir DIR ...`` (or
  ``JAXLIGHT_CACHE_DIR=DIR``) moves it. ``jaxlight cache info`` says where it is and how big;
  ``jaxlight cache clear`` empties it.
* From Python it is opt-in: ``jaxlight.enable_compilation_cache()`` (or ``(path)``), before
  the first render of the session. It sets JAX's own options (``jax_compilation_cache_dir``,
  ``jax_persistent_cache_min_compile_time_secs``), so everything JAX compiles afterwards in
  the process is cached too, not only jaxlight's kernels.

The folder (:func:`cache_dir`): ``$JAXLIGHT_CACHE_DIR`` if set, else the user's cache folder
plus ``jaxlight/jax``: ``$XDG_CACHE_HOME/jaxlight/jax`` (default ``~/.cache/jaxlight/jax``) on
Linux and other Unix systems, ``~/Library/Caches/jaxlight/jax`` on macOS,
``%LOCALAPPDATA%\\jaxlight\\jax`` on Windows (platformdirs' choices). JAX treats its cache as
trusted (an entry is code that runs): keep the folder private to you, never shared with
other users. Entries are keyed by the program, the JAX/jaxlib version and the device, so a
stale entry is never used, only left on disk; there is no size limit (``jaxlight cache
clear`` empties it). Beside JAX's entries, ``programs/`` keeps jaxlight's traced and lowered
programs, so that a warm process skips the tracing too (:mod:`jaxlight.program_cache`).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

__all__ = ["CacheInfo", "cache_dir", "cache_info", "clear_cache", "disabled_by_env", "enable_compilation_cache"]

ENV_DIR = "JAXLIGHT_CACHE_DIR"
ENV_SWITCH = "JAXLIGHT_CACHE"
_OFF = ("0", "false", "no", "off")
_ON = ("1", "true", "yes", "on")
# the names JAX's file cache (jax._src.lru_cache) gives its entries, and its lock file
_SUFFIXES = ("-cache", "-atime")
_LOCK = ".lockfile"


def _user_cache_home() -> Path:
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches"
    if os.name == "nt":
        return Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    return Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"  # the XDG spec ignores relative paths


def cache_dir() -> Path:
    """Where the cache lives: ``$JAXLIGHT_CACHE_DIR``, else the user's cache folder +
    ``jaxlight/jax`` (see the module docstring). The folder need not exist yet."""
    env = os.environ.get(ENV_DIR, "").strip()
    return Path(env).expanduser() if env else _user_cache_home() / "jaxlight" / "jax"


def disabled_by_env() -> bool:
    """Whether ``JAXLIGHT_CACHE`` turns the cache off (``0``, ``false``, ``no``, ``off``);
    ValueError for a value that is neither on nor off."""
    value = os.environ.get(ENV_SWITCH, "").strip().lower()
    if value and value not in _OFF + _ON:
        raise ValueError(f"{ENV_SWITCH} = {os.environ[ENV_SWITCH]!r}; allowed: 0 / false / no / off to turn the "
                         "compilation cache off, 1 / true / yes / on (or unset) to keep it")
    return value in _OFF


def enable_compilation_cache(path: str | os.PathLike | None = None, *, min_compile_time_secs: float = 0.0) -> Path:
    """Turn on JAX's persistent compilation cache in ``path`` (default :func:`cache_dir`)
    and return the folder (created, private to the user: mode 0o700 where it is new).

    ``min_compile_time_secs``: programs that compile faster than this are not written
    (JAX's default is 1 s; jaxlight's default 0 also keeps the many small programs a render
    compiles, whose compile time adds up). Call it before the first computation you want
    cached; calling it again with another folder switches to that folder.
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    folder = Path(cache_dir() if path is None else os.fspath(path)).expanduser().absolute()
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"compilation cache folder {str(folder)!r} exists and is not a folder")
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    if jax.config.jax_compilation_cache_dir != str(folder):
        cc.set_cache_dir(str(folder))
        cc.reset_cache()  # JAX opens its cache once per process: let it reopen in the new folder
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_secs))
    return folder


def disable_compilation_cache() -> None:
    """Turn JAX's persistent compilation cache off for the rest of the process."""
    import jax

    jax.config.update("jax_enable_compilation_cache", False)


def _entries(folder: Path) -> list[Path]:
    """The files of JAX's cache in ``folder`` (its entries and their access times), nothing else."""
    try:
        return [p for p in folder.iterdir() if p.is_file() and p.name.endswith(_SUFFIXES)]
    except (FileNotFoundError, NotADirectoryError):
        return []


def _programs(folder: Path) -> list[Path]:
    """The stored programs of :mod:`jaxlight.program_cache` under ``folder``."""
    from . import program_cache

    return program_cache.entries(folder / program_cache.SUBFOLDER)


@dataclass(frozen=True)
class CacheInfo:
    """``folder``, whether it ``exists``, the number of compiled programs (``entries``),
    the number of stored (exported) programs (``programs``, :mod:`jaxlight.program_cache`)
    and the bytes all of the cache's files take (``size_bytes``)."""

    folder: Path
    exists: bool
    entries: int
    size_bytes: int
    programs: int = 0


def cache_info(path: str | os.PathLike | None = None) -> CacheInfo:
    """What the cache in ``path`` (default :func:`cache_dir`) holds. Reads no entry."""
    folder = Path(cache_dir() if path is None else os.fspath(path)).expanduser().absolute()
    files, programs = _entries(folder), _programs(folder)
    return CacheInfo(folder, folder.is_dir(), sum(p.name.endswith("-cache") for p in files),
                     sum(p.stat().st_size for p in files + programs), len(programs))


def clear_cache(path: str | os.PathLike | None = None) -> CacheInfo:
    """Delete the compiled and the stored programs in ``path`` (default
    :func:`cache_dir`); return what was there. Only the cache's own files (JAX's
    ``*-cache``, ``*-atime``, ``.lockfile``; the ``programs/*.jlxp`` of
    :mod:`jaxlight.program_cache`) are removed, so a folder given by mistake loses nothing
    else; a folder is removed when that leaves it empty."""
    from . import program_cache

    before = cache_info(path)
    for p in _entries(before.folder) + _programs(before.folder):
        p.unlink(missing_ok=True)
    (before.folder / _LOCK).unlink(missing_ok=True)
    for folder in (before.folder / program_cache.SUBFOLDER, before.folder):
        try:
            folder.rmdir()
        except OSError:  # not empty (other files), or absent
            pass
    return before
