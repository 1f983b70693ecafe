"""The Mesa oracle: what real OpenGL computes for a jaxlight scene's vertex colours.

This oracle is *independent*: it imports nothing of jaxlight's own (its GL side runs in a
child process that imports neither jaxlight nor JAX, see :mod:`.launch`). It takes scenes as
plain Python dicts in the JSON scene format (``/work/shared/SCENE_FORMAT.md``) and asks
Mesa's fixed-function pipeline (through OSMesa) to light every mesh vertex.

API
---
``shade_vertices(scenes, driver="llvmpipe") -> list[dict[str, np.ndarray]]``
    One dict per scene, float64 arrays of shape (N, 4), N = number of mesh vertices:

    ``"front"``
        The lit front primary colour of each vertex. Measured: GL feedback mode
        (``GL_4D_COLOR_TEXTURE``), the colour of corner 0 of a small *counter-clockwise*
        (front-facing) triangle whose corner 0 is the vertex itself (its position, normal
        and colour); the two helper corners carry the same normal and colour.
    ``"back"``
        The colour a back-facing polygon gets at that vertex. Measured exactly like
        ``front`` but from a *clockwise* triangle (same corners, helpers swapped). With
        ``two_side`` this is Mesa's back colour (back material, negated normal); without it
        Mesa gives the front colour, and so does this array (it is measured, not copied).
    ``"front_secondary"``, ``"back_secondary"`` (only when ``light_model.color_control`` is
    ``SEPARATE_SPECULAR_COLOR``)
        The separate specular (secondary) colour, RGB read exactly, no subtraction:
        Mesa renders, into a framebuffer object with a ``GL_RGBA32F`` colour renderbuffer,
        the same front (CCW) / back (CW) triangle per vertex with ``GL_FLAT`` shading and
        ``glProvokingVertex(GL_FIRST_VERTEX_CONVENTION)`` (so the pixel takes corner 0's
        colours unchanged), with a bound 1x1 texture of (0, 0, 0, 0) in ``GL_REPLACE``
        mode. Texturing replaces the primary colour by 0 and the colour sum (which the
        fixed-function pipeline applies *after* texturing) then adds the secondary colour,
        so the pixel's RGB is exactly Mesa's secondary RGB as float32 (fragment and read
        clamping are disabled, so nothing is clamped after the vertex stage).
        The pixel's alpha is the texture alpha (0) plus whatever Mesa's colour sum adds to
        alpha (it adds nothing: the fixed-function fragment program sums RGB only), so the
        returned alpha is 0 = the GL spec's secondary alpha. Mesa's own internal secondary
        alpha (1, see MESA_NOTES.md) never reaches any output and cannot be observed here.
        With ``lighting`` false GL applies no colour sum, and these arrays are 0.
        Cross-check: (colour sum read without the texture) - (feedback primary) equals
        this to 3e-8, the float32 rounding of the sum, so the flat-shaded pixel does carry
        corner 0's colours and the feedback primary is the primary the rasterizer uses.

    Every value is a float32 that Mesa computed, widened to float64 without change.

Whether Mesa can run it here, and why not: :func:`jaxlight.mesa.unavailable_reason`.

Drivers: ``"llvmpipe"`` (default) or ``"softpipe"`` (``GALLIUM_DRIVER=softpipe`` and
``DRAW_USE_LLVM=0``, because softpipe with LLVM draw crashes in feedback mode).

How it runs
-----------
All GL work happens in a child process (:mod:`.launch`; the scenes' plans go in as JSON,
the colours come back as ``.npz``) so that ``PYOPENGL_PLATFORM=osmesa`` and the GL library
never enter the calling process. ``shade_vertices`` launches one subprocess for the whole list; the child creates a
fresh OSMesa context per scene, so every state not given in the scene keeps its GL default
(the harness simply does not set it).

What is set from the scene (everything else in the file is accepted and ignored, because it
does not affect per-vertex lighting): ``lighting``, ``lights`` (every field, at most 8),
``light_modelview`` (loaded as the modelview before ``glLightfv(POSITION)`` and
``glLightfv(SPOT_DIRECTION)`` so GL transforms them), ``material`` (top-level keys with
``GL_FRONT_AND_BACK``, then ``front`` / ``back`` overrides with ``GL_FRONT`` / ``GL_BACK``),
``light_model``, ``color_material`` (``glColorMaterial`` then ``glEnable``; colours are sent
per vertex with ``glColor4d``, which Mesa stores as float32 exactly as ``glColor4f`` would), ``current_color``, ``mesh.positions`` (N x 3 or N x 4),
``mesh.normals`` (default (0,0,1)), ``mesh.colors``, ``modelview`` (transposed to
column-major) or ``camera`` (its view matrix built the way GLU's ``gluLookAt`` builds it, in
float32, then ``glMultMatrixf`` + ``glTranslated``), ``normalize``, ``rescale_normal`` and
``clamp_vertex_color`` (``glClampColor(GL_CLAMP_VERTEX_COLOR, ...)``; Mesa honours it in
feedback and in the FBO path: with ``false`` the returned colours exceed [0, 1]).
Enum strings may carry the ``GL_`` prefix and any case. A GL error while setting a field
(e.g. a spot cutoff of 100: ``GL_INVALID_VALUE``) is raised as ``MesaOracleError`` naming
the field, never ignored. ``mesh.file`` and ``mesh.primitive`` are not supported (give
arrays).

The projection and viewport are the harness's own, per vertex: a projective matrix maps
the vertex's eye-space position to clip (-0.9, -0.9, 0, 1) and the two helper corners
(object-space offsets along two coordinate axes, chosen so the three eye-space points are
well-conditioned) to (0.9, -0.9, 0, 1) and (-0.9, 0.9, 0, 1). Every corner is thus inside
the clip volume with w = 1 (feedback drops clipped triangles), the triangle is large in
window space, and its winding is known. The projection does not affect lighting (which is
in eye space); the scene's modelview stays the modelview for drawing. The harness checks
the window position feedback returns for corner 0 and fails loudly if it does not match.
Cull face, depth test and all other per-fragment state stay disabled; ``front_face`` stays
CCW (a scene's ``front_face`` only changes *which* polygons face back, not the colour a
back-facing polygon gets), and ``shade_model`` / ``provoking_vertex`` / the scene's own
projection and viewport are not used (they do not change per-vertex colours).

Accuracy and cost (measured on the 2-core build machine, Mesa 22.3.6, llvmpipe LLVM 15)
----------------------------------------------------------------------------------------
Against a float64 evaluation of SPEC.md: within 6.4e-7 over 30 random scenes (1-3 lights,
positional/directional/spot, attenuation, local viewer, two-sided, separate specular,
shininess up to 60), both drivers; the hand-computed values of test_mesa_oracle.py within
2e-6. The secondary colour read through the texture path equals (FBO colour sum without
the texture) - (feedback primary) to 3e-8, i.e. to the float32 rounding of that sum.
One subprocess costs ~0.3 s to start; each scene ~0.05-0.2 s with llvmpipe (LLVM compiles
the vertex program per fresh context; a SEPARATE_SPECULAR_COLOR scene compiles twice) and
~0.03 s with softpipe. 30 small scenes: ~4.6 s llvmpipe, ~1.5 s softpipe; a 2000-vertex
two-sided separate-specular scene ~0.9 s.

Mesa behaviour seen through this oracle that SPEC.md does not describe
--------------------------------------------------------------------
* ``color_material`` with ``face: BACK`` (only) and two-sided lighting: the back colour
  is wrong for AMBIENT, DIFFUSE, AMBIENT_AND_DIFFUSE and SPECULAR: only the red channel
  follows the vertex colour; green/blue are garbage that differs by driver (llvmpipe
  e.g. colour (.1,.2,.3,.4) tracked as DIFFUSE gives back (.1,.1,.4,.4) unclamped;
  softpipe gives (.1,0,0) or mixes in front-material values). EMISSION/BACK, and FRONT or
  FRONT_AND_BACK for every mode, are correct. A Mesa 22.3 bug: conformance tests must skip
  BACK-only colour material (its *front* colour is still correct).
* Homogeneous vertices (w != 1): Mesa lights with the eye-space xyz *as is*, without
  dividing by w (VP = P_light - V.xyz, and the local-viewer vector -V.xyz). A vertex
  (x,y,z,w) is lit like (x,y,z,1), not like (x/w,y/w,z/w,1).
* The MESA_NOTES.md table rows checked here hold: a vertex exactly on a 90-degree cone is
  outside; shininess 0 with an attenuated light gives (n.L)^(n.L) (0.6 -> 0.7359);
  a light exactly at the vertex gives 1 (llvmpipe) / 0 (softpipe) after clamping.
* ``glClampColor(GL_CLAMP_VERTEX_COLOR, GL_FALSE)`` works in both feedback and the FBO
  path (lit colours above 1 and below 0 come back), with lighting on and off.
"""

from __future__ import annotations

import functools
import json
import tempfile
from pathlib import Path

import numpy as np

from .launch import check_driver, run_child
from .vertex_plan import MesaOracleError, normalize_scene

__all__ = ["MesaOracleError", "shade_vertices"]


@functools.lru_cache(maxsize=None)
def probe(driver: str = "llvmpipe") -> str | None:
    """None when a child process can create an OSMesa context with ``driver``, else why not."""
    check_driver(driver)
    try:
        proc = run_child("vertex", ["--probe"], driver, timeout=60)
    except Exception as exc:  # noqa: BLE001 - any failure means "not available"
        return f"could not run the Mesa probe subprocess: {exc!r}"
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return f"OSMesa context creation failed ({driver}): " + " | ".join(tail)
    info = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    if driver not in info.lower():
        return f"OSMesa context is not {driver}: renderer {info!r}"
    return None


def shade_vertices(scenes: list[dict], driver: str = "llvmpipe", timeout: float = 600.0) -> list[dict[str, np.ndarray]]:
    """Light every mesh vertex of every scene with Mesa (one subprocess for the list).

    Returns, per scene, float64 (N, 4) arrays "front", "back" and, with
    SEPARATE_SPECULAR_COLOR, "front_secondary" and "back_secondary" (see the module
    docstring for exactly which Mesa output each comes from).
    """
    if isinstance(scenes, dict):
        raise TypeError("shade_vertices takes a list of scene dicts")
    plans = []
    for i, scene in enumerate(scenes):
        try:
            plans.append(normalize_scene(scene))
        except MesaOracleError as exc:
            raise MesaOracleError(f"scene {i}: {exc}") from None
    if not plans:
        return []
    with tempfile.TemporaryDirectory(prefix="mesa_oracle_") as tmp:
        inp, out = Path(tmp) / "scenes.json", Path(tmp) / "out.npz"
        inp.write_text(json.dumps(plans))
        proc = run_child("vertex", [str(inp), str(out)], driver, timeout=timeout)
        if proc.returncode != 0 or not out.exists():
            raise MesaOracleError(
                f"Mesa oracle subprocess failed (rc={proc.returncode}, driver={driver}):\n"
                f"{proc.stderr[-4000:]}{proc.stdout[-2000:]}")
        with np.load(out) as data:
            errors = json.loads(str(data["errors"]))
            if errors:
                msg = "; ".join(f"scene {k}: {v}" for k, v in sorted(errors.items(), key=lambda kv: int(kv[0])))
                raise MesaOracleError(msg)
            results = []
            for i, plan in enumerate(plans):
                keys = ["front", "back"]
                if plan["separate_specular"]:
                    keys += ["front_secondary", "back_secondary"]
                results.append({k: data[f"{i}/{k}"].astype(np.float64) for k in keys})
    return results
