"""The image oracle's scene checks and plan (runs in the caller's process; no GL here).

:func:`normalize_image_scene` checks a scene dict and returns the JSON plan for the GL child
(:mod:`.image_child`) and the mesh arrays; the lighting state is checked and planned by the
vertex oracle's :func:`.vertex_plan.normalize_scene`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .vertex_plan import MesaOracleError, _bool, _check_keys, _enum, _floats, _matrix, _scalar, normalize_scene

_MAX_VIEWPORT = 32768
_MESH_KEYS = {"positions", "normals", "colors", "triangles", "file", "primitive"}
_CAMERA_KEYS = {"eye", "center", "up", "fovy", "near", "far"}
DEPTH_FORMATS = ("32F", "24")
# Fields the image oracle sets itself; the rest of the scene goes to the vertex oracle's checks.
_OWN_FIELDS = ("mesh", "camera", "modelview", "projection")


class MesaImageError(MesaOracleError):
    """The image oracle could not draw a scene (bad field, GL error, subprocess failure)."""


def _int(value: Any, path: str, lo: int, hi: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise MesaImageError(f"{path}: expected an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= int(value) <= hi:
        raise MesaImageError(f"{path}: {value!r} is outside [{lo}, {hi}]")
    return int(value)


def _viewport(value: Any) -> tuple[int, int]:
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise MesaImageError(f"viewport: expected [width, height], got {value!r}")
        return (_int(value[0], "viewport[0]", 1, _MAX_VIEWPORT), _int(value[1], "viewport[1]", 1, _MAX_VIEWPORT))
    d = _check_keys(value, {"width", "height"}, "viewport")
    return (_int(d.get("width", 64), "viewport.width", 1, _MAX_VIEWPORT),
            _int(d.get("height", 64), "viewport.height", 1, _MAX_VIEWPORT))


def look_at(eye, center, up) -> np.ndarray:
    """gluLookAt's matrix (row-major), float64: rotation rows side, up', -forward, then
    the translation by -eye (GLU: glMultMatrixf(rotation); glTranslated(-eye))."""
    eye, center, up = (np.asarray(v, np.float64) for v in (eye, center, up))
    f = center - eye
    f = f / np.linalg.norm(f)
    s = np.cross(f, up)
    s = s / np.linalg.norm(s)
    u = np.cross(s, f)
    rot = np.stack([s, u, -f])
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = -rot @ eye
    return m


def perspective(fovy: float, aspect: float, near: float, far: float) -> np.ndarray:
    """gluPerspective's matrix (row-major), float64, with GLU's formulas."""
    radians = fovy / 2 * math.pi / 180
    cotangent = math.cos(radians) / math.sin(radians)
    dz = far - near
    m = np.zeros((4, 4))
    m[0, 0] = cotangent / aspect
    m[1, 1] = cotangent
    m[2, 2] = -(far + near) / dz
    m[2, 3] = -2 * near * far / dz
    m[3, 2] = -1.0
    return m


def _camera(value: Any, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    d = _check_keys(value, _CAMERA_KEYS, "camera")
    eye = np.asarray(_floats(d.get("eye", [0, 0, 0]), 3, "camera.eye"))
    center = np.asarray(_floats(d.get("center", [0, 0, -1]), 3, "camera.center"))
    up = np.asarray(_floats(d.get("up", [0, 1, 0]), 3, "camera.up"))
    fovy = _scalar(d.get("fovy", 60.0), "camera.fovy")
    near = _scalar(d.get("near", 0.1), "camera.near")
    far = _scalar(d.get("far", 100.0), "camera.far")
    if not 0 < fovy < 180:
        raise MesaImageError(f"camera.fovy: {fovy!r} is not in (0, 180) degrees")
    if not near > 0:
        raise MesaImageError(f"camera.near: {near!r} must be > 0")
    if not (far > near and math.isfinite(far)):
        raise MesaImageError(f"camera.far: {far!r} must be finite and > near ({near!r})")
    f = center - eye
    if not np.linalg.norm(f) > 0:
        raise MesaImageError(f"camera.center: {center.tolist()} equals camera.eye")
    if not np.linalg.norm(np.cross(f / np.linalg.norm(f), up)) > 1e-12:
        raise MesaImageError(f"camera.up: {up.tolist()} is zero or parallel to the view direction")
    return look_at(eye, center, up), perspective(fovy, width / height, near, far)


def _mesh(mesh: Any) -> dict[str, np.ndarray]:
    if not isinstance(mesh, dict):
        raise MesaImageError("mesh: required, an object with positions and triangles")
    for k in ("primitive", "file"):
        if k in mesh:
            raise MesaImageError(
                f"mesh.{k}: not supported by the Mesa image oracle (it never builds or loads "
                "meshes); pass mesh.positions and mesh.triangles arrays instead")
    _check_keys(mesh, _MESH_KEYS, "mesh")
    if "positions" not in mesh or "triangles" not in mesh:
        raise MesaImageError("mesh: positions and triangles are required")
    pos = np.asarray(mesh["positions"], dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] not in (3, 4) or pos.shape[0] < 1:
        raise MesaImageError(f"mesh.positions: expected N x 3 or N x 4, got shape {pos.shape}")
    n = pos.shape[0]
    out = {"positions": pos}
    if mesh.get("normals") is not None:
        nrm = np.asarray(mesh["normals"], dtype=np.float64)
        if nrm.shape != (n, 3):
            raise MesaImageError(f"mesh.normals: expected {n} x 3, got shape {nrm.shape}")
        out["normals"] = nrm
    if mesh.get("colors") is not None:
        col = np.asarray(mesh["colors"], dtype=np.float64)
        if col.shape != (n, 4):
            raise MesaImageError(f"mesh.colors: expected {n} x 4, got shape {col.shape}")
        out["colors"] = col
    for name, arr in out.items():
        if not np.all(np.isfinite(arr)):
            raise MesaImageError(f"mesh.{name}: contains non-finite values")
    tri = np.asarray(mesh["triangles"])
    if tri.size == 0 and tri.ndim == 1:
        tri = np.zeros((0, 3), np.int64)  # JSON [] (no triangles: only the clear)
    if tri.ndim != 2 or tri.shape[1] != 3:
        raise MesaImageError(f"mesh.triangles: expected M x 3, got shape {tri.shape}")
    if tri.dtype.kind not in "iu":
        raise MesaImageError(f"mesh.triangles: expected integer indices, got dtype {tri.dtype}")
    if tri.size and (tri.min() < 0 or tri.max() >= n):
        raise MesaImageError(f"mesh.triangles: indices must be in [0, {n}), got [{tri.min()}, {tri.max()}]")
    out["triangles"] = tri.astype(np.uint32)
    return out


def normalize_image_scene(scene: dict) -> tuple[dict, dict[str, np.ndarray]]:
    """Check a scene; return (JSON plan for the child, mesh arrays)."""
    if not isinstance(scene, dict):
        raise MesaImageError(f"scene: expected an object, got {type(scene).__name__}")
    # Lighting state, checked and planned by the vertex oracle on a stand-in mesh (one
    # vertex in front of an identity modelview, so its helper geometry always exists).
    rest = {k: v for k, v in scene.items() if k not in _OWN_FIELDS}
    plan = normalize_scene({**rest, "mesh": {"positions": [[0.0, 0.0, -1.0]]}})
    for k in ("positions", "normals", "colors", "helpers"):
        plan.pop(k, None)

    arrays = _mesh(scene.get("mesh"))
    width, height = _viewport(scene.get("viewport", {"width": 64, "height": 64}))
    plan["width"], plan["height"] = width, height
    plan["clear_color"] = _floats(scene.get("clear_color", [0, 0, 0, 0]), 4, "clear_color")
    plan["current_color"] = _floats(scene.get("current_color", [1, 1, 1, 1]), 4, "current_color")
    if scene.get("camera") is not None:
        if "modelview" in scene or "projection" in scene:
            raise MesaImageError("camera: it is an error to give both camera and modelview/projection")
        mv, proj = _camera(scene["camera"], width, height)
    else:
        mv = _matrix(scene.get("modelview", np.eye(4)), "modelview")
        proj = _matrix(scene.get("projection", np.eye(4)), "projection")
    for name, m in (("modelview", mv), ("projection", proj)):
        if not np.all(np.isfinite(m)):
            raise MesaImageError(f"{name}: contains non-finite values")
    plan["draw_modelview"], plan["draw_projection"] = mv.tolist(), proj.tolist()
    plan["shade_model"] = _enum(scene.get("shade_model", "SMOOTH"), {"SMOOTH", "FLAT"}, "shade_model")
    plan["provoking_vertex"] = _enum(scene.get("provoking_vertex", "LAST"), {"LAST", "FIRST"}, "provoking_vertex")
    cull = scene.get("cull_face", {})
    _check_keys(cull, {"enabled", "mode"}, "cull_face")
    plan["cull_enabled"] = _bool(cull.get("enabled", False), "cull_face.enabled")
    plan["cull_mode"] = _enum(cull.get("mode", "BACK"), {"FRONT", "BACK", "FRONT_AND_BACK"}, "cull_face.mode")
    plan["front_face"] = _enum(scene.get("front_face", "CCW"), {"CCW", "CW"}, "front_face")
    plan["depth_test"] = _bool(scene.get("depth_test", True), "depth_test")
    plan["clamp_vertex_color"] = _bool(scene.get("clamp_vertex_color", True), "clamp_vertex_color")
    plan["clamp_fragment_color"] = _bool(scene.get("clamp_fragment_color", True), "clamp_fragment_color")
    plan["has_normals"] = "normals" in arrays
    plan["has_colors"] = "colors" in arrays
    plan["pos_size"] = int(arrays["positions"].shape[1])
    return plan, arrays
