"""Whether Mesa (through OSMesa) can run an oracle here, and if not, why: one question with
a one-line answer, for the tests (skip, or fail under ``CI=true``) and the benchmarks (skip
the comparison with the reason)."""

from __future__ import annotations

import ctypes.util
import importlib.util

from .launch import check_driver

__all__ = ["NEEDS", "unavailable_reason"]

NEEDS = ("vertex", "images", "glsl")
_MAX_REASON = 400  # characters


def _one_line(reason: str) -> str:
    line = " ".join(reason.split())
    return line if len(line) <= _MAX_REASON else line[:_MAX_REASON - 3] + "..."


def unavailable_reason(driver: str = "llvmpipe", needs: str = "vertex") -> str | None:
    """None when Mesa can run the ``needs`` oracle with ``driver`` here, else why not (one line).

    ``needs``: ``"vertex"`` (an OSMesa context: :func:`shade_vertices`), ``"images"`` (also a
    complete ``GL_RGBA32F`` framebuffer object: :func:`render_images`) or ``"glsl"`` (also the
    per-fragment GLSL program compiles and draws: :func:`render_images_glsl`). Each level asks
    the ones before it. The probes run in a child process, once per driver (cached); a
    missing PyOpenGL or libOSMesa is a reason, never an exception. An unknown ``driver`` or
    ``needs`` raises ValueError.
    """
    check_driver(driver)
    if needs not in NEEDS:
        raise ValueError(f"needs: {needs!r} is not one of {NEEDS}")
    if importlib.util.find_spec("OpenGL") is None:
        return "PyOpenGL is not installed (pip install PyOpenGL)"
    from . import glsl_oracle, image_oracle, vertex_oracle

    reason = vertex_oracle.probe(driver)
    if reason is not None:
        if ctypes.util.find_library("OSMesa") is None:
            reason = f"libOSMesa is not installed (Debian: apt install libosmesa6): {reason}"
        return _one_line(reason)
    if needs == "vertex":
        return None
    reason = image_oracle.probe(driver)[0]
    if reason is not None or needs == "images":
        return None if reason is None else _one_line(reason)
    reason = glsl_oracle.probe(driver)
    return None if reason is None else _one_line(reason)
