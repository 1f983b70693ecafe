"""The Mesa image oracle: what real OpenGL draws for a jaxlight scene.

Like the vertex oracle (:mod:`.vertex_oracle`, whose scene checks, lighting-state code and
child process it reuses), it imports nothing of jaxlight's own. It takes scenes as plain Python dicts in the JSON scene format (``/work/shared/SCENE_FORMAT.md``),
draws each with Mesa's fixed-function pipeline through OSMesa exactly as the file says, and
returns the framebuffer.

API
---
``render_images(scenes, driver="llvmpipe", *, depth="32F", timeout=600) -> list[np.ndarray]``
    One float64 array of shape (H, W, 4) per scene, **row 0 = the top of the image**
    (glReadPixels returns the bottom row first; the rows are flipped). Every value is the
    float32 Mesa stored in its ``GL_RGBA32F`` colour buffer, widened without change.
``render_images_timed(scene, repeats=20, driver="llvmpipe", *, warmup=3, threads=None,
depth="32F") -> dict``
    Draws one scene ``1 + warmup + repeats`` times in one context and times each of the
    last ``repeats`` frames: ``glClear`` (colour and depth) + ``glDrawElements`` +
    ``glFinish``, with ``time.perf_counter``. Context creation, buffer upload, state set-up
    and the first frame (where llvmpipe compiles its shaders) are not timed, nor are the
    warm-up frames. Returns ``{"image": (H, W, 4) float64, "times": (repeats,) seconds,
    "median": seconds, "clear_times"/"clear_median": the same number of frames with only
    glClear + glFinish (what the clear alone costs), "threads": LP_NUM_THREADS used or None
    (llvmpipe's default, one rasterizer thread per core), "renderer": GL_RENDERER}``.
    The timed frames must reproduce the first frame's image bit for bit (checked). ``threads=None`` leaves
    llvmpipe's own default even when the environment sets ``LP_NUM_THREADS`` for the
    oracles; an int sets it.
``image_info(driver) -> dict``
    What the probe of a child with a complete ``GL_RGBA32F`` framebuffer object reported
    (cached per driver): ``renderer``, ``version``, ``provoking_vertex`` (glProvokingVertex
    usable), ``max_renderbuffer_size``. Whether it is usable at all, and why not:
    :func:`jaxlight.mesa.unavailable_reason` with ``needs="images"``.

Drivers: ``"llvmpipe"`` (default) and ``"softpipe"`` (``GALLIUM_DRIVER=softpipe``,
``DRAW_USE_LLVM=0``): the environment of the vertex oracle (:mod:`.launch`). Unless the environment says
otherwise ``render_images`` runs llvmpipe with ``LP_NUM_THREADS=1`` (as the vertex oracle
does; the output is bitwise the same for any thread count).

How it runs
-----------
One child process for the whole list (:mod:`.launch`; the plans go in as JSON, the mesh
arrays in an ``.npz`` beside it, named by the JSON), so that
``PYOPENGL_PLATFORM=osmesa`` and the GL library never enter the caller's process. The child
creates a fresh OSMesa context per scene, so every state the scene does not give keeps its
OpenGL default. Per scene it:

* binds a framebuffer object of the viewport size with a ``GL_RGBA32F`` colour renderbuffer
  and a ``GL_DEPTH_COMPONENT32F`` (``depth="32F"``, default: closest to a float32 z-buffer)
  or ``GL_DEPTH_COMPONENT24`` (``depth="24"``) depth renderbuffer (the OSMesa GL_FLOAT
  window buffer never clamps fragments; the FBO clamps as specified);
* ``glViewport(0, 0, w, h)``; ``glDisable`` DITHER, MULTISAMPLE and BLEND;
* ``glClampColor``: ``GL_CLAMP_FRAGMENT_COLOR`` = ``clamp_fragment_color`` (default true;
  set explicitly, because GL's own default ``GL_FIXED_ONLY`` would not clamp a float
  buffer), ``GL_CLAMP_VERTEX_COLOR`` = ``clamp_vertex_color`` (GL default true) and
  ``GL_CLAMP_READ_COLOR`` = false, so the read-back is what the buffer holds;
* the lighting state exactly as the vertex oracle sets it (``light_modelview`` loaded
  as the modelview before ``glLightfv`` POSITION / SPOT_DIRECTION, lights, ``material``
  front/back, ``light_model`` incl. ``two_side`` and ``color_control``, ``color_material``,
  ``lighting``, ``normalize``, ``rescale_normal``): the scene is checked by the oracle's own
  ``normalize_scene`` and applied by its ``Child.apply_state``;
* ``projection`` and ``modelview`` (row-major in the file, transposed, ``glLoadMatrixd``), or
  ``camera``: gluLookAt's and gluPerspective's matrices (aspect = w / h) computed here in
  float64 with GLU's formulas and loaded with ``glLoadMatrixd`` (GLU itself builds the
  look-at rotation in GLfloat; the difference is below float32 rounding of the matrix Mesa
  stores). Camera defaults as jaxlight's loader: eye (0,0,0), center (0,0,-1), up (0,1,0),
  fovy 60, near 0.1, far 100;
* ``shade_model``, ``provoking_vertex`` (``glProvokingVertex``: Mesa 22.3 exposes it, GL 3.2
  core / ARB_provoking_vertex), ``cull_face`` (``glCullFace`` + enable), ``front_face``,
  ``depth_test`` (``glDepthFunc(GL_LESS)``, buffer cleared to 1);
* ``glClearColor(clear_color)``, clears colour and depth, draws the mesh as buffer-object
  vertex arrays (float32 positions with 3 or 4 components, normals, colours; uint32 indices)
  with one ``glDrawElements(GL_TRIANGLES)``, ``glFinish``, reads back with ``glReadPixels``
  (``GL_RGBA``, ``GL_FLOAT``). Without ``mesh.normals`` the current normal (0,0,1) is used;
  without ``mesh.colors`` the current colour ``current_color`` (set with ``glColor4d``
  after the colour-material state, so ``color_material`` tracks it).

``mesh.file`` and ``mesh.primitive`` are rejected with an error (pass ``positions`` and
``triangles`` arrays). A GL error while setting a field is raised naming the field. Errors
are ``MesaImageError`` (a ``MesaOracleError``).

Measured (Mesa 22.3.6, llvmpipe LLVM 15, OSMesa "4.5 (Compatibility Profile)")
-----------------------------------------------------------------------------
* ``glProvokingVertex`` works: FLAT takes the last corner, FIRST the first.
* Fill rule: in GL window coordinates (y up) a triangle owns its left edges and its bottom
  horizontal edges (pixels on a shared horizontal edge go to the triangle above it, on a
  shared vertical edge to the one on its right; a diagonal through pixel centres goes to the
  triangle for which it is a left edge). Same in the FBO and the OSMesa window buffer, and
  as ``jaxlight/raster/setup.py`` documents it.
* The clear colour is never clamped, even with ``clamp_fragment_color`` true (fragments
  are). Vertex and fragment clamping each clamp on their own (either one gives [0, 1]).
* Equal colours at three corners interpolate to that colour exactly in RGB under an
  orthographic projection; under perspective an ulp can move (seen in alpha, 6e-8).
* softpipe gives the same images to about 1e-6 (its lighting rounds differently).
* Cost: ~0.25 s per ``render_images`` call for one small scene (subprocess start and
  llvmpipe's shader compile); per frame on the shared 2-core machine, clear + draw +
  glFinish of a lit 20k-triangle uv sphere at 512x512 about 5-8 ms (about 5 ms at 128x128:
  per-triangle work dominates), 100k triangles 20-35 ms, 200k about 40 ms; the clear alone
  about 0.5 ms. The machine's load moves these by 1.5x.
"""

from __future__ import annotations

import functools
import json
import tempfile
from pathlib import Path

import numpy as np

from .image_plan import DEPTH_FORMATS, MesaImageError, _int, look_at, normalize_image_scene, perspective
from .launch import ORACLE_THREADS, check_driver, run_child
from .vertex_plan import MesaOracleError

__all__ = ["MesaImageError", "render_images", "render_images_timed", "image_info", "look_at", "perspective",
           "DEPTH_FORMATS"]


@functools.lru_cache(maxsize=None)
def probe(driver: str = "llvmpipe") -> tuple[str | None, dict]:
    """(None, info) when a child process can render into an RGBA32F FBO with ``driver``,
    else (why not, what it found). :func:`jaxlight.mesa.unavailable_reason` asks the vertex
    oracle's probe first."""
    check_driver(driver)
    try:
        proc = run_child("image", ["--probe"], driver, timeout=60)
    except Exception as exc:  # noqa: BLE001 - any failure means "not available"
        return f"could not run the Mesa image probe subprocess: {exc!r}", {}
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return f"OSMesa RGBA32F framebuffer set-up failed ({driver}): " + " | ".join(tail), {}
    info = json.loads(lines[-1])
    if info.get("error"):
        return f"OSMesa RGBA32F framebuffer unusable ({driver}): {info['error']}", info
    return None, info


def image_info(driver: str = "llvmpipe") -> dict:
    """What the probe found: renderer, version, provoking_vertex, max_renderbuffer_size."""
    return dict(probe(driver)[1])


def _check_depth(depth: str) -> str:
    if depth not in DEPTH_FORMATS:
        raise ValueError(f"depth: {depth!r} is not one of {DEPTH_FORMATS}")
    return depth


def render_plans(scenes: list[dict], driver: str, depth: str, timeout: float, repeats: int = 0,
                 warmup: int = 0, threads=ORACLE_THREADS, kind: str = "image") -> list[dict[str, np.ndarray]]:
    """Draw every scene in one ``kind`` child (``"image"`` or ``"glsl"``): per scene the image
    and, with ``repeats``, the frame and clear times, and the renderer."""
    _check_depth(depth)
    if threads is not ORACLE_THREADS and threads is not None:
        threads = _int(threads, "threads", 0, 1024)
    plans, arrays = [], {}
    for i, scene in enumerate(scenes):
        try:
            plan, arr = normalize_image_scene(scene)
        except MesaOracleError as exc:
            raise MesaImageError(f"scene {i}: {exc}") from None
        plan["depth"], plan["repeats"], plan["warmup"] = depth, int(repeats), int(warmup)
        plans.append(plan)
        arrays.update({f"{i}/{k}": v for k, v in arr.items()})
    if not plans:
        return []
    with tempfile.TemporaryDirectory(prefix="mesa_images_") as tmp:
        inp, arr_path, out = Path(tmp) / "scenes.json", Path(tmp) / "scenes.arrays.npz", Path(tmp) / "out.npz"
        np.savez(arr_path, **arrays)
        inp.write_text(json.dumps({"arrays": arr_path.name, "plans": plans}))
        proc = run_child(kind, [str(inp), str(out)], driver, timeout, threads)
        if proc.returncode != 0 or not out.exists():
            raise MesaImageError(
                f"Mesa image subprocess failed (rc={proc.returncode}, driver={driver}):\n"
                f"{proc.stderr[-4000:]}{proc.stdout[-2000:]}")
        with np.load(out) as data:
            errors = json.loads(str(data["errors"]))
            if errors:
                msg = "; ".join(f"scene {k}: {v}" for k, v in sorted(errors.items(), key=lambda kv: int(kv[0])))
                raise MesaImageError(msg)
            meta = json.loads(str(data["meta"]))
            results = []
            for i in range(len(plans)):
                r = {"image": data[f"{i}/image"].astype(np.float64)}
                if repeats:
                    r["times"] = data[f"{i}/times"].astype(np.float64)
                    r["clear_times"] = data[f"{i}/clear_times"].astype(np.float64)
                r.update(meta)
                results.append(r)
    return results


def render_images(scenes: list[dict], driver: str = "llvmpipe", *, depth: str = "32F",
                  timeout: float = 600.0) -> list[np.ndarray]:
    """Draw every scene with Mesa (one subprocess, a fresh context per scene).

    Returns float64 (H, W, 4) framebuffers, row 0 = top of the image.
    """
    if isinstance(scenes, dict):
        raise TypeError("render_images takes a list of scene dicts")
    return [r["image"] for r in render_plans(list(scenes), driver, depth, timeout)]


def render_images_timed(scene: dict, repeats: int = 20, driver: str = "llvmpipe", *, warmup: int = 3,
                        threads: int | None = None, depth: str = "32F", timeout: float = 600.0) -> dict:
    """Mesa's per-frame time for one scene (clear + draw + glFinish; median of `repeats`
    frames after the first frame and `warmup` more; context creation excluded)."""
    if not isinstance(scene, dict):
        raise TypeError("render_images_timed takes one scene dict")
    repeats = _int(repeats, "repeats", 1, 100000)
    warmup = _int(warmup, "warmup", 0, 100000)
    r = render_plans([scene], driver, depth, timeout, repeats=repeats, warmup=warmup, threads=threads)[0]
    r["median"] = float(np.median(r["times"]))
    r["clear_median"] = float(np.median(r["clear_times"]))
    r["threads"] = threads
    return r
