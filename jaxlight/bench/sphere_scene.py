"""The rendering benchmarks' workload: a lit UV sphere (``jaxlight.mesh.sphere``, about 2k,
20k and 200k triangles) seen by a perspective camera, back faces culled, two directional
lights with specular and a shiny material, as a scene dict that jaxlight
(``scene_from_dict``) and Mesa (:mod:`jaxlight.mesa`) both take; and the soft settings the
benchmarks use."""

from __future__ import annotations

import importlib

# triangles = 2 * segments^2 (sphere(segments, rings=segments + 1))
MESHES = {"2k": 32, "20k": 100, "200k": 316}
RESOLUTIONS = (256, 512, 1024)
SOFT_DEFAULT = dict(sigma=1e-5, gamma=1e-4, faces_per_pixel=8)
SOFT_WIDE_SIGMA = 1e-4


def scene_dict(segments: int, res: int) -> dict:
    """The benchmark scene in the JSON scene format (arrays as numpy)."""
    M = importlib.import_module("jaxlight.mesh")

    m = M.sphere(1.0, segments, segments + 1)
    return {
        "name": f"sphere {m.triangles.shape[0]} faces, {res}x{res}",
        "viewport": [res, res],
        "camera": {"eye": [0.0, 0.0, 3.5], "center": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
                   "fovy": 40.0, "near": 0.5, "far": 10.0},
        "lighting": True,
        "cull_face": {"enabled": True, "mode": "BACK"},
        "lights": [
            {"enabled": True, "position": [1.0, 1.0, 1.0, 0.0], "diffuse": [1.0, 1.0, 1.0, 1.0],
             "specular": [1.0, 1.0, 1.0, 1.0]},
            {"enabled": True, "position": [-1.0, 0.2, 0.5, 0.0], "diffuse": [0.3, 0.3, 0.4, 1.0],
             "specular": [0.3, 0.3, 0.3, 1.0]},
        ],
        "material": {"diffuse": [0.7, 0.5, 0.3, 1.0], "specular": [0.8, 0.8, 0.8, 1.0], "shininess": 40.0},
        "mesh": {"positions": m.positions, "normals": m.normals, "triangles": m.triangles},
    }
