"""Where Ctrl-C is wanted as ``KeyboardInterrupt``.

The command line (:mod:`jaxlight.cli.signals`) ends the process at once on Ctrl-C, with one
line and status 130, unless an atomic write is in progress (:func:`jaxlight.files.writing`:
it is unwound, so no temporary file is left) or code has said here that it catches the
interrupt to finish cleanly (``fit``'s solver loop, which keeps the fit so far)::

    with catching():
        for step in ...:   # Ctrl-C raises KeyboardInterrupt in here
            ...

Outside the command line nothing changes: Python raises ``KeyboardInterrupt`` as always.
"""

from __future__ import annotations

import contextlib

__all__ = ["catching", "caught"]

_depth = 0


@contextlib.contextmanager
def catching():
    """Mark the block as one that catches ``KeyboardInterrupt`` and finishes cleanly."""
    global _depth
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1


def caught() -> bool:
    """Whether a :func:`catching` block is running."""
    return _depth > 0
