"""The Mesa oracle: what real OpenGL computes for a jaxlight scene's vertex colours.

This module is an *independent* oracle: it never imports jaxlight. It takes scenes as plain
Python dicts in the JSON scene format (``/work/shared/SCENE_FORMAT.md``) and asks Mesa's
fixed-function pipeline (through OSMesa) to light every mesh vertex.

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

``mesa_available(driver="llvmpipe") -> bool`` and ``mesa_unavailable_reason(driver)``
    Whether a subprocess can create an OSMesa context (cached per driver).

Drivers: ``"llvmpipe"`` (default) or ``"softpipe"`` (``GALLIUM_DRIVER=softpipe`` and
``DRAW_USE_LLVM=0``, because softpipe with LLVM draw crashes in feedback mode).

How it runs
-----------
All GL work happens in a subprocess (``python -m tests.mesa_oracle IN.json OUT.npz``) so
that ``PYOPENGL_PLATFORM=osmesa`` and the GL library never enter the calling (pytest)
process. ``shade_vertices`` launches one subprocess for the whole list; the child creates a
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
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "MesaOracleError",
    "shade_vertices",
    "mesa_available",
    "mesa_unavailable_reason",
    "DRIVERS",
]

DRIVERS = ("llvmpipe", "softpipe")
_REPO_ROOT = Path(__file__).resolve().parent.parent
_MAX_LIGHTS = 8


class MesaOracleError(RuntimeError):
    """The oracle could not evaluate a scene (bad field, GL error, subprocess failure)."""


# --------------------------------------------------------------------------------------
# Scene normalisation (pure Python, runs in the caller's process; no GL here)
# --------------------------------------------------------------------------------------

_TOP_LEVEL = {
    "name", "description", "viewport", "clear_color", "projection", "modelview", "camera",
    "light_modelview", "mesh", "current_color", "lighting", "lights", "material",
    "light_model", "color_material", "shade_model", "provoking_vertex", "normalize",
    "rescale_normal", "cull_face", "front_face", "depth_test", "clamp_vertex_color",
    "clamp_fragment_color", "max_lights",
}
_LIGHT_VEC4 = {"ambient", "diffuse", "specular", "position"}
_LIGHT_SCALAR = {
    "spot_exponent", "spot_cutoff", "constant_attenuation", "linear_attenuation",
    "quadratic_attenuation",
}
_LIGHT_KEYS = _LIGHT_VEC4 | _LIGHT_SCALAR | {"enabled", "spot_direction"}
_MATERIAL_VEC4 = ("ambient", "diffuse", "specular", "emission")
_MATERIAL_KEYS = set(_MATERIAL_VEC4) | {"shininess"}
_LIGHT_MODEL_KEYS = {"ambient", "local_viewer", "two_side", "color_control"}
_COLOR_MATERIAL_KEYS = {"enabled", "face", "mode"}
_FACES = {"FRONT", "BACK", "FRONT_AND_BACK"}
_CM_MODES = {"EMISSION", "AMBIENT", "DIFFUSE", "SPECULAR", "AMBIENT_AND_DIFFUSE"}
_COLOR_CONTROLS = {"SINGLE_COLOR", "SEPARATE_SPECULAR_COLOR"}


def _enum(value: Any, allowed: set[str], path: str) -> str:
    if not isinstance(value, str):
        raise MesaOracleError(f"{path}: expected an enum string, got {value!r}")
    name = value.strip().upper()
    if name.startswith("GL_"):
        name = name[3:]
    if name not in allowed:
        raise MesaOracleError(f"{path}: {value!r} is not one of {sorted(allowed)}")
    return name


def _bool(value: Any, path: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise MesaOracleError(f"{path}: expected true/false, got {value!r}")
    return bool(value)


def _floats(value: Any, n: int, path: str) -> list[float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise MesaOracleError(f"{path}: expected {n} numbers, got shape {arr.shape}")
    return [float(x) for x in arr]


def _scalar(value: Any, path: str) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise MesaOracleError(f"{path}: expected a number, got {value!r}")
    return float(value)


def _matrix(value: Any, path: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (4, 4):
        raise MesaOracleError(f"{path}: expected a 4x4 matrix, got shape {arr.shape}")
    return arr


def _check_keys(obj: Any, allowed: set[str], path: str) -> dict:
    if not isinstance(obj, dict):
        raise MesaOracleError(f"{path}: expected an object, got {type(obj).__name__}")
    unknown = set(obj) - allowed
    if unknown:
        raise MesaOracleError(f"{path}: unknown field(s) {sorted(unknown)}; allowed {sorted(allowed)}")
    return obj


def _look_at_float32(camera: dict) -> np.ndarray:
    """gluLookAt's view matrix as GLU computes it (GLfloat), row-major, without the
    translation (that is applied by glTranslated in the child, as GLU does)."""
    eye = np.asarray(camera.get("eye", [0, 0, 0]), np.float32)
    center = np.asarray(camera.get("center", [0, 0, -1]), np.float32)
    up = np.asarray(camera.get("up", [0, 1, 0]), np.float32)
    forward = (center - eye).astype(np.float32)

    def _norm(v: np.ndarray) -> np.ndarray:
        r = np.float32(math.sqrt(float(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])))
        return v if r == 0 else (v / r).astype(np.float32)

    forward = _norm(forward)
    side = _norm(np.cross(forward, up).astype(np.float32))
    up2 = np.cross(side, forward).astype(np.float32)
    rot = np.eye(4, dtype=np.float32)
    rot[0, :3], rot[1, :3], rot[2, :3] = side, up2, -forward
    return rot


def _normalize_scene(scene: dict) -> dict:
    """Check a scene dict and turn it into a plain, explicit plan for the child."""
    _check_keys(scene, _TOP_LEVEL, "scene")
    plan: dict[str, Any] = {}

    mesh = scene.get("mesh")
    if not isinstance(mesh, dict):
        raise MesaOracleError("mesh: required, an object with positions")
    if "positions" not in mesh:
        raise MesaOracleError("mesh.positions: required (mesh.file / mesh.primitive are not supported by the oracle)")
    pos = np.asarray(mesh["positions"], dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] not in (3, 4) or pos.shape[0] < 1:
        raise MesaOracleError(f"mesh.positions: expected N x 3 or N x 4, got shape {pos.shape}")
    n = pos.shape[0]
    if pos.shape[1] == 3:
        pos = np.concatenate([pos, np.ones((n, 1))], axis=1)
    normals = np.asarray(mesh.get("normals", [[0.0, 0.0, 1.0]] * n), dtype=np.float64)
    if normals.shape != (n, 3):
        raise MesaOracleError(f"mesh.normals: expected {n} x 3, got shape {normals.shape}")
    if mesh.get("colors") is not None:
        colors = np.asarray(mesh["colors"], dtype=np.float64)
        if colors.shape != (n, 4):
            raise MesaOracleError(f"mesh.colors: expected {n} x 4, got shape {colors.shape}")
    else:
        cc = _floats(scene.get("current_color", [1, 1, 1, 1]), 4, "current_color")
        colors = np.tile(np.asarray(cc), (n, 1))
    for name, arr in (("positions", pos), ("normals", normals), ("colors", colors)):
        if not np.all(np.isfinite(arr)):
            raise MesaOracleError(f"mesh.{name}: contains non-finite values")
    plan["positions"], plan["normals"], plan["colors"] = pos.tolist(), normals.tolist(), colors.tolist()

    if "camera" in scene and scene["camera"] is not None:
        if "modelview" in scene or "projection" in scene:
            raise MesaOracleError("camera: it is an error to give both camera and modelview/projection")
        cam = scene["camera"]
        plan["camera_rot"] = _look_at_float32(cam).astype(np.float64).tolist()
        plan["camera_eye"] = _floats(cam.get("eye", [0, 0, 0]), 3, "camera.eye")
        # The modelview the oracle uses to choose helper corners (float64 is fine there).
        t = np.eye(4)
        t[:3, 3] = -np.asarray(plan["camera_eye"])
        mv = np.asarray(plan["camera_rot"]) @ t
    else:
        mv = _matrix(scene.get("modelview", np.eye(4)), "modelview")
        plan["modelview"] = mv.tolist()
    plan["light_modelview"] = _matrix(scene.get("light_modelview", np.eye(4)), "light_modelview").tolist()

    plan["lighting"] = _bool(scene.get("lighting", False), "lighting")
    plan["normalize"] = _bool(scene.get("normalize", False), "normalize")
    plan["rescale_normal"] = _bool(scene.get("rescale_normal", False), "rescale_normal")
    if "clamp_vertex_color" in scene:
        plan["clamp_vertex_color"] = _bool(scene["clamp_vertex_color"], "clamp_vertex_color")

    lights = scene.get("lights", [])
    if not isinstance(lights, list):
        raise MesaOracleError("lights: expected a list")
    if len(lights) > _MAX_LIGHTS:
        raise MesaOracleError(f"lights: Mesa has GL_MAX_LIGHTS = {_MAX_LIGHTS}, got {len(lights)} lights")
    plan_lights = []
    for i, light in enumerate(lights):
        p = f"lights[{i}]"
        _check_keys(light, _LIGHT_KEYS, p)
        entry: dict[str, Any] = {"enabled": _bool(light.get("enabled", False), f"{p}.enabled")}
        for k in _LIGHT_VEC4:
            if k in light:
                entry[k] = _floats(light[k], 4, f"{p}.{k}")
        if "spot_direction" in light:
            entry["spot_direction"] = _floats(light["spot_direction"], 3, f"{p}.spot_direction")
        for k in _LIGHT_SCALAR:
            if k in light:
                entry[k] = _scalar(light[k], f"{p}.{k}")
        plan_lights.append(entry)
    plan["lights"] = plan_lights

    material = scene.get("material", {})
    _check_keys(material, _MATERIAL_KEYS | {"front", "back"}, "material")
    mat_plan = []  # (face, key, values, path) in the order they are applied

    def _material_entries(obj: dict, face: str, path: str) -> None:
        for k in _MATERIAL_VEC4:
            if k in obj:
                mat_plan.append((face, k, _floats(obj[k], 4, f"{path}.{k}"), f"{path}.{k}"))
        if "shininess" in obj:
            mat_plan.append((face, "shininess", [_scalar(obj["shininess"], f"{path}.shininess")], f"{path}.shininess"))

    _material_entries(material, "FRONT_AND_BACK", "material")
    for face in ("front", "back"):
        if face in material:
            _check_keys(material[face], _MATERIAL_KEYS, f"material.{face}")
            _material_entries(material[face], face.upper(), f"material.{face}")
    plan["material"] = mat_plan

    lm = scene.get("light_model", {})
    _check_keys(lm, _LIGHT_MODEL_KEYS, "light_model")
    lm_plan: dict[str, Any] = {}
    if "ambient" in lm:
        lm_plan["ambient"] = _floats(lm["ambient"], 4, "light_model.ambient")
    if "local_viewer" in lm:
        lm_plan["local_viewer"] = _bool(lm["local_viewer"], "light_model.local_viewer")
    if "two_side" in lm:
        lm_plan["two_side"] = _bool(lm["two_side"], "light_model.two_side")
    color_control = _enum(lm.get("color_control", "SINGLE_COLOR"), _COLOR_CONTROLS, "light_model.color_control")
    if "color_control" in lm:
        lm_plan["color_control"] = color_control
    plan["light_model"] = lm_plan
    plan["separate_specular"] = color_control == "SEPARATE_SPECULAR_COLOR"

    cm = scene.get("color_material")
    if cm is not None:
        _check_keys(cm, _COLOR_MATERIAL_KEYS, "color_material")
        plan["color_material"] = {
            "enabled": _bool(cm.get("enabled", False), "color_material.enabled"),
            "face": _enum(cm.get("face", "FRONT_AND_BACK"), _FACES, "color_material.face"),
            "mode": _enum(cm.get("mode", "AMBIENT_AND_DIFFUSE"), _CM_MODES, "color_material.mode"),
        }

    plan["helpers"] = _helper_geometry(mv, pos).tolist()
    return plan


# Clip-space targets of the three corners of every per-vertex triangle (w = 1).
_CORNER0 = np.array([-0.9, -0.9, 0.0, 1.0])
_EDGE_A = np.array([1.8, 0.0, 0.0, 0.0])
_EDGE_B = np.array([0.0, 1.8, 0.0, 0.0])
_PAIRS = [(0, 1), (0, 2), (1, 2), (0, 3), (1, 3), (2, 3)]


def _helper_geometry(mv: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """For each vertex: helper object positions A, B (4-vectors) and a projection P
    (row-major) with P M p = corner0, P M A = corner0 + edge_a, P M B = corner0 + edge_b.

    Returns (N, 24): A (4), B (4), P (16, row-major).
    """
    eye = pos @ mv.T  # (N, 4) eye-space positions
    enorm = np.linalg.norm(eye, axis=1)
    if np.any(enorm == 0):
        raise MesaOracleError("mesh.positions: a vertex maps to the zero vector in eye space")
    cols = mv.T  # cols[k] = M e_k
    cnorm = np.linalg.norm(cols, axis=1)
    best = np.full(len(pos), -1.0)
    choice = np.zeros(len(pos), dtype=int)
    for idx, (j, k) in enumerate(_PAIRS):
        if cnorm[j] == 0 or cnorm[k] == 0:
            continue
        a = np.stack([eye / enorm[:, None],
                      np.broadcast_to(cols[j] / cnorm[j], eye.shape),
                      np.broadcast_to(cols[k] / cnorm[k], eye.shape)], axis=2)  # (N, 4, 3)
        smin = np.linalg.svd(a, compute_uv=False)[:, -1]
        better = smin > best
        best[better], choice[better] = smin[better], idx
    if np.any(best < 1e-6):
        raise MesaOracleError("modelview: too close to singular to place helper corners around a vertex")
    out = np.zeros((len(pos), 24))
    for i in range(len(pos)):
        j, k = _PAIRS[choice[i]]
        sj, sk = enorm[i] / cnorm[j], enorm[i] / cnorm[k]
        b0, b1, b2 = eye[i], cols[j] * sj, cols[k] * sk
        q, _ = np.linalg.qr(np.stack([b0, b1, b2], axis=1), mode="complete")
        b3 = q[:, 3] * enorm[i]
        basis = np.stack([b0, b1, b2, b3], axis=1)
        target = np.stack([_CORNER0, _EDGE_A, _EDGE_B, np.array([0.0, 0.0, 1.0, 0.0])], axis=1)
        proj = target @ np.linalg.inv(basis)
        ha = pos[i].copy()
        ha[j] += sj
        hb = pos[i].copy()
        hb[k] += sk
        out[i, 0:4], out[i, 4:8], out[i, 8:24] = ha, hb, proj.reshape(-1)
    return out


# --------------------------------------------------------------------------------------
# Parent side: launching the child
# --------------------------------------------------------------------------------------

def _child_env(driver: str) -> dict[str, str]:
    if driver not in DRIVERS:
        raise ValueError(f"driver: {driver!r} is not one of {DRIVERS}")
    env = dict(os.environ)
    env["PYOPENGL_PLATFORM"] = "osmesa"
    env["GALLIUM_DRIVER"] = driver
    if driver == "softpipe":
        env["DRAW_USE_LLVM"] = "0"
    else:
        env.pop("DRAW_USE_LLVM", None)
    env.setdefault("LP_NUM_THREADS", "1")
    env["PYTHONPATH"] = str(_REPO_ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _run_child(args: list[str], driver: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tests.mesa_oracle", *args],
        cwd=str(_REPO_ROOT), env=_child_env(driver), capture_output=True, text=True,
        timeout=timeout,
    )


@functools.lru_cache(maxsize=None)
def mesa_unavailable_reason(driver: str = "llvmpipe") -> str | None:
    """None when a subprocess can create an OSMesa context with `driver`, else why not."""
    try:
        proc = _run_child(["--probe"], driver, timeout=60)
    except Exception as exc:  # noqa: BLE001 - any failure means "not available"
        return f"could not run the Mesa probe subprocess: {exc!r}"
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return f"OSMesa context creation failed ({driver}): " + " | ".join(tail)
    info = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    if driver not in info.lower():
        return f"OSMesa context is not {driver}: renderer {info!r}"
    return None


def mesa_available(driver: str = "llvmpipe") -> bool:
    """Can a subprocess create an OSMesa context with this Gallium driver?"""
    return mesa_unavailable_reason(driver) is None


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
            plans.append(_normalize_scene(scene))
        except MesaOracleError as exc:
            raise MesaOracleError(f"scene {i}: {exc}") from None
    if not plans:
        return []
    with tempfile.TemporaryDirectory(prefix="mesa_oracle_") as tmp:
        inp, out = Path(tmp) / "scenes.json", Path(tmp) / "out.npz"
        inp.write_text(json.dumps(plans))
        proc = _run_child([str(inp), str(out)], driver, timeout=timeout)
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


# --------------------------------------------------------------------------------------
# Child side: everything below runs only in the subprocess (imports OpenGL lazily)
# --------------------------------------------------------------------------------------

_FLOATS_PER_TRIANGLE = 2 + 2 + 3 * 12  # pass-through token+tag, polygon token+count, 3 x (xyzw rgba stpq)
_BATCH = 4096  # triangles per feedback buffer
_TILE_COLS = 256  # FBO tiles (2x2 pixels) per row


class _Child:
    def __init__(self) -> None:
        import OpenGL  # noqa: PLC0415

        # No automatic glGetError after each call: it is invalid inside glBegin/glEnd for
        # the raw entry points of the hot loop. Errors are checked explicitly instead.
        OpenGL.ERROR_CHECKING = False
        from OpenGL import GL, osmesa  # noqa: PLC0415
        from OpenGL.raw.GL.VERSION import GL_1_0 as raw  # noqa: PLC0415

        self.GL, self.osmesa, self.raw = GL, osmesa, raw

    # --- context -------------------------------------------------------------------
    def make_context(self):
        GL, osmesa = self.GL, self.osmesa
        import ctypes  # noqa: PLC0415

        ctx = osmesa.OSMesaCreateContextExt(osmesa.OSMESA_RGBA, 24, 0, 0, None)
        if not ctx:
            raise MesaOracleError("OSMesaCreateContextExt failed")
        self._window = (ctypes.c_ubyte * (16 * 16 * 4))()
        if not osmesa.OSMesaMakeCurrent(ctx, self._window, GL.GL_UNSIGNED_BYTE, 16, 16):
            raise MesaOracleError("OSMesaMakeCurrent failed")
        return ctx

    def destroy_context(self, ctx) -> None:
        self.osmesa.OSMesaDestroyContext(ctx)

    # --- state ---------------------------------------------------------------------
    def _gl(self, path: str, fn, *args):
        fn(*args)
        err = self.GL.glGetError()
        if err != self.GL.GL_NO_ERROR:
            name = {0x500: "GL_INVALID_ENUM", 0x501: "GL_INVALID_VALUE", 0x502: "GL_INVALID_OPERATION"}.get(err, hex(err))
            shown = [a.tolist() if isinstance(a, np.ndarray) else a for a in args]
            raise MesaOracleError(f"{path}: OpenGL rejected {shown!r} with {name}")

    def apply_state(self, plan: dict) -> None:
        GL = self.GL
        g = lambda name: getattr(GL, "GL_" + name)  # noqa: E731
        GL.glMatrixMode(GL.GL_MODELVIEW)
        GL.glLoadMatrixd(np.asarray(plan["light_modelview"], np.float64).T.copy())
        for i, light in enumerate(plan["lights"]):
            lid = GL.GL_LIGHT0 + i
            p = f"lights[{i}]"
            if light["enabled"]:
                self._gl(f"{p}.enabled", GL.glEnable, lid)
            for k in ("ambient", "diffuse", "specular", "position"):
                if k in light:
                    self._gl(f"{p}.{k}", GL.glLightfv, lid, g(k.upper()), np.asarray(light[k], np.float32))
            if "spot_direction" in light:
                self._gl(f"{p}.spot_direction", GL.glLightfv, lid, GL.GL_SPOT_DIRECTION,
                         np.asarray(light["spot_direction"], np.float32))
            for k in ("spot_exponent", "spot_cutoff", "constant_attenuation", "linear_attenuation",
                      "quadratic_attenuation"):
                if k in light:
                    self._gl(f"{p}.{k}", GL.glLightf, lid, g(k.upper()), float(light[k]))
        for face, key, values, path in plan["material"]:
            if key == "shininess":
                self._gl(path, GL.glMaterialf, g(face), GL.GL_SHININESS, float(values[0]))
            else:
                self._gl(path, GL.glMaterialfv, g(face), g(key.upper()), np.asarray(values, np.float32))
        lm = plan["light_model"]
        if "ambient" in lm:
            self._gl("light_model.ambient", GL.glLightModelfv, GL.GL_LIGHT_MODEL_AMBIENT,
                     np.asarray(lm["ambient"], np.float32))
        if "local_viewer" in lm:
            self._gl("light_model.local_viewer", GL.glLightModeli, GL.GL_LIGHT_MODEL_LOCAL_VIEWER, int(lm["local_viewer"]))
        if "two_side" in lm:
            self._gl("light_model.two_side", GL.glLightModeli, GL.GL_LIGHT_MODEL_TWO_SIDE, int(lm["two_side"]))
        if "color_control" in lm:
            self._gl("light_model.color_control", GL.glLightModeli, GL.GL_LIGHT_MODEL_COLOR_CONTROL,
                     g(lm["color_control"]))
        cm = plan.get("color_material")
        if cm is not None:
            # glColorMaterial before glEnable(GL_COLOR_MATERIAL), after the glMaterial calls.
            self._gl("color_material", GL.glColorMaterial, g(cm["face"]), g(cm["mode"]))
            if cm["enabled"]:
                self._gl("color_material.enabled", GL.glEnable, GL.GL_COLOR_MATERIAL)
        if plan["lighting"]:
            GL.glEnable(GL.GL_LIGHTING)
        if plan["normalize"]:
            GL.glEnable(GL.GL_NORMALIZE)
        if plan["rescale_normal"]:
            GL.glEnable(GL.GL_RESCALE_NORMAL)
        if "clamp_vertex_color" in plan:
            self._gl("clamp_vertex_color", GL.glClampColor, GL.GL_CLAMP_VERTEX_COLOR,
                     GL.GL_TRUE if plan["clamp_vertex_color"] else GL.GL_FALSE)
        # The drawing modelview.
        GL.glMatrixMode(GL.GL_MODELVIEW)
        if "camera_rot" in plan:
            GL.glLoadIdentity()
            GL.glMultMatrixf(np.asarray(plan["camera_rot"], np.float32).T.copy())
            ex, ey, ez = plan["camera_eye"]
            GL.glTranslated(-ex, -ey, -ez)
        else:
            GL.glLoadMatrixd(np.asarray(plan["modelview"], np.float64).T.copy())
        GL.glDisable(GL.GL_CULL_FACE)
        GL.glDisable(GL.GL_DEPTH_TEST)
        GL.glPolygonMode(GL.GL_FRONT_AND_BACK, GL.GL_FILL)
        GL.glFrontFace(GL.GL_CCW)
        err = GL.glGetError()
        if err != GL.GL_NO_ERROR:
            raise MesaOracleError(f"OpenGL error {err:#x} after setting the scene state")

    # --- drawing -------------------------------------------------------------------
    def _draw_triangles(self, plan: dict, items, per_triangle) -> None:
        """items: iterable of (vertex index, back?) ; per_triangle(t, i, back) is called
        before each triangle (outside glBegin/glEnd). Uses the raw entry points (no
        PyOpenGL wrapper) in this hot loop; errors are checked by the caller."""
        GL = self.GL
        from OpenGL.raw.GL.VERSION import GL_1_0 as r  # noqa: PLC0415

        pos, nrm, col, helpers = plan["_pos"], plan["_nrm"], plan["_col"], plan["_helpers"]
        proj = plan["_proj_cm"]
        glBegin, glEnd, glColor4d, glNormal3d, glVertex4d = (
            r.glBegin, r.glEnd, r.glColor4d, r.glNormal3d, r.glVertex4d)
        glMatrixMode, glLoadMatrixd = r.glMatrixMode, r.glLoadMatrixd
        PROJECTION, MODELVIEW, TRIANGLES = GL.GL_PROJECTION, GL.GL_MODELVIEW, GL.GL_TRIANGLES
        for t, (i, back) in enumerate(items):
            per_triangle(t, i, back)
            glMatrixMode(PROJECTION)
            glLoadMatrixd(proj[i])
            glMatrixMode(MODELVIEW)
            h = helpers[i]
            corners = (pos[i], h[4:8], h[0:4]) if back else (pos[i], h[0:4], h[4:8])
            c, n = col[i], nrm[i]
            glBegin(TRIANGLES)
            for v in corners:
                glColor4d(c[0], c[1], c[2], c[3])
                glNormal3d(n[0], n[1], n[2])
                glVertex4d(v[0], v[1], v[2], v[3])
            glEnd()

    def feedback_colors(self, plan: dict) -> tuple[np.ndarray, np.ndarray]:
        import ctypes  # noqa: PLC0415

        GL, raw = self.GL, self.raw
        n = len(plan["_pos"])
        items = [(i, back) for back in (False, True) for i in range(n)]
        out = np.full((len(items), 4), np.nan, np.float32)
        vw = 64
        GL.glViewport(0, 0, vw, vw)
        expect_xy = (_CORNER0[0] + 1) * vw / 2
        for start in range(0, len(items), _BATCH):
            chunk = items[start:start + _BATCH]
            size = _FLOATS_PER_TRIANGLE * len(chunk) + 16
            buf = (ctypes.c_float * size)()
            raw.glFeedbackBuffer(size, GL.GL_4D_COLOR_TEXTURE, buf)
            raw.glRenderMode(GL.GL_FEEDBACK)
            self._draw_triangles(plan, chunk, lambda t, i, back: raw.glPassThrough(float(start + t)))
            count = raw.glRenderMode(GL.GL_RENDER)
            if count < 0:
                raise MesaOracleError("feedback buffer overflow")
            fb = np.frombuffer(buf, dtype=np.float32, count=count)
            k, tag = 0, None
            seen = 0
            while k < count:
                token = int(fb[k])
                if token == GL.GL_PASS_THROUGH_TOKEN:
                    tag = int(fb[k + 1])
                    k += 2
                elif token == GL.GL_POLYGON_TOKEN:
                    nv = int(fb[k + 1])
                    if nv != 3 or tag is None:
                        raise MesaOracleError(f"unexpected feedback polygon with {nv} vertices (tag {tag})")
                    v0 = fb[k + 2:k + 2 + 12]
                    if abs(v0[0] - expect_xy) > 1e-2 or abs(v0[1] - expect_xy) > 1e-2 or abs(v0[3] - 1) > 1e-3:
                        raise MesaOracleError(
                            f"feedback corner 0 of triangle {tag} is at {v0[:4]}, expected ({expect_xy}, {expect_xy}, *, 1)")
                    out[tag] = v0[4:8]
                    seen += 1
                    tag = None
                    k += 2 + 12 * nv
                else:
                    raise MesaOracleError(f"unexpected feedback token {token} at {k}")
            if seen != len(chunk):
                raise MesaOracleError(f"feedback returned {seen} triangles, expected {len(chunk)} (some were clipped or culled)")
        if np.isnan(out).any():
            raise MesaOracleError("feedback did not return every vertex")
        return out[:n], out[n:]

    def secondary_colors(self, plan: dict) -> tuple[np.ndarray, np.ndarray]:
        GL = self.GL
        n = len(plan["_pos"])
        items = [(i, back) for back in (False, True) for i in range(n)]
        tiles = len(items)
        width = 2 * min(tiles, _TILE_COLS)
        height = 2 * ((tiles + _TILE_COLS - 1) // _TILE_COLS)
        fbo = GL.glGenFramebuffers(1)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
        rb_color, rb_depth = GL.glGenRenderbuffers(2)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb_color)
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_RGBA32F, width, height)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, rb_color)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb_depth)
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT24, width, height)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, rb_depth)
        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            raise MesaOracleError(f"RGBA32F framebuffer incomplete: {status:#x}")
        GL.glDrawBuffer(GL.GL_COLOR_ATTACHMENT0)
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
        GL.glClampColor(GL.GL_CLAMP_FRAGMENT_COLOR, GL.GL_FALSE)
        GL.glClampColor(GL.GL_CLAMP_READ_COLOR, GL.GL_FALSE)
        sentinel = -12345.0
        GL.glClearColor(sentinel, sentinel, sentinel, sentinel)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        # A 1x1 zero texture in REPLACE mode: the primary colour becomes (0,0,0,0) and the
        # colour sum that follows texturing adds the secondary colour.
        tex = GL.glGenTextures(1)
        GL.glBindTexture(GL.GL_TEXTURE_2D, tex)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_NEAREST)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_NEAREST)
        GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_RGBA32F, 1, 1, 0, GL.GL_RGBA, GL.GL_FLOAT,
                        np.zeros(4, np.float32))
        GL.glTexEnvi(GL.GL_TEXTURE_ENV, GL.GL_TEXTURE_ENV_MODE, GL.GL_REPLACE)
        GL.glEnable(GL.GL_TEXTURE_2D)
        GL.glShadeModel(GL.GL_FLAT)
        GL.glProvokingVertex(GL.GL_FIRST_VERTEX_CONVENTION)
        err = GL.glGetError()
        if err != GL.GL_NO_ERROR:
            raise MesaOracleError(f"OpenGL error {err:#x} while setting up the secondary-colour pass")

        def viewport(t, i, back):
            GL.glViewport(2 * (t % _TILE_COLS), 2 * (t // _TILE_COLS), 2, 2)

        self._draw_triangles(plan, items, viewport)
        GL.glFinish()
        pix = GL.glReadPixels(0, 0, width, height, GL.GL_RGBA, GL.GL_FLOAT)
        pix = np.asarray(pix, np.float32).reshape(height, width, 4)
        t = np.arange(tiles)
        out = pix[2 * (t // _TILE_COLS), 2 * (t % _TILE_COLS)]
        if np.any(np.all(out == sentinel, axis=1)):
            raise MesaOracleError("secondary-colour pass left a tile uncovered")
        # Restore the feedback state (not needed afterwards, but keep the context tidy).
        GL.glDisable(GL.GL_TEXTURE_2D)
        GL.glShadeModel(GL.GL_SMOOTH)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        return out[:n], out[n:]

    def shade(self, plan: dict) -> dict[str, np.ndarray]:
        import ctypes  # noqa: PLC0415

        # Plain Python floats for the hot loop (the raw entry points take C doubles).
        plan["_pos"] = [tuple(p) for p in plan["positions"]]
        plan["_nrm"] = [tuple(p) for p in plan["normals"]]
        plan["_col"] = [tuple(p) for p in plan["colors"]]
        h = np.asarray(plan["helpers"], np.float64)
        plan["_helpers"] = [tuple(row) for row in h[:, :8].tolist()]
        # column-major projection matrices for glLoadMatrixd
        plan["_proj_cm"] = [(ctypes.c_double * 16)(*p.reshape(4, 4).T.reshape(-1)) for p in h[:, 8:24]]
        ctx = self.make_context()
        # On an error the context is left alive (not destroyed): it may be mid-feedback,
        # and OSMesaDestroyContext can crash then. The child process ends soon anyway.
        self.apply_state(plan)
        front, back = self.feedback_colors(plan)
        result = {"front": front, "back": back}
        if plan["separate_specular"]:
            fs, bs = self.secondary_colors(plan)
            result["front_secondary"], result["back_secondary"] = fs, bs
        err = self.GL.glGetError()
        if err != self.GL.GL_NO_ERROR:
            raise MesaOracleError(f"OpenGL error {err:#x} while drawing")
        self.destroy_context(ctx)
        return result


def _child_main(argv: list[str]) -> int:
    child = _Child()
    if argv[:1] == ["--probe"]:
        ctx = child.make_context()
        renderer = child.GL.glGetString(child.GL.GL_RENDERER).decode()
        version = child.GL.glGetString(child.GL.GL_VERSION).decode()
        child.destroy_context(ctx)
        print(f"{version} | {renderer}")
        return 0
    inp, out = argv
    plans = json.loads(Path(inp).read_text())
    arrays: dict[str, np.ndarray] = {}
    errors: dict[str, str] = {}
    for i, plan in enumerate(plans):
        try:
            for k, v in child.shade(plan).items():
                arrays[f"{i}/{k}"] = v
        except MesaOracleError as exc:
            errors[str(i)] = str(exc)
    np.savez(out, errors=np.array(json.dumps(errors)), **arrays)
    return 0


if __name__ == "__main__":
    if os.environ.get("PYOPENGL_PLATFORM") != "osmesa":
        sys.stderr.write("tests.mesa_oracle child: run it through shade_vertices (needs PYOPENGL_PLATFORM=osmesa)\n")
        sys.exit(2)
    sys.exit(_child_main(sys.argv[1:]))


def require_mesa(driver: str = "llvmpipe") -> None:
    """In a test: skip with the reason when Mesa is unavailable, but fail under CI=true
    (the project rule: with CI=true the Mesa tests must run, never skip)."""
    import pytest

    reason = mesa_unavailable_reason(driver)
    if reason is None:
        return
    if os.environ.get("CI", "").strip().lower() in ("true", "1"):
        pytest.fail(f"CI=true and the Mesa oracle ({driver}) is unavailable, so the Mesa tests cannot run: {reason}")
    pytest.skip(f"Mesa/OSMesa ({driver}) not available: {reason}")
