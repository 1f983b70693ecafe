"""Per-fragment (Phong-interpolated) shading against float64 NumPy references.

* An exact per-pixel reference of the *mesh*: a ray through every pixel centre is
  intersected with the eye-space triangles in float64 (Möller–Trumbore: the hit's
  barycentrics are exactly the perspective-correct ones), the vertex normals are
  interpolated with them and renormalised, and ``jaxlight/reference/`` (SPEC.md, float64)
  lights that point. jaxlight's per-fragment image must match it to float32 rounding.
* The exact *sphere*: ray-sphere intersection with the true normal. A coarse mesh is not a
  sphere (its facets are up to r (1 - cos(π/segments)) inside it and its interpolated
  normals bend), so nothing matches it exactly; what must hold is that the highlight of the
  per-fragment image is where and as bright as the sphere's, which Gouraud's is not.
* Per-vertex and per-fragment images converge as the tessellation grows.
* Specialisation on compiled HLO, gradients against central differences in float64, the
  soft rasterizer, error messages.

Every sphere is padded to one mesh size and rasterized under one shared plan (one
rasterizer compilation for the whole file, as ``test_render_mesa`` does).
"""

from __future__ import annotations

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlight as jl
from jaxlight import mesh as jm
from jaxlight import raster, transform
from jaxlight.raster import RasterPlan
from jaxlight.pipeline import SoftSettings, _render, rasterize_scene, render
from jaxlight.scene import scene_from_dict
from jaxlight.reference import reference_shade
from tests.render_scenes import frustum, translation
from tests.test_render_mesa import padded

W = H = 64
MODELVIEW = translation(0.0, 0.0, -3.2)
PROJECTION = frustum(-0.4, 0.4, -0.4, 0.4, 1.0, 10.0)
TESSELLATIONS = ((8, 4), (16, 8), (32, 16), (64, 32))  # (segments, rings): 48 .. 3968 triangles
# Not saturated anywhere (max ~0.95), so the highlight's peak is a single pixel.
MATERIAL = {"diffuse": [0.4, 0.3, 0.2, 1.0], "specular": [0.45, 0.45, 0.45, 1.0], "shininess": 40,
            "ambient": [0.2, 0.2, 0.2, 1.0]}
POINT_LIGHT = {"enabled": True, "position": [1.5, 2.0, 1.0, 1.0], "linear_attenuation": 0.05}


def sphere_scene(segments, rings, **over):
    m = jm.sphere(1.0, segments, rings)
    scene = {"viewport": [W, H], "modelview": MODELVIEW.tolist(), "projection": PROJECTION.tolist(),
             "mesh": {"positions": np.asarray(m.positions, np.float32), "normals": np.asarray(m.normals, np.float32),
                      "triangles": np.asarray(m.triangles, np.int32)},
             "lighting": True, "lights": [POINT_LIGHT], "material": MATERIAL,
             "light_model": {"local_viewer": True}}
    scene.update(over)
    return padded(scene)


@pytest.fixture(scope="module")
def plan():
    """One rasterizer plan that holds every padded sphere of this file."""
    plans = []
    for seg, rings in TESSELLATIONS:
        sc = scene_from_dict(sphere_scene(seg, rings))
        clip = transform.clip_positions(sc.camera.projection, sc.camera.modelview, jnp.asarray(sc.mesh.positions))
        plans.append(raster.plan_rasterize(clip, jnp.asarray(sc.mesh.triangles), W, H))
    faces = max(p.max_faces_per_tile for p in plans)
    return RasterPlan(tile_size=plans[0].tile_size, pair_capacity=max(p.pair_capacity for p in plans),
                      clip_capacity=max(p.clip_capacity for p in plans),
                      classes=((faces, max(p.tiles_capacity for p in plans)),))


def draw(scene_dict, plan, shading="PER_FRAGMENT", **kw):
    sc = scene_from_dict(scene_dict)
    frags = rasterize_scene(sc, plan=plan)
    return np.asarray(render(sc, fragments=frags, shading=shading, **kw), np.float64), np.asarray(frags.face_id), sc


# ----------------------------------------------------------------------------- references
def pixel_rays():
    """Eye-space ray directions through every pixel centre (row 0 = top), float64."""
    col, row = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    x_ndc, y_ndc = 2 * col / W - 1, 1 - 2 * row / H
    inv = np.linalg.inv(PROJECTION)
    near = np.stack([x_ndc, y_ndc, -np.ones_like(x_ndc), np.ones_like(x_ndc)], -1) @ inv.T
    d = near[..., :3] / near[..., 3:]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def ray_mesh(positions, normals, triangles):
    """(face id or -1, V, interpolated unit normal) per pixel: nearest ray-triangle hit."""
    P = np.c_[positions, np.ones(len(positions))] @ MODELVIEW.T
    P = P[:, :3]
    Nrm = normals @ np.linalg.inv(MODELVIEW[:3, :3])
    d = pixel_rays().reshape(-1, 3)
    a, b, c = (P[triangles[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    pv = np.cross(d[:, None, :], e2[None])  # (pixels, faces, 3)
    det = np.einsum("pfk,fk->pf", pv, e1)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1 / np.where(ok, det, 1), 0)
    s = -a  # ray origin is the eye (0, 0, 0)
    u = np.einsum("fk,pfk->pf", s, pv) * inv
    q = np.cross(s, e1)
    v = np.einsum("pk,fk->pf", d, q) * inv
    t = np.einsum("fk,fk->f", e2, q)[None] * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(hit, t, np.inf)
    f = np.argmin(t, axis=1)
    rows = np.arange(len(d))
    has = np.isfinite(t[rows, f])
    bary = np.stack([1 - u[rows, f] - v[rows, f], u[rows, f], v[rows, f]], -1)
    tri = triangles[f]
    V = np.einsum("pk,pkc->pc", bary, P[tri])
    n = np.einsum("pk,pkc->pc", bary, Nrm[tri])
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return np.where(has, f, -1).reshape(H, W), V.reshape(H, W, 3), n.reshape(H, W, 3)


def ray_sphere():
    """(hit, V, exact normal) per pixel for the unit sphere at the modelview's centre."""
    d = pixel_rays()
    centre = MODELVIEW[:3, 3]
    b = d @ centre
    disc = b * b - (centre @ centre - 1.0)
    hit = disc > 0
    t = b - np.sqrt(np.where(hit, disc, 0))
    V = d * t[..., None]
    return hit, V, V - centre


def shade_points(scene_dict, V, n):
    """Float64 SPEC.md colours (clamped primary, single colour) of eye-space points V with
    normals n, through jaxlight/reference/ (identity modelview: the points are eye space)."""
    flat = {k: v for k, v in scene_dict.items() if k not in ("mesh", "modelview", "projection", "viewport")}
    flat["mesh"] = {"positions": V.reshape(-1, 3), "normals": n.reshape(-1, 3),
                    "triangles": np.zeros((0, 3), np.int64)}
    return reference_shade(flat)["front"].reshape(V.shape[:-1] + (4,))


def interior(hit, margin=2):
    """Pixels whose (2 margin + 1)^2 neighbourhood is all covered."""
    ok = hit.copy()
    for dy in range(-margin, margin + 1):
        for dx in range(-margin, margin + 1):
            ok &= np.roll(np.roll(hit, dy, 0), dx, 1)
    return ok


# ----------------------------------------------------------------------------- tests
@pytest.mark.slow
@pytest.mark.parametrize("tess", [(16, 8), (32, 16)])
def test_matches_the_exact_per_pixel_reference_of_the_mesh(plan, tess):
    scene = sphere_scene(*tess)
    img, face_id, _ = draw(scene, plan)
    m = jm.sphere(1.0, *tess)
    f_ref, V, n = ray_mesh(np.asarray(m.positions, np.float64), np.asarray(m.normals, np.float64),
                           np.asarray(m.triangles))
    same = (f_ref >= 0) & (face_id == f_ref)
    assert same.sum() > 0.95 * (f_ref >= 0).sum()  # coverage rules differ only on edges
    ref = shade_points(scene, V, n)
    err = np.abs(img - ref).max(-1)[same]
    assert err.max() < 1e-5, err.max()  # measured 1.8e-6


@pytest.mark.slow
def test_highlight_matches_the_analytic_sphere_where_gouraud_does_not(plan):
    """Coarse mesh (16 x 8, 224 triangles): the per-fragment highlight peaks within a pixel of
    the exact sphere's and as bright (to the tessellation's normal error); Gouraud's misses."""
    scene = sphere_scene(16, 8)
    pf, _, _ = draw(scene, plan)
    pv, _, _ = draw(scene, plan, shading="PER_VERTEX")
    hit, V, n = ray_sphere()
    exact = np.where(hit[..., None], shade_points(scene, V, n), 0.0)
    assert exact[..., :3].max() < 0.99  # nothing clamped: the peak is a single pixel
    inner = interior(hit)
    lum = lambda im: np.where(inner, im[..., :3].sum(-1), -1)  # noqa: E731
    peak = np.unravel_index(np.argmax(lum(exact)), (H, W))
    peak_pf = np.unravel_index(np.argmax(lum(pf)), (H, W))
    assert np.hypot(*np.subtract(peak, peak_pf)) <= 1.0, (peak, peak_pf)
    assert abs(lum(pf).max() / lum(exact).max() - 1) < 0.02  # measured 0.4 %
    assert abs(lum(pv).max() / lum(exact).max() - 1) > 0.1  # Gouraud: 30 % dimmer, 4 px off
    highlight = inner & (lum(exact) > 0.8 * lum(exact).max())
    assert highlight.sum() >= 6
    err_pf = np.abs(pf - exact)[highlight].max()
    err_pv = np.abs(pv - exact)[highlight].max()
    assert err_pf < 0.03 and err_pv > 10 * err_pf, (err_pf, err_pv)  # measured 0.009 and 0.26


def test_per_vertex_and_per_fragment_converge_with_tessellation(plan):
    errors = []
    for tess in TESSELLATIONS:
        scene = sphere_scene(*tess)
        pf, f1, _ = draw(scene, plan)
        pv, f2, _ = draw(scene, plan, shading="PER_VERTEX")
        both = (f1 >= 0) & (f2 >= 0)
        errors.append(float(np.abs(pf - pv).max(-1)[both].mean()))
    assert all(b < a for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] < 0.1 * errors[0], errors


def test_scene_setting_and_keyword_select_the_path(plan):
    scene = sphere_scene(16, 8)
    by_keyword, _, _ = draw(scene, plan)
    by_setting, _, sc = draw({**scene, "shading": "per_fragment"}, plan, shading=None)
    assert sc.settings.shading == "PER_FRAGMENT"
    np.testing.assert_array_equal(by_keyword, by_setting)
    gouraud, _, _ = draw(scene, plan, shading=None)
    assert np.abs(gouraud - by_keyword).max() > 0.05


def test_without_renormalisation_the_normal_is_used_as_interpolated(plan):
    scene = sphere_scene(16, 8)
    plain, face_id, _ = draw(scene, plan, renormalize=False)
    m = jm.sphere(1.0, 16, 8)
    f_ref, V, _ = ray_mesh(np.asarray(m.positions, np.float64), np.asarray(m.normals, np.float64),
                           np.asarray(m.triangles))
    # the unnormalised interpolated normal, recomputed from the hit's barycentrics
    tri = np.asarray(m.triangles)[np.maximum(f_ref, 0)]
    P = (np.c_[np.asarray(m.positions, np.float64), np.ones(len(m.positions))] @ MODELVIEW.T)[:, :3]
    corners = P[tri]  # (H, W, 3, 3)
    bary = np.linalg.solve(np.swapaxes(corners, -1, -2), V[..., None])[..., 0]
    n = np.einsum("hwk,hwkc->hwc", bary, np.asarray(m.normals, np.float64)[tri])
    same = (f_ref >= 0) & (face_id == f_ref)
    ref = shade_points(scene, V, n)
    assert np.abs(plain - ref).max(-1)[same].max() < 1e-5
    assert np.linalg.norm(n, axis=-1)[same].min() < 0.99  # really shorter than unit


@pytest.mark.slow
def test_soft_mode_tends_to_the_hard_image_inside_the_silhouette(plan):
    scene = sphere_scene(32, 16)
    hard, face_id, sc = draw(scene, plan)
    soft = SoftSettings(sigma=1e-7, gamma=1e-6, faces_per_pixel=4)
    sf = rasterize_scene(sc, "soft", soft)
    img = np.asarray(render(sc, "soft", soft, fragments=sf, shading="PER_FRAGMENT"), np.float64)
    assert np.isfinite(img).all()
    # Pixels where the soft blend is one face: the nearest candidate's blend weight
    # sigmoid(-d / sigma) exp((z - z_max) / gamma) is ~ 1 and the others' sum below 1e-7.
    # Within a few sigma of an edge (~0.01 pixel) the blend mixes faces, per vertex as well.
    d, valid = np.asarray(sf.dist, np.float64), np.asarray(sf.face_id) >= 0
    z = np.where(valid, (soft.zfar - np.asarray(sf.zbuf, np.float64)) / (soft.zfar - soft.znear), 0.0)
    z_max = np.max(z, axis=-1, keepdims=True)
    weight = np.where(valid, np.exp((z - z_max) / soft.gamma) / (1 + np.exp(np.clip(d / soft.sigma, -700, 700))), 0)
    single = (weight[..., 0] > 1 - 1e-7) & (weight[..., 1:].sum(-1) < 1e-7) & (np.asarray(sf.face_id)[..., 0] == face_id)
    inner = interior(face_id >= 0, 1)
    assert single[inner].mean() > 0.8  # (a column of pixel centres lies exactly on meridian edges)
    assert np.abs(img - hard).max(-1)[inner & single].max() < 1e-5


# ----------------------------------------------------------------------------- specialisation
def _compiled_scopes(scene_dict, plan):
    sc = scene_from_dict(scene_dict)
    frags = rasterize_scene(sc, plan=plan)
    features = jl.features_of(sc.state)
    text = _render.lower(features, sc.state, sc.mesh, sc.camera, sc.settings, frags, "hard", SoftSettings(),
                         "PER_FRAGMENT").compile().as_text()
    return text, set(re.findall(r'op_name="([^"]*)"', text))


def _has(scopes, name):
    return any(f"/{name}/" in s or s.endswith(f"/{name}") for s in scopes)


def test_per_fragment_render_without_a_spot_computes_none(plan):
    spot = dict(POINT_LIGHT, spot_cutoff=25.0, spot_exponent=4.0, spot_direction=[-1.5, -2.0, -4.2])
    text_no, scopes_no = _compiled_scopes(sphere_scene(16, 8), plan)
    text_spot, scopes_spot = _compiled_scopes(sphere_scene(16, 8, lights=[spot]), plan)
    assert _has(scopes_spot, "spot") and not _has(scopes_no, "spot")
    assert not _has(scopes_no, "back_color")  # nor a back colour without two-sided lighting
    exp = lambda t: len(re.findall(r"\sexponential\(", t))  # noqa: E731
    assert exp(text_no) < exp(text_spot), (exp(text_no), exp(text_spot))


# ----------------------------------------------------------------------------- gradients
def _loss_parts(plan, spot_antialias):
    """A float64 loss over a per-fragment image of a coarse sphere lit by an attenuated
    spot whose cone edge crosses it, as a function of a flat parameter vector."""
    spot = dict(POINT_LIGHT, spot_cutoff=8.0, spot_exponent=3.0, spot_direction=[-1.5, -2.0, -4.2],
                constant_attenuation=0.9, specular=[0.8, 0.9, 1.0, 1.0])
    scene = sphere_scene(16, 8, lights=[spot], clamp_vertex_color=False, clamp_fragment_color=False,
                         light_model={"local_viewer": True, "two_side": True})
    sc32 = scene_from_dict(scene)
    frags = rasterize_scene(sc32, plan=plan)
    with jax.enable_x64(True):
        sc = scene_from_dict(scene)
        frags = eqx.tree_at(lambda f: f.bary, frags, jnp.asarray(frags.bary, jnp.float64))
        keep = ("*",)
        features = jl.features_of(sc.state, keep)
        weights = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, (H, W, 4)))

        def build(x):
            st = sc.state.with_light(0, diffuse=jnp.r_[x[0:3], 1.0], position=jnp.r_[x[3:6], 1.0],
                                     linear_attenuation=x[6], spot_exponent=x[7], spot_cutoff=x[8])
            st = eqx.tree_at(lambda s: (s.front.specular, s.front.shininess), st, (jnp.r_[x[9:12], 1.0], x[12]))
            return eqx.tree_at(lambda s: s.state, sc, st)

        def loss(x):
            img = render(build(x), fragments=frags, features=features, shading="PER_FRAGMENT",
                         spot_antialias=spot_antialias)
            return jnp.sum(weights * img)

        x0 = jnp.asarray([1.0, 1.0, 1.0, 1.5, 2.0, 1.0, 0.05, 3.0, 8.0, 0.9, 0.9, 0.9, 40.0])
        return loss, x0


def _central(f, x, eps):
    g = np.zeros(len(x))
    for i in range(len(x)):
        e = np.zeros(len(x))
        e[i] = eps
        g[i] = (float(f(x + e)) - float(f(x - e))) / (2 * eps)
    return g


@pytest.mark.slow
def test_gradients_match_finite_differences_in_float64(plan):
    loss, x0 = _loss_parts(plan, spot_antialias=False)
    with jax.enable_x64(True):
        g = np.asarray(jax.grad(loss)(x0))
        assert np.all(np.isfinite(g))
        fd = _central(jax.jit(loss), x0, 1e-6)
    # The exact cone is a step in every pixel: its derivative is honestly 0.
    assert g[8] == 0.0
    mask = np.arange(len(x0)) != 8
    np.testing.assert_allclose(g[mask], fd[mask], rtol=1e-5, atol=1e-6 * np.abs(fd).max())


@pytest.mark.slow
def test_antialiased_cone_edge_gives_the_cutoff_a_gradient(plan):
    loss, x0 = _loss_parts(plan, spot_antialias=True)
    with jax.enable_x64(True):
        g = np.asarray(jax.grad(loss)(x0))
        fd = _central(jax.jit(loss), x0, 1e-6)
    assert np.all(np.isfinite(g))
    assert abs(g[8]) > 1.0  # the edge crosses covered pixels
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())


# ----------------------------------------------------------------------------- errors
def test_bad_options_are_clear_errors(plan):
    sc = scene_from_dict(sphere_scene(8, 4))
    frags = rasterize_scene(sc, plan=plan)
    with pytest.raises(ValueError, match="shading.*PER_FRAGMENT.*'phong'"):
        render(sc, fragments=frags, shading="phong")
    with pytest.raises(ValueError, match="spot_antialias"):
        render(sc, fragments=frags, shading="PER_VERTEX", spot_antialias=True)
    with pytest.raises(jl.SceneError, match="shading"):
        scene_from_dict({**sphere_scene(8, 4), "shading": "GOURAUD"})


@pytest.mark.slow
def test_cli_render_shading_option_and_scene_field(tmp_path, capsys):
    """``jaxlight render --shading per_fragment`` and the scene file's ``"shading"`` give
    render(shading="PER_FRAGMENT"); (test_cli's small scene: its rasterizer is shared)."""
    import json

    from jaxlight.cli import main
    from jaxlight.scene import load_scene
    from tests.test_cli import SCENE

    small = dict(SCENE, viewport=[24, 16], projection=[[1.5, 0, 0, 0], [0, 1.5, 0, 0], [0, 0, -1.2, -2.2], [0, 0, -1, 0]])
    path, path_pf = tmp_path / "small.json", tmp_path / "small_pf.json"
    path.write_text(json.dumps(small))
    path_pf.write_text(json.dumps({**small, "shading": "PER_FRAGMENT"}))
    assert main(["render", str(path), "-o", str(tmp_path / "a.npy"), "--shading", "per_fragment"]) == 0
    assert "per_fragment shading" in capsys.readouterr().err
    assert main(["render", str(path_pf), "-o", str(tmp_path / "b.npy")]) == 0
    assert main(["render", str(path_pf), "-o", str(tmp_path / "c.npy"), "--shading", "per_vertex"]) == 0
    expected = np.asarray(render(load_scene(path), shading="PER_FRAGMENT"))
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), expected)
    np.testing.assert_array_equal(np.load(tmp_path / "b.npy"), expected)
    np.testing.assert_array_equal(np.load(tmp_path / "c.npy"), np.asarray(render(load_scene(path))))
    assert np.abs(np.load(tmp_path / "c.npy") - expected).max() > 0.01
    assert main(["render", str(path), "-o", str(tmp_path / "d.npy"), "--shading", "phong"]) == 2
