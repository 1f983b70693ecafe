"""The built-in demonstration scene: the lecture's three kinds of light on a lit sphere
standing on a plane.

* GL_LIGHT0, directional (w = 0): a dim, cool key light from the upper left;
* GL_LIGHT1, positional with attenuation: a warm point light to the right, fading with
  1 / (1 + 0.1 d + 0.05 d²);
* GL_LIGHT2, a spot light from above (cutoff 25°, exponent 12) casting a pool of light on
  the floor beside the sphere.

Shiny material (Blinn specular, shininess 40) whose ambient and diffuse follow the vertex
colours (glColorMaterial), smooth (Gouraud) shading, a finely tessellated floor so that
per-vertex lighting can draw the spot's pool.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np

from . import mesh as meshes
from .mesh import Mesh
from .scene import Scene, scene_from_dict
from .transform import look_at


def _demo_mesh() -> Mesh:
    sphere = meshes.sphere(radius=1.0, segments=96, rings=48)
    floor = meshes.plane(width=8.0, height=8.0, segments_x=96, segments_y=96)
    # The floor: the z = 0 plane turned to y = -1 (normal +y).
    fp = np.stack([floor.positions[:, 0], np.full(len(floor.positions), -1.0), -floor.positions[:, 1]], axis=1)
    fn = np.tile([0.0, 1.0, 0.0], (len(fp), 1))
    positions = np.concatenate([sphere.positions, fp])
    normals = np.concatenate([sphere.normals, fn])
    triangles = np.concatenate([sphere.triangles, floor.triangles + len(sphere.positions)])
    colors = np.concatenate([np.tile([0.85, 0.3, 0.22, 1.0], (len(sphere.positions), 1)),
                             np.tile([0.45, 0.47, 0.5, 1.0], (len(fp), 1))])
    return Mesh(positions.astype(np.float32), normals.astype(np.float32), triangles.astype(np.int32),
                colors.astype(np.float32))


def _demo_settings(width: int, height: int) -> dict:
    return {
        "name": "jaxlight demo",
        "description": "directional, attenuated point and spot light on a shiny sphere over a floor",
        "viewport": {"width": width, "height": height},
        "clear_color": [0.005, 0.006, 0.012, 1.0],
        "camera": {"eye": [0.0, 1.6, 5.5], "center": [0.0, -0.2, 0.0], "up": [0, 1, 0], "fovy": 45, "near": 0.5, "far": 30},
        "lighting": True,
        # the lights are given in world space: set under the view matrix, as after gluLookAt
        "light_modelview": np.asarray(look_at([0.0, 1.6, 5.5], [0.0, -0.2, 0.0], [0, 1, 0]), float).tolist(),
        "lights": [
            {"enabled": True, "position": [-1.0, 1.5, 1.0, 0.0], "diffuse": [0.25, 0.3, 0.45, 1], "specular": [0.3, 0.3, 0.4, 1]},
            {"enabled": True, "position": [2.5, 1.0, 1.5, 1.0], "diffuse": [1.0, 0.6, 0.3, 1], "specular": [1.0, 0.8, 0.6, 1],
             "constant_attenuation": 1.0, "linear_attenuation": 0.1, "quadratic_attenuation": 0.05},
            {"enabled": True, "position": [-1.2, 5.0, 1.5, 1.0], "spot_direction": [0.2, -1.0, -0.1],
             "spot_cutoff": 14, "spot_exponent": 8, "diffuse": [0.9, 0.9, 0.8, 1], "specular": [0.6, 0.6, 0.6, 1]},
        ],
        "material": {"specular": [0.7, 0.7, 0.7, 1], "shininess": 40},
        "light_model": {"ambient": [0.04, 0.04, 0.05, 1]},
        "cull_face": {"enabled": True, "mode": "BACK"},
        "color_material": {"enabled": True, "face": "FRONT", "mode": "AMBIENT_AND_DIFFUSE"},
    }


def demo_scene_dict(width: int = 512, height: int = 384) -> dict:
    m = _demo_mesh()
    return {**_demo_settings(width, height),
            "mesh": {"positions": m.positions.tolist(), "normals": m.normals.tolist(), "triangles": m.triangles.tolist(),
                     "colors": m.colors.tolist()}}


def demo_scene(width: int = 512, height: int = 384) -> Scene:
    # the mesh as arrays, not through the dict's lists (20k vertices: seconds of parsing)
    placeholder = {"positions": [[0.0, 0.0, 0.0]], "triangles": []}
    scene = scene_from_dict({**_demo_settings(width, height), "mesh": placeholder})
    return eqx.tree_at(lambda s: s.mesh, scene, _demo_mesh())
