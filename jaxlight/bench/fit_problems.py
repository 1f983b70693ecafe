"""The fitting problems of ``bench_fit``'s solver comparison: a scene with the true values,
the names freed, and the start values (GL's defaults where they make sense).

Each target is rendered by jaxlight (hard mode, float32, linear) from the true state, so
the true parameters are known exactly and the parameter error can be measured; the
recovery against Mesa-rendered targets is tested in ``tests/test_fit_mesa.py``.

* ``material``: diffuse, specular and shininess of a sphere under a directional light and
  a point light, from GL's default material (diffuse 0.8, specular 0, shininess 0).
* ``point_light``: a point light's position and diffuse colour (quadratic attenuation),
  the material fixed.
* ``stiff``: a tight highlight (shininess 100) on a dim diffuse (0.05): the shininess and
  the specular colour are nearly confounded and the residual is dominated by a few pixels.
"""

from __future__ import annotations

import numpy as np


def _sphere(segments: int):
    from jaxlight.mesh import sphere

    return sphere(1.0, segments, segments // 2 + 1)


def _base(res: int, segments: int) -> dict:
    m = _sphere(segments)
    return {
        "viewport": [res, res],
        "camera": {"eye": [0.0, 0.0, 3.5], "center": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
                   "fovy": 40.0, "near": 0.5, "far": 10.0},
        "lighting": True,
        "cull_face": {"enabled": True, "mode": "BACK"},
        "light_model": {"ambient": [0.1, 0.1, 0.1, 1.0]},
        "mesh": {"positions": m.positions, "normals": m.normals, "triangles": m.triangles},
    }


def material(res: int, segments: int) -> dict:
    scene = _base(res, segments)
    scene["lights"] = [
        {"enabled": True, "position": [1.0, 1.0, 1.5, 0.0]},
        {"enabled": True, "position": [-1.5, 0.5, -2.0, 1.0], "diffuse": [0.5, 0.5, 0.6, 1.0],
         "specular": [0.5, 0.5, 0.5, 1.0], "linear_attenuation": 0.3},
    ]
    truth = {"front.diffuse": [0.7, 0.45, 0.3], "front.specular": [0.5, 0.5, 0.45], "front.shininess": 24.0}
    start = {"front.diffuse": [0.8, 0.8, 0.8], "front.specular": [0.0, 0.0, 0.0], "front.shininess": 0.0}
    return {"name": "material", "label": "material: diffuse + specular + shininess", "scene": scene,
            "truth": truth, "start": start}


def point_light(res: int, segments: int) -> dict:
    scene = _base(res, segments)
    scene["material"] = {"diffuse": [0.7, 0.6, 0.5, 1.0], "specular": [0.3, 0.3, 0.3, 1.0], "shininess": 16.0}
    scene["lights"] = [{"enabled": True, "position": [0.0, 0.0, 0.0, 1.0], "quadratic_attenuation": 0.15,
                        "constant_attenuation": 0.5}]
    truth = {"lights[0].position": [1.5, 1.0, -1.0], "lights[0].diffuse": [0.9, 0.7, 0.5]}
    start = {"lights[0].position": [0.3, 0.3, 0.5], "lights[0].diffuse": [1.0, 1.0, 1.0]}
    return {"name": "point_light", "label": "point light: position + colour", "scene": scene,
            "truth": truth, "start": start}


def stiff(res: int, segments: int) -> dict:
    scene = _base(res, segments)
    scene["lights"] = [{"enabled": True, "position": [0.5, 0.6, 1.0, 0.0]}]
    truth = {"front.diffuse": [0.05, 0.05, 0.05], "front.specular": [0.8, 0.8, 0.8], "front.shininess": 100.0}
    start = {"front.diffuse": [0.8, 0.8, 0.8], "front.specular": [0.3, 0.3, 0.3], "front.shininess": 20.0}
    return {"name": "stiff", "label": "stiff: shininess 100 on a dim diffuse", "scene": scene,
            "truth": truth, "start": start}


PROBLEMS = (material, point_light, stiff)


def param_error(values: dict, truth: dict) -> float:
    """The largest relative error ``|x - x*| / |x*|`` (Euclidean, per parameter) over the
    freed parameters (RGB of colours; xyz of positions)."""
    worst = 0.0
    for name, t in truth.items():
        t = np.atleast_1d(np.asarray(t, np.float64))
        x = np.atleast_1d(np.asarray(values[name], np.float64)).ravel()[: t.size]
        worst = max(worst, float(np.linalg.norm(x - t) / np.linalg.norm(t)))
    return worst


def with_values(scene: dict, values: dict) -> dict:
    """A copy of the scene dict with the named parameters set (``front.x``/``back.x`` in
    ``material``, ``lights[i].x``; colours keep alpha 1, a position keeps its w)."""
    import copy
    import re

    scene = copy.deepcopy(scene)
    for name, v in values.items():
        v = np.atleast_1d(np.asarray(v, np.float64)).tolist()
        m = re.fullmatch(r"(front|back)\.(\w+)", name)
        if m:
            face = scene.setdefault("material", {}).setdefault(m.group(1), {})
            face[m.group(2)] = v[0] if m.group(2) == "shininess" else v + [1.0]
            continue
        m = re.fullmatch(r"lights\[(\d+)\]\.(\w+)", name)
        light = scene["lights"][int(m.group(1))]
        if m.group(2) == "position":
            light["position"] = v + [light.get("position", [0, 0, 1, 0])[3]]
        elif len(v) == 3:
            light[m.group(2)] = v + [1.0]
        else:
            light[m.group(2)] = v[0]
    return scene
