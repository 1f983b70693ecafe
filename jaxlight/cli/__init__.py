"""The ``jaxlight`` command line: ``jaxlight shade | render | demo | fit | bench | cache``.

This module is the dispatcher; each subcommand is a module ``cmd_<name>`` with ``add(sub)``,
which declares its arguments, and ``run(args) -> int``, which runs it and imports JAX and
the heavy parts of jaxlight only then (so that ``--help`` and usage errors stay light).
Warnings (:mod:`jaxlight.diagnostics`: a scene that renders as OpenGL does but probably not
as meant) print one line each, ``jaxlight: warning: <message>``.

The commands that compile keep their compiled kernels between runs in JAX's persistent
compilation cache (:mod:`.cache_options`: ``--no-cache``, ``--cache-dir DIR``, before or
after the subcommand; ``jaxlight cache info | clear``).

Exit statuses, the same for every subcommand (``docs/limits.md``):

* 0: done.
* 1: a failure that is not the input's fault (a bug, out of memory, a benchmark suite that
  failed): one line ``jaxlight: internal error: ...`` on stderr.
* 2: bad input or usage (a bad scene, a missing file, a bad option, an output that names an
  input): one line ``jaxlight: error: <message>`` on stderr, without a traceback and without
  writing any output file.
* 130: interrupted (Ctrl-C; ``jaxlight fit`` writes its best fit so far first); 143:
  terminated (SIGTERM). Nothing is left half-written (:mod:`.signals`).

Set the environment variable ``JAXLIGHT_TRACEBACK=1`` to get the traceback instead of the
one line. Messages are printed with control characters escaped, so a hostile file name or
field name cannot write to the terminal.

:func:`main` returns the exit status (``sys.exit(main())`` is what the console script does),
so tests can call it in-process and share JAX's compilation cache.
"""

from __future__ import annotations

import argparse
import atexit
import os
import signal
import sys
from typing import Sequence

from .._version import __version__
from . import cache_options, cmd_bench, cmd_cache, cmd_demo, cmd_fit, cmd_render, cmd_shade
from .shared import PROG, CommandError, Parser, error, failure, info, warnings_as_lines
from .signals import INTERRUPTED, TERMINATED, Terminated, handled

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
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    Run as the command (``argv`` None), a signal ends the process at once with its status
    (:mod:`.signals`; ``os._exit`` after flushing also when the status comes back here: XLA
    may still be compiling in its own threads, and tearing the interpreter down under them
    can crash it, SIGSEGV instead of 130), and so does the end of every command (after the
    exit handlers: :func:`_end`). In-process, signals raise and the status is returned."""
    with handled(PROG, hard_exit=argv is None) as signals:
        try:
            status = _dispatch(argv, signals)
        except (KeyboardInterrupt, Terminated):  # a second signal while the first was being reported
            if os.environ.get("JAXLIGHT_TRACEBACK"):
                raise
            status = _signalled(signals) or INTERRUPTED
    if argv is None:
        _end(status)
    return status


def _end(status: int) -> None:
    """End the command's process without tearing the interpreter down: finalizing JAX's
    runtime and the thousand modules a command loads takes half a second (the outputs are
    written and closed by then). The exit handlers run first, except after a signal."""
    if status not in (INTERRUPTED, TERMINATED):
        atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more can be said
            pass
    os._exit(status)


def _dispatch(argv: Sequence[str] | None, signals) -> int:
    traceback = bool(os.environ.get("JAXLIGHT_TRACEBACK"))
    try:
        args = build_parser().parse_args(argv)
        with cache_options.configured(args), warnings_as_lines():
            return args.func(args)
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except (KeyboardInterrupt, Terminated):
        if traceback:
            raise
        return _signalled(signals) or INTERRUPTED
    except (CommandError, ValueError, OSError) as e:
        signals.settled = True
        if traceback:
            raise
        message = str(e) or type(e).__name__
        if isinstance(e, OSError) and e.filename is not None and e.strerror:
            message = f"{e.filename}: {e.strerror}"
        return _signalled(signals) or error(" ".join(message.split()))
    except MemoryError:
        signals.settled = True
        if traceback:
            raise
        return _signalled(signals) or failure("out of memory (see docs/limits.md for the sizes jaxlight accepts)")
    except Exception as e:  # a bug, or the runtime (XLA) failing: exit 1, not "bad input"
        signals.settled = True
        if traceback:
            raise
        text = " ".join(str(e).split())[:400]
        return _signalled(signals) or failure(f"{type(e).__name__}: {text} (set JAXLIGHT_TRACEBACK=1 for the traceback)")


def _signalled(signals) -> int | None:
    """After a signal (whatever error it surfaced as: an ImportError while JAX loads, say):
    its line (once) and status; None when none arrived."""
    signals.settled = True
    if not signals.received:
        return None
    status = TERMINATED if signals.received[-1] == signal.SIGTERM else INTERRUPTED
    if not signals.reported:
        signals.reported = True
        info("terminated" if status == TERMINATED else "interrupted")
    return status
