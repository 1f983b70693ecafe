"""render(): the composition of shade, rasterize, interpolate and blend. Gradients against
finite differences in float64 (hard mode w.r.t. lighting parameters, soft mode w.r.t.
vertex positions and lighting), soft -> hard convergence, two-sided / flat / separate
specular at the pixel level, and finite gradients on degenerate geometry."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import jaxlight as jl
import jaxlight.scene
from jaxlight import mesh as meshes
from jaxlight.pipeline import SoftSettings, plan_scene, rasterize_scene, render
from jaxlight.scene import scene_from_dict


def scene_dict(size=(20, 16), **extra):
    m = meshes.sphere(radius=1.0, segments=8, rings=6)
    d = {
        "viewport": list(size),
        "camera": {"eye": [0.3, 0.4, 3.2], "center": [0, 0, 0], "up": [0, 1, 0], "fovy": 50, "near": 0.5, "far": 10},
        "lighting": True,
        "lights": [{"enabled": True, "position": [1, 1, 2, 0], "specular": [0.6, 0.6, 0.6, 1]},
                   {"enabled": True, "position": [-1, 0.5, 2, 1], "diffuse": [0.3, 0.4, 0.6, 1],
                    "specular": [0.2, 0.2, 0.3, 1], "linear_attenuation": 0.2,
                    "spot_cutoff": 60, "spot_exponent": 2, "spot_direction": [0.3, -0.1, -1]}],
        "material": {"specular": [0.7, 0.6, 0.5, 1], "shininess": 9},
        "clamp_vertex_color": False, "clamp_fragment_color": False,
        "clear_color": [0.1, 0.0, 0.2, 1.0],
        "mesh": {"positions": m.positions, "normals": m.normals, "triangles": m.triangles},
    }
    d.update(extra)
    return d


def fd(f, x, eps):
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = eps
        g.flat[i] = (f(x + e) - f(x - e)) / (2 * eps)
    return g


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


@pytest.mark.slow
def test_hard_render_gradient_wrt_every_lighting_parameter(x64):
    scene = scene_from_dict(scene_dict())
    fragments = rasterize_scene(scene)
    features = jl.features_of(scene.state, keep={"*"})
    flat, unravel = ravel_pytree(scene.state)
    weights = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, (16, 20, 4)))

    def loss(x):
        s = jl.scene.Scene(state=unravel(x), mesh=scene.mesh, camera=scene.camera, settings=scene.settings)
        return jnp.sum(weights * render(s, features=features, fragments=fragments))

    g = jax.grad(loss)(flat)
    assert np.all(np.isfinite(g)) and np.count_nonzero(g) > 30
    live = np.flatnonzero(g)
    rng = np.random.default_rng(1)
    pick = np.concatenate([live[:: max(1, len(live) // 25)], rng.choice(len(flat), 10, replace=False)])
    f = jax.jit(loss)
    for i in pick:
        e = np.zeros(len(flat))
        e[i] = 1e-6
        num = (float(f(flat + e)) - float(f(flat - e))) / 2e-6
        np.testing.assert_allclose(g[i], num, rtol=1e-5, atol=1e-7)


@pytest.mark.slow
def test_soft_render_gradient_wrt_vertex_positions_and_light(x64):
    soft = SoftSettings(sigma=2e-3, gamma=5e-2, faces_per_pixel=16)
    base = scene_from_dict(scene_dict(size=(12, 10)))
    plan = plan_scene(base, "soft", soft, margin=2.0)
    P0 = jnp.asarray(base.mesh.positions)
    L0 = base.state.lights[0].position
    features = jl.features_of(base.state, keep={"*"})
    weights = jnp.asarray(np.random.default_rng(2).uniform(0.5, 1.5, (10, 12, 4)))

    def loss(P, light_pos):
        state = base.state.with_light(0, position=light_pos)
        s = jl.scene.Scene(state=state, mesh=base.mesh._replace(positions=P), camera=base.camera, settings=base.settings)
        return jnp.sum(weights * render(s, "soft", soft, features=features, plan=plan))

    gP, gL = jax.grad(loss, argnums=(0, 1))(P0, L0)
    assert np.all(np.isfinite(gP)) and np.all(np.isfinite(gL))
    f = jax.jit(loss)
    idx = np.argsort(-np.abs(np.asarray(gP)).ravel())[:8]  # the vertices that matter most
    for i in idx:
        e = np.zeros(P0.size)
        e[i] = 1e-6
        e = e.reshape(P0.shape)
        num = (float(f(P0 + e, L0)) - float(f(P0 - e, L0))) / 2e-6
        np.testing.assert_allclose(np.asarray(gP).ravel()[i], num, rtol=1e-4, atol=1e-6)
    numL = fd(lambda x: float(f(P0, jnp.asarray(x))), np.asarray(L0), 1e-6)
    np.testing.assert_allclose(gL[:3], numL[:3], rtol=1e-5, atol=1e-7)


@pytest.mark.slow
def test_soft_converges_to_hard_away_from_edges():
    scene = scene_from_dict(scene_dict(size=(32, 24)))
    hard = np.asarray(render(scene))
    frags = rasterize_scene(scene)
    fid = np.asarray(frags.face_id)
    interior = np.zeros_like(fid, bool)
    interior[1:-1, 1:-1] = True
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            interior &= np.roll(np.roll(fid, di, 0), dj, 1) == fid
    previous = np.inf
    for sigma in (1e-3, 1e-5, 1e-7):
        soft = np.asarray(render(scene, "soft", SoftSettings(sigma=sigma, gamma=sigma, faces_per_pixel=4)))
        err = np.max(np.abs(soft - hard)[interior])
        assert err <= previous + 1e-6
        previous = err
    assert previous < 1e-4, previous


@pytest.mark.slow
def test_two_sided_flat_and_separate_specular_pixels():
    # A plane seen from behind: with two-sided lighting its pixels take the back material.
    plane = meshes.plane(width=2, height=2)
    d = scene_dict(size=(8, 8), camera={"eye": [0, 0, -3], "center": [0, 0, 0], "up": [0, 1, 0], "fovy": 40},
                   lights=[{"enabled": True}],  # eye space: towards the viewer
                   material={"diffuse": [0.8, 0.8, 0.8, 1], "back": {"diffuse": [0.1, 0.9, 0.1, 1], "ambient": [0, 0, 0, 1]}},
                   light_model={"two_side": True, "ambient": [0, 0, 0, 1]},
                   mesh={"positions": plane.positions, "normals": plane.normals, "triangles": plane.triangles})
    img = np.asarray(render(scene_from_dict(d)))
    np.testing.assert_allclose(img[4, 4], [0.1, 0.9, 0.1, 1.0], atol=1e-6)
    # Flat: every covered pixel of each face equals its last corner's colour.
    s = scene_from_dict(scene_dict(size=(24, 20), shade_model="FLAT"))
    img = np.asarray(render(s))
    frags = rasterize_scene(s)
    shaded = jl.shade_vertices(s.state, s.mesh.positions, s.mesh.normals, modelview=s.camera.modelview)
    fid = np.asarray(frags.face_id)
    last = np.asarray(shaded.front)[np.asarray(s.mesh.triangles)[:, 2]]
    covered = fid >= 0
    np.testing.assert_allclose(img[covered], last[fid[covered]], atol=1e-6)
    # Separate specular: primary and secondary interpolated apart, then summed.
    s2 = scene_from_dict(scene_dict(size=(24, 20), light_model={"color_control": "SEPARATE_SPECULAR_COLOR"}))
    s1 = scene_from_dict(scene_dict(size=(24, 20)))
    a, b = np.asarray(render(s1)), np.asarray(render(s2))
    np.testing.assert_allclose(a[..., :3], b[..., :3], atol=1e-5)  # unclamped: the sum is the same


@pytest.mark.slow
def test_reused_fragments_give_the_same_image():
    scene = scene_from_dict(scene_dict())
    np.testing.assert_array_equal(render(scene), render(scene, fragments=rasterize_scene(scene)))


@pytest.mark.slow
def test_compact_soft_fragments_are_the_image_layout_without_the_empty_tiles(x64):
    """render computes soft fragments only on the pixels of tiles a face can reach: the same
    fragments, image and gradients as the image layout, with fewer rows. 37 x 29 pixels:
    partial tiles at the right and top edges (their rows outside the image are dropped)."""
    soft = SoftSettings(sigma=1e-3, gamma=1e-2, faces_per_pixel=4)
    d = scene_dict(size=(37, 29))
    d["camera"]["eye"] = [0.3, 0.4, 5.5]  # the sphere small in the frame: empty tiles around it
    base = scene_from_dict(d)
    plan = plan_scene(base, "soft", soft)
    dense = rasterize_scene(base, "soft", soft, plan=plan)
    compact = rasterize_scene(base, "soft", soft, plan=plan, compact=True)
    assert not dense.compact and dense.face_id.shape == (29, 37, 4)
    rows = sum(t for _, t in plan.classes) * plan.tile_size ** 2
    assert compact.face_id.shape == (rows, 4) and compact.bary.shape == (rows, 4, 3)
    assert rows < 0.6 * 29 * 37 < 5 * 4 * 64  # fewer rows than the image's pixels and its 20 tiles
    pixels = np.asarray(compact.pixels)
    inside = pixels < 29 * 37
    assert len(np.unique(pixels[inside])) == inside.sum()  # each pixel at most once
    assert np.all(np.asarray(compact.face_id)[~inside] == -1)
    back = compact.dense()
    for name in ("face_id", "bary", "dist", "zbuf", "depth"):
        np.testing.assert_array_equal(getattr(back, name), getattr(dense, name), err_msg=name)
    assert np.asarray(dense.face_id)[~np.isin(np.arange(29 * 37), pixels).reshape(29, 37)].max() == -1

    features = jl.features_of(base.state, keep={"*"})
    weights = jnp.asarray(np.random.default_rng(3).uniform(0.5, 1.5, (29, 37, 4)))

    def loss(P, light_pos, layout):
        state = base.state.with_light(0, position=light_pos)
        s = jl.scene.Scene(state=state, mesh=base.mesh._replace(positions=P), camera=base.camera, settings=base.settings)
        frags = rasterize_scene(s, "soft", soft, plan=plan, compact=layout == "compact")
        return jnp.sum(weights * render(s, "soft", soft, features=features, fragments=frags))

    P0, L0 = jnp.asarray(base.mesh.positions), base.state.lights[0].position
    grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)), static_argnums=2)
    values = {k: grad(P0, L0, k) for k in ("dense", "compact")}
    (va, (gPa, gLa)), (vb, (gPb, gLb)) = values["dense"], values["compact"]
    np.testing.assert_allclose(vb, va, rtol=1e-13)
    np.testing.assert_allclose(gPb, gPa, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(gLb, gLa, rtol=1e-10, atol=1e-14)
    assert np.abs(np.asarray(gPa)).max() > 0
    # render's own rasterization (the compact one) gives the same image
    np.testing.assert_allclose(jnp.sum(weights * render(base, "soft", soft, features=features, plan=plan)), va,
                               rtol=1e-13)


@pytest.mark.slow
def test_soft_entries_in_chunks_are_the_entries_at_once(x64, monkeypatch):
    """The per-entry geometry runs in chunks of pixels (chunked_rows, a lax.map, each chunk
    rematerialised in the backward pass): chunks of 80 rows (the last one padded) give the
    fragments, float64 gradients and forward-mode derivatives that one pass over all rows
    gives."""
    from jaxlight.raster import soft as soft_module
    soft = SoftSettings(sigma=1e-3, gamma=1e-2, faces_per_pixel=4)
    d = scene_dict(size=(37, 29))
    d["camera"]["eye"] = [0.3, 0.4, 5.5]
    base = scene_from_dict(d)
    plan = plan_scene(base, "soft", soft)
    rows = sum(t for _, t in plan.classes) * plan.tile_size ** 2
    assert rows > 3 * 80 and rows % 80 != 0  # several chunks, and padding
    features = jl.features_of(base.state, keep={"*"})
    weights = jnp.asarray(np.random.default_rng(4).uniform(0.5, 1.5, (29, 37, 4)))

    def loss(P, light_pos):
        state = base.state.with_light(0, position=light_pos)
        s = jl.scene.Scene(state=state, mesh=base.mesh._replace(positions=P), camera=base.camera, settings=base.settings)
        frags = rasterize_scene(s, "soft", soft, plan=plan, compact=True)
        return jnp.sum(weights * render(s, "soft", soft, features=features, fragments=frags)), frags

    P0, L0 = jnp.asarray(base.mesh.positions), base.state.lights[0].position
    dP = jnp.asarray(np.random.default_rng(5).normal(size=P0.shape))
    out, tangents = {}, {}
    for chunk in (None, 80):
        monkeypatch.setattr(soft_module, "CHUNK_ROWS", chunk)
        out[chunk] = jax.jit(jax.value_and_grad(loss, argnums=(0, 1), has_aux=True))(P0, L0)
        # forward mode too (optimistix builds Jacobians with it)
        tangents[chunk] = jax.jit(lambda P: jax.jvp(lambda q: loss(q, L0)[0], (P,), (dP,))[1])(P0)
    ((va, fa), (gPa, gLa)), ((vb, fb), (gPb, gLb)) = out[None], out[80]
    np.testing.assert_allclose(tangents[80], tangents[None], rtol=1e-10)
    np.testing.assert_allclose(tangents[None], jnp.vdot(gPa, dP), rtol=1e-10)
    for name in ("face_id", "bary", "dist", "zbuf", "depth"):
        np.testing.assert_allclose(getattr(fb, name), getattr(fa, name), rtol=1e-13, atol=1e-15, err_msg=name)
    np.testing.assert_allclose(vb, va, rtol=1e-13)
    np.testing.assert_allclose(gPb, gPa, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(gLb, gLa, rtol=1e-10, atol=1e-14)
    assert np.abs(np.asarray(gPa)).max() > 0


@pytest.mark.slow
def test_soft_render_of_nothing_visible_is_the_clear_colour():
    soft = SoftSettings(sigma=1e-4, gamma=1e-4, faces_per_pixel=4)
    d = scene_dict(size=(16, 12))
    d["camera"]["eye"], d["camera"]["center"] = [0.0, 0.0, 3.0], [0.0, 0.0, 6.0]  # looking away
    scene = scene_from_dict(d)
    frags = rasterize_scene(scene, "soft", soft, compact=True)
    assert frags.face_id.shape[0] == 0
    img = np.asarray(render(scene, "soft", soft, fragments=frags))
    np.testing.assert_array_equal(img, np.broadcast_to(np.float32([0.1, 0.0, 0.2, 1.0]), (12, 16, 4)))


@pytest.mark.slow
@pytest.mark.parametrize("case", ["zero_area", "edge_on", "behind_eye"])
def test_no_nan_in_soft_gradients_on_degenerate_geometry(case):
    P = np.array([[-0.5, -0.5, -2.0], [0.5, -0.5, -2.0], [0.0, 0.5, -2.0], [0.2, 0.1, -1.5], [0.2, 0.1, -1.5], [0.2, 0.1, -1.5]])
    if case == "edge_on":
        P[3:] = [[0.0, -0.5, -1.0], [0.0, 0.5, -3.0], [0.0, 0.0, -2.0]]
    if case == "behind_eye":
        P[3:] = [[-0.5, -0.3, -2.0], [0.5, -0.3, -2.0], [0.0, 0.2, 1.0]]
    d = scene_dict(size=(10, 10), camera={"eye": [0, 0, 0], "center": [0, 0, -1], "up": [0, 1, 0], "fovy": 60, "near": 0.1},
                   mesh={"positions": P.tolist(), "normals": [[0, 0, 1]] * 6, "triangles": [[0, 1, 2], [3, 4, 5]]})
    scene = scene_from_dict(d)
    for sigma in (1e-4, 1e-7):
        soft = SoftSettings(sigma=sigma, gamma=1e-8 if sigma < 1e-6 else 1e-4, faces_per_pixel=2)
        plan = plan_scene(scene, "soft", soft, margin=2.0)
        features = jl.features_of(scene.state, keep={"*"})

        def loss(Pos):
            s = jl.scene.Scene(state=scene.state, mesh=scene.mesh._replace(positions=Pos), camera=scene.camera,
                               settings=scene.settings)
            return jnp.sum(render(s, "soft", soft, features=features, plan=plan) ** 2)

        g = jax.grad(loss)(jnp.asarray(scene.mesh.positions))
        assert np.all(np.isfinite(g)), (case, sigma)
