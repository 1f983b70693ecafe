"""The ``jaxlight`` command line: ``jaxlight shade | render | demo | fit | bench | cache``.

This module is the dispatcher; each subcommand is a module ``cmd_<name>`` with ``add(sub)``,
which declares its arguments, and ``run(args) -> int``, which runs it and imports JAX and
the heavy parts of jaxlight only then (so that ``--help`` and usage errors stay light).
Errors the user can fix (a bad scene, a missing file, a bad option) print one line
``jaxlight: error: <message>`` on stderr and exit with status 2, without a traceback and
without writing any output file. Set the environment variable ``JAXLIGHT_TRACEBACK=1`` to
get the traceback instead. Warnings (:mod:`jaxlight.diagnostics`: a scene that renders as OpenGL
does but probably not as meant) print one line each, ``jaxlight: warning: <message>``.

The commands that compile keep their compiled kernels between runs in JAX's persistent
compilation cache (:mod:`.cache_options`: ``--no-cache``, ``--cache-dir DIR``, before or
after the subcommand; ``jaxlight cache info | clear``).

:func:`main` returns the exit status (``sys.exit(main())`` is what the console script does),
so tests can call it in-process and share JAX's compilation cache.
"""

from __future__ import annotations

import argparse
import os
from typing import Sequence

from .._version import __version__
from . import cache_options, cmd_bench, cmd_cache, cmd_demo, cmd_fit, cmd_render, cmd_shade
from .shared import PROG, CommandError, Parser, error, warnings_as_lines

__all__ = ["CommandError", "PROG", "SUBCOMMANDS", "build_parser", "main"]

SUBCOMMANDS = (cmd_shade, cmd_render, cmd_demo, cmd_fit, cmd_bench, cmd_cache)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog=PROG, description="OpenGL's fixed-function lighting as a differentiable JAX kernel.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    cache_options.add_options(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for command in SUBCOMMANDS:
        command.add(sub)
    for name, p in sub.choices.items():
        if name in cache_options.COMPILING or name == "cache":
            cache_options.add_options(p, suppress=True)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    try:
        args = build_parser().parse_args(argv)
        with cache_options.configured(args), warnings_as_lines():
            return args.func(args)
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except (CommandError, ValueError, OSError) as e:
        if os.environ.get("JAXLIGHT_TRACEBACK"):
            raise
        message = str(e) or type(e).__name__
        if isinstance(e, OSError) and e.filename is not None and e.strerror:
            message = f"{e.filename}: {e.strerror}"
        return error(" ".join(message.split()))
