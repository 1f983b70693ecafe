"""Scene files and dicts to a :class:`~jaxlight.scene.Scene`: the sections,
:func:`scene_from_dict` and :func:`load_scene`.

Choices where ``SCENE_FORMAT.md`` is silent
-------------------------------------------
* ``lights``: the state always has ``max_lights`` lights (default 8; an integer in
  [1, 1024]); listed light i is GL_LIGHTi, the others keep OpenGL's initial values (light 0
  white, the rest black, all disabled). More listed lights than ``max_lights`` is an error.
* ``light_modelview`` applies to every field of a *listed* light, given or defaulted (as if
  each light's POSITION and SPOT_DIRECTION had been set, with their default values where the
  file gives none, under that matrix; this is what :mod:`jaxlight.reference` does). Unlisted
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
* Every number must be finite in the working float type (float32 unless ``jax_enable_x64``):
  ``1e39`` is refused at its field rather than stored as inf. Colours whose products or
  (with ``clamp_vertex_color`` false) whose sum in the equation would overflow it are
  refused too, naming the fields (:mod:`.overflow`).
* ``mesh.file`` must lie in the scene file's folder, symlinks resolved, unless the caller
  opts in (``allow_outside``); the sizes of everything are bounded by :mod:`jaxlight.limits`
  (a primitive's vertex and triangle counts before it is built, the viewport's pixels).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from .. import limits, transform
from ..files import read_regular_file
from ..mesh import Mesh, load_mesh, primitive_from_spec
from .source import source_of
from ..state import (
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
    validate,
)
from .pytrees import (
    CULL_MODES,
    FRONT_FACES,
    MAX_VIEWPORT,
    PROVOKING_VERTICES,
    SHADINGS,
    Camera,
    RenderSettings,
    Scene,
    _float_dtype,
)
from .json_text import parse_json_bytes
from .overflow import check_colour_range, check_distances
from .readers import (
    SceneError,
    _boolean,
    _enum,
    _fail,
    _get,
    _indices,
    _integer,
    _kind,
    _matrix4,
    _number,
    _object,
    _show,
    _string,
    _table,
    _vector,
)

MAX_LIGHTS_LIMIT = limits.LIGHTS
SINGULAR_CONDITION = 1e12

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


def _check_pixels(width: int, height: int):
    if width * height > limits.VIEWPORT_PIXELS:
        raise SceneError(
            f"viewport = [{width}, {height}] has {width * height} pixels; allowed: at most "
            f"{limits.VIEWPORT_PIXELS} (jaxlight.limits.VIEWPORT_PIXELS, e.g. 8192 x 4096)"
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


def _inside(path: str, folder: str) -> bool:
    return os.path.commonpath([path, folder]) == folder


def _mesh_path(name: str, base_dir: str, allow_outside: bool) -> str:
    """The path of ``mesh.file``: relative to ``base_dir``; unless ``allow_outside``, its real
    path (symlinks resolved) must lie inside ``base_dir``'s real path."""
    path = os.path.join(base_dir, name)
    if allow_outside:
        return path
    real, folder = os.path.realpath(path), os.path.realpath(base_dir)
    if not _inside(real, folder):
        escapes = os.path.normpath(name).split(os.sep)[0] == os.pardir
        how = "an absolute path" if os.path.isabs(name) else ("a relative path" if escapes else "a symlink")
        raise SceneError(
            f"mesh.file = {_show(name)}: {how} to {real}, outside the scene's folder {folder}; allowed: a file in "
            "that folder or below it (opt in with --allow-outside, or load_scene(..., allow_outside=True))"
        )
    return path


def _mesh(value, base_dir: str, allow_outside: bool = False, files: list | None = None) -> Mesh:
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
        if not name or "\0" in name:
            _fail("mesh.file", name, "is not a file name", "a path relative to the scene's folder")
        path = _mesh_path(name, base_dir, allow_outside)
        if files is not None:
            files.append(path)
        try:
            return load_mesh(path, within=None if allow_outside else base_dir)
        except (OSError, ValueError) as e:
            message = f"{e.filename}: {e.strerror}" if isinstance(e, OSError) and e.strerror else str(e)
            raise SceneError(f"mesh.file = {_show(name)}: {message}") from None
    if "primitive" in d:
        try:
            return primitive_from_spec(d["primitive"], "mesh.primitive")
        except ValueError as e:
            raise SceneError(str(e)) from None
    for key in ("positions", "triangles"):
        if key not in d:
            raise SceneError(f"mesh.{key}: missing; allowed: mesh arrays need both mesh.positions and mesh.triangles")
    dtype = _float_dtype()
    for key, count, limit in (("positions", limits.MESH_VERTICES, "MESH_VERTICES"),
                              ("triangles", limits.MESH_TRIANGLES, "MESH_TRIANGLES")):
        rows = len(d[key]) if hasattr(d[key], "__len__") and not isinstance(d[key], (str, dict)) else 0
        if rows > count:
            raise SceneError(f"mesh.{key}: {rows} rows; allowed: at most {count} (jaxlight.limits.{limit})")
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


def scene_from_dict(data: dict, base_dir: str | os.PathLike | None = None, *, allow_outside: bool = False,
                    files: list | None = None) -> Scene:
    """Build a :class:`Scene` from a dict in the scene format. ``mesh.file`` is relative to
    ``base_dir`` (default: the current directory) and must lie in it, symlinks resolved,
    unless ``allow_outside``; its path is appended to ``files`` when that is a list."""
    if not isinstance(data, dict):
        raise SceneError(f"the scene is {_kind(data)}; allowed: a JSON object")
    d = _object(data, "", _TOP_LEVEL)
    base_dir = os.fspath(base_dir) if base_dir is not None else os.getcwd()
    if "mesh" not in d:
        raise SceneError("mesh: missing; allowed: an object with positions + triangles, file or primitive")

    name = _string(_get(d, "name", ""), "name")
    description = _string(_get(d, "description", ""), "description")
    width, height = _viewport(d["viewport"]) if "viewport" in d else (64, 64)
    _check_pixels(width, height)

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

    mesh = _mesh(d["mesh"], base_dir, allow_outside, files)
    check_colour_range(state, mesh.colors, bool(state.clamp_vertex_color))
    source = next((k for k in ("file", "primitive") if isinstance(d["mesh"], dict) and k in d["mesh"]), None)
    check_distances(state, mesh.positions, modelview, f"the vertices of mesh.{source}" if source else "mesh.positions")
    return Scene(
        state=state,
        mesh=mesh,
        mesh_source=source_of(d["mesh"], base_dir, mesh),
        camera=Camera(modelview=modelview, projection=projection, width=width, height=height),
        settings=RenderSettings(**settings),
        light_modelview=light_modelview,
        name=name,
        description=description,
    )


def load_scene(source: str | os.PathLike | dict, *, allow_outside: bool = False, files: list | None = None) -> Scene:
    """Read a scene from a JSON file (path) or from a dict in the same format.

    ``mesh.file`` is relative to the scene file's folder (to the current directory for a
    dict) and must lie inside it once symlinks are resolved (no ``../``, no absolute path
    elsewhere, no symlink out of it) unless ``allow_outside=True``. The file must be a regular
    file of at most :data:`jaxlight.limits.SCENE_FILE_BYTES` in UTF-8 (a FIFO or a device is
    refused without blocking). ``files``: a list to which the paths of the files read are
    appended (the scene file, then ``mesh.file``). Raises :class:`SceneError` for anything the
    format does not allow (naming the file or the field), ``FileNotFoundError`` / ``OSError``
    when the file cannot be read.
    """
    if isinstance(source, dict):
        return scene_from_dict(source, allow_outside=allow_outside, files=files)
    path = os.fspath(source)
    try:
        data = read_regular_file(path, limits.SCENE_FILE_BYTES)
    except ValueError as e:
        raise SceneError(str(e)) from None
    if files is not None:
        files.append(path)
    parsed = parse_json_bytes(data, path)
    del data
    return scene_from_dict(parsed, base_dir=os.path.dirname(os.path.abspath(path)), allow_outside=allow_outside,
                           files=files)
