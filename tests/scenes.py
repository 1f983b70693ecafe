"""Conformance scenes (plain scene-format dicts) that together exercise every lighting
feature and the edge cases of MESA_NOTES.md, plus a hypothesis strategy for random valid
scenes. Shared by the reference, Mesa and property tests; makes its own meshes."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st


def random_mesh(n=48, seed=0, facing=0.75, z=-3.0, spread=1.5, colors=False):
    """n vertices in front of the eye with unit normals, ``facing`` of them towards +z."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(-spread, spread, size=(n, 3)) + np.array([0.0, 0.0, z])
    N = rng.normal(size=(n, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    flip = rng.uniform(size=n) > facing
    N[:, 2] = np.where(flip, -np.abs(N[:, 2]), np.abs(N[:, 2]))
    mesh = {"positions": P.tolist(), "normals": N.tolist(), "triangles": [[0, 1, 2]]}
    if colors:
        mesh["colors"] = rng.uniform(0.05, 0.95, size=(n, 4)).tolist()
    return mesh


def _scene(seed, **fields):
    mesh_kw = fields.pop("mesh_kw", {})
    scene = {"lighting": True, "mesh": random_mesh(seed=seed, **mesh_kw)}
    scene.update(fields)
    return scene


SHINY = {"specular": [0.9, 0.8, 0.7, 1], "shininess": 24}
RED_LIGHT = {"enabled": True, "diffuse": [1, 0.3, 0.2, 1], "specular": [0.8, 0.8, 0.8, 1]}


def _rot(angle_deg, axis):
    a = np.radians(angle_deg)
    c, s = np.cos(a), np.sin(a)
    m = np.eye(4)
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def near_axis_scene(cutoff, angles, seed=0, axis_aligned=False):
    """A spot light with cutoff ``cutoff`` (degrees) and vertices ``angles`` (radians) off its
    axis, at distances 1 to 5 and random azimuths; only the light's ambient term lights them,
    so each vertex is 0.5 inside the cone and 0 outside. ``axis_aligned``: the light at the
    eye pointing down -z (vertices exactly on the axis are then exactly representable)."""
    rng = np.random.default_rng(seed)
    if axis_aligned:
        light, s = np.zeros(3), np.array([0.0, 0.0, -1.0])
    else:
        light, s = np.array([0.3, -0.2, 0.5]), np.array([0.1, 0.2, -1.0]) / np.linalg.norm([0.1, 0.2, -1.0])
    u = np.cross(s, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(s, u)
    P = []
    for a in angles:
        phi = rng.uniform(0, 2 * np.pi)
        ray = np.cos(a) * s + np.sin(a) * (np.cos(phi) * u + np.sin(phi) * w)
        P.append((light + rng.uniform(1.0, 5.0) * ray).tolist())
    while len(P) < 3:
        P.append((light + 2.0 * np.array([1.0, 0.3, -1.0])).tolist())  # far outside every small cone
    return {"lighting": True,
            "lights": [{"enabled": True, "position": [*light.tolist(), 1], "spot_direction": s.tolist(), "spot_cutoff": cutoff,
                        "ambient": [0.5, 0.5, 0.5, 1], "diffuse": [0, 0, 0, 1], "specular": [0, 0, 0, 1]}],
            "material": {"ambient": [1, 1, 1, 1]}, "light_model": {"ambient": [0, 0, 0, 1]},
            "mesh": {"positions": P, "normals": [[0, 0, 1]] * len(P), "triangles": [[0, 1, 2]]}}


OFF_AXIS = [1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 1e-2, 0.1]


def conformance_scenes():
    """(name, scene, mesa_follows_spec). Where the last is a string, Mesa is documented to
    differ there (MESA_NOTES.md, or measured by jaxlight/mesa/vertex_oracle.py) and the scene is
    asserted against the spec (the float64 reference) instead."""
    S = []
    add = lambda name, scene, mesa=True: S.append((name, scene, mesa))
    add("unlit_vertex_colors", _scene(1, lighting=False, mesh_kw={"colors": True}))
    add("unlit_unclamped", {"lighting": False, "clamp_vertex_color": False,
                            "mesh": {**random_mesh(seed=2), "colors": (np.random.default_rng(2).uniform(-1, 2, (48, 4))).tolist()}})
    add("default_light0", _scene(3, lights=[{"enabled": True}]))
    add("directional_specular", _scene(4, lights=[{"enabled": True, "position": [0.3, 0.5, 1, 0]}], material=SHINY))
    add("shininess_128", _scene(5, lights=[{"enabled": True, "position": [0.1, 0.2, 1, 0]}],
                                material={"specular": [1, 1, 1, 1], "shininess": 128}))
    add("point_light", _scene(6, lights=[{**RED_LIGHT, "position": [1, 2, 1, 1]}], material=SHINY))
    add("point_attenuated", _scene(7, lights=[{**RED_LIGHT, "position": [0.5, 1, 0, 1], "constant_attenuation": 0.5,
                                               "linear_attenuation": 0.3, "quadratic_attenuation": 0.1}], material=SHINY))
    add("spot_cutoff_30", _scene(8, lights=[{"enabled": True, "position": [0, 0, 1, 1], "spot_cutoff": 30}],
                                 mesh_kw={"spread": 2.5}))
    add("spot_exponent_attenuated", _scene(9, lights=[{**RED_LIGHT, "position": [0.5, 0.5, 1, 1], "spot_direction": [-0.1, -0.1, -1],
                                                       "spot_cutoff": 45, "spot_exponent": 20, "linear_attenuation": 0.2,
                                                       "ambient": [0.1, 0.1, 0.1, 1]}], material=SHINY))
    add("spot_exponent_100", _scene(10, lights=[{"enabled": True, "position": [0, 0, 2, 1], "spot_cutoff": 60, "spot_exponent": 100}]))
    add("directional_spot", _scene(11, lights=[{"enabled": True, "position": [0.2, 0.1, 1, 0], "spot_direction": [-0.1, -0.1, -1],
                                                "spot_cutoff": 40, "spot_exponent": 3}]))
    add("local_viewer", _scene(12, lights=[{"enabled": True, "position": [0.5, 1, 1, 0]}], material=SHINY,
                               light_model={"local_viewer": True}))
    add("local_viewer_point_spot", _scene(13, lights=[{**RED_LIGHT, "position": [0, 1, 0, 1], "spot_direction": [0, -0.5, -1],
                                                       "spot_cutoff": 50, "spot_exponent": 5}], material=SHINY,
                                          light_model={"local_viewer": True}))
    back = {"ambient": [0.1, 0.3, 0.1, 1], "diffuse": [0.2, 0.9, 0.3, 0.5], "specular": [0.5, 0.5, 1, 1], "shininess": 8}
    add("two_side", _scene(14, lights=[{"enabled": True, "position": [0.3, 0.2, 1, 0]}],
                           material={**SHINY, "back": back}, light_model={"two_side": True}, mesh_kw={"facing": 0.5}))
    add("two_side_separate_specular", _scene(15, lights=[{**RED_LIGHT, "position": [0, 1, -1, 1]}],
                                             material={**SHINY, "back": back},
                                             light_model={"two_side": True, "color_control": "SEPARATE_SPECULAR_COLOR"},
                                             mesh_kw={"facing": 0.5}))
    add("separate_specular_color_material_specular",
        _scene(17, lights=[{**RED_LIGHT, "position": [0.3, 0.4, 1, 0]}], material=SHINY,
               color_material={"enabled": True, "face": "FRONT", "mode": "SPECULAR"},
               light_model={"color_control": "SEPARATE_SPECULAR_COLOR"}, mesh_kw={"colors": True}))
    add("separate_specular", _scene(16, lights=[{"enabled": True, "position": [0.2, 0.4, 1, 0]}],
                                    material={"specular": [1, 1, 1, 1], "shininess": 5},
                                    light_model={"color_control": "GL_SEPARATE_SPECULAR_COLOR"}))
    for k, mode in enumerate(["EMISSION", "AMBIENT", "DIFFUSE", "SPECULAR", "AMBIENT_AND_DIFFUSE"]):
        for face in ("FRONT", "FRONT_AND_BACK"):
            add(f"color_material_{mode.lower()}_{face.lower()}",
                _scene(20 + k * 2 + (face == "FRONT"), lights=[{**RED_LIGHT, "position": [0.4, 0.3, 1, 0],
                                                                "ambient": [0.3, 0.2, 0.1, 1]}],
                       material=SHINY, color_material={"enabled": True, "face": face, "mode": mode},
                       light_model={"two_side": True}, mesh_kw={"colors": True, "facing": 0.6}))
    add("color_material_back_emission", _scene(31, lights=[{"enabled": True}], color_material={"enabled": True, "face": "BACK", "mode": "EMISSION"},
                                               light_model={"two_side": True}, mesh_kw={"colors": True, "facing": 0.5}))
    eight = []
    for i in range(8):
        eight.append({"enabled": True, "position": [np.cos(i) * 2, np.sin(i) * 2, 1, float(i % 2)],
                      "diffuse": [0.2, 0.1 * (i % 3), 0.15, 1], "specular": [0.1, 0.1, 0.1 * (i % 2), 1],
                      "ambient": [0.02, 0.02, 0.02, 1], "spot_cutoff": 180 if i % 3 else 70, "spot_exponent": i,
                      "spot_direction": [-np.cos(i) * 0.3, -np.sin(i) * 0.3, -1], "linear_attenuation": 0.05 * i})
    add("eight_lights", _scene(32, lights=eight, material=SHINY, light_model={"local_viewer": True}))
    mv = _rot(30, 1) @ _rot(-20, 0)
    mv[:3, 3] = (0.2, -0.1, -1.0)
    add("light_modelview_world_light", _scene(33, modelview=mv.tolist(), light_modelview=mv.tolist(),
                                              lights=[{"enabled": True, "position": [1, 2, 3, 1], "spot_direction": [-1, -2, -5],
                                                       "spot_cutoff": 60}, {"enabled": True, "position": [0, 1, 1, 0], "diffuse": [0.3, 0.3, 0.3, 1]}],
                                              material=SHINY, mesh_kw={"z": 0.0}))
    scaled = np.diag([2.0, 0.5, 1.5, 1.0]) @ _rot(25, 2)
    scaled[:3, 3] = (0, 0, -3)
    add("normalize_nonuniform_scale", _scene(34, modelview=scaled.tolist(), normalize=True, lights=[{"enabled": True}],
                                             material=SHINY, mesh_kw={"z": 0.0}))
    uniform = 2.5 * _rot(40, 0)
    uniform[3] = (0, 0, 0, 1)
    uniform[:3, 3] = (0, 0, -4)
    add("rescale_normal_uniform_scale", _scene(35, modelview=uniform.tolist(), rescale_normal=True,
                                               lights=[{"enabled": True, "position": [0.3, 0.3, 1, 0]}], material=SHINY, mesh_kw={"z": 0.0}))
    mesh = random_mesh(seed=36)
    mesh["normals"] = (np.asarray(mesh["normals"]) * np.random.default_rng(36).uniform(0.3, 2.0, (48, 1))).tolist()
    add("non_unit_normals", {"lighting": True, "mesh": mesh, "lights": [{"enabled": True}], "material": SHINY})
    add("negative_light_colors", _scene(37, lights=[{"enabled": True, "diffuse": [1.2, -0.3, 0.5, 1], "ambient": [-0.1, 0.2, 0, 1]},
                                                    {"enabled": True, "position": [1, 0, 1, 0], "diffuse": [0.5, 0.6, -0.2, 1]}]))
    add("unclamped", _scene(38, clamp_vertex_color=False, lights=[{"enabled": True, "diffuse": [3, 2, 1, 1], "specular": [2, 2, 2, 1]}],
                            material={"specular": [1, 1, 1, 1], "shininess": 3, "emission": [0.5, -0.2, 0.1, 1]}))
    add("ambient_emission", _scene(39, lights=[{"enabled": True, "ambient": [0.3, 0.2, 0.4, 1], "diffuse": [0.2, 0.2, 0.2, 1]}],
                                   material={"ambient": [0.5, 0.6, 0.7, 1], "emission": [0.1, 0.05, 0.0, 1], "diffuse": [0.3, 0.4, 0.5, 0.7]},
                                   light_model={"ambient": [0.1, 0.3, 0.2, 1]}))
    add("camera", _scene(40, camera={"eye": [1, 2, 3], "center": [0, 0, -3], "up": [0, 1, 0]},
                         lights=[{"enabled": True, "position": [0, 0, 1, 1], "quadratic_attenuation": 0.05}], material=SHINY))
    add("spot_cutoff_90", _scene(41, lights=[{"enabled": True, "position": [0, 0, -3, 1], "spot_direction": [0.3, 1, 0.2],
                                              "spot_cutoff": 90, "spot_exponent": 2}], mesh_kw={"spread": 2.0}))
    add("spot_cutoff_0", _scene(42, lights=[{"enabled": True, "position": [0, 0, 1, 1], "spot_cutoff": 0,
                                             "ambient": [0.5, 0.5, 0.5, 1]}]))
    # small cutoffs in float32: v . s and cos(cutoff) both round to 1 within about 3e-4 rad
    # of the axis, so the cone test must not compare them (jaxlight.lighting.cone_margin)
    add("spot_cutoff_0_off_axis", near_axis_scene(0.0, OFF_AXIS, seed=46))
    add("spot_cutoff_0.001_outside", near_axis_scene(0.001, [5e-5, 1e-4, 3e-4, 1e-3, 1e-2], seed=47))
    add("spot_cutoff_0.1_near_edge", near_axis_scene(0.1, [2e-4, 5e-4, 1e-3, 3e-3, 1e-2, 0.1], seed=48))
    # --- where Mesa is documented to differ: asserted against the spec ---------------------
    add("spot_cutoff_0_on_axis", near_axis_scene(0.0, [0.0, 0.0, 1e-2], seed=49, axis_aligned=True),
        "Mesa tests the cone strictly (MESA_NOTES.md): at cutoff 0 the axis is the cone's edge")
    add("spot_cutoff_0.001_inside", near_axis_scene(0.001, [0.0, 2e-6, 5e-6, 1e-2], seed=50, axis_aligned=True),
        "Mesa keeps cos(cutoff) in float32, where it is 1 below about 0.014 degrees, and tests it strictly: "
        "the cone is empty (measured by jaxlight/mesa/vertex_oracle.py)")
    on_cone = {"lighting": True, "lights": [{"enabled": True, "position": [0, 0, 0, 1], "spot_direction": [0, 0, -1], "spot_cutoff": 90}],
               "mesh": {"positions": [[1, 0, 0], [0, 1, 0], [0, 0, -1]], "normals": [[-1, 0, 0], [0, -1, 0], [0, 0, 1]], "triangles": [[0, 1, 2]]}}
    add("vertex_on_cone_edge", on_cone, "Mesa tests the cone strictly (MESA_NOTES.md)")
    add("shininess_0_attenuated", _scene(43, lights=[{"enabled": True, "position": [0, 1, 1, 1], "linear_attenuation": 0.2}],
                                         material={"specular": [1, 1, 1, 1], "shininess": 0}),
        "Mesa's shortcut gives (n.L)^(n.L) (MESA_NOTES.md)")
    add("light_at_vertex", {"lighting": True, "lights": [{"enabled": True, "position": [0, 0, -2, 1], "constant_attenuation": 2,
                                                          "ambient": [0.5, 0.5, 0.5, 1]}],
                            "mesh": {"positions": [[0, 0, -2], [1, 0, -2], [0, 1, -2]], "triangles": [[0, 1, 2]]}},
        "Mesa gives NaN at d = 0 (MESA_NOTES.md)")
    add("pow_0_0", {"lighting": True, "lights": [{"enabled": True, "position": [1, 0, 0, 0]}],
                    "material": {"specular": [1, 1, 1, 1], "shininess": 0},
                    "mesh": {"positions": [[0, 0, -1]], "normals": [[0.6, 0, -0.8]], "triangles": []}},
        "pow(0, 0) differs between Mesa drivers (MESA_NOTES.md)")
    add("color_material_back_diffuse", _scene(44, lights=[{"enabled": True}], color_material={"enabled": True, "face": "BACK", "mode": "DIFFUSE"},
                                              light_model={"two_side": True}, mesh_kw={"colors": True, "facing": 0.5}),
        "Mesa 22.3 tracks only the red channel for BACK-only colour material (measured by jaxlight/mesa/vertex_oracle.py)")
    hom = random_mesh(seed=45)
    hom["positions"] = [p + [w] for p, w in zip(hom["positions"], np.random.default_rng(45).uniform(0.5, 2.0, 48).tolist())]
    add("homogeneous_vertices", {"lighting": True, "mesh": hom, "lights": [{"enabled": True, "position": [0, 1, 1, 1]}], "material": SHINY},
        "Mesa lights (x, y, z) without dividing by w (measured by jaxlight/mesa/vertex_oracle.py)")
    return S


def tolerance(scene) -> float:
    """4e-6, or 2e-5 where shininess or a spot exponent is 64 or more (the issue's bounds)."""
    exps = [scene.get("material", {}).get("shininess", 0)]
    for face in ("front", "back"):
        exps.append(scene.get("material", {}).get(face, {}).get("shininess", 0))
    exps += [l.get("spot_exponent", 0) for l in scene.get("lights", [])]
    return 2e-5 if max(exps) >= 64 else 4e-6


# ---------------------------------------------------------------------------------------------
# hypothesis: random valid scenes

_unit = st.floats(0.0, 1.0, allow_nan=False, width=32)
_rgba = st.tuples(_unit, _unit, _unit, _unit).map(list)


@st.composite
def random_scene(draw, max_lights=4, n=12):
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    lights = []
    for i in range(draw(st.integers(1, max_lights))):
        kind = draw(st.sampled_from(["directional", "point", "spot", "directional_spot"]))
        w = 0.0 if kind.startswith("directional") else 1.0
        light = {"enabled": draw(st.booleans()) or i == 0,
                 "position": rng.uniform(-2, 2, 3).tolist() + [w], "ambient": draw(_rgba),
                 "diffuse": draw(_rgba), "specular": draw(_rgba)}
        if w == 0:
            light["position"][2] = abs(light["position"][2]) + 0.2
        if "spot" in kind:
            light["spot_direction"] = (rng.normal(size=3) * 0.3 + np.array([0, 0, -1])).tolist()
            light["spot_cutoff"] = draw(st.sampled_from([10.0, 35.0, 60.0, 89.0, 90.0]))
            light["spot_exponent"] = draw(st.sampled_from([0.0, 1.0, 7.5, 40.0]))
        if kind != "directional" and draw(st.booleans()):
            light["constant_attenuation"] = draw(st.floats(0.2, 2.0))
            light["linear_attenuation"] = draw(st.floats(0.0, 1.0))
            light["quadratic_attenuation"] = draw(st.floats(0.0, 0.5))
        lights.append(light)
    material = {"ambient": draw(_rgba), "diffuse": draw(_rgba), "specular": draw(_rgba),
                "emission": draw(_rgba), "shininess": draw(st.sampled_from([0.0, 1.0, 5.0, 30.0, 100.0]))}
    two_side = draw(st.booleans())
    if two_side:
        material["back"] = {"diffuse": draw(_rgba), "specular": draw(_rgba), "shininess": draw(st.sampled_from([0.0, 3.0, 50.0]))}
    scene = {"lighting": True, "lights": lights, "material": material,
             "light_model": {"ambient": draw(_rgba), "local_viewer": draw(st.booleans()), "two_side": two_side,
                             "color_control": draw(st.sampled_from(["SINGLE_COLOR", "SEPARATE_SPECULAR_COLOR"]))},
             "clamp_vertex_color": draw(st.booleans()),
             "normalize": draw(st.booleans()),
             "mesh": random_mesh(n=n, seed=seed % 1000, facing=0.6, colors=True)}
    if draw(st.booleans()):
        scene["color_material"] = {"enabled": True, "face": draw(st.sampled_from(["FRONT", "BACK", "FRONT_AND_BACK"])),
                                   "mode": draw(st.sampled_from(["EMISSION", "AMBIENT", "DIFFUSE", "SPECULAR", "AMBIENT_AND_DIFFUSE"]))}
    if draw(st.booleans()):
        m = _rot(draw(st.floats(-60, 60)), 1) @ np.diag([draw(st.floats(0.5, 2.0)), 1.0, 1.0, 1.0])
        m[:3, 3] = (0.1, -0.2, 0.3)
        scene["modelview"] = m.tolist()
        scene["light_modelview"] = m.tolist()
    return scene
