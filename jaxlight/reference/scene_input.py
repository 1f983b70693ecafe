"""How the float64 reference reads a scene dict: OpenGL's defaults, the value checks, and
the resolved camera, materials, lights, positions and colours (plain Python and NumPy; it
does not import jaxlight). The equation itself is in :mod:`.equation`."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# ---------------------------------------------------------------------------------------
# OpenGL defaults (SPEC.md "State and defaults")
# ---------------------------------------------------------------------------------------

MATERIAL_DEFAULTS = {
    "ambient": (0.2, 0.2, 0.2, 1.0),
    "diffuse": (0.8, 0.8, 0.8, 1.0),
    "specular": (0.0, 0.0, 0.0, 1.0),
    "emission": (0.0, 0.0, 0.0, 1.0),
    "shininess": 0.0,
}

LIGHT_MODEL_DEFAULTS = {
    "ambient": (0.2, 0.2, 0.2, 1.0),
    "local_viewer": False,
    "two_side": False,
    "color_control": "SINGLE_COLOR",
}


def _light_defaults(index: int) -> dict[str, Any]:
    """GL defaults of light ``index``: light 0 has white diffuse and specular."""
    white_or_black = (1.0, 1.0, 1.0, 1.0) if index == 0 else (0.0, 0.0, 0.0, 1.0)
    return {
        "enabled": False,
        "ambient": (0.0, 0.0, 0.0, 1.0),
        "diffuse": white_or_black,
        "specular": white_or_black,
        "position": (0.0, 0.0, 1.0, 0.0),
        "spot_direction": (0.0, 0.0, -1.0),
        "spot_exponent": 0.0,
        "spot_cutoff": 180.0,
        "constant_attenuation": 1.0,
        "linear_attenuation": 0.0,
        "quadratic_attenuation": 0.0,
    }


FACES = ("FRONT", "BACK", "FRONT_AND_BACK")
COLOR_MATERIAL_MODES = ("EMISSION", "AMBIENT", "DIFFUSE", "SPECULAR", "AMBIENT_AND_DIFFUSE")
COLOR_CONTROLS = ("SINGLE_COLOR", "SEPARATE_SPECULAR_COLOR")

# ---------------------------------------------------------------------------------------
# Small parsing helpers (strict enough to catch obvious mistakes, not exhaustive)
# ---------------------------------------------------------------------------------------


def _enum(value: Any, allowed: tuple[str, ...], path: str) -> str:
    """Parse an enum string: optional GL_ prefix, any case."""
    if not isinstance(value, str):
        raise ValueError(f"{path}: expected one of {allowed}, got {value!r}")
    name = value.strip().upper()
    if name.startswith("GL_"):
        name = name[3:]
    if name not in allowed:
        raise ValueError(f"{path}: expected one of {allowed}, got {value!r}")
    return name


def _bool(value: Any, path: str) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise ValueError(f"{path}: expected a boolean, got {value!r}")


def _number(value: Any, path: str, lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise ValueError(f"{path}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{path}: expected a finite number, got {value!r}")
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        raise ValueError(f"{path}: {x} is outside [{lo}, {hi}]")
    return x


def _array(value: Any, shape: tuple[int | None, ...], path: str) -> np.ndarray:
    """A finite float64 array of the given shape (None = any length)."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not numeric: {exc}") from None
    if a.ndim != len(shape) or any(s is not None and s != t for s, t in zip(shape, a.shape)):
        want = "x".join("N" if s is None else str(s) for s in shape)
        raise ValueError(f"{path}: expected shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{path}: contains non-finite values")
    return a


def _dict(value: Any, path: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{path}: expected an object, got {type(value).__name__}")
    return value


# ---------------------------------------------------------------------------------------
# Scene resolution: defaults, enums, shapes
# ---------------------------------------------------------------------------------------


def _look_at(camera: dict) -> np.ndarray:
    """gluLookAt(eye, center, up) as a 4x4 row-major matrix (column vectors)."""
    eye = _array(camera.get("eye", (0.0, 0.0, 0.0)), (3,), "camera.eye")
    center = _array(camera.get("center", (0.0, 0.0, -1.0)), (3,), "camera.center")
    up = _array(camera.get("up", (0.0, 1.0, 0.0)), (3,), "camera.up")
    f = center - eye
    if np.linalg.norm(f) == 0:
        raise ValueError("camera: eye and center coincide")
    f = f / np.linalg.norm(f)
    s = np.cross(f, up)
    if np.linalg.norm(s) == 0:
        raise ValueError("camera.up: parallel to the viewing direction")
    s = s / np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def _modelview(scene: dict) -> np.ndarray:
    if "camera" in scene and scene["camera"] is not None:
        if "modelview" in scene or "projection" in scene:
            raise ValueError("camera: give either camera or modelview/projection, not both")
        return _look_at(_dict(scene["camera"], "camera"))
    return _array(scene.get("modelview", np.eye(4)), (4, 4), "modelview")


def _material_face(material: dict, face: str) -> dict[str, Any]:
    """The material of one face: defaults, then top-level keys, then the face's own."""
    merged = dict(MATERIAL_DEFAULTS)
    merged.update({k: v for k, v in material.items() if k not in ("front", "back")})
    merged.update(_dict(material.get(face.lower()), f"material.{face.lower()}"))
    out: dict[str, Any] = {}
    for key in ("ambient", "diffuse", "specular", "emission"):
        out[key] = _array(merged[key], (4,), f"material.{face.lower()}.{key}")
    out["shininess"] = _number(merged["shininess"], f"material.{face.lower()}.shininess", 0, 128)
    unknown = set(merged) - set(MATERIAL_DEFAULTS)
    if unknown:
        raise ValueError(f"material: unknown keys {sorted(unknown)}")
    return out


def _light(light: dict, index: int) -> dict[str, Any]:
    path = f"lights[{index}]"
    merged = _light_defaults(index)
    unknown = set(light) - set(merged)
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}")
    merged.update(light)
    out: dict[str, Any] = {"enabled": _bool(merged["enabled"], f"{path}.enabled")}
    for key in ("ambient", "diffuse", "specular", "position"):
        out[key] = _array(merged[key], (4,), f"{path}.{key}")
    out["spot_direction"] = _array(merged["spot_direction"], (3,), f"{path}.spot_direction")
    out["spot_exponent"] = _number(merged["spot_exponent"], f"{path}.spot_exponent", 0, 128)
    cutoff = _number(merged["spot_cutoff"], f"{path}.spot_cutoff")
    if not (0.0 <= cutoff <= 90.0 or cutoff == 180.0):
        raise ValueError(f"{path}.spot_cutoff: {cutoff} is not in [0, 90] and not 180")
    out["spot_cutoff"] = cutoff
    for key in ("constant_attenuation", "linear_attenuation", "quadratic_attenuation"):
        out[key] = _number(merged[key], f"{path}.{key}", 0, None)
    return out


def _positions(mesh: dict) -> np.ndarray:
    if "positions" not in mesh:
        raise ValueError("mesh.positions: required (mesh.file / mesh.primitive are not "
                         "supported by the reference)")
    p = np.asarray(mesh["positions"], dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (3, 4):
        raise ValueError(f"mesh.positions: expected N x 3 or N x 4, got {p.shape}")
    p = _array(p, (None, p.shape[1]), "mesh.positions")
    if p.shape[1] == 3:
        p = np.concatenate([p, np.ones((p.shape[0], 1))], axis=1)
    return p


def _current_colors(scene: dict, n_vertices: int) -> np.ndarray:
    """The current colour of every vertex: mesh.colors, else current_color (N x 4)."""
    mesh = _dict(scene.get("mesh"), "mesh")
    if mesh.get("colors") is not None:
        c = _array(mesh["colors"], (n_vertices, 4), "mesh.colors")
    else:
        c = np.tile(_array(scene.get("current_color", (1.0, 1.0, 1.0, 1.0)), (4,),
                           "current_color"), (n_vertices, 1))
    return c
