"""The safe functions at their singular points: OpenGL's value where it defines one, a
documented finite value where it does not, finite JVPs and VJPs everywhere."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlight import safe


@pytest.mark.parametrize("s", [0.0, 1e-6, 0.5, 1.0, 2.0, 128.0])
@pytest.mark.parametrize("x", [0.0, 1e-37, 1e-30, 1e-7, 0.5, 1.0])
def test_pow0_value_and_gradients_finite(x, s):
    x32, s32 = jnp.float32(x), jnp.float32(s)
    y = safe.pow0(x32, s32)
    expected = 1.0 if s == 0 else (0.0 if x == 0 else np.float32(x) ** np.float32(s))
    np.testing.assert_allclose(y, expected, rtol=1e-5, atol=1e-30)
    gx, gs = jax.grad(safe.pow0, argnums=(0, 1))(x32, s32)
    assert np.isfinite(gx) and np.isfinite(gs)
    _, tangent = jax.jvp(safe.pow0, (x32, s32), (jnp.float32(1), jnp.float32(1)))
    assert np.isfinite(tangent)
    if x > 0:  # the exact derivatives s x^(s-1) and x^s log x (float64 of the float32 inputs)
        xf, sf = float(x32), float(s32)
        # float32's exp(s log x) is good to ~|s log x| eps (< 1e-5 here); x^s underflows to 0
        # below float32's smallest normal, and so do its derivatives
        dx = sf * xf ** (sf - 1) if xf**sf >= 1.2e-38 else 0.0
        ds = xf**sf * np.log(xf) if xf**sf >= 1.2e-38 else 0.0
        np.testing.assert_allclose(gx, dx, rtol=2e-5, atol=1e-30)
        np.testing.assert_allclose(gs, ds, rtol=2e-5, atol=1e-30)
        np.testing.assert_allclose(tangent, dx + ds, rtol=2e-5, atol=1e-30)


def test_pow0_documented_derivatives_at_zero():
    assert safe.pow0(0.0, 0.0) == 1.0  # 0^0 = 1
    assert jax.grad(safe.pow0)(0.0, 1.0) == 1.0  # d/dx x at 0
    assert jax.grad(safe.pow0)(0.0, 2.0) == 0.0
    assert jax.grad(safe.pow0)(0.0, 0.5) == 0.0  # the one-sided slope is +inf: 0 by choice
    assert jax.grad(safe.pow0, argnums=1)(0.0, 3.0) == 0.0


def test_pow0_gradients_match_analytic_in_float64():
    with jax.enable_x64(True):
        x, s = 0.3, 7.5
        gx, gs = jax.grad(safe.pow0, argnums=(0, 1))(x, s)
        np.testing.assert_allclose(gx, s * x ** (s - 1), rtol=1e-12)
        np.testing.assert_allclose(gs, x**s * np.log(x), rtol=1e-12)


def test_normalize_zero_vector_is_zero_with_zero_gradient():
    f = lambda v: sum(safe.normalize((v[0], v[1], v[2])))
    assert f(jnp.zeros(3)) == 0
    g = jax.grad(f)(jnp.zeros(3))
    assert np.all(np.isfinite(g)) and np.all(g == 0)
    _, t = jax.jvp(f, (jnp.zeros(3),), (jnp.ones(3),))
    assert np.isfinite(t)


@pytest.mark.parametrize("magnitude", [1e-37, 1e-30, 1.0, 1e20, 1e37])
def test_normalize_robust_handles_denormal_and_huge(magnitude):
    v = jnp.asarray([3.0, 0.0, 4.0], jnp.float32) * jnp.float32(magnitude)
    n = jnp.stack(safe.normalize_robust((v[0], v[1], v[2])))
    np.testing.assert_allclose(n, [0.6, 0.0, 0.8], rtol=1e-5)
    g = jax.jacfwd(lambda v: jnp.stack(safe.normalize_robust((v[0], v[1], v[2]))))(v)
    assert np.all(np.isfinite(g))
    # d n/d v = (I - n n^T) / |v|, |v| = 5 magnitude, to float32 rounding; entries below
    # float32's smallest normal (at 1e37: 1/|v| = 2e-38) are flushed to 0 on XLA:CPU
    n64 = np.array([0.6, 0.0, 0.8])
    expected = (np.eye(3) - np.outer(n64, n64)) / (5 * float(np.float32(magnitude)))
    np.testing.assert_allclose(np.asarray(g, np.float64), expected, rtol=1e-5, atol=np.finfo(np.float32).tiny)


def test_length_at_zero():
    assert safe.length((0.0, 0.0, 0.0)) == 0
    g = jax.grad(lambda v: safe.length((v[0], v[1], v[2])))(jnp.zeros(3))
    assert np.all(g == 0)
    # away from 0: |v| and v / |v|
    v = jnp.asarray([3.0, 0.0, 4.0])
    assert float(safe.length((v[0], v[1], v[2]))) == 5.0
    np.testing.assert_allclose(jax.grad(lambda v: safe.length((v[0], v[1], v[2])))(v), [0.6, 0.0, 0.8], rtol=1e-6)


def test_reciprocal_attenuation_finite_at_zero():
    r = safe.reciprocal_attenuation(jnp.float32(0))
    assert np.isfinite(r) and r > 1e37
    # at 0 the documented slope is 0 (below float_min the derivative is not -1/den^2)
    assert jax.grad(safe.reciprocal_attenuation)(jnp.float32(0)) == 0.0
    np.testing.assert_allclose(safe.reciprocal_attenuation(jnp.float32(4)), 0.25)
    np.testing.assert_allclose(jax.grad(safe.reciprocal_attenuation)(jnp.float32(4)), -1 / 16, rtol=1e-7)
    # the slope is capped at sqrt(float_max) = 1.8e19 below float_max^(-1/4): still -1/den^2 above it
    np.testing.assert_allclose(jax.grad(safe.reciprocal_attenuation)(jnp.float32(1e-4)), -1e8, rtol=1e-6)


def test_denormals_are_flushed_to_zero_on_this_backend():
    """XLA:CPU runs with flush-to-zero: a denormal normal behaves as a zero normal."""
    v = jnp.asarray([1e-40, 0.0, 0.0], jnp.float32)
    n = jax.jit(lambda v: jnp.stack(safe.normalize_robust((v[0], v[1], v[2]))))(v)
    assert np.all(np.isfinite(n))
    if jax.default_backend() == "cpu":  # the zero normal's documented value: zero
        np.testing.assert_array_equal(n, [0.0, 0.0, 0.0])
    else:  # elsewhere either the zero normal's value or the unit vector
        assert np.array_equal(n, [0.0, 0.0, 0.0]) or np.allclose(n, [1.0, 0.0, 0.0])


def test_clamp01_value_and_derivative():
    """GL's colour clamp: value clamped to [0, 1]; derivative 1 on the closed interval (a
    colour exactly at 0 or 1 keeps its gradient), 0 outside; the input dtype is kept."""
    x = jnp.asarray([-2.0, -1e-7, 0.0, 0.25, 1.0, 1.0 + 1e-6, 7.0], jnp.float32)
    y = safe.clamp01(x)
    assert y.dtype == x.dtype
    np.testing.assert_array_equal(np.asarray(y), np.clip(np.asarray(x), 0, 1))
    g = jax.vmap(jax.grad(lambda t: safe.clamp01(t)))(x)
    np.testing.assert_array_equal(np.asarray(g), [0, 0, 1, 1, 1, 0, 0])
