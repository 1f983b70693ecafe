"""What the subcommands share: the user error, its one-line printing, all-or-nothing .npy
writing and the soft rasterizer's options. Nothing heavy is imported at module level."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import warnings
from typing import Sequence

PROG = "jaxlight"


class CommandError(Exception):
    """A user error in a subcommand: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse, but usage errors become :class:`CommandError` (one line, status 2)."""

    def error(self, message):
        raise CommandError(f"{message} (see '{self.prog} --help')")


def printable(message: str) -> str:
    """``message`` with control characters (ANSI escapes, newlines in a file name) and lone
    surrogates escaped, so that what a file holds cannot act on the terminal."""
    out = []
    for ch in message:
        if ch.isprintable() or ch == " ":
            out.append(ch if not 0xD800 <= ord(ch) <= 0xDFFF else f"\\u{ord(ch):04x}")
        else:
            out.append(repr(ch)[1:-1] if ord(ch) < 0x10000 else f"\\U{ord(ch):08x}")
    return "".join(out)


def _emit(line: str) -> None:
    stream = sys.stderr
    encoding = getattr(stream, "encoding", None) or "utf-8"
    print(line.encode(encoding, "backslashreplace").decode(encoding, "replace"), file=stream)


def error(message: str) -> int:
    """Print ``jaxlight: error: <message>`` on stderr; the exit status 2."""
    _emit(f"{PROG}: error: {printable(message)}")
    return 2


def failure(message: str) -> int:
    """Print ``jaxlight: internal error: <message>`` on stderr; the exit status 1."""
    _emit(f"{PROG}: internal error: {printable(message)}")
    return 1


def info(message: str) -> None:
    _emit(f"{PROG}: {printable(message)}")


@contextlib.contextmanager
def warnings_as_lines():
    """Show jaxlight's own warnings (:class:`jaxlight.diagnostics.JaxlightWarning`) as one line
    each on stderr, ``jaxlight: warning: <message>``, every time; other warnings as Python
    shows them."""
    from ..diagnostics import JaxlightWarning

    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, JaxlightWarning):
            _emit(f"{PROG}: warning: {printable(' '.join(str(message).split()))}")
        else:
            shown(message, category, filename, lineno, file, line)

    with warnings.catch_warnings():
        warnings.simplefilter("always", JaxlightWarning)
        warnings.showwarning = show
        yield


def check_folder(path: str, option: str = "") -> None:
    """CommandError naming ``path`` unless it can be written: its folder exists, and it is new
    or a regular file (not a folder, a device such as /dev/null, or a FIFO)."""
    from ..files import check_output_path

    try:
        check_output_path(path, option or "output")
    except ValueError as e:
        raise CommandError(str(e)) from None


def _same_file(a: str, b: str) -> bool:
    """Whether ``a`` and ``b`` are one file: the same inode (hard links, symlinks) when both
    exist, else the same real path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def check_outputs(outputs: Sequence[tuple[str, str]], inputs: Sequence[str] = ()) -> None:
    """CommandError unless every ``(option, path)`` output can be written (:func:`check_folder`),
    no two name the same file, and none names an input (compared by real path and inode):
    ``-o names the input file scene.json``."""
    for option, path in outputs:
        check_folder(path, option)
    for i, (opt_a, a) in enumerate(outputs):
        for opt_b, b in outputs[i + 1:]:
            if _same_file(a, b):
                raise CommandError(f"{opt_a} and {opt_b} must name different files (both are {a})")
    for option, path in outputs:
        if not os.path.lexists(path):
            continue
        for source in inputs:
            if _same_file(path, source):
                raise CommandError(f"{option} names the input file {source}; allowed: a new file or one that "
                                   "is not read by this command")


def add_allow_outside(p) -> None:
    p.add_argument("--allow-outside", action="store_true",
                   help="let the scene's mesh.file lie outside the scene file's folder (default: refused, so that "
                   "a scene from elsewhere cannot read other files)")


def load_scene_arg(path: str, allow_outside: bool = False, files: list | None = None):
    """:func:`jaxlight.load_scene` for a command-line argument: a SceneError becomes a
    CommandError naming the file."""
    from ..scene import SceneError, load_scene

    try:
        return load_scene(path, allow_outside=allow_outside, files=files)
    except SceneError as e:
        message = str(e)
        raise CommandError(message if message.startswith(f"{path}:") else f"{path}: {message}") from None


def write_npy(arrays: dict) -> None:
    """Write every ``path -> array`` as a float32 .npy, atomically and all or none."""
    import numpy as np

    from ..files import atomic_write

    for path in arrays:
        check_folder(path, "output")
    arrays = {path: float32_output(a, path) for path, a in arrays.items()}
    atomic_write({path: (lambda f, a=a: np.save(f, a, allow_pickle=False)) for path, a in arrays.items()})


def float32_output(a, path: str):
    """``a`` as float32, or a CommandError when a value is not finite there (a float64
    computation, ``--x64``, can exceed float32's range): nothing is written."""
    import numpy as np

    with np.errstate(over="ignore", invalid="ignore"):
        out = np.asarray(a, np.float32)
    bad = ~np.isfinite(out)
    if bad.any():
        raise CommandError(f"{path}: {int(bad.sum())} value(s) are not finite in float32 (the first at "
                           f"{[int(i) for i in np.argwhere(bad)[0]]}); nothing written")
    return out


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
    from ..limits import FACES_PER_PIXEL

    if not 1 <= args.faces_per_pixel <= FACES_PER_PIXEL:
        raise CommandError(f"--faces-per-pixel = {args.faces_per_pixel}: allowed: an integer in [1, {FACES_PER_PIXEL}] "
                           "(jaxlight.limits)")
    if args.blur_radius is not None and not (args.blur_radius >= 0 and math.isfinite(args.blur_radius)):
        raise CommandError(f"--blur-radius = {args.blur_radius}: allowed: a finite number >= 0")
    from ..pipeline import SoftSettings

    return SoftSettings(sigma=args.sigma, gamma=args.gamma, faces_per_pixel=args.faces_per_pixel,
                        blur_radius=args.blur_radius)
