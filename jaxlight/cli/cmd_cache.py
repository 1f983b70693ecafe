"""``jaxlight cache info | clear``: where the compilation cache is, how big, and emptying it
(:mod:`jaxlight.cache`)."""

from __future__ import annotations

from .shared import PROG


def add(sub) -> None:
    p = sub.add_parser("cache", help="where the compilation cache is and how big (info), or empty it (clear)",
                       description="The compiled kernels the other commands keep between runs (JAX's persistent "
                       "compilation cache): `info` prints the folder, the number of compiled programs and their "
                       "size; `clear` deletes them. The folder: --cache-dir, else $JAXLIGHT_CACHE_DIR, else the "
                       "user's cache folder (~/.cache/jaxlight/jax on Linux).")
    p.add_argument("action", choices=("info", "clear"), help="info: where and how big; clear: delete the entries")
    p.set_defaults(func=run)


def _size(n: int) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def run(args) -> int:
    from .. import cache

    folder = getattr(args, "cache_dir", None)
    if args.action == "clear":
        was = cache.clear_cache(folder)
        stored = f" and {was.programs} traced programs" if was.programs else ""
        print(f"{PROG} cache: cleared {was.folder}: removed {was.entries} compiled programs{stored} "
              f"({_size(was.size_bytes)})")
        return 0
    info = cache.cache_info(folder)
    if getattr(args, "no_cache", False) or cache.disabled_by_env():
        state = "off (--no-cache)" if getattr(args, "no_cache", False) else f"off ({cache.ENV_SWITCH}=0)"
    else:
        state = "on"
    stored = f" and {info.programs} traced programs" if info.programs else ""
    held = (f"{info.entries} compiled programs{stored}, {_size(info.size_bytes)}" if info.exists
            else "empty (no folder yet)")
    print(f"{PROG} cache: {info.folder}: {held}; the command line's cache is {state}")
    return 0
