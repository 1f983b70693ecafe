"""What the subcommands share: the user error, its one-line printing, all-or-nothing .npy
writing and the soft rasterizer's options. Nothing heavy is imported at module level."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import warnings

PROG = "jaxlight"


class CommandError(Exception):
    """A user error in a subcommand: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse, but usage errors become :class:`CommandError` (one line, status 2)."""

    def error(self, message):
        raise CommandError(f"{message} (see '{self.prog} --help')")


def error(message: str) -> int:
    """Print ``jaxlight: error: <message>`` on stderr; the exit status 2."""
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 2


def info(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr)


@contextlib.contextmanager
def warnings_as_lines():
    """Show jaxlight's own warnings (:class:`jaxlight.diagnostics.JaxlightWarning`) as one line
    each on stderr, ``jaxlight: warning: <message>``, every time; other warnings as Python
    shows them."""
    from ..diagnostics import JaxlightWarning

    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, JaxlightWarning):
            print(f"{PROG}: warning: {' '.join(str(message).split())}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    with warnings.catch_warnings():
        warnings.simplefilter("always", JaxlightWarning)
        warnings.showwarning = show
        yield


def check_folder(path: str) -> None:
    """CommandError naming ``path`` when the folder it would be written into does not exist."""
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise CommandError(f"{path}: the folder {directory!r} does not exist")


def write_npy(arrays: dict) -> None:
    """Write every ``path -> array`` as a float32 .npy, atomically and all or none."""
    import numpy as np

    from ..files import atomic_write

    for path in arrays:
        check_folder(path)
    atomic_write(
        {path: (lambda f, a=a: np.save(f, np.asarray(a, np.float32), allow_pickle=False)) for path, a in arrays.items()}
    )


def add_soft_options(p) -> None:
    g = p.add_argument_group("soft rasterizer (--mode soft), SoftRas / PyTorch3D conventions")
    g.add_argument("--sigma", type=float, default=1e-4, help="edge sharpness (default 1e-4)")
    g.add_argument("--gamma", type=float, default=1e-4, help="depth blending temperature (default 1e-4)")
    g.add_argument("--faces-per-pixel", type=int, default=8, help="K candidate faces per pixel (default 8)")
    g.add_argument("--blur-radius", type=float, default=None, help="default: derived from sigma")


def soft_settings(args):
    """The :class:`~jaxlight.pipeline.SoftSettings` of the soft options (CommandError if bad)."""
    for name in ("sigma", "gamma"):
        v = getattr(args, name)
        if not (v > 0 and math.isfinite(v)):
            raise CommandError(f"--{name} = {v}: allowed: a finite number > 0")
    if args.faces_per_pixel < 1:
        raise CommandError(f"--faces-per-pixel = {args.faces_per_pixel}: allowed: an integer >= 1")
    from ..pipeline import SoftSettings

    return SoftSettings(sigma=args.sigma, gamma=args.gamma, faces_per_pixel=args.faces_per_pixel,
                        blur_radius=args.blur_radius)
