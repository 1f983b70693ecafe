"""Whole-image conformance scenes: plain scene-format dicts (``/work/shared/SCENE_FORMAT.md``)
that ``tests/test_render_mesa.py`` renders with jaxlight and with Mesa (``tests/mesa_images``).

Meshes come from :mod:`jaxlight.mesh` primitives, passed as numpy arrays (the Mesa image
oracle rejects ``mesh.primitive``). Every scene is chosen so that the OpenGL result is
unambiguous:

* no two faces are coplanar where both are visible (Mesa's depth buffer and jaxlight's float
  depth would then break ties by rounding, not by the rule); the two-sphere scene
  intersects spheres, whose intersection curve is transversal;
* every lit material has shininess > 0, and no vertex sits exactly on a spot cone or on a
  light (the MESA_NOTES.md cases where Mesa departs from the spec);
* colour material is never BACK-only (a Mesa 22.3 bug, see jaxlight/mesa/vertex_oracle.py).

``render_scenes()`` returns ``[(name, scene), ...]``; names are unique.
"""

from __future__ import annotations

import math

import numpy as np

from jaxlight import mesh as jm

__all__ = ["render_scenes", "ortho", "frustum", "rotation", "translation"]


# ----------------------------------------------------------------------------- matrices
def ortho(left, right, bottom, top, near, far) -> np.ndarray:
    """glOrtho, row-major."""
    m = np.eye(4)
    m[0, 0], m[1, 1], m[2, 2] = 2 / (right - left), 2 / (top - bottom), -2 / (far - near)
    m[0, 3] = -(right + left) / (right - left)
    m[1, 3] = -(top + bottom) / (top - bottom)
    m[2, 3] = -(far + near) / (far - near)
    return m


def frustum(left, right, bottom, top, near, far) -> np.ndarray:
    """glFrustum, row-major."""
    m = np.zeros((4, 4))
    m[0, 0] = 2 * near / (right - left)
    m[1, 1] = 2 * near / (top - bottom)
    m[0, 2] = (right + left) / (right - left)
    m[1, 2] = (top + bottom) / (top - bottom)
    m[2, 2] = -(far + near) / (far - near)
    m[2, 3] = -2 * far * near / (far - near)
    m[3, 2] = -1.0
    return m


def rotation(angle_deg, axis) -> np.ndarray:
    """glRotate about a coordinate axis (0 = x, 1 = y, 2 = z), row-major 4x4."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    m = np.eye(4)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def translation(x, y, z) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _mat(m) -> list:
    return np.asarray(m, np.float64).tolist()


# ----------------------------------------------------------------------------- meshes
def _arrays(m: jm.Mesh, colors=None, transform=None) -> dict:
    """Scene ``mesh`` object from a jaxlight Mesh (numpy arrays; optional object-space
    4x4 transform of positions and normals, and per-vertex colours)."""
    p = np.asarray(m.positions, np.float64)
    n = np.asarray(m.normals, np.float64)
    if transform is not None:
        t = np.asarray(transform, np.float64)
        p = p @ t[:3, :3].T + t[:3, 3]
        n = n @ np.linalg.inv(t[:3, :3])  # inverse transpose
    out = {
        "positions": p.astype(np.float32),
        "normals": n.astype(np.float32),
        "triangles": np.asarray(m.triangles, np.int32),
    }
    if colors is not None:
        out["colors"] = np.asarray(colors, np.float32)
    elif m.colors is not None:
        out["colors"] = np.asarray(m.colors, np.float32)
    return out


def _concat(*meshes: dict) -> dict:
    out, base = {k: [] for k in meshes[0]}, 0
    for m in meshes:
        for k in out:
            out[k].append(m[k] + base if k == "triangles" else m[k])
        base += len(m["positions"])
    return {k: np.concatenate(v) for k, v in out.items()}


def _normal_colors(m: jm.Mesh, alpha=1.0) -> np.ndarray:
    n = np.asarray(m.normals, np.float64)
    return np.concatenate([0.5 + 0.45 * n, np.full((len(n), 1), alpha)], axis=1)


def _random_colors(n, seed, lo=0.05, hi=0.95) -> np.ndarray:
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 4))


# ----------------------------------------------------------------------------- state
SHINY = {"diffuse": [0.8, 0.6, 0.4, 1.0], "specular": [0.6, 0.6, 0.6, 1.0], "shininess": 24}
DIR_LIGHT = {"enabled": True, "position": [0.4, 0.6, 1.0, 0.0]}
# Every lit scene sets shininess > 0 (MESA_NOTES.md: shininess 0 with attenuation/spot).


def _cam(eye, center=(0, 0, 0), up=(0, 1, 0), fovy=45.0, near=0.5, far=20.0) -> dict:
    return {"eye": list(eye), "center": list(center), "up": list(up), "fovy": fovy, "near": near, "far": far}


def render_scenes() -> list[tuple[str, dict]]:
    S: list[tuple[str, dict]] = []

    def add(name, **scene):
        scene.setdefault("name", name)
        S.append((name, scene))

    # --- projections --------------------------------------------------------------------
    sph = jm.sphere(1.0, 32, 16)  # 960 triangles
    add("sphere_camera_directional", viewport=[64, 64], camera=_cam((0.4, 0.3, 3.6)),
        mesh=_arrays(sph), lighting=True, lights=[DIR_LIGHT], material=SHINY)

    tor = jm.torus(1.0, 0.35, 48, 24)  # 2304 triangles
    add("torus_ortho_point", viewport=[96, 64],
        projection=_mat(ortho(-1.65, 1.65, -1.1, 1.1, 1.0, 10.0)),
        modelview=_mat(translation(0, 0, -5) @ rotation(62, 0) @ rotation(20, 2)),
        mesh=_arrays(tor), lighting=True,
        lights=[{"enabled": True, "position": [1.5, 2.0, 1.0, 1.0], "linear_attenuation": 0.15,
                 "diffuse": [1.0, 0.9, 0.8, 1.0]}],
        material={"diffuse": [0.3, 0.7, 0.9, 1.0], "specular": [0.8, 0.8, 0.8, 1.0], "shininess": 50})

    box = jm.box([1.0, 1.4, 0.8])
    add("box_frustum_small", viewport=[32, 32],
        projection=_mat(frustum(-0.3, 0.3, -0.3, 0.3, 1.0, 10.0)),
        modelview=_mat(translation(0.1, -0.05, -3.2) @ rotation(30, 0) @ rotation(-40, 1)),
        mesh=_arrays(box), lighting=True, lights=[DIR_LIGHT],
        material={"diffuse": [0.9, 0.4, 0.3, 1.0], "specular": [0.3, 0.3, 0.3, 1.0], "shininess": 10})

    # --- culling: an open tube seen obliquely shows outside (front, CCW) and inside (back)
    tube = jm.cylinder(0.8, 2.0, 96, caps=False)  # 192 triangles
    tube_view = dict(viewport=[64, 48], camera=_cam((0.0, 3.2, 2.6), up=(0, 0, 1), fovy=50.0),
                     lighting=True, lights=[DIR_LIGHT, {"enabled": True, "position": [0, 0, 0, 1],
                                                       "diffuse": [0.3, 0.3, 0.6, 1], "specular": [0, 0, 0, 1]}],
                     material=SHINY)
    for ff in ("CCW", "CW"):
        for mode in ("BACK", "FRONT", "FRONT_AND_BACK"):
            add(f"tube_cull_{mode.lower()}_{ff.lower()}", mesh=_arrays(tube), front_face=ff,
                cull_face={"enabled": True, "mode": mode}, **tube_view)
    # Closed sphere, culling FRONT: only the inner far hemisphere remains.
    add("sphere_cull_front", viewport=[64, 48], camera=_cam((0.0, 0.0, 3.5), fovy=40.0),
        mesh=_arrays(jm.sphere(1.0, 40, 20)), cull_face={"enabled": True, "mode": "FRONT"},
        lighting=True, lights=[DIR_LIGHT], material=SHINY,
        light_model={"two_side": True}, shade_model="SMOOTH")

    # --- two-sided lighting ---------------------------------------------------------------
    two_mat = {"front": {"diffuse": [0.9, 0.7, 0.2, 1.0], "specular": [0.5, 0.5, 0.5, 1.0], "shininess": 30},
               "back": {"diffuse": [0.2, 0.4, 1.0, 0.8], "ambient": [0.1, 0.0, 0.3, 1.0],
                        "specular": [0.9, 0.2, 0.2, 1.0], "shininess": 12, "emission": [0.05, 0.0, 0.0, 1.0]}}
    two_lights = [{"enabled": True, "position": [0.0, 0.5, 1.0, 0.0]},
                  {"enabled": True, "position": [0.0, -0.4, -3.0, 1.0], "diffuse": [0.8, 0.8, 0.6, 1.0],
                   "specular": [0.5, 0.5, 0.5, 1.0], "quadratic_attenuation": 0.05}]
    add("tube_two_side_inside", viewport=[96, 64], camera=_cam((0.3, 2.4, 1.9), up=(0, 0, 1), fovy=55.0),
        mesh=_arrays(jm.cylinder(0.8, 2.0, 64, caps=False)), lighting=True, lights=two_lights,
        material=two_mat, light_model={"two_side": True})
    pl = jm.plane(2.0, 2.0, 8, 8)
    add("plane_two_side_tilted_away", viewport=[64, 64],
        projection=_mat(frustum(-0.5, 0.5, -0.5, 0.5, 1.0, 10.0)),
        modelview=_mat(translation(0, 0, -3.0) @ rotation(125, 0) @ rotation(15, 2)),
        mesh=_arrays(pl), lighting=True, lights=two_lights, material=two_mat,
        light_model={"two_side": True, "local_viewer": True})
    add("tube_two_side_cw_flat", viewport=[48, 80], camera=_cam((0.5, 2.6, 2.0), up=(0, 0, 1), fovy=55.0),
        mesh=_arrays(jm.cylinder(0.8, 2.0, 24, caps=False)), lighting=True, lights=two_lights,
        material=two_mat, light_model={"two_side": True}, front_face="CW", shade_model="FLAT")

    # --- flat shading: provoking vertex -------------------------------------------------------
    low = jm.sphere(1.0, 10, 6)
    for pv in ("LAST", "FIRST"):
        add(f"sphere_flat_lit_{pv.lower()}", viewport=[64, 64], camera=_cam((0.3, 0.5, 3.3)),
            mesh=_arrays(low), lighting=True, shade_model="FLAT", provoking_vertex=pv,
            lights=[{"enabled": True, "position": [2.0, 1.5, 2.0, 1.0], "specular": [1, 1, 1, 1]}],
            material={"diffuse": [0.7, 0.7, 0.9, 1.0], "specular": [0.7, 0.7, 0.7, 1.0], "shininess": 16})
        add(f"torus_flat_unlit_{pv.lower()}", viewport=[48, 80], camera=_cam((0.0, -2.4, 2.2), up=(0, 0, 1)),
            mesh=_arrays(jm.torus(1.0, 0.4, 16, 8), colors=_random_colors(17 * 9, seed=7)),
            lighting=False, shade_model="FLAT", provoking_vertex=pv)

    # --- separate specular, local viewer ------------------------------------------------------
    add("sphere_separate_specular", viewport=[96, 64], camera=_cam((0.0, 0.0, 3.4)),
        mesh=_arrays(jm.sphere(1.0, 48, 24)), lighting=True,
        lights=[{"enabled": True, "position": [1.0, 1.0, 2.0, 1.0], "specular": [1, 1, 1, 1],
                 "diffuse": [0.9, 0.3, 0.3, 1]},
                {"enabled": True, "position": [-1.0, 0.2, 0.5, 0.0], "diffuse": [0.2, 0.3, 0.9, 1],
                 "specular": [0.6, 0.6, 1.0, 1]}],
        material={"diffuse": [0.7, 0.7, 0.7, 1.0], "specular": [1.0, 1.0, 1.0, 1.0], "shininess": 40},
        light_model={"color_control": "SEPARATE_SPECULAR_COLOR", "local_viewer": True})

    # --- unclamped (HDR) colours with bright lights ------------------------------------------
    add("torus_unclamped_bright", viewport=[64, 64], camera=_cam((0.0, -2.5, 2.0), up=(0, 0, 1)),
        mesh=_arrays(jm.torus(1.0, 0.35, 40, 20)), lighting=True,
        clamp_vertex_color=False, clamp_fragment_color=False,
        lights=[{"enabled": True, "position": [0.5, 1.0, 1.0, 0.0], "diffuse": [3.0, 2.5, 2.0, 1.0],
                 "specular": [4.0, 4.0, 4.0, 1.0], "ambient": [0.5, 0.5, 0.5, 1.0]}],
        material={"diffuse": [0.9, 0.8, 0.7, 1.0], "specular": [1.0, 1.0, 1.0, 1.0], "shininess": 20,
                  "emission": [0.2, 0.0, 0.1, 1.0]})
    add("sphere_unclamped_fragment_only", viewport=[64, 64], camera=_cam((0.0, 0.0, 3.4)),
        mesh=_arrays(jm.sphere(1.0, 24, 12)), lighting=True, clamp_fragment_color=False,
        lights=[{"enabled": True, "position": [0.3, 0.4, 1.0, 0.0], "diffuse": [3.0, 3.0, 3.0, 1.0]}],
        material={"diffuse": [0.5, 0.6, 0.7, 1.0], "specular": [0.2, 0.2, 0.2, 1.0], "shininess": 8})

    # Known jaxlight bug (reported): with clamp_vertex_color true and clamp_fragment_color
    # false, Mesa keeps the colour sum primary + secondary unclamped (up to 2), jaxlight clamps
    # it to 1. tests/test_render_mesa.py marks this scene xfail(strict) until it is fixed.
    add("sphere_separate_specular_sum_unclamped", viewport=[64, 64], camera=_cam((0.0, 0.0, 3.4)),
        mesh=_arrays(jm.sphere(1.0, 24, 12)), lighting=True, clamp_fragment_color=False,
        lights=[{"enabled": True, "position": [0.3, 0.4, 1.0, 0.0], "diffuse": [2.0, 1.5, 1.0, 1.0],
                 "specular": [3.0, 3.0, 3.0, 1.0]}],
        material={"diffuse": [0.7, 0.6, 0.5, 1.0], "specular": [1.0, 1.0, 1.0, 1.0], "shininess": 10},
        light_model={"color_control": "SEPARATE_SPECULAR_COLOR"})

    # --- fill rule: pixel-aligned grid under glOrtho, every diagonal runs through pixel centres
    add("grid_fill_rule_ortho", viewport=[32, 32], projection=_mat(ortho(-1, 1, -1, 1, -1, 1)),
        mesh=_arrays(jm.plane(2.0, 2.0, 16, 16), colors=_random_colors(17 * 17, seed=5)), lighting=False)

    # --- near plane: a big floor runs under and behind the camera ------------------------------
    floor = jm.plane(60.0, 60.0, 3, 3)  # triangles ~20 units long; many cross z_eye = -near
    floor_xf = translation(0, -1.0, 0) @ rotation(-90, 0)  # z = 0 plane -> y = -1, normal +y
    floor_cam = _cam((0.0, 0.0, 0.0), center=(0.3, -0.35, -1.0), fovy=60.0, near=0.1, far=50.0)
    add("floor_near_plane_unlit", viewport=[96, 64], camera=floor_cam,
        mesh=_arrays(floor, colors=_random_colors(16, seed=3), transform=floor_xf), lighting=False)
    add("floor_near_plane_spot", viewport=[64, 64], camera=floor_cam,
        mesh=_arrays(jm.plane(60.0, 60.0, 5, 5), transform=floor_xf), lighting=True,
        lights=[{"enabled": True, "position": [0.0, 1.0, -2.0, 1.0], "spot_direction": [0.1, -1.0, -0.3],
                 "spot_cutoff": 70.0, "spot_exponent": 2.0, "linear_attenuation": 0.05}],
        material={"diffuse": [0.8, 0.8, 0.8, 1.0], "specular": [0.4, 0.4, 0.4, 1.0], "shininess": 6})

    # Seen from below: clipped triangles, back faces, flat shading with the FIRST provoking vertex.
    add("floor_below_two_side_flat_first", viewport=[64, 64],
        camera=_cam((0.0, -1.5, 0.0), center=(0.3, -0.8, -1.0), fovy=60.0, near=0.1, far=50.0),
        mesh=_arrays(jm.plane(60.0, 60.0, 3, 3), transform=floor_xf), lighting=True,
        shade_model="FLAT", provoking_vertex="FIRST", light_model={"two_side": True},
        lights=[{"enabled": True, "position": [0.0, -1.0, -2.0, 1.0], "specular": [1, 1, 1, 1]}],
        material={"front": {"diffuse": [1.0, 0.2, 0.2, 1.0]}, "back": {"diffuse": [0.2, 1.0, 0.2, 1.0]},
                  "specular": [1.0, 1.0, 1.0, 1.0], "shininess": 5})

    # --- lighting off, vertex colours ------------------------------------------------------------
    add("sphere_unlit_vertex_colors_ortho", viewport=[64, 64],
        projection=_mat(ortho(-1.2, 1.2, -1.2, 1.2, -5.0, 5.0)), modelview=_mat(rotation(35, 0) @ rotation(20, 1)),
        mesh=_arrays(sph, colors=_normal_colors(sph, alpha=0.7)), lighting=False)

    # --- depth test: two intersecting spheres; without the test the last-drawn wins -----------
    s1 = _arrays(jm.sphere(1.0, 40, 20), colors=np.tile([0.9, 0.2, 0.2, 1.0], (41 * 21, 1)),
                 transform=translation(-0.45, 0.0, 0.0))
    s2 = _arrays(jm.sphere(0.8, 40, 20), colors=np.tile([0.2, 0.3, 0.9, 1.0], (41 * 21, 1)),
                 transform=translation(0.5, 0.15, 0.3))
    pair = _concat(s1, s2)
    pair_state = dict(camera=_cam((0.3, 0.8, 3.8)), lighting=True,
                      color_material={"enabled": True, "face": "FRONT_AND_BACK", "mode": "AMBIENT_AND_DIFFUSE"},
                      lights=[DIR_LIGHT], material={"specular": [0.5, 0.5, 0.5, 1.0], "shininess": 30})
    add("two_spheres_depth_test", viewport=[96, 64], mesh=pair, **pair_state)
    add("two_spheres_no_depth_test", viewport=[64, 48], mesh=pair, depth_test=False,
        cull_face={"enabled": True, "mode": "BACK"}, **pair_state)

    # --- mesh size from 10^3 to 10^5 triangles ------------------------------------------------
    add("torus_10k", viewport=[96, 96], camera=_cam((0.0, -2.2, 2.4), up=(0, 0, 1)),
        mesh=_arrays(jm.torus(1.0, 0.4, 100, 50)), lighting=True, normalize=True,
        lights=[DIR_LIGHT, {"enabled": True, "position": [-2.0, 0.0, 1.0, 1.0], "diffuse": [0.5, 0.2, 0.7, 1.0],
                            "specular": [0.5, 0.5, 0.5, 1.0], "quadratic_attenuation": 0.1}],
        material=SHINY)
    add("sphere_100k", viewport=[96, 96], camera=_cam((0.0, 0.0, 3.0)),
        mesh=_arrays(jm.sphere(1.0, 320, 160)), lighting=True,  # 101 760 triangles
        lights=[{"enabled": True, "position": [1.0, 1.0, 1.5, 0.0]},
                {"enabled": True, "position": [-1.5, -0.5, 1.0, 1.0], "diffuse": [0.3, 0.3, 0.8, 1.0],
                 "specular": [0.5, 0.5, 0.5, 1.0], "linear_attenuation": 0.2}],
        material={"diffuse": [0.8, 0.5, 0.3, 1.0], "specular": [0.9, 0.9, 0.9, 1.0], "shininess": 60})

    # --- spot + point + directional on a tessellated plane -----------------------------------
    add("plane_spot_point_directional", viewport=[96, 64], camera=_cam((0.0, -2.6, 2.2), up=(0, 0, 1), fovy=50.0),
        mesh=_arrays(jm.plane(3.0, 3.0, 40, 40)), lighting=True,  # 3200 triangles
        light_modelview=_mat(_look_at((0.0, -2.6, 2.2), (0, 0, 0), (0, 0, 1))),  # lights in world space
        lights=[{"enabled": True, "position": [0.6, 0.3, 1.2, 1.0], "spot_direction": [-0.2, -0.1, -1.0],
                 "spot_cutoff": 30.0, "spot_exponent": 10.0, "diffuse": [1.0, 0.9, 0.5, 1.0],
                 "specular": [1.0, 1.0, 1.0, 1.0]},
                {"enabled": True, "position": [-0.8, -0.4, 0.5, 1.0], "diffuse": [0.3, 0.4, 1.0, 1.0],
                 "specular": [0.5, 0.5, 0.8, 1.0], "constant_attenuation": 0.5, "quadratic_attenuation": 1.5},
                {"enabled": True, "position": [0.0, 1.0, 1.0, 0.0], "diffuse": [0.25, 0.2, 0.2, 1.0],
                 "specular": [0.2, 0.2, 0.2, 1.0], "ambient": [0.05, 0.05, 0.05, 1.0]}],
        material={"diffuse": [0.8, 0.8, 0.8, 1.0], "specular": [0.7, 0.7, 0.7, 1.0], "shininess": 32},
        light_model={"local_viewer": True, "ambient": [0.05, 0.05, 0.05, 1.0]})

    # --- colour material with lighting, tall viewport, closed cylinder ------------------------
    cyl = jm.cylinder(0.6, 1.8, 48, caps=True)
    add("cylinder_color_material_tall", viewport=[48, 80], camera=_cam((2.2, 1.0, 2.8)),
        mesh=_arrays(cyl, colors=_random_colors(len(cyl.positions), seed=11, lo=0.2, hi=1.0),
                     transform=rotation(-90, 0)),
        lighting=True, color_material={"enabled": True, "face": "FRONT", "mode": "DIFFUSE"},
        lights=[DIR_LIGHT], material={"specular": [0.4, 0.4, 0.4, 1.0], "shininess": 12})

    names = [n for n, _ in S]
    assert len(set(names)) == len(names), "scene names must be unique"
    return S


def _look_at(eye, center, up) -> np.ndarray:
    """gluLookAt's matrix (row-major), to give lights in world space via light_modelview."""
    eye, center, up = (np.asarray(v, np.float64) for v in (eye, center, up))
    f = center - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[:3, :3] = np.stack([s, u, -f])
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def shared_plans(scenes: list[dict]):
    """Load scene dicts and give each one rasterizer plan shared by every scene of the same
    mesh size, viewport and depth test (so one kernel compiles for them): ([(scene,
    plan)], number of distinct plans). One class per plan: fewer unrolled passes, about half
    the compile time of a graded plan."""
    import jax.numpy as jnp

    from jaxlight import raster, transform
    from jaxlight.raster import RasterPlan
    from jaxlight.scene import scene_from_dict

    loaded, groups = [], {}
    for s in scenes:
        sc = scene_from_dict(s)
        cam, st = sc.camera, sc.settings
        clip = transform.clip_positions(cam.projection, cam.modelview, jnp.asarray(sc.mesh.positions, cam.modelview.dtype))
        plan = raster.plan_rasterize(clip, jnp.asarray(sc.mesh.triangles, jnp.int32), cam.width, cam.height,
                                     cull=st.cull_face_mode if st.cull_face else None, front_face=st.front_face)
        key = (len(sc.mesh.positions), len(sc.mesh.triangles), cam.width, cam.height, st.depth_test)
        groups.setdefault(key, []).append(plan)
        loaded.append((sc, key))
    shared = {}
    for key, plans in groups.items():
        faces = max(p.max_faces_per_tile for p in plans)
        shared[key] = RasterPlan(
            tile_size=plans[0].tile_size,
            pair_capacity=max(p.pair_capacity for p in plans),
            clip_capacity=max(p.clip_capacity for p in plans),
            classes=((faces, max(p.tiles_capacity for p in plans)),) if faces else (),
        )
    return [(sc, shared[key]) for sc, key in loaded], len(shared)
