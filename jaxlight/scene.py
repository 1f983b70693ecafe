"""Scene files (JSON, ``SCENE_FORMAT.md``) to and from Python: state, mesh, camera, settings.

    scene = load_scene("teapot.json")          # or a dict in the same format
    m = scene.mesh
    shaded = shade_vertices(scene.state, m.positions, m.normals, m.colors,
                            modelview=scene.camera.modelview)
    save_scene(scene, "copy.json")

Reading is strict: JSON is parsed with :mod:`json` (never ``eval`` or pickle), the literals
``NaN``/``Infinity`` and duplicate keys are rejected, and an unknown field, a wrong type (a
string or a boolean where a number goes, a number where a boolean goes), a wrong shape or an
out-of-range value raises :class:`SceneError` naming the field path (``lights[2].spot_cutoff``,
``material.front.shininess``, ``mesh.triangles[5][1]``), the value and what is allowed.
Nothing is clamped or ignored. A missing field takes OpenGL's default.

Choices where ``SCENE_FORMAT.md`` is silent
-------------------------------------------
* ``lights``: the state always has ``max_lights`` lights (default 8; an integer in
  [1, 1024]); listed light i is GL_LIGHTi, the others keep OpenGL's initial values (light 0
  white, the rest black, all disabled). More listed lights than ``max_lights`` is an error.
* ``light_modelview`` applies to every field of a *listed* light, given or defaulted (as if
  each light's POSITION and SPOT_DIRECTION had been set, with their default values where the
  file gives none, under that matrix; this is what ``tests/reference.py`` does). Unlisted
  lights keep OpenGL's initial eye-space values. Any 4x4 is allowed, singular included.
* ``camera``: every key is optional: ``eye`` (0,0,0), ``center`` (0,0,-1), ``up`` (0,1,0),
  ``fovy`` 60 (in (0, 180)), ``near`` 0.1 (> 0), ``far`` 100 (> near). eye = center and an
  ``up`` parallel to the view direction are errors. The loaded scene keeps the two matrices
  only; saving writes ``modelview`` and ``projection``.
* The modelview's upper-left 3x3 must be invertible (condition number <= 1e12): the normal
  matrix is its inverse transpose. The projection may be any finite 4x4.
* ``viewport``: ``{"width": w, "height": h}`` (each optional, 64) or ``[w, h]``; integers in
  [1, 32768] (a float such as ``64.0`` is rejected).
* ``mesh``: ``positions`` and ``triangles`` (required together) with optional ``normals``
  and ``colors``, or ``file``, or ``primitive``: exactly one of the three, and nothing else
  beside ``file``/``primitive``. Positions need at least one vertex; ``triangles`` may be
  empty (``jaxlight shade`` needs none). Indices are JSON integers (``1.0`` is rejected).
  Arrays from the file are stored as numpy arrays of JAX's default float dtype (float32, or
  float64 under ``jax_enable_x64``) and int32 indices; ``mesh.file`` / ``mesh.primitive``
  give :mod:`jaxlight.mesh`'s float32 arrays. A missing ``normals`` becomes an explicit
  (0, 0, 1) array; a missing ``colors`` stays None.
* ``cull_face`` must be an object (``{"enabled": bool, "mode": ...}``, both optional).
* ``shading``: "PER_VERTEX" (default) or "PER_FRAGMENT", a render setting.
* Enum strings follow the state's rule: ``GL_`` prefix optional, any case, no whitespace.
* Python input (a dict) may hold numpy arrays wherever the JSON has a list of numbers.

Saving (:func:`save_scene`, :func:`scene_to_dict`)
--------------------------------------------------
Every field is written explicitly (its default too), except trailing lights that are at
their OpenGL initial values and ``max_lights`` when it is 8. The mesh is always written as
arrays (a ``mesh.file`` / ``mesh.primitive`` source is not remembered). The lights are in eye
space in the state; the file keeps the scene's ``light_modelview`` and the positions and spot
directions mapped back through its inverse, so a scene written with world-fixed lights stays
that way. Where ``light_modelview`` is numerically singular (no inverse), the file gets the
identity and the eye-space values instead. Floats are written as the shortest decimal that
reads back to the same float32 / float64 value, so ``load_scene(save_scene(s))`` equals ``s``
(bit for bit, except eye-space light positions under a non-identity ``light_modelview``,
which go through its inverse and back in float64 and agree to float rounding). Files are
written atomically (a temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import difflib
import json
import math
import os
import uuid
from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import transform
from .mesh import Mesh, load_mesh, primitive_from_spec
from .state import (
    COLOR_CONTROLS,
    COLOR_MATERIAL_MODES,
    FACES,
    MAX_LIGHTS,
    SHADE_MODELS,
    ColorMaterial,
    Light,
    LightingState,
    LightModel,
    Material,
    StateError,
    _bool,
    enum,
    validate,
)

__all__ = [
    "Camera",
    "RenderSettings",
    "Scene",
    "SceneError",
    "load_scene",
    "save_scene",
    "scene_from_dict",
    "scene_to_dict",
]

CULL_MODES = FACES
FRONT_FACES = ("CCW", "CW")
PROVOKING_VERTICES = ("LAST", "FIRST")
SHADINGS = ("PER_VERTEX", "PER_FRAGMENT")
MAX_LIGHTS_LIMIT = 1024
MAX_VIEWPORT = 32768
SINGULAR_CONDITION = 1e12


class SceneError(ValueError):
    """An invalid scene: names the field path, the value and what is allowed."""


# ---------------------------------------------------------------------------------------------
# The Python side


def _float_dtype():
    return jnp.result_type(float)


def _matrix(x):
    a = jnp.asarray(x, dtype=_float_dtype())
    if a.shape != (4, 4):
        raise StateError(f"expected a 4x4 matrix, got an array of shape {a.shape}")
    return a


def _size(what: str):
    def convert(value):
        if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
            if 1 <= int(value) <= MAX_VIEWPORT:
                return int(value)
        raise StateError(f"{what} = {value!r} is not allowed; allowed: an integer in [1, {MAX_VIEWPORT}]")

    return convert


def _rgba_tuple(value):
    t = tuple(float(v) for v in np.asarray(value, dtype=np.float64).reshape(-1))
    if len(t) != 4 or not all(math.isfinite(v) for v in t):
        raise StateError(f"clear_color = {value!r} is not allowed; allowed: 4 finite numbers")
    return t


class Camera(eqx.Module):
    """The matrices in effect when the mesh is drawn (row-major, column vectors:
    ``p_eye = modelview @ p``, ``p_clip = projection @ p_eye``) and the viewport size."""

    modelview: Float[Array, "4 4"] = eqx.field(converter=_matrix, default_factory=lambda: np.eye(4))
    projection: Float[Array, "4 4"] = eqx.field(converter=_matrix, default_factory=lambda: np.eye(4))
    width: int = eqx.field(static=True, converter=_size("viewport.width"), default=64)
    height: int = eqx.field(static=True, converter=_size("viewport.height"), default=64)


class RenderSettings(eqx.Module):
    """The rasterizer's switches, all static (hashable, usable as a jit static argument)."""

    clear_color: tuple[float, float, float, float] = eqx.field(
        static=True, converter=_rgba_tuple, default=(0.0, 0.0, 0.0, 0.0)
    )
    cull_face: bool = eqx.field(static=True, converter=_bool("cull_face.enabled"), default=False)
    cull_face_mode: str = eqx.field(
        static=True, converter=enum(CULL_MODES, "cull_face.mode"), default="BACK"
    )
    front_face: str = eqx.field(static=True, converter=enum(FRONT_FACES, "front_face"), default="CCW")
    depth_test: bool = eqx.field(static=True, converter=_bool("depth_test"), default=True)
    provoking_vertex: str = eqx.field(
        static=True, converter=enum(PROVOKING_VERTICES, "provoking_vertex"), default="LAST"
    )
    clamp_fragment_color: bool = eqx.field(
        static=True, converter=_bool("clamp_fragment_color"), default=True
    )
    shading: str = eqx.field(static=True, converter=enum(SHADINGS, "shading"), default="PER_VERTEX")


class Scene(eqx.Module):
    """One draw call: lighting state (eye space), mesh, camera and render settings.

    ``light_modelview`` (float64 numpy 4x4) is the matrix the file's lights were given under;
    the state already holds them in eye space, and it is kept only so that
    :func:`save_scene` can write the lights back in the file's frame.
    """

    state: LightingState
    mesh: Mesh
    camera: Camera = eqx.field(default_factory=Camera)
    settings: RenderSettings = eqx.field(default_factory=RenderSettings)
    light_modelview: np.ndarray = eqx.field(
        converter=lambda m: np.asarray(m, dtype=np.float64), default_factory=lambda: np.eye(4)
    )
    name: str = eqx.field(static=True, default="")
    description: str = eqx.field(static=True, default="")


# ---------------------------------------------------------------------------------------------
# Strict readers. Each takes the value and its path and returns the parsed value or raises.


def _show(value) -> str:
    """The value as the user wrote it (JSON spelling where possible), shortened."""
    if isinstance(value, np.ndarray):
        text = f"array of shape {value.shape}" if value.size > 16 else json.dumps(value.tolist())
    else:
        try:
            text = json.dumps(value, allow_nan=True, default=repr)
        except (TypeError, ValueError):
            text = repr(value)
    return text if len(text) <= 80 else text[:72] + " ...]"


def _kind(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if value is None:
        return "null"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, (list, tuple, np.ndarray)):
        return "a list"
    if isinstance(value, (int, np.integer)):
        return "an integer"
    if isinstance(value, (float, np.floating)):
        return "a number"
    return f"a {type(value).__name__}"


def _fail(path: str, value, problem: str, allowed: str):
    raise SceneError(f"{path} = {_show(value)} {problem}; allowed: {allowed}")


def _plain(value):
    """A JAX array (in Python input) as numpy, a 0-d array as its scalar; the rest as it is."""
    if isinstance(value, jax.Array):
        value = np.asarray(value)
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    return value


def _is_number(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _number(value, path: str, allowed: str = "a finite number", check: Callable[[float], bool] | None = None) -> float:
    value = _plain(value)
    if not _is_number(value):
        _fail(path, value, f"is {_kind(value)}", allowed)
    x = float(value)
    if not math.isfinite(x):
        _fail(path, value, "is not finite", allowed)
    if check is not None and not check(x):
        _fail(path, value, "is out of range", allowed)
    return x


def _integer(value, path: str, lo: int, hi: int) -> int:
    allowed = f"an integer in [{lo}, {hi}]"
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        _fail(path, value, f"is {_kind(value)}", allowed)
    if not lo <= int(value) <= hi:
        _fail(path, value, "is out of range", allowed)
    return int(value)


def _boolean(value, path: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        _fail(path, value, f"is {_kind(value)}", "true or false")
    return bool(value)


def _enum(value, path: str, allowed: tuple[str, ...]) -> str:
    text = ", ".join(f'"{a}"' for a in allowed) + ' (any case, "GL_" prefix optional)'
    if not isinstance(value, str):
        _fail(path, value, f"is {_kind(value)}", text)
    name = value.upper()
    if name.startswith("GL_"):
        name = name[3:]
    if name not in allowed:
        _fail(path, value, "is not one of them", text)
    return name


def _string(value, path: str) -> str:
    if not isinstance(value, str):
        _fail(path, value, f"is {_kind(value)}", "a string")
    return value


def _object(value, path: str, allowed_keys) -> dict:
    if not isinstance(value, dict):
        _fail(path, value, f"is {_kind(value)}", "an object")
    for key in value:
        if key not in allowed_keys:
            where = f"{path}.{key}" if path else str(key)
            close = difflib.get_close_matches(str(key), list(allowed_keys), n=1)
            hint = f' (did you mean "{close[0]}"?)' if close else ""
            raise SceneError(f"{where}: unknown field{hint}; allowed: {', '.join(allowed_keys)}")
    return value


def _vector(value, path: str, n: int, what: str = "finite numbers") -> np.ndarray:
    value = _plain(value)
    allowed = f"a list of {n} {what}"
    if isinstance(value, np.ndarray) and value.ndim == 1:
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        _fail(path, value, f"is {_kind(value)}", allowed)
    if len(value) != n:
        _fail(path, value, f"has {len(value)} components", allowed)
    return np.array([_number(x, f"{path}[{k}]", allowed) for k, x in enumerate(value)])


def _matrix4(value, path: str) -> np.ndarray:
    value = _plain(value)
    allowed = "a 4x4 matrix of finite numbers, row-major (a list of 4 rows of 4)"
    if isinstance(value, np.ndarray) and value.ndim == 2:
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        _fail(path, value, f"is {_kind(value)}", allowed)
    if len(value) != 4:
        _fail(path, value, f"has {len(value)} rows", allowed)
    return np.stack([_vector(row, f"{path}[{i}]", 4) for i, row in enumerate(value)])


_NUMBER_TYPES = (int, float)


def _table(value, path: str, widths: tuple[int, ...], rows: int | None = None) -> np.ndarray:
    """An R x C table of finite numbers (C in ``widths``; R = ``rows`` when given), float64."""
    value = _plain(value)
    width_text = " or ".join(str(w) for w in widths)
    allowed = f"{rows if rows is not None else 'N'} x {width_text} finite numbers"
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf" or value.ndim != 2 or value.shape[1] not in widths or (
            rows is not None and value.shape[0] != rows
        ):
            _fail(path, value, f"is an array of dtype {value.dtype} and shape {value.shape}", allowed)
        a = value.astype(np.float64)
        bad = np.argwhere(~np.isfinite(a))
        if len(bad):
            i, j = bad[0]
            _fail(f"{path}[{i}][{j}]", a[i, j].item(), "is not finite", allowed)
        return a
    if not isinstance(value, (list, tuple)):
        _fail(path, value, f"is {_kind(value)}", allowed)
    if rows is not None and len(value) != rows:
        _fail(path, value, f"has {len(value)} rows", allowed)
    width = None
    for i, row in enumerate(value):
        if isinstance(row, np.ndarray):
            row = row.tolist()
        if not isinstance(row, (list, tuple)):
            _fail(f"{path}[{i}]", row, f"is {_kind(row)}", f"a list of {width or width_text} numbers")
        if width is None:
            if len(row) not in widths:
                _fail(f"{path}[{i}]", row, f"has {len(row)} components", f"{width_text} numbers per row")
            width = len(row)
        elif len(row) != width:
            _fail(f"{path}[{i}]", row, f"has {len(row)} components", f"{width} numbers, as in {path}[0]")
        if not all(type(x) in _NUMBER_TYPES for x in row):
            for j, x in enumerate(row):
                _number(x, f"{path}[{i}][{j}]", allowed)
    a = np.array(value, dtype=np.float64).reshape(len(value), width or widths[0])
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        i, j = bad[0]
        _fail(f"{path}[{i}][{j}]", value[i][j], "is not finite", allowed)
    return a


def _indices(value, path: str, n: int) -> np.ndarray:
    """M x 3 vertex indices, each an integer in [0, n), as int32."""
    value = _plain(value)
    allowed = f"M x 3 integer vertex indices, each in [0, {n})"
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iu" or value.ndim != 2 or value.shape[1] != 3:
            _fail(path, value, f"is an array of dtype {value.dtype} and shape {value.shape}", allowed)
        bad = np.argwhere((value < 0) | (value >= n))
        if len(bad):
            i, j = bad[0]
            _fail(f"{path}[{i}][{j}]", value[i, j].item(), "is out of range", allowed)
        return value.astype(np.int32)
    if not isinstance(value, (list, tuple)):
        _fail(path, value, f"is {_kind(value)}", allowed)
    for i, row in enumerate(value):
        if isinstance(row, np.ndarray):
            row = row.tolist()
        if not isinstance(row, (list, tuple)):
            _fail(f"{path}[{i}]", row, f"is {_kind(row)}", "a list of 3 vertex indices")
        if len(row) != 3:
            _fail(f"{path}[{i}]", row, f"has {len(row)} components", "3 vertex indices (GL_TRIANGLES)")
        for j, x in enumerate(row):
            if type(x) is not int or not 0 <= x < n:
                if not isinstance(x, (int, np.integer)) or isinstance(x, (bool, np.bool_)):
                    _fail(f"{path}[{i}][{j}]", x, f"is {_kind(x)}", allowed)
                if not 0 <= x < n:
                    _fail(f"{path}[{i}][{j}]", x, "is out of range", allowed)
    return np.array(value, dtype=np.int32).reshape(len(value), 3)


def _get(d: dict, key: str, default):
    return d[key] if key in d else default


# ---------------------------------------------------------------------------------------------
# Scene sections

_TOP_LEVEL = (
    "name",
    "description",
    "viewport",
    "clear_color",
    "projection",
    "modelview",
    "camera",
    "light_modelview",
    "mesh",
    "current_color",
    "lighting",
    "lights",
    "max_lights",
    "material",
    "light_model",
    "color_material",
    "shade_model",
    "provoking_vertex",
    "normalize",
    "rescale_normal",
    "cull_face",
    "front_face",
    "depth_test",
    "clamp_vertex_color",
    "clamp_fragment_color",
    "shading",
)
_LIGHT_COLORS = ("ambient", "diffuse", "specular")
_LIGHT_KEYS = (
    "enabled",
    "ambient",
    "diffuse",
    "specular",
    "position",
    "spot_direction",
    "spot_exponent",
    "spot_cutoff",
    "constant_attenuation",
    "linear_attenuation",
    "quadratic_attenuation",
)
_MATERIAL_KEYS = ("ambient", "diffuse", "specular", "emission", "shininess")
_LIGHT_MODEL_KEYS = ("ambient", "local_viewer", "two_side", "color_control")
_COLOR_MATERIAL_KEYS = ("enabled", "face", "mode")
_CAMERA_KEYS = ("eye", "center", "up", "fovy", "near", "far")
_MESH_KEYS = ("positions", "normals", "colors", "triangles", "file", "primitive")
_SPOT_EXPONENT = "a number in [0, 128]"
_CUTOFF = "a number in [0, 90] or exactly 180"
_ATTENUATION = "a finite number >= 0"


def _light(value, i: int, light_modelview: np.ndarray) -> Light:
    p = f"lights[{i}]"
    d = _object(value, p, _LIGHT_KEYS)
    kw: dict[str, Any] = {}
    if "enabled" in d:
        kw["enabled"] = _boolean(d["enabled"], f"{p}.enabled")
    for name in _LIGHT_COLORS:
        if name in d:
            kw[name] = _vector(d[name], f"{p}.{name}", 4)
    position = _vector(_get(d, "position", (0.0, 0.0, 1.0, 0.0)), f"{p}.position", 4)
    direction = _vector(_get(d, "spot_direction", (0.0, 0.0, -1.0)), f"{p}.spot_direction", 3)
    kw["position"] = light_modelview @ position
    kw["spot_direction"] = light_modelview[:3, :3] @ direction
    if "spot_exponent" in d:
        kw["spot_exponent"] = _number(d["spot_exponent"], f"{p}.spot_exponent", _SPOT_EXPONENT, lambda x: 0 <= x <= 128)
    if "spot_cutoff" in d:
        kw["spot_cutoff"] = _number(d["spot_cutoff"], f"{p}.spot_cutoff", _CUTOFF, lambda x: 0 <= x <= 90 or x == 180)
    for name in ("constant_attenuation", "linear_attenuation", "quadratic_attenuation"):
        if name in d:
            kw[name] = _number(d[name], f"{p}.{name}", _ATTENUATION, lambda x: x >= 0)
    return Light.default(i, **kw)


def _material_face(values: dict, path: str) -> dict:
    out = {}
    for name in ("ambient", "diffuse", "specular", "emission"):
        if name in values:
            out[name] = _vector(values[name], f"{path}.{name}", 4)
    if "shininess" in values:
        out["shininess"] = _number(values["shininess"], f"{path}.shininess", "a number in [0, 128]", lambda x: 0 <= x <= 128)
    return out


def _materials(value) -> tuple[Material, Material]:
    d = _object(value, "material", _MATERIAL_KEYS + ("front", "back"))
    both = _material_face(d, "material")
    faces = []
    for face in ("front", "back"):
        own = _material_face(_object(d[face], f"material.{face}", _MATERIAL_KEYS), f"material.{face}") if face in d else {}
        faces.append(Material(**{**both, **own}))
    return faces[0], faces[1]


def _light_model(value) -> LightModel:
    d = _object(value, "light_model", _LIGHT_MODEL_KEYS)
    kw: dict[str, Any] = {}
    if "ambient" in d:
        kw["ambient"] = _vector(d["ambient"], "light_model.ambient", 4)
    for name in ("local_viewer", "two_side"):
        if name in d:
            kw[name] = _boolean(d[name], f"light_model.{name}")
    if "color_control" in d:
        kw["color_control"] = _enum(d["color_control"], "light_model.color_control", COLOR_CONTROLS)
    return LightModel(**kw)


def _color_material(value) -> ColorMaterial:
    d = _object(value, "color_material", _COLOR_MATERIAL_KEYS)
    kw: dict[str, Any] = {}
    if "enabled" in d:
        kw["enabled"] = _boolean(d["enabled"], "color_material.enabled")
    if "face" in d:
        kw["face"] = _enum(d["face"], "color_material.face", FACES)
    if "mode" in d:
        kw["mode"] = _enum(d["mode"], "color_material.mode", COLOR_MATERIAL_MODES)
    return ColorMaterial(**kw)


def _viewport(value) -> tuple[int, int]:
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            _fail("viewport", value, f"has {len(value)} components", '[width, height] or {"width": w, "height": h}')
        w, h = value
        return (_integer(w, "viewport[0]", 1, MAX_VIEWPORT), _integer(h, "viewport[1]", 1, MAX_VIEWPORT))
    if not isinstance(value, dict):
        _fail("viewport", value, f"is {_kind(value)}", '[width, height] or {"width": w, "height": h}')
    d = _object(value, "viewport", ("width", "height"))
    return (
        _integer(_get(d, "width", 64), "viewport.width", 1, MAX_VIEWPORT),
        _integer(_get(d, "height", 64), "viewport.height", 1, MAX_VIEWPORT),
    )


def _camera_matrices(value, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    d = _object(value, "camera", _CAMERA_KEYS)
    eye = _vector(_get(d, "eye", (0.0, 0.0, 0.0)), "camera.eye", 3)
    center = _vector(_get(d, "center", (0.0, 0.0, -1.0)), "camera.center", 3)
    up = _vector(_get(d, "up", (0.0, 1.0, 0.0)), "camera.up", 3)
    fovy = _number(_get(d, "fovy", 60.0), "camera.fovy", "degrees in (0, 180)", lambda x: 0 < x < 180)
    near = _number(_get(d, "near", 0.1), "camera.near", "a number > 0", lambda x: x > 0)
    far = _number(_get(d, "far", 100.0), "camera.far", f"a finite number > near ({near:g})", lambda x: x > near)
    f = center - eye
    if not np.linalg.norm(f) > 0:
        _fail("camera.center", center.tolist(), "equals camera.eye", "a point other than the eye")
    if not np.linalg.norm(np.cross(f / np.linalg.norm(f), up)) > 1e-12:
        _fail("camera.up", up.tolist(), "is zero or parallel to the view direction (center - eye)", "a vector not parallel to it")
    modelview = np.asarray(transform.look_at(eye, center, up), dtype=np.float64)
    projection = np.asarray(transform.perspective(fovy, width / height, near, far), dtype=np.float64)
    return modelview, projection


def _check_modelview(m: np.ndarray):
    cond = np.linalg.cond(m[:3, :3])
    if not (np.isfinite(cond) and cond <= SINGULAR_CONDITION):
        _fail(
            "modelview",
            m.tolist(),
            "is singular (its upper-left 3x3 has no inverse, which the normal matrix needs)",
            "a matrix whose upper-left 3x3 is invertible",
        )


def _mesh(value, base_dir: str) -> Mesh:
    d = _object(value, "mesh", _MESH_KEYS)
    sources = [k for k in ("file", "primitive") if k in d] + (["positions"] if any(k in d for k in ("positions", "normals", "colors", "triangles")) else [])
    if len(sources) != 1:
        given = ", ".join(f"mesh.{k}" for k in _MESH_KEYS if k in d) or "none"
        raise SceneError(
            f"mesh: {len(sources)} mesh sources given ({given}); allowed: exactly one of "
            "mesh.positions + mesh.triangles (with optional normals and colors), mesh.file or mesh.primitive"
        )
    if "file" in d:
        name = _string(d["file"], "mesh.file")
        path = os.path.join(base_dir, name)
        try:
            return load_mesh(path)
        except (OSError, ValueError) as e:
            raise SceneError(f"mesh.file = {_show(name)}: {e}") from None
    if "primitive" in d:
        try:
            return primitive_from_spec(d["primitive"], "mesh.primitive")
        except ValueError as e:
            raise SceneError(str(e)) from None
    for key in ("positions", "triangles"):
        if key not in d:
            raise SceneError(f"mesh.{key}: missing; allowed: mesh arrays need both mesh.positions and mesh.triangles")
    dtype = _float_dtype()
    positions = _table(d["positions"], "mesh.positions", (3, 4))
    n = len(positions)
    if n == 0:
        _fail("mesh.positions", d["positions"], "has no vertices", "N x 3 or N x 4 finite numbers, N >= 1")
    if "normals" in d:
        normals = _table(d["normals"], "mesh.normals", (3,), rows=n)
    else:
        normals = np.tile([0.0, 0.0, 1.0], (n, 1))
    colors = _table(d["colors"], "mesh.colors", (4,), rows=n).astype(dtype) if "colors" in d else None
    triangles = _indices(d["triangles"], "mesh.triangles", n)
    return Mesh(positions.astype(dtype), normals.astype(dtype), triangles, colors)


def scene_from_dict(data: dict, base_dir: str | os.PathLike | None = None) -> Scene:
    """Build a :class:`Scene` from a dict in the scene format. ``mesh.file`` is relative to
    ``base_dir`` (default: the current directory)."""
    if not isinstance(data, dict):
        raise SceneError(f"the scene is {_kind(data)}; allowed: a JSON object")
    d = _object(data, "", _TOP_LEVEL)
    base_dir = os.fspath(base_dir) if base_dir is not None else os.getcwd()
    if "mesh" not in d:
        raise SceneError("mesh: missing; allowed: an object with positions + triangles, file or primitive")

    name = _string(_get(d, "name", ""), "name")
    description = _string(_get(d, "description", ""), "description")
    width, height = _viewport(d["viewport"]) if "viewport" in d else (64, 64)

    if "camera" in d:
        both = [k for k in ("modelview", "projection") if k in d]
        if both:
            raise SceneError(
                f"camera: given together with {' and '.join(both)}; allowed: either camera or "
                "modelview/projection, not both"
            )
        modelview, projection = _camera_matrices(d["camera"], width, height)
    else:
        modelview = _matrix4(d["modelview"], "modelview") if "modelview" in d else np.eye(4)
        projection = _matrix4(d["projection"], "projection") if "projection" in d else np.eye(4)
    _check_modelview(modelview)
    light_modelview = _matrix4(d["light_modelview"], "light_modelview") if "light_modelview" in d else np.eye(4)

    max_lights = _integer(d["max_lights"], "max_lights", 1, MAX_LIGHTS_LIMIT) if "max_lights" in d else MAX_LIGHTS
    lights_in = _get(d, "lights", [])
    if not isinstance(lights_in, (list, tuple)):
        _fail("lights", lights_in, f"is {_kind(lights_in)}", "a list of light objects")
    if len(lights_in) > max_lights:
        raise SceneError(
            f"lights: {len(lights_in)} lights given; allowed: at most max_lights = {max_lights} "
            "(set max_lights to raise it)"
        )
    lights = [_light(v, i, light_modelview) for i, v in enumerate(lights_in)]
    lights += [Light.default(i) for i in range(len(lights), max_lights)]

    front, back = _materials(d["material"]) if "material" in d else (Material(), Material())
    flags = {
        name: _boolean(d[name], name)
        for name in ("lighting", "normalize", "rescale_normal", "clamp_vertex_color")
        if name in d
    }
    state = LightingState(
        lights=tuple(lights),
        front=front,
        back=back,
        light_model=_light_model(d["light_model"]) if "light_model" in d else LightModel(),
        color_material=_color_material(d["color_material"]) if "color_material" in d else ColorMaterial(),
        current_color=_vector(d["current_color"], "current_color", 4) if "current_color" in d else (1.0, 1.0, 1.0, 1.0),
        shade_model=_enum(d["shade_model"], "shade_model", SHADE_MODELS) if "shade_model" in d else "SMOOTH",
        **flags,
    )
    try:
        validate(state)
    except StateError as e:  # every range is checked above; this is a safety net
        raise SceneError(str(e)) from None

    settings: dict[str, Any] = {}
    if "clear_color" in d:
        settings["clear_color"] = tuple(_vector(d["clear_color"], "clear_color", 4).tolist())
    if "cull_face" in d:
        cf = _object(d["cull_face"], "cull_face", ("enabled", "mode"))
        if "enabled" in cf:
            settings["cull_face"] = _boolean(cf["enabled"], "cull_face.enabled")
        if "mode" in cf:
            settings["cull_face_mode"] = _enum(cf["mode"], "cull_face.mode", CULL_MODES)
    for key, allowed in (("front_face", FRONT_FACES), ("provoking_vertex", PROVOKING_VERTICES), ("shading", SHADINGS)):
        if key in d:
            settings[key] = _enum(d[key], key, allowed)
    for key in ("depth_test", "clamp_fragment_color"):
        if key in d:
            settings[key] = _boolean(d[key], key)

    return Scene(
        state=state,
        mesh=_mesh(d["mesh"], base_dir),
        camera=Camera(modelview=modelview, projection=projection, width=width, height=height),
        settings=RenderSettings(**settings),
        light_modelview=light_modelview,
        name=name,
        description=description,
    )


def _reject_constant(name: str):
    raise SceneError(f"{name} is not allowed in a scene file; allowed: finite numbers")


def _unique_keys(pairs):
    out = {}
    for key, value in pairs:
        if key in out:
            raise SceneError(f"{key}: the field is given twice in one object; allowed: each field once")
        out[key] = value
    return out


def load_scene(source: str | os.PathLike | dict) -> Scene:
    """Read a scene from a JSON file (path) or from a dict in the same format.

    ``mesh.file`` is relative to the scene file's folder (to the current directory for a
    dict). Raises :class:`SceneError` for anything the format does not allow, and
    ``OSError`` when the file cannot be read.
    """
    if isinstance(source, dict):
        return scene_from_dict(source)
    path = os.fspath(source)
    with open(path, encoding="utf-8") as f:
        text = f.read()
    try:
        data = json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as e:
        raise SceneError(f"{path}: not valid JSON: {e}") from None
    except SceneError as e:
        raise SceneError(f"{path}: {e}") from None
    return scene_from_dict(data, base_dir=os.path.dirname(os.path.abspath(path)))


# ---------------------------------------------------------------------------------------------
# Writing


def _lists(x):
    """A numpy/JAX array as nested lists of the shortest decimals that read back exactly."""
    a = np.asarray(x)
    if a.dtype.kind in "iub":
        return a.tolist()
    if a.dtype == np.float32:
        flat = np.array(list(map(float, a.reshape(-1).astype(str))), dtype=object)
        return flat.reshape(a.shape).tolist()
    return a.astype(np.float64).tolist()


def _light_is_initial(light: Light, i: int) -> bool:
    initial = Light.default(i)
    return light.enabled == initial.enabled and all(
        np.array_equal(np.asarray(getattr(light, k)), np.asarray(getattr(initial, k))) for k in _LIGHT_KEYS[1:]
    )


def _light_frame(light_modelview: np.ndarray) -> np.ndarray | None:
    """The inverse of ``light_modelview``; None for the identity or a singular matrix."""
    if np.array_equal(light_modelview, np.eye(4)):
        return None
    cond = np.linalg.cond(light_modelview)
    if not (np.isfinite(cond) and cond <= SINGULAR_CONDITION and np.linalg.cond(light_modelview[:3, :3]) <= SINGULAR_CONDITION):
        return None
    return np.linalg.inv(light_modelview)


def scene_to_dict(scene: Scene) -> dict:
    """The scene as a dict in the scene format (plain Python lists, numbers, strings, bools),
    ready for ``json.dump``; :func:`load_scene` reads it back to an equal scene."""
    s, st = scene.settings, scene.state
    lm = np.asarray(scene.light_modelview, dtype=np.float64)
    inverse = _light_frame(lm)
    if inverse is None:
        lm = np.eye(4)

    lights = []
    count = len(st.lights)
    while count and _light_is_initial(st.lights[count - 1], count - 1):
        count -= 1
    for light in st.lights[:count]:
        out: dict[str, Any] = {"enabled": light.enabled}
        for name in _LIGHT_COLORS:
            out[name] = _lists(getattr(light, name))
        position = np.asarray(light.position)
        direction = np.asarray(light.spot_direction)
        if inverse is None:
            out["position"], out["spot_direction"] = _lists(position), _lists(direction)
        else:
            out["position"] = (inverse @ position.astype(np.float64)).tolist()
            out["spot_direction"] = (inverse[:3, :3] @ direction.astype(np.float64)).tolist()
        for name in _LIGHT_KEYS[6:]:
            out[name] = _lists(getattr(light, name))
        lights.append(out)

    faces = {}
    for face in ("front", "back"):
        m = getattr(st, face)
        faces[face] = {name: _lists(getattr(m, name)) for name in _MATERIAL_KEYS}
    common = {k: v for k, v in faces["front"].items() if faces["back"][k] == v}
    material: dict[str, Any] = dict(common)
    for face in ("front", "back"):
        own = {k: v for k, v in faces[face].items() if k not in common}
        if own:
            material[face] = own

    mesh = scene.mesh
    mesh_out: dict[str, Any] = {
        "positions": _lists(mesh.positions),
        "normals": _lists(mesh.normals),
        "triangles": _lists(np.asarray(mesh.triangles).reshape(-1, 3)),
    }
    if mesh.colors is not None:
        mesh_out["colors"] = _lists(mesh.colors)

    out: dict[str, Any] = {
        "name": scene.name,
        "description": scene.description,
        "viewport": {"width": scene.camera.width, "height": scene.camera.height},
        "clear_color": list(s.clear_color),
        "projection": _lists(scene.camera.projection),
        "modelview": _lists(scene.camera.modelview),
        "light_modelview": lm.tolist(),
        "current_color": _lists(st.current_color),
        "lighting": st.lighting,
    }
    if len(st.lights) != MAX_LIGHTS:
        out["max_lights"] = len(st.lights)
    out.update(
        {
            "lights": lights,
            "material": material,
            "light_model": {
                "ambient": _lists(st.light_model.ambient),
                "local_viewer": st.light_model.local_viewer,
                "two_side": st.light_model.two_side,
                "color_control": st.light_model.color_control,
            },
            "color_material": {
                "enabled": st.color_material.enabled,
                "face": st.color_material.face,
                "mode": st.color_material.mode,
            },
            "shade_model": st.shade_model,
            "provoking_vertex": s.provoking_vertex,
            "normalize": st.normalize,
            "rescale_normal": st.rescale_normal,
            "cull_face": {"enabled": s.cull_face, "mode": s.cull_face_mode},
            "front_face": s.front_face,
            "depth_test": s.depth_test,
            "clamp_vertex_color": st.clamp_vertex_color,
            "clamp_fragment_color": s.clamp_fragment_color,
            "shading": s.shading,
            "mesh": mesh_out,
        }
    )
    return out


def _dumps(value, indent: str = "") -> str:
    """JSON with objects spread over lines and every list of scalars on one line."""
    inner = indent + "  "
    if isinstance(value, dict):
        if not value:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {_dumps(v, inner)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    compact = lambda v: json.dumps(v, allow_nan=False, separators=(", ", ": "))  # noqa: E731
    if isinstance(value, list) and value and all(type(row) is list for row in value) and not any(
        isinstance(x, (list, dict, str)) for row in value for x in row
    ):  # a table of numbers: one C-encoded string, one row per line
        return "[\n" + inner + compact(value)[1:-1].replace("], [", "],\n" + inner + "[") + "\n" + indent + "]"
    if isinstance(value, list) and any(isinstance(v, (list, dict)) for v in value):
        return "[\n" + ",\n".join(inner + _dumps(v, inner) for v in value) + "\n" + indent + "]"
    return compact(value)


def atomic_write(writers: dict[str | os.PathLike, Callable[[Any], None]], binary: bool = True) -> None:
    """Write files atomically: ``write(f)`` for every ``path -> write`` on a temporary file
    beside ``path``; when all are complete they are moved into place with ``os.replace``.
    Readers see the old file or the whole new one; on a failure no temporary file is left
    and no target is touched."""
    staged = []
    try:
        for path, write in writers.items():
            path = os.fspath(path)
            directory = os.path.dirname(os.path.abspath(path))
            tmp = os.path.join(directory, f".{os.path.basename(path)}.{uuid.uuid4().hex}.tmp")
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
            staged.append((tmp, path))
            with os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8") as f:
                write(f)
                f.flush()
                os.fsync(f.fileno())
        for tmp, path in staged:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in staged:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        raise


def save_scene(scene: Scene, path: str | os.PathLike) -> None:
    """Write ``scene`` as a JSON scene file, atomically (see the module docstring for how the
    lights and the mesh are written)."""
    try:
        text = _dumps(scene_to_dict(scene)) + "\n"
    except ValueError as e:  # allow_nan=False: a NaN or infinity in the state or the mesh
        raise SceneError(f"the scene holds a value JSON cannot represent: {e}") from None
    atomic_write({path: lambda f: f.write(text)}, binary=False)
