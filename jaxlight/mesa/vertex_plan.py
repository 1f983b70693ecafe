"""The vertex oracle's scene checks and plan (runs in the caller's process; no GL here).

:func:`normalize_scene` checks a scene dict in the JSON scene format and turns it into a plain,
explicit plan for the GL child (:mod:`.vertex_child`), including the helper geometry that
puts every vertex at a known corner of a small triangle (see :mod:`.vertex_oracle`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

_MAX_LIGHTS = 8


class MesaOracleError(RuntimeError):
    """The oracle could not evaluate a scene (bad field, GL error, subprocess failure)."""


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


def normalize_scene(scene: dict) -> dict:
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
