"""Per-fragment shading against real OpenGL: jaxlight's hard render with
``shading="PER_FRAGMENT"`` (float32) vs Mesa llvmpipe running a GLSL fragment shader of
SPEC.md's equation (``jaxlight/mesa/glsl_oracle.py``) on the same scene dicts.

* coverage: Mesa's from two draws with different clear colours (as ``test_render_mesa``),
  jaxlight's from ``face_id >= 0``; they must agree on >= 99.9 % of the pixels;
* colour: where both cover a pixel, max |jaxlight - Mesa| over RGBA <= 1e-4 — except on the
  pixels whose fragment lies within ``CONE_BAND`` of a spot cone's edge (|v·ŝ - cos cutoff|,
  computed from jaxlight's interpolated eye-space position in float64): there the two
  float32 evaluations of ``v·ŝ`` may fall on different sides of the exact step. Those
  pixels are counted and must be a small minority of the edge.

All Mesa images come from ONE subprocess; jaxlight shares one rasterizer plan over the
scenes (padded to one mesh size, as in ``test_render_mesa``). ``-s`` prints the table.
"""

from __future__ import annotations

import numpy as np
import pytest

from jaxlight import mesh as jm
from jaxlight import mesa
from tests.mesa_required import require_glsl
from tests.render_scenes import _arrays, _cam, _random_colors, frustum, rotation, translation
from tests.test_render_mesa import CLEAR_A, CLEAR_B, padded

pytestmark = pytest.mark.mesa

COVERAGE_MIN = 0.999
COLOUR_TOL = 1e-4
CONE_BAND = 1e-5  # |v·ŝ - cos cutoff| below which a pixel is on the cone's edge

SHINY = {"diffuse": [0.8, 0.6, 0.4, 1.0], "specular": [0.6, 0.6, 0.6, 1.0], "shininess": 24}


def _mat(m):
    return np.asarray(m, np.float64).tolist()


def glsl_scenes() -> list[tuple[str, dict]]:
    S = []

    def add(name, **scene):
        S.append((name, {"viewport": [64, 64], **scene}))

    sph = _arrays(jm.sphere(1.0, 24, 12))  # 528 triangles: coarse, so Phong differs from Gouraud
    cam = _cam((0.4, 0.3, 3.4))
    add("directional_specular", camera=cam, mesh=sph, lighting=True,
        lights=[{"enabled": True, "position": [0.4, 0.6, 1.0, 0.0]}],
        material={**SHINY, "shininess": 40})
    add("point_attenuated_local_viewer", camera=cam, mesh=sph, lighting=True,
        lights=[{"enabled": True, "position": [1.2, 1.0, -1.6, 1.0], "constant_attenuation": 0.5,
                 "linear_attenuation": 0.3, "quadratic_attenuation": 0.2, "diffuse": [1.0, 0.9, 0.7, 1.0]}],
        material={"diffuse": [0.3, 0.7, 0.9, 1.0], "specular": [0.9, 0.9, 0.9, 1.0], "shininess": 60},
        light_model={"local_viewer": True})
    add("spot_exponent_local_viewer", camera=cam, mesh=sph, lighting=True,
        lights=[{"enabled": True, "position": [1.0, 1.5, 0.5, 1.0], "spot_direction": [-0.45, -0.6, -1.0],
                 "spot_cutoff": 14.0, "spot_exponent": 6.0, "linear_attenuation": 0.1}],
        material=SHINY, light_model={"local_viewer": True, "ambient": [0.05, 0.05, 0.05, 1.0]})
    plane = _arrays(jm.plane(3.0, 3.0, 6, 6))  # 72 triangles: the cone edge crosses them
    add("spot_hard_edge_on_plane", projection=_mat(frustum(-0.5, 0.5, -0.5, 0.5, 1.0, 10.0)),
        modelview=_mat(translation(0, 0, -3.0) @ rotation(-50, 0)), mesh=plane, lighting=True,
        light_modelview=_mat(translation(0, 0, -3.0) @ rotation(-50, 0)),
        lights=[{"enabled": True, "position": [0.3, 0.2, 1.5, 1.0], "spot_direction": [-0.2, -0.1, -1.0],
                 "spot_cutoff": 30.0, "diffuse": [1.0, 0.8, 0.5, 1.0]},
                {"enabled": True, "position": [0.0, 0.0, 1.0, 0.0], "diffuse": [0.1, 0.1, 0.2, 1.0],
                 "specular": [0.0, 0.0, 0.0, 1.0]}],
        material={"diffuse": [0.8, 0.8, 0.8, 1.0], "specular": [0.5, 0.5, 0.5, 1.0], "shininess": 20})
    two_mat = {"front": {"diffuse": [0.9, 0.7, 0.2, 1.0], "specular": [0.5, 0.5, 0.5, 1.0], "shininess": 30},
               "back": {"diffuse": [0.2, 0.4, 1.0, 0.8], "ambient": [0.1, 0.0, 0.3, 1.0],
                        "specular": [0.9, 0.2, 0.2, 1.0], "shininess": 12, "emission": [0.05, 0.0, 0.0, 1.0]}}
    two_lights = [{"enabled": True, "position": [0.0, 0.5, 1.0, 0.0]},
                  {"enabled": True, "position": [0.0, -0.4, -3.0, 1.0], "diffuse": [0.8, 0.8, 0.6, 1.0],
                   "specular": [0.5, 0.5, 0.5, 1.0], "quadratic_attenuation": 0.05}]
    tube = _arrays(jm.cylinder(0.8, 2.0, 32, caps=False))
    add("two_side_tube_inside", camera=_cam((0.3, 2.4, 1.9), up=(0, 0, 1), fovy=55.0), mesh=tube,
        lighting=True, lights=two_lights, material=two_mat, light_model={"two_side": True})
    add("two_side_cw_flat_facets", camera=_cam((0.5, 2.6, 2.0), up=(0, 0, 1), fovy=55.0),
        mesh=_arrays(jm.cylinder(0.8, 2.0, 12, caps=False)), lighting=True, lights=two_lights,
        material=two_mat, light_model={"two_side": True, "local_viewer": True}, front_face="CW",
        shade_model="FLAT")
    low = _arrays(jm.sphere(1.0, 10, 6))
    for pv in ("LAST", "FIRST"):
        add(f"flat_facets_point_{pv.lower()}", camera=_cam((0.3, 0.5, 3.3)), mesh=low, lighting=True,
            shade_model="FLAT", provoking_vertex=pv,
            lights=[{"enabled": True, "position": [2.0, 1.5, 2.0, 1.0], "specular": [1, 1, 1, 1]}],
            material={"diffuse": [0.7, 0.7, 0.9, 1.0], "specular": [0.7, 0.7, 0.7, 1.0], "shininess": 16})
    add("separate_specular_global_ambient", camera=_cam((0.0, 0.0, 3.4)), mesh=sph, lighting=True,
        lights=[{"enabled": True, "position": [-0.5, 0.7, 1.0, 0.0], "specular": [0.9, 0.8, 1.0, 1.0]}],
        material={"diffuse": [0.6, 0.2, 0.2, 0.7], "specular": [1.0, 1.0, 1.0, 1.0], "shininess": 80,
                  "emission": [0.05, 0.02, 0.0, 1.0]},
        light_model={"color_control": "SEPARATE_SPECULAR_COLOR", "ambient": [0.3, 0.1, 0.1, 1.0],
                     "local_viewer": True})
    tor = jm.torus(1.0, 0.4, 24, 12)
    tor_colors = _random_colors(len(tor.positions), seed=3)
    add("color_material_ambient_diffuse", camera=_cam((0.0, -2.6, 2.2), up=(0, 0, 1)),
        mesh=_arrays(tor, colors=tor_colors), lighting=True,
        color_material={"enabled": True, "face": "FRONT_AND_BACK", "mode": "AMBIENT_AND_DIFFUSE"},
        lights=[{"enabled": True, "position": [0.3, 0.4, 1.0, 0.0]},
                {"enabled": True, "position": [-2.0, 1.0, 1.0, 1.0], "diffuse": [0.4, 0.4, 0.8, 1.0],
                 "specular": [0.4, 0.4, 0.4, 1.0], "linear_attenuation": 0.2}],
        material={"specular": [0.5, 0.5, 0.5, 1.0], "shininess": 30})
    add("color_material_specular_separate", camera=_cam((0.0, -2.6, 2.2), up=(0, 0, 1)),
        mesh=_arrays(tor, colors=tor_colors), lighting=True,
        color_material={"enabled": True, "face": "FRONT", "mode": "SPECULAR"},
        light_model={"color_control": "SEPARATE_SPECULAR_COLOR", "local_viewer": True},
        lights=[{"enabled": True, "position": [0.5, 0.2, 3.0, 1.0]}], material={"shininess": 20})
    add("color_material_emission_unlit_light", camera=_cam((0.0, -2.6, 2.2), up=(0, 0, 1)),
        mesh=_arrays(tor, colors=tor_colors), lighting=True,
        color_material={"enabled": True, "mode": "EMISSION"},
        lights=[{"enabled": True, "position": [0.0, 0.0, 1.0, 0.0], "diffuse": [0.3, 0.3, 0.3, 1.0]}])
    scaled = _mat(translation(0, 0, -4.0) @ np.diag([1.6, 1.6, 1.6, 1.0]) @ rotation(20, 0))
    for flag in ("normalize", "rescale_normal"):
        add(f"scaled_modelview_{flag}", projection=_mat(frustum(-0.6, 0.6, -0.6, 0.6, 1.5, 10.0)),
            modelview=scaled, mesh=sph, lighting=True, **{flag: True},
            lights=[{"enabled": True, "position": [1.0, 1.0, 1.0, 0.0]}], material={**SHINY, "shininess": 50})
    add("four_lights_world_fixed_unclamped", camera=cam, mesh=sph, lighting=True,
        light_modelview=_mat(np.asarray(_look_at(cam))),
        lights=[{"enabled": True, "position": [2.0, 0.0, 1.0, 0.0], "diffuse": [0.9, 0.2, 0.2, 1.0]},
                {"enabled": True, "position": [0.0, 2.0, 1.5, 1.0], "diffuse": [0.2, 0.9, 0.2, 1.0],
                 "quadratic_attenuation": 0.1},
                {"enabled": True, "position": [-1.5, -0.5, 2.0, 1.0], "spot_direction": [1.5, 0.5, -2.0],
                 "spot_cutoff": 20.0, "spot_exponent": 2.0, "diffuse": [0.3, 0.3, 1.5, 1.0],
                 "specular": [2.0, 2.0, 2.0, 1.0]},
                {"enabled": True, "position": [0.0, 0.0, 3.0, 1.0], "ambient": [0.2, 0.2, 0.2, 1.0],
                 "diffuse": [0.6, 0.6, 0.6, 1.0], "specular": [1.0, 1.0, 1.0, 1.0]}],
        material={**SHINY, "shininess": 10}, clamp_vertex_color=False, clamp_fragment_color=False)
    add("lighting_off_vertex_colors", camera=_cam((0.0, -2.6, 2.2), up=(0, 0, 1)),
        mesh=_arrays(tor, colors=tor_colors), lighting=False)
    return S


def _look_at(cam):
    from jaxlight.mesa import look_at

    return look_at(cam["eye"], cam["center"], cam["up"])


SCENES = [(n, {**s, "shading": "PER_FRAGMENT"}) for n, s in glsl_scenes()]
NAMES = [n for n, _ in SCENES]


def _jaxlight_all(scenes):
    """[(image, face_id, cone_g)]: per-fragment hard renders under one shared plan, and per
    pixel the smallest |v·ŝ - cos cutoff| over the spot lights (float64; inf without spots)."""
    import jax.numpy as jnp

    from jaxlight.per_fragment import fragment_inputs
    from jaxlight.pipeline import rasterize_scene, render

    from .render_scenes import shared_plans

    planned, _ = shared_plans(scenes)
    out = []
    for sc, plan in planned:
        frags = rasterize_scene(sc, "hard", plan=plan)
        img = np.asarray(render(sc, "hard", fragments=frags))
        assert sc.settings.shading == "PER_FRAGMENT" and img.dtype == np.float32
        V, _, _ = fragment_inputs(sc.state, sc.camera.modelview, jnp.asarray(sc.mesh.positions),
                                  jnp.asarray(sc.mesh.normals), None, frags)
        V = np.asarray(V, np.float64)
        g = np.full(V.shape[:2], np.inf)
        sides = None  # (pixels inside, outside) the first spot light's cone
        for light in sc.state.lights:
            cutoff = float(light.spot_cutoff)
            if not bool(light.enabled) or cutoff == 180:
                continue
            p = np.asarray(light.position, np.float64)
            v = V - p[:3] / p[3] if p[3] != 0 else np.broadcast_to(p[:3], V.shape)
            v = v / np.linalg.norm(v, axis=-1, keepdims=True)
            s = np.asarray(light.spot_direction, np.float64)
            c = 0.0 if cutoff == 90 else np.cos(np.deg2rad(cutoff))
            signed = v @ (s / np.linalg.norm(s)) - c
            g = np.minimum(g, np.abs(signed))
            if sides is None:
                cov = np.asarray(frags.face_id) >= 0
                sides = (int(np.sum(cov & (signed > 0))), int(np.sum(cov & (signed < 0))))
        out.append((img, np.asarray(frags.face_id), g, sides))
    return out


@pytest.fixture(scope="module")
def results():
    require_glsl()
    scenes = [padded(s) for _, s in SCENES]
    variants = []
    for s in scenes:
        variants += [{**s, "clear_color": list(CLEAR_A)}, {**s, "clear_color": list(CLEAR_B)}]
    images = mesa.render_images_glsl([{k: v for k, v in s.items() if k != "shading"} for s in variants])
    out = {}
    for k, ((name, scene), (j_img, face_id, g, sides)) in enumerate(zip(SCENES, _jaxlight_all(scenes))):
        a, b = images[2 * k], images[2 * k + 1]
        m_cov = np.any(a != np.asarray(CLEAR_A), axis=-1) | np.any(b != np.asarray(CLEAR_B), axis=-1)
        j_cov = face_id >= 0
        both = m_cov & j_cov
        on_edge = both & (g < CONE_BAND)
        compared = both & ~on_edge
        err = np.abs(j_img.astype(np.float64) - a).max(axis=-1)
        out[name] = {
            "pixels": m_cov.size, "agree": int(np.sum(m_cov == j_cov)), "both": int(both.sum()),
            "on_edge": int(on_edge.sum()), "edge_mismatch": int(np.sum(on_edge & (err > COLOUR_TOL))),
            "max_err": float(err[compared].max()) if compared.any() else 0.0,
            "mean_err": float(err[compared].mean()) if compared.any() else 0.0,
            "mesa_stable": bool(np.array_equal(a[m_cov], b[m_cov])),
            "worst": tuple(int(v) for v in np.unravel_index(np.argmax(np.where(compared, err, -1)), err.shape)),
            "all_finite": bool(np.isfinite(j_img).all()),
            "cone_sides": sides,
            "mesa": a,
            "mesa_covered": m_cov,
        }
    lines = ["", f"{'scene':40s} {'cov%':>6s} {'agree%':>8s} {'edge px':>7s} {'max err':>9s} {'mean err':>9s}"]
    for name, r in out.items():
        lines.append(f"{name:40s} {100 * r['both'] / r['pixels']:6.1f} {100 * r['agree'] / r['pixels']:8.3f} "
                     f"{r['on_edge']:7d} {r['max_err']:9.2e} {r['mean_err']:9.2e}")
    print("\n".join(lines))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_per_fragment_matches_mesa_glsl(results, name):
    r = results[name]
    assert r["all_finite"]
    assert r["mesa_stable"], "Mesa drew different fragments under the two clear colours"
    assert r["agree"] / r["pixels"] >= COVERAGE_MIN, f"coverage agrees on {r['agree']} of {r['pixels']} pixels"
    assert r["both"] > 0.05 * r["pixels"], "the scene hardly draws anything"
    assert r["max_err"] <= COLOUR_TOL, f"max colour error {r['max_err']:.3g} at pixel {r['worst']}"


@pytest.mark.slow
def test_scene_set_covers_the_light_model(results):
    assert len(results) >= 10
    flags = {n: s for n, s in SCENES}
    kinds = set()
    for s in flags.values():
        for light in s.get("lights", []):
            if light.get("spot_cutoff", 180) != 180:
                kinds.add("spot")
            elif light.get("position", [0, 0, 1, 0])[3] != 0:
                kinds.add("point_attenuated" if any(light.get(k, 0) for k in
                          ("linear_attenuation", "quadratic_attenuation")) else "point")
            else:
                kinds.add("directional")
        lm = s.get("light_model", {})
        kinds |= {k for k in ("local_viewer", "two_side") if lm.get(k)}
        if lm.get("color_control") == "SEPARATE_SPECULAR_COLOR":
            kinds.add("separate_specular")
        if "ambient" in lm:
            kinds.add("global_ambient")
        if s.get("color_material", {}).get("enabled"):
            kinds.add("color_material")
    assert {"directional", "point_attenuated", "spot", "local_viewer", "two_side", "separate_specular",
            "global_ambient", "color_material"} <= kinds
    # The cone edges really cross covered pixels, and the excluded edge band stays thin.
    edge = sum(r["on_edge"] for r in results.values())
    both = sum(r["both"] for r in results.values())
    assert edge <= 0.002 * both, f"{edge} of {both} pixels are on a cone edge"


def test_cone_edges_cross_the_images(results):
    for name in ("spot_exponent_local_viewer", "spot_hard_edge_on_plane", "four_lights_world_fixed_unclamped"):
        inside, outside = results[name]["cone_sides"]
        assert inside > 50 and outside > 50, (name, inside, outside)


def test_the_oracle_is_per_fragment(results):
    """The GLSL images are not Gouraud's: Mesa's own fixed-function image of the coarse
    sphere differs from them by far more than the tolerance (the highlight)."""
    from jaxlight.mesa import render_images

    by_name = dict(SCENES)
    for name in ("directional_specular", "spot_exponent_local_viewer"):
        scene = {k: v for k, v in padded(by_name[name]).items() if k != "shading"}
        gouraud = render_images([{**scene, "clear_color": list(CLEAR_A)}])[0]
        cov = results[name]["mesa_covered"]
        assert np.array_equal(np.any(gouraud != np.asarray(CLEAR_A), axis=-1), cov)  # same coverage (ftransform)
        diff = np.abs(gouraud - results[name]["mesa"])[cov].max()
        print(f"{name}: max |fixed-function - GLSL| = {diff:.3f}")
        assert diff > 0.02, (name, diff)
