"""The CPU evaluation of the lighting equation (jaxlight.lighting_cpu, jaxlight.blocks) equals
the reference evaluation (jaxlight.lighting): values and gradients in float64 on random valid
scenes, and each of its strategies (blocks of vertices, blocked derivatives, batched lights,
row-by-row weights) equals the plain form it replaces."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from jax.flatten_util import ravel_pytree

import jaxlight as jl
from jaxlight import lighting, lighting_cpu
from jaxlight.lighting_cpu import CpuEvaluation
from jaxlight.scene import load_scene
from jaxlight.vertex import _shade_vertices
from tests.scenes import random_scene
from tests.test_gradients import central_differences, mesh, one_light_state


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


def _both(scene: dict):
    s = load_scene(scene)
    m = s.mesh
    features = jl.features_of(s.state, keep={"*"})
    args = (s.state, s.camera.modelview, jnp.asarray(m.positions), jnp.asarray(m.normals),
            None if m.colors is None else jnp.asarray(m.colors))
    w = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, (len(m.positions), 4)))

    def loss(evaluation):
        def f(state, modelview, P, N, C):
            out = _shade_vertices(features, state, modelview, P, N, C, evaluation=evaluation)
            return sum(jnp.sum(w * x) for x in out if x is not None)
        return f

    out = {e: (_shade_vertices(features, *args, evaluation=e),
               jax.jit(jax.grad(loss(e), argnums=(0, 1, 2, 3)))(*args)) for e in ("reference", "cpu")}
    return out["reference"], out["cpu"]


# 12 scenes: each compiles four float64 programs (values and gradients, both evaluations);
# test_lighting holds the default evaluation to the NumPy reference on many more
@pytest.mark.slow
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_scene())
def test_random_scenes_cpu_evaluation_equals_reference_values_and_gradients(scene):
    ref, cpu = _both(scene)
    for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(cpu)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-10, atol=1e-12)


def test_cpu_evaluation_config_is_checked():
    with pytest.raises(ValueError, match=r"CpuEvaluation.block_size = 0; allowed: an integer >= 1"):
        CpuEvaluation(block_size=0)
    with pytest.raises(ValueError, match=r"evaluation = 'fast'; allowed: 'auto', 'reference', 'cpu'"):
        lighting_cpu.resolve("fast")
    assert lighting_cpu.resolve("auto") == ("cpu" if jax.default_backend() == "cpu" else "reference")


@pytest.mark.slow
def test_lights_of_one_key_are_batched_and_match_one_at_a_time():
    """Several lights of one key run as one vmapped batch (``lighting_cpu.light_groups``): seven
    lights in three keys (four attenuated spots, two directional, one attenuated point) with
    ambient terms, two-sided: float64 colours and their gradients equal those computed one
    light at a time (the random-scene tests hold both to the NumPy reference)."""
    with jax.enable_x64(True):
        state = jl.LightingState.default(
            lighting=True, front=jl.Material(specular=(0.5, 0.5, 0.5, 1), shininess=12.0),
            light_model=jl.LightModel(two_side=True, local_viewer=True))
        for i in range(4):
            a = 2 * np.pi * i / 4
            state = state.with_light(i, enabled=True, position=(2 * np.cos(a), 2 * np.sin(a), 1.0, 1.0),
                                     ambient=(0.05, 0.04, 0.03, 1), diffuse=(0.4, 0.3, 0.2, 1),
                                     specular=(0.3, 0.3, 0.3, 1), spot_direction=(-np.cos(a), -np.sin(a), -1.5),
                                     spot_cutoff=50.0, spot_exponent=4.0, linear_attenuation=0.2)
        state = state.with_light(4, enabled=True, position=(0.3, 0.5, 1.0, 0.0), diffuse=(0.2, 0.2, 0.5, 1),
                                 ambient=(0.02, 0.02, 0.02, 1))
        state = state.with_light(5, enabled=True, position=(-0.3, 0.2, 1.0, 0.0), diffuse=(0.5, 0.2, 0.2, 1),
                                 ambient=(0.1, 0.1, 0.1, 1))
        state = state.with_light(6, enabled=True, position=(0, 1, 0, 1), diffuse=(0.3, 0.6, 0.3, 1),
                                 quadratic_attenuation=0.5)
        features = jl.features_of(state)
        assert [len(g) for g in lighting_cpu.light_groups(features, 3)] == [3, 1, 2, 1]
        rng = np.random.default_rng(3)
        V = jnp.asarray(rng.uniform(-1, 1, (40, 3)) + np.array([0, 0, -3]))
        n = rng.normal(size=(40, 3))
        n = jnp.asarray(n / np.linalg.norm(n, axis=1, keepdims=True))

        def run(config):
            def shade(s):
                return lighting_cpu.shade(features, s, V, n, config=config)

            colours = jax.jit(shade)(state)
            grad = jax.jit(jax.grad(lambda s: jnp.sum(jnp.stack([shade(s).front, shade(s).back]) ** 2)))(state)
            return colours, grad

        batched = run(CpuEvaluation(lights_per_group=3))
        assert all(len(g) == 1 for g in lighting_cpu.light_groups(features, 1))
        single = run(CpuEvaluation(lights_per_group=1))
    for a, b in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(single)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-13)
    assert batched[0].front.shape == (40, 4) and np.ptp(np.asarray(batched[0].front)) > 0.1


def test_weight_rows_are_not_concatenated():
    """Several lights' weight rows are written row by row (``lighting_cpu.stack_rows``): the
    same array as jnp.stack, the same derivative, and no per-vertex ``concatenate`` in the
    compiled kernel (XLA:CPU would fuse the lights' computations into one slow loop)."""
    rows = [jnp.arange(5.0) * (j + 1) for j in range(3)]
    np.testing.assert_array_equal(lighting_cpu.stack_rows(rows), jnp.stack(rows))
    tangents = [jnp.ones(5) * j for j in range(3)]
    _, dW = jax.jvp(lighting_cpu.stack_rows, (rows,), (tangents,))
    np.testing.assert_array_equal(dW, jnp.stack(tangents))
    g = jax.grad(lambda r: jnp.sum(lighting_cpu.stack_rows(r) ** 2))(rows)
    np.testing.assert_allclose(jnp.stack(g), 2 * jnp.stack(rows))

    state = jl.LightingState.default(lighting=True, front=jl.Material(specular=(1, 1, 1, 1), shininess=8.0))
    state = state.with_light(0, enabled=True, position=(1, 1, 1, 1)).with_light(
        1, enabled=True, position=(0.2, 0.5, 1, 0), diffuse=(1, 0, 0, 1), specular=(0.5, 0.5, 0.5, 1))
    features = jl.features_of(state)
    assert [len(g) for g in lighting_cpu.light_groups(features, 3)] == [1, 1]  # two keys: one at a time
    m = 64
    text = _shade_vertices.lower(features, state, jnp.eye(4), jnp.ones((m, 3)), jnp.ones((m, 3)), None,
                                 evaluation="cpu").compile().as_text()
    assert re.search(r"= f(?:32|64)\[\d+,64\]\{[^}]*\} (?:fusion|dynamic-update-slice)", text)  # the (k, M) rows
    assert not re.search(r"= f(?:32|64)\[\d+,64\]\{[^}]*\} concatenate\(", text)
    assert not re.search(r"concatenate_fusion[.\d]* = f(?:32|64)\[\d+,64\]", text)


@pytest.mark.slow
def test_blocks_value_and_derivative_match_one_pass():
    """In blocks, the value comes from a loop that overlaps its last block on the one before
    and the derivative from a padded scan (``blocks.blocked``): both equal the one-pass
    kernel's in float64, forward and reverse mode, 1000 vertices in blocks of 96."""
    with jax.enable_x64(True):
        state = jl.LightingState.default(lighting=True, front=jl.Material(specular=(1, 1, 1, 1), shininess=10.0),
                                         light_model=jl.LightModel(two_side=True, local_viewer=True))
        state = state.with_light(0, enabled=True, position=(1, 1, 1, 1), spot_cutoff=60.0, linear_attenuation=0.1)
        state = state.with_light(1, enabled=True, position=(0.3, 1, 1, 0), diffuse=(1, 0, 0, 1))
        rng = np.random.default_rng(1)
        P = jnp.asarray(rng.uniform(-1, 1, (1000, 3)) + np.array([0, 0, -2]))
        N = jnp.asarray(rng.normal(size=(1000, 3)))
        f = jl.features_of(state)

        def run(block_size):
            config = CpuEvaluation(block_size=block_size)

            def shade(s, P):
                return lighting_cpu.shade_transformed(f, s, jnp.eye(4), P, N, None, config=config)

            def back(s, P):
                return shade(s, P).back

            out = shade(state, P)
            grad = jax.grad(lambda s, P: jnp.sum(back(s, P) ** 2), argnums=(0, 1))(state, P)
            tangent = jax.jvp(lambda P: back(state, P), (P,), (jnp.ones_like(P),))[1]
            return out, grad, tangent

        whole, blocks = run(4096), run(96)
    for a, b in zip(jax.tree_util.tree_leaves(whole), jax.tree_util.tree_leaves(blocks)):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-14)


@pytest.mark.slow
@pytest.mark.parametrize("clamp", [False, True])
def test_one_light_derivative_in_blocks_equals_one_pass(clamp):
    """Above CpuEvaluation.tangent_block_size vertices the value is one pass and the derivative
    runs in blocks (with padding: 10 vertices in blocks of 4): the same gradient and JVP as
    the derivative in one pass, and (unclamped) as central differences."""
    state = one_light_state(clamp)
    features = jl.features_of(state, keep={"*"})
    P, N, _ = mesh(10, seed=5)
    V, n = jnp.asarray(P), jnp.asarray(N)
    w = jnp.asarray(np.random.default_rng(2).uniform(0.5, 1.5, size=(10, 4)))
    flat, unravel = ravel_pytree(state)

    def run(tangent_block):
        config = CpuEvaluation(tangent_block_size=tangent_block)

        def loss(flat, V, n):
            out = lighting_cpu.shade(features, unravel(flat), V, n, jnp.ones((10, 4)) * 0.7, config=config)
            return jnp.sum(w * out.front) + jnp.sum(w * out.back) + jnp.sum(out.front_secondary)

        g = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(flat, V, n)
        d = jnp.asarray(np.random.default_rng(4).normal(size=flat.shape))
        _, t = jax.jit(lambda f: jax.jvp(lambda x: loss(x, V, n), (f,), (d,)))(flat)
        scans = (str(jax.make_jaxpr(jax.grad(loss))(flat, V, n)).count("scan["),
                 str(jax.make_jaxpr(loss)(flat, V, n)).count("scan["))
        return g, t, loss, scans

    g_blocks, t_blocks, loss, scans = run(4)
    assert scans[0] >= 1 and scans[1] == 0  # blocks in the derivative only
    g_one, t_one, _, scans = run(1 << 20)
    assert scans == (0, 0)
    for a, b in zip(g_blocks, g_one):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(t_blocks, t_one, rtol=1e-12)
    if not clamp:  # (clamped, an alpha of exactly 1 has the one-sided slope 1: documented)
        value = jax.jit(lambda x: loss(x, V, n))  # one compiled program, not an op-by-op pass per point
        fd = central_differences(lambda x: float(value(jnp.asarray(x))), flat, 1e-6)
        np.testing.assert_allclose(g_blocks[0], fd, rtol=1e-6, atol=1e-8)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in g_blocks)
