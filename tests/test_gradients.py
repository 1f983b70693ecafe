"""Gradients with respect to every continuous parameter agree with central finite
differences in float64, and no gradient is NaN or inf at the edge cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import jaxlight as jl
from jaxlight.vertex import _shade_vertices


def general_state():
    """Every term live: attenuated spot, directional spot, point light, local viewer,
    two-sided, separate specular, unclamped (so that no clamp kink sits near the point)."""
    front = jl.Material(ambient=(0.3, 0.2, 0.1, 1), diffuse=(0.7, 0.5, 0.4, 0.9),
                        specular=(0.6, 0.7, 0.8, 1), emission=(0.05, 0.02, 0.01, 1), shininess=12.0)
    back = jl.Material(ambient=(0.1, 0.3, 0.2, 1), diffuse=(0.4, 0.6, 0.3, 1),
                       specular=(0.5, 0.4, 0.3, 1), emission=(0.02, 0.03, 0.04, 1), shininess=7.0)
    state = jl.LightingState.default(
        lighting=True, front=front, back=back,
        light_model=jl.LightModel(ambient=(0.15, 0.1, 0.05, 1), local_viewer=True, two_side=True,
                                  color_control="SEPARATE_SPECULAR_COLOR"),
        clamp_vertex_color=False,
    )
    state = state.with_light(0, enabled=True, position=(0.5, 1.5, 3.0, 1.0), ambient=(0.1, 0.2, 0.1, 1),
                             diffuse=(0.9, 0.8, 0.7, 1), specular=(0.8, 0.9, 1.0, 1),
                             spot_direction=(-0.1, -0.3, -1.0), spot_cutoff=60.0, spot_exponent=3.5,
                             constant_attenuation=0.8, linear_attenuation=0.2, quadratic_attenuation=0.05)
    state = state.with_light(1, enabled=True, position=(-0.3, 0.4, 0.9, 0.0), ambient=(0.05, 0.05, 0.1, 1),
                             diffuse=(0.5, 0.4, 0.6, 1), specular=(0.3, 0.2, 0.4, 1),
                             spot_direction=(0.1, -0.2, -0.9), spot_cutoff=40.0, spot_exponent=2.0)
    state = state.with_light(2, enabled=True, position=(1.0, -1.0, 2.0, 1.0),
                             diffuse=(0.3, 0.3, 0.2, 1), specular=(0.2, 0.2, 0.2, 1),
                             linear_attenuation=0.3)
    return state


def mesh(n=6, seed=1):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-0.5, 0.5, size=(n, 3)) + np.array([0.0, 0.0, -0.5])
    N = rng.normal(size=(n, 3)) * 0.3 + np.array([0.0, 0.0, 1.0])
    N[::2] *= -1  # some vertices face away: their back colour is lit
    C = rng.uniform(0.2, 0.9, size=(n, 4))
    return P, N, C


def loss_fn(features, structure_fn, weights, evaluation="auto"):
    def loss(flat, modelview, P, N, C):
        state = structure_fn(flat)
        out = _shade_vertices(features, state, modelview, P, N, C, evaluation=evaluation)
        parts = [out.front, out.back, out.front_secondary, out.back_secondary]
        return sum(jnp.sum(w * o) for w, o in zip(weights, parts))
    return loss


def central_differences(f, x, eps):
    x = np.asarray(x, dtype=np.float64)
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = eps
        g.flat[i] = (f(x + e) - f(x - e)) / (2 * eps)
    return g


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


def _check(state, P, N, C, modelview=None, color_material=None, eps=1e-6, rtol=1e-6, atol=1e-8, evaluation="auto"):
    features = jl.features_of(state, keep={"*"})
    flat, unravel = ravel_pytree(state)
    rng = np.random.default_rng(7)
    weights = [jnp.asarray(rng.uniform(0.5, 1.5, size=(len(P), 4))) for _ in range(4)]
    modelview = jnp.eye(4) if modelview is None else jnp.asarray(modelview)
    loss = jax.jit(loss_fn(features, unravel, weights, evaluation))  # one program for the many evaluations
    args = (modelview, jnp.asarray(P), jnp.asarray(N), jnp.asarray(C))
    grads = jax.grad(loss, argnums=(0, 1, 2, 3, 4))(flat, *args)
    fd_state = central_differences(lambda x: float(loss(jnp.asarray(x), *args)), flat, eps)
    np.testing.assert_allclose(grads[0], fd_state, rtol=rtol, atol=atol)
    # forward mode (what optimistix uses for Jacobians) agrees with reverse mode
    jvp_dir = jnp.asarray(rng.normal(size=flat.shape))
    _, t = jax.jvp(lambda f: loss(f, *args), (flat,), (jvp_dir,))
    np.testing.assert_allclose(t, jnp.dot(grads[0], jvp_dir), rtol=1e-9, atol=1e-10)
    for k, name in enumerate(["modelview", "positions", "normals", "colors"], start=1):
        def f_arg(x, k=k):
            a = list(args)
            a[k - 1] = jnp.asarray(x)
            return float(loss(flat, *a))
        fd = central_differences(f_arg, args[k - 1], eps)
        np.testing.assert_allclose(grads[k], fd, rtol=rtol, atol=atol, err_msg=name)
    return grads


@pytest.mark.slow
@pytest.mark.parametrize("evaluation", ["reference", "cpu"])
def test_gradients_every_parameter_match_finite_differences(x64, evaluation):
    state = general_state()
    P, N, C = mesh()
    grads = _check(state, P, N, C, evaluation=evaluation)
    g_state = grads[0]
    assert np.all(np.isfinite(g_state))
    # Every light and material colour channel that enters the equation has a non-zero gradient.
    g = jax.tree_util.tree_map(np.asarray, ravel_pytree(state)[1](g_state))
    for name in ("ambient", "diffuse", "specular", "emission"):
        assert np.all(g.front.__getattribute__(name)[:3] != 0), name
    assert g.lights[0].spot_exponent != 0 and g.lights[0].quadratic_attenuation != 0
    assert np.all(g.lights[0].position[:3] != 0) and np.all(g.lights[1].spot_direction != 0)
    assert g.front.shininess != 0 and g.back.shininess != 0


@pytest.mark.slow
def test_gradients_with_modelview_normalize_and_colour_material(x64):
    for cm_mode in ("AMBIENT_AND_DIFFUSE", "SPECULAR", "EMISSION"):
        state = general_state()
        state = jl.LightingState(**{**{f: getattr(state, f) for f in state.__dataclass_fields__},
                                    "normalize": True,
                                    "color_material": jl.ColorMaterial(enabled=True, face="FRONT", mode=cm_mode)})
        P, N, C = mesh(seed=3)
        angle = 0.3
        mv = np.array([[np.cos(angle), 0, np.sin(angle), 0.1], [0, 1.3, 0, -0.2],
                       [-np.sin(angle), 0, np.cos(angle), -0.4], [0, 0, 0, 1.0]])
        _check(state, P, N, C, modelview=mv)


@pytest.mark.slow
def test_gradients_rescale_normal(x64):
    state = general_state()
    state = jl.LightingState(**{**{f: getattr(state, f) for f in state.__dataclass_fields__}, "rescale_normal": True})
    P, N, C = mesh(seed=4)
    mv = np.diag([2.0, 2.0, 2.0, 1.0])
    mv[:3, 3] = (0.1, 0.2, -1.0)
    _check(state, P, N, C, modelview=mv)


EDGE_CASES = {
    "light_at_vertex": dict(light=dict(position=(0.0, 0.0, 0.0, 1.0), linear_attenuation=0.5), P=(0, 0, 0)),
    "light_at_vertex_spot": dict(light=dict(position=(0.0, 0.0, 0.0, 1.0), spot_cutoff=90.0, spot_exponent=2.0), P=(0, 0, 0)),
    "zero_attenuation_at_vertex": dict(light=dict(position=(0.0, 0.0, 0.0, 1.0), constant_attenuation=0.0), P=(0, 0, 0)),
    "zero_normal": dict(light=dict(), N=(0, 0, 0)),
    "zero_normal_normalize": dict(light=dict(), N=(0, 0, 0), normalize=True),
    "n_dot_h_zero_shininess_0": dict(light=dict(position=(1.0, 0.0, 0.0, 0.0)), N=(0, 0, 1), shininess=0.0),
    "n_dot_h_zero_shininess_half": dict(light=dict(position=(1.0, 0.0, -1.0, 0.0)), N=(0, 0, 1), shininess=0.5),
    "spot_exponent_0_on_edge": dict(light=dict(position=(0.0, 0.0, 1.0, 1.0), spot_cutoff=90.0,
                                               spot_direction=(1.0, 0.0, 0.0)), P=(0, 0, 0)),
    "spot_cutoff_0": dict(light=dict(position=(0.0, 0.0, 1.0, 1.0), spot_cutoff=0.0), P=(0, 0, 0)),
    "huge_attenuation": dict(light=dict(position=(0.0, 0.0, 1.0, 1.0), quadratic_attenuation=1e30), P=(0, 0, 0)),
    # k_c = 1e-30: att = 1e30 and d att / d k_c = -1e60, capped at the float maximum. (With the
    # light 1e6 away, d att / d k_q = -d²/den² = -1e72 has no float32 value at all: use x64.)
    "tiny_attenuation": dict(light=dict(position=(0.0, 0.0, 1.0, 1.0), constant_attenuation=1e-30), P=(0, 0, 0)),
    "far_light": dict(light=dict(position=(0.0, 0.0, 1e6, 1.0), quadratic_attenuation=1e-12), P=(0, 0, 0)),
    "directional_zero_direction": dict(light=dict(position=(0.0, 0.0, 0.0, 0.0)), P=(0, 0, 0)),
    "half_vector_zero": dict(light=dict(position=(0.0, 0.0, -1.0, 0.0)), P=(0, 0, 0)),
    "vertex_at_eye_local_viewer": dict(light=dict(), P=(0, 0, 0), local_viewer=True),
}


# Where the float64 reference refuses the input (GL leaves it undefined), jaxlight's documented
# value (README "Numerics"): VP = normalize(0) = 0 leaves the ambient terms, 0.04 + 0.2 * 0.2;
# all-zero attenuation is 1/float_min, and the clamped colour saturates.
DOCUMENTED = {"directional_zero_direction": 0.08, "zero_attenuation_at_vertex": 1.0}


def _edge_case_scene(spec, light):
    """The edge case as a scene dict for the float64 reference."""
    return {"lighting": True, "normalize": spec.get("normalize", False),
            "light_model": {"local_viewer": spec.get("local_viewer", False), "two_side": True},
            "material": {"front": {"specular": [1, 1, 1, 1], "shininess": spec.get("shininess", 5.0)}},
            "lights": [{"enabled": True, **{k: list(v) if isinstance(v, tuple) else v for k, v in light.items()}}],
            "mesh": {"positions": [list(spec.get("P", (0.1, 0.2, -1.0)))],
                     "normals": [list(spec.get("N", (0.0, 0.0, 1.0)))], "triangles": []}}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(EDGE_CASES))
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_no_nan_at_edge_cases(case, dtype):
    from jaxlight.reference import reference_shade

    spec = EDGE_CASES[case]
    with jax.enable_x64(dtype == "float64"):
        light = dict(diffuse=(1, 1, 1, 1), specular=(1, 1, 1, 1), ambient=(0.2, 0.2, 0.2, 1))
        light.update(spec["light"])
        state = jl.LightingState.default(
            lighting=True,
            front=jl.Material(specular=(1, 1, 1, 1), shininess=spec.get("shininess", 5.0)),
            light_model=jl.LightModel(local_viewer=spec.get("local_viewer", False), two_side=True),
            normalize=spec.get("normalize", False),
        ).with_light(0, enabled=True, **light)
        features = jl.features_of(state, keep={"*"})
        flat, unravel = ravel_pytree(state)
        P = jnp.asarray([spec.get("P", (0.1, 0.2, -1.0))], dtype)
        N = jnp.asarray([spec.get("N", (0.0, 0.0, 1.0))], dtype)

        def loss(flat, P, N):
            out = _shade_vertices(features, unravel(flat), jnp.eye(4, dtype=dtype), P, N, None)
            return jnp.sum(out.front) + jnp.sum(out.back)

        value = loss(flat, P, N)
        grads = jax.grad(loss, argnums=(0, 1, 2))(flat, P, N)
        assert np.isfinite(value)
        for g in grads:
            assert np.all(np.isfinite(g)), case
        # Forward mode along each parameter, as optimistix builds its Jacobians.
        assert np.all(np.isfinite(jax.jacfwd(loss)(flat, P, N)))
        # and the value at the singular point is the spec's (the float64 reference), or the
        # documented one where the reference refuses the input
        out = _shade_vertices(features, unravel(flat), jnp.eye(4, dtype=dtype), P, N, None)
        got = np.stack([np.asarray(out.front[0], np.float64), np.asarray(out.back[0], np.float64)])
    if case in DOCUMENTED:
        expected = np.tile(np.r_[[DOCUMENTED[case]] * 3, 1.0], (2, 1))
    else:
        ref = reference_shade(_edge_case_scene(spec, light))
        expected = np.stack([ref["front"][0], ref["back"][0]])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 if dtype == "float64" else 2e-6, err_msg=case)


def one_light_state(clamp=False):
    """One light with every term live (attenuated spot, local viewer, two-sided, separate
    specular, unclamped, colour material on the front): the CPU evaluation's one-light
    derivatives, by channel (FaceSum.colors) and in blocks (blocks.blocked)."""
    s = general_state()
    s = jl.LightingState.default(
        lighting=True, front=s.front, back=s.back, light_model=s.light_model, clamp_vertex_color=clamp,
        color_material=jl.ColorMaterial(enabled=True, face="FRONT", mode="AMBIENT_AND_DIFFUSE"))
    return s.with_light(0, enabled=True, position=(0.5, 1.5, 3.0, 1.0), ambient=(0.1, 0.2, 0.1, 1),
                        diffuse=(0.9, 0.8, 0.7, 1), specular=(0.8, 0.9, 1.0, 1),
                        spot_direction=(-0.1, -0.3, -1.0), spot_cutoff=60.0, spot_exponent=3.5,
                        constant_attenuation=0.8, linear_attenuation=0.2, quadratic_attenuation=0.05)


@pytest.mark.slow
def test_gradients_one_light_by_channel_match_finite_differences(x64):
    state = one_light_state()
    assert len(jl.features_of(state).lights) == 1
    P, N, C = mesh(8, seed=3)
    _check(state, P, N, C)
