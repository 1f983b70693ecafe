"""A :class:`~jaxlight.scene.Scene` to a dict in the scene format and to a JSON file.

Saving (:func:`save_scene`, :func:`scene_to_dict`)
--------------------------------------------------
Every field is written explicitly (its default too), except trailing lights that are at
their OpenGL initial values and ``max_lights`` when it is 8. A mesh that came from a
``mesh.file`` is written back as that file reference (relative to the saved file's folder
where possible; absolute across drives), and one from ``mesh.primitive`` as the primitive's
spec, as long as the mesh arrays are unchanged (``Scene.mesh_source`` and its digest);
``inline_mesh=True``, a changed mesh or a scene built in Python write the arrays. The lights are in eye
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

import json
import os
from typing import Any

import numpy as np

from ..files import atomic_write
from ..state import MAX_LIGHTS, Light
from .parse import _LIGHT_COLORS, _LIGHT_KEYS, _MATERIAL_KEYS, SINGULAR_CONDITION
from .pytrees import Scene
from .readers import SceneError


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


def scene_to_dict(scene: Scene, *, inline_mesh: bool = False, folder: str | os.PathLike | None = None) -> dict:
    """The scene as a dict in the scene format (plain Python lists, numbers, strings, bools),
    ready for ``json.dump``; :func:`load_scene` reads it back to an equal scene.

    The mesh: its source (a file reference, relative to ``folder`` when given, else
    absolute; or a primitive spec) while it is unchanged, unless ``inline_mesh``; else the
    arrays."""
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
    source = None if inline_mesh or scene.mesh_source is None else scene.mesh_source.entry(
        mesh, None if folder is None else os.path.abspath(os.fspath(folder)))
    if source is not None:
        mesh_out: dict[str, Any] = source
    else:
        mesh_out = {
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


def scene_text(scene: Scene, path: str | os.PathLike, *, inline_mesh: bool = False) -> str:
    """The JSON text :func:`save_scene` writes to ``path`` (a mesh file reference relative to
    its folder)."""
    try:
        folder = os.path.dirname(os.path.abspath(os.fspath(path)))
        return _dumps(scene_to_dict(scene, inline_mesh=inline_mesh, folder=folder)) + "\n"
    except ValueError as e:  # allow_nan=False: a NaN or infinity in the state or the mesh
        raise SceneError(f"the scene holds a value JSON cannot represent: {e}") from None


def save_scene(scene: Scene, path: str | os.PathLike, *, inline_mesh: bool = False) -> None:
    """Write ``scene`` as a JSON scene file, atomically (see the module docstring for how the
    lights and the mesh are written: a mesh from a file stays a reference to that file,
    relative to ``path``'s folder, unless ``inline_mesh=True`` writes its arrays)."""
    text = scene_text(scene, path, inline_mesh=inline_mesh)
    atomic_write({path: lambda f: f.write(text)}, binary=False)
