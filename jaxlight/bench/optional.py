"""The benchmarks' optional dependencies (matplotlib for the plots, PyOpenGL and OSMesa for
the Mesa comparisons, Mitsuba 3, optax for Adam, tqdm for fit's progress bar): whether each
is here, and if not, the one line the report gives instead of a measurement."""

from __future__ import annotations

import importlib.util

__all__ = ["missing", "one_line"]

# module -> what to install
_INSTALL = {"matplotlib": "matplotlib", "OpenGL": "PyOpenGL", "mitsuba": "mitsuba", "drjit": "mitsuba",
            "optax": "optax", "tqdm": "tqdm"}


def missing(module: str) -> str | None:
    """None when ``module`` can be imported here, else a one-line reason (it is not imported)."""
    if importlib.util.find_spec(module) is not None:
        return None
    package = _INSTALL.get(module, module)
    return f"{package} is not installed (pip install {package})"


def one_line(text: str, limit: int = 300) -> str:
    """``text`` on one line (whitespace collapsed), at most ``limit`` characters."""
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[:limit - 3] + "..."
