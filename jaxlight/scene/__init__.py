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

==============  ==================================================================================
module          job
==============  ==================================================================================
``pytrees``     :class:`Scene`, :class:`Camera`, :class:`RenderSettings` and their converters
``readers``     strict readers of JSON values and their error messages (:class:`SceneError`)
``parse``       the sections of a scene file, :func:`scene_from_dict`, :func:`load_scene`; the
                choices where ``SCENE_FORMAT.md`` is silent
``write``       :func:`scene_to_dict`, :func:`save_scene`: every field written explicitly
==============  ==================================================================================
"""

from .parse import load_scene, scene_from_dict
from .pytrees import Camera, RenderSettings, Scene
from .readers import SceneError
from .write import save_scene, scene_to_dict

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
