"""The command line's compilation cache: on by default for the commands that compile
(:mod:`jaxlight.cache`), ``--no-cache`` / ``--cache-dir DIR`` (before or after the
subcommand), ``JAXLIGHT_CACHE=0`` / ``JAXLIGHT_CACHE_DIR=DIR``.

Precedence: ``--no-cache``, then ``--cache-dir``, then ``JAXLIGHT_CACHE=0``, then
``JAXLIGHT_CACHE_DIR``; without any of them a cache folder JAX already has in this process
(``JAX_COMPILATION_CACHE_DIR``, or a program that calls :func:`jaxlight.cli.main` after
setting one) is kept, else :func:`jaxlight.cache.cache_dir`. Called in-process, the JAX
settings are restored when the command returns.
"""

from __future__ import annotations

import argparse
import contextlib
import os

from .shared import CommandError

# the subcommands that compile (bench measures compile times: its suites use a cache only
# when JAX is given one, as before)
COMPILING = ("shade", "render", "demo", "fit")


def add_options(parser, *, suppress: bool = False) -> None:
    """``--no-cache`` and ``--cache-dir`` on ``parser`` (``suppress``: on a subcommand, so
    that its defaults do not overwrite what was given before the subcommand)."""
    default = {"default": argparse.SUPPRESS} if suppress else {}
    g = parser.add_argument_group("compilation cache (kept between runs; see `jaxlight cache info`)")
    g.add_argument("--no-cache", action="store_true", help="do not read or write the compilation cache "
                   "(the same as JAXLIGHT_CACHE=0)", **default)
    g.add_argument("--cache-dir", metavar="DIR", help="keep the compilation cache in DIR (default: "
                   "$JAXLIGHT_CACHE_DIR, else ~/.cache/jaxlight/jax or the platform's user cache folder)",
                   **({"default": argparse.SUPPRESS} if suppress else {"default": None}))


@contextlib.contextmanager
def configured(args):
    """Set up JAX's compilation cache for ``args.command`` (see the module docstring)."""
    if args.command not in COMPILING:
        yield
        return
    from .. import cache

    try:
        off_by_env = cache.disabled_by_env()
    except ValueError as e:
        raise CommandError(str(e)) from None
    import jax

    saved = {k: getattr(jax.config, k) for k in ("jax_compilation_cache_dir", "jax_enable_compilation_cache",
                                                  "jax_persistent_cache_min_compile_time_secs")}
    folder = args.cache_dir
    if folder is None and not os.environ.get(cache.ENV_DIR, "").strip() and saved["jax_compilation_cache_dir"]:
        folder = saved["jax_compilation_cache_dir"]  # the process's own choice
        min_time = saved["jax_persistent_cache_min_compile_time_secs"]
    else:
        min_time = 0.0
    try:
        if args.no_cache or (off_by_env and args.cache_dir is None):
            cache.disable_compilation_cache()
        else:
            try:
                cache.enable_compilation_cache(folder, min_compile_time_secs=min_time)
            except OSError as e:
                raise CommandError(f"--cache-dir {folder or cache.cache_dir()}: cannot be used: "
                                   f"{e.strerror or e}") from None
            except ValueError as e:
                raise CommandError(str(e)) from None
        yield
    finally:
        from jax.experimental.compilation_cache import compilation_cache as cc

        if saved["jax_compilation_cache_dir"] != jax.config.jax_compilation_cache_dir:
            cc.set_cache_dir(saved["jax_compilation_cache_dir"])
            cc.reset_cache()
        jax.config.update("jax_enable_compilation_cache", saved["jax_enable_compilation_cache"])
        jax.config.update("jax_persistent_cache_min_compile_time_secs",
                          saved["jax_persistent_cache_min_compile_time_secs"])
