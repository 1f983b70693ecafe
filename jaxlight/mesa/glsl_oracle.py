"""The Mesa GLSL oracle: real OpenGL evaluating SPEC.md's equation per fragment.

The image oracle (:mod:`.image_oracle`) draws a scene with Mesa's fixed-function pipeline
(per-vertex lighting). This one draws the same scene dicts through the same machinery (a
child process, a fresh OSMesa compatibility context per scene, ``GL_RGBA32F`` framebuffer
object, the same ``glLight`` / ``glMaterial`` / ``glLightModel`` / ``glColorMaterial``
calls), but with a GLSL program bound that lights every *fragment* (:mod:`.glsl_program`).
Like the image oracle it imports nothing of jaxlight's own.

API
---
``render_images_glsl(scenes, driver="llvmpipe", *, depth="32F", timeout=600) -> list[np.ndarray]``
    One float64 (H, W, 4) framebuffer per scene, row 0 = top (as ``render_images``).
``render_images_glsl_timed(scene, repeats=20, ...) -> dict``
    ``render_images_timed`` with the GLSL program bound (clear + draw + glFinish).
``jaxlight.mesa.unavailable_reason(driver, needs="glsl")``
    Whether the program compiles and draws here, and why not (cached).
``program_source(plan) -> (vertex, fragment)``
    The generated GLSL for a normalised scene plan (for reading and debugging).

The shaders (GLSL 1.30, compatibility built-ins)
------------------------------------------------
Vertex: ``gl_Position = ftransform()`` (invariant with the fixed-function transform, so
coverage is what ``render_images`` draws); varyings ``V = (M p).xyz / (M p).w``,
``n = gl_NormalMatrix * gl_Normal`` then ``normalize`` (GL_NORMALIZE) or ``* gl_NormalScale``
(GL_RESCALE_NORMAL), and ``gl_Color``. ``V`` is always smoothly (perspective-correctly)
interpolated; ``n`` and the colour get the ``flat`` qualifier under ``GL_FLAT`` (facet
lighting; the provoking vertex follows ``glProvokingVertex``).

Fragment: the equation of SPEC.md written out per enabled light (the light list is
generated from the scene, as Mesa's ffvertex_prog does), reading ``gl_LightSource[i]``
(eye-space position and spot direction as GL stored them), ``gl_FrontMaterial`` /
``gl_BackMaterial`` and ``gl_LightModel``. The interpolated normal is renormalised (GLSL
interpolates it unnormalised). Choices follow SPEC.md / jaxlight where Mesa's fixed
function departs (MESA_NOTES.md): the cone test is inclusive (``v·ŝ >= cos cutoff``, evaluated as
``|v - ŝ|² <= 4 sin²(cutoff/2)``, which does not cancel near small cutoffs) with cos 90° = 0; ``pow(0, 0) = 1``; a light exactly at the fragment has VP = 0. Colour material
is applied in the shader from the interpolated ``gl_Color`` (the built-in material uniforms
do not track a colour *array* per vertex). Two-sided lighting picks the back material and
the negated normal where ``!gl_FrontFacing``. ``clamp_vertex_color`` clamps the lit primary
and secondary colours in the shader (GL clamps only vertex-shader outputs); the FBO's
fragment clamp does ``clamp_fragment_color``.
"""

from __future__ import annotations

import functools

import numpy as np

from .image_oracle import render_plans
from .launch import check_driver

__all__ = ["render_images_glsl", "render_images_glsl_timed"]


def render_images_glsl(scenes: list[dict], driver: str = "llvmpipe", *, depth: str = "32F",
                       timeout: float = 600.0) -> list[np.ndarray]:
    """Every scene drawn by Mesa with the per-fragment GLSL program (one subprocess)."""
    if isinstance(scenes, dict):
        raise TypeError("render_images_glsl takes a list of scene dicts")
    return [r["image"] for r in render_plans(list(scenes), driver, depth, timeout, kind="glsl")]


def render_images_glsl_timed(scene: dict, repeats: int = 20, driver: str = "llvmpipe", *, warmup: int = 3,
                             threads: int | None = None, depth: str = "32F", timeout: float = 600.0) -> dict:
    """Mesa's per-frame time with the GLSL program (see ``render_images_timed``)."""
    if not isinstance(scene, dict):
        raise TypeError("render_images_glsl_timed takes one scene dict")
    r = render_plans([scene], driver, depth, timeout, repeats=repeats, warmup=warmup, threads=threads,
                     kind="glsl")[0]
    r["median"] = float(np.median(r["times"]))
    r["clear_median"] = float(np.median(r["clear_times"]))
    r["threads"] = threads
    return r


_PROBE_SCENE = {
    "viewport": [4, 4], "lighting": True, "lights": [{"enabled": True}],
    "mesh": {"positions": [[-1, -1, 0], [3, -1, 0], [-1, 3, 0]], "triangles": [[0, 1, 2]]},
}


@functools.lru_cache(maxsize=None)
def probe(driver: str = "llvmpipe") -> str | None:
    """None when the GLSL program compiles and draws a lit triangle with ``driver``, else why
    not. :func:`jaxlight.mesa.unavailable_reason` asks the vertex and image probes first."""
    check_driver(driver)
    try:
        img = render_images_glsl([_PROBE_SCENE], driver, timeout=120)[0]
    except Exception as exc:  # noqa: BLE001 - any failure means "not available"
        return f"the GLSL 1.30 program does not compile or draw ({driver}): {exc}"
    if not np.all(np.isfinite(img)) or not np.any(img[..., :3] > 0):
        return f"the GLSL probe drew nothing lit ({driver}): {img[0, 0].tolist()}"
    return None
