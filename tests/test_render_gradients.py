"""``jax.grad``, ``jax.jit`` and ``jax.vmap`` through the public API with default arguments.

A user writes ``jax.grad(lambda d: loss(jl.render(eqx.tree_at(lambda s: s.state.front.diffuse,
scene, d))))(d0)``: no ``features=``, no ``plan=``. Traced state values keep their terms live
(``features_of``), traced geometry is rasterized with a plan sized from the shapes. Each
gradient is checked against central differences in float64 along random directions (rtol
1e-4), for the lighting state, the mesh and the camera, in hard and soft mode, per vertex and
per fragment, and for ``shade_vertices``.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlight as jl
from jaxlight.raster import CapacityError

# (alpha 0.9: at exactly 1 the colour clamp has its documented one-sided slope)
SCENE = {
    "viewport": [24, 20],
    "camera": {"eye": [0.3, 0.4, 3.2], "center": [0, 0, 0], "fovy": 40, "near": 1.0, "far": 10.0},
    "lighting": True,
    "light_modelview": "camera",
    "lights": [{"enabled": True, "position": [1.5, 2.0, 3.0, 1.0], "diffuse": [0.7, 0.6, 0.5, 1],
                "specular": [0.4, 0.4, 0.4, 1], "ambient": [0.05, 0.05, 0.05, 1],
                "spot_direction": [-0.4, -0.5, -0.8], "spot_cutoff": 75.0, "spot_exponent": 2.0,
                "constant_attenuation": 0.9, "linear_attenuation": 0.1, "quadratic_attenuation": 0.02}],
    "material": {"diffuse": [0.6, 0.5, 0.4, 0.9], "specular": [0.3, 0.3, 0.3, 1], "shininess": 8.0,
                 "ambient": [0.2, 0.2, 0.2, 1]},
    "light_model": {"local_viewer": True},
    "mesh": {"primitive": {"type": "sphere", "radius": 1.0, "segments": 8, "rings": 6}},
}

# parameter -> where it lives in a Scene
WHERE = {
    "front.diffuse": lambda s: s.state.front.diffuse,
    "front.specular": lambda s: s.state.front.specular,
    "front.shininess": lambda s: s.state.front.shininess,
    "lights[0].position": lambda s: s.state.lights[0].position,
    "lights[0].spot_direction": lambda s: s.state.lights[0].spot_direction,
    "lights[0].linear_attenuation": lambda s: s.state.lights[0].linear_attenuation,
    "lights[0].quadratic_attenuation": lambda s: s.state.lights[0].quadratic_attenuation,
    "mesh.positions": lambda s: s.mesh.positions,
    "mesh.normals": lambda s: s.mesh.normals,
    "camera.modelview": lambda s: s.camera.modelview,
}


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


def make_scene(shading="PER_VERTEX"):
    """The scene in float64 with its lights world-fixed, as OpenGL code sets them after the
    view transform."""
    d = dict(SCENE, shading=shading)
    base = jl.scene_from_dict({k: v for k, v in d.items() if k != "light_modelview"})
    d["light_modelview"] = np.asarray(base.camera.modelview).tolist()
    s = jl.scene_from_dict(d)
    mesh = s.mesh._replace(positions=np.asarray(s.mesh.positions, np.float64),
                           normals=np.asarray(s.mesh.normals, np.float64))
    return eqx.tree_at(lambda s: s.mesh, s, mesh)


def directional_check(f, x0, n_dirs=3, eps=1e-6, rtol=1e-4, seed=0):
    """grad f · d against (f(x0 + eps d) - f(x0 - eps d)) / (2 eps) for random unit d."""
    x0 = jnp.asarray(x0)
    g = jax.grad(f)(x0)
    assert np.all(np.isfinite(np.asarray(g))), "gradient not finite"
    rng = np.random.default_rng(seed)
    for _ in range(n_dirs):
        d = rng.normal(size=x0.shape)
        d = jnp.asarray(d / np.linalg.norm(d))
        fd = (f(x0 + eps * d) - f(x0 - eps * d)) / (2 * eps)
        ad = jnp.vdot(g, d)
        assert abs(float(ad) - float(fd)) <= rtol * abs(float(fd)) + 1e-9, (float(ad), float(fd))
    return g


def image_loss(scene, where, mode, soft=jl.SoftSettings()):
    w = jnp.asarray(np.random.default_rng(1).uniform(0.5, 1.5, (scene.camera.height, scene.camera.width, 3)))

    def f(x):
        image = jl.render(eqx.tree_at(where, scene, x), mode, soft)
        return jnp.sum(w * image[..., :3])
    return f


# K large enough to hold every face of non-negligible weight: with fewer, the image jumps where
# the K-th and the next candidate swap (PyTorch3D's soft rasterizer behaves the same)
SOFT = jl.SoftSettings(sigma=2e-3, gamma=1e-2, faces_per_pixel=16)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hard", "soft"])
@pytest.mark.parametrize("name", list(WHERE))
def test_grad_of_render_matches_central_differences(x64, mode, name):
    scene = make_scene()
    f = image_loss(scene, WHERE[name], mode, SOFT)
    g = directional_check(f, WHERE[name](scene))
    assert np.any(np.asarray(g) != 0), f"{name}: the image does not depend on it"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["front.diffuse", "front.shininess", "lights[0].position", "mesh.normals",
                                  "mesh.positions"])
def test_grad_of_per_fragment_render_matches_central_differences(x64, name):
    scene = make_scene("PER_FRAGMENT")
    g = directional_check(image_loss(scene, WHERE[name], "hard"), WHERE[name](scene))
    assert np.any(np.asarray(g) != 0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["front.diffuse", "front.specular", "front.shininess", "lights[0].position",
                                  "lights[0].spot_direction", "lights[0].linear_attenuation", "positions",
                                  "normals"])
def test_grad_of_shade_vertices_matches_central_differences(x64, name):
    scene = make_scene()
    state, m = scene.state, scene.mesh
    mv = scene.camera.modelview
    w = jnp.asarray(np.random.default_rng(2).uniform(0.5, 1.5, (len(m.positions), 4)))
    if name in ("positions", "normals"):
        x0 = getattr(m, name)

        def f(x):
            args = {"positions": m.positions, "normals": m.normals, name: x}
            return jnp.sum(w * jl.shade_vertices(state, args["positions"], args["normals"], modelview=mv).front)
    else:
        where = WHERE[name]
        x0 = where(scene)

        def f(x):
            s = eqx.tree_at(where, scene, x).state
            return jnp.sum(w * jl.shade_vertices(s, m.positions, m.normals, modelview=mv).front)
    g = directional_check(f, x0)
    assert np.any(np.asarray(g) != 0), f"{name}: the colours do not depend on it"


def test_traced_light_position_decides_its_kind_per_value(x64):
    """A traced light position: w = 0 lights as a directional light, w != 0 as a positional
    one, exactly as when the position is concrete."""
    scene = make_scene()
    state, m, mv = scene.state, scene.mesh, scene.camera.modelview
    f = jax.jit(lambda p: jl.shade_vertices(state.with_light(0, position=p), m.positions, m.normals, modelview=mv).front)
    for p in ([0.3, 0.5, 1.0, 0.0], [1.5, 2.0, 3.0, 1.0], [3.0, 4.0, 6.0, 2.0]):
        concrete = jl.shade_vertices(state.with_light(0, position=p), m.positions, m.normals, modelview=mv).front
        np.testing.assert_allclose(f(jnp.asarray(p)), concrete, rtol=1e-12, atol=1e-14)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_jit_and_vmap_of_render(x64, mode):
    """jit and vmap of render as a function of the state and of the geometry equal the plain
    calls, one at a time."""
    scene = make_scene()
    where_d, where_p = WHERE["front.diffuse"], WHERE["mesh.positions"]

    def img(d, p):
        return jl.render(eqx.tree_at(where_p, eqx.tree_at(where_d, scene, d), p), mode, SOFT)

    rng = np.random.default_rng(3)
    ds = jnp.asarray(np.concatenate([rng.uniform(0.2, 0.8, (3, 3)), np.ones((3, 1))], axis=1))
    ps = jnp.stack([jnp.asarray(scene.mesh.positions) * s for s in (0.9, 1.0, 1.1)])
    batched = jax.vmap(img)(ds, ps)
    jitted = jax.jit(img)(ds[1], ps[1])
    for k in range(3):
        one = img(ds[k], ps[k])
        np.testing.assert_allclose(batched[k], one, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(jitted, img(ds[1], ps[1]), rtol=1e-10, atol=1e-12)
    assert float(jnp.ptp(batched[0][..., 0])) > 0.1  # a lit sphere, not a blank image


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_jit_of_grad_with_the_geometry_closed_over(x64, mode):
    """``jax.jit(jax.grad(...))`` of a render whose scene is closed over (the geometry
    concrete, only the material traced): the concrete geometry is rasterized while the jit
    traces (a measured plan, no worst case), and the image and gradient equal the eager ones."""
    scene = make_scene()
    where = WHERE["front.diffuse"]

    def loss(d):
        return jnp.sum(jl.render(eqx.tree_at(where, scene, d), mode, SOFT)[..., :3] ** 2)

    d = where(scene)
    np.testing.assert_allclose(jax.jit(loss)(d), loss(d), rtol=1e-12)
    g = jax.jit(jax.grad(loss))(d)
    np.testing.assert_allclose(g, jax.grad(loss)(d), rtol=1e-10, atol=1e-12)
    assert np.all(np.asarray(g)[:3] != 0)


@pytest.mark.slow
def test_whole_scene_filter_jit_does_not_recompile_for_a_new_name(x64):
    """The scene's name and description are text, not static configuration: renaming a scene
    neither changes the image nor compiles the render again."""
    from jaxlight.pipeline import _render

    scene = make_scene()
    f = eqx.filter_jit(lambda s: jl.render(s))
    a = f(scene)
    size = _render.plain._cache_size()
    b = f(eqx.tree_at(lambda s: (s.name, s.description), scene, ("another name", "and a description")))
    np.testing.assert_array_equal(a, b)
    assert _render.plain._cache_size() == size


@pytest.mark.slow
def test_traced_geometry_too_large_for_a_shape_plan_says_what_to_pass():
    scene = jl.scene_from_dict({"viewport": [512, 512], "camera": {"eye": [0, 0, 3], "center": [0, 0, 0]},
                                "mesh": {"primitive": {"type": "sphere", "segments": 64, "rings": 32}}})
    f = jax.jit(lambda p: jl.render(eqx.tree_at(lambda s: s.mesh.positions, scene, p)))
    with pytest.raises(CapacityError, match=r"pass plan=\.\.\..*jaxlight\.plan_scene"):
        f(jnp.asarray(scene.mesh.positions))
    plan = jl.plan_scene(scene, margin=1.5)
    g = jax.jit(lambda p: jl.render(eqx.tree_at(lambda s: s.mesh.positions, scene, p), plan=plan))
    np.testing.assert_allclose(g(jnp.asarray(scene.mesh.positions)), jl.render(scene), atol=1e-6)
