"""Stability on stiff and extreme inputs (issue 5, item 3): for each case the forward value is
finite and correct against the float64 NumPy reference (``jaxlight/reference/``) or Mesa, the
gradient is finite and matches central finite differences in float64 where it exists, and
where a case has no well-defined answer the documented choice (SPEC.md, MESA_NOTES.md,
README "Numerics") is asserted.

Extends, without repeating, ``test_safe.py`` (the safe functions alone), ``test_gradients.py``
(no NaN at single edge cases, finite differences at an ordinary point) and
``test_raster_soft.py`` (two sigma/gamma pairs): here the whole kernel runs on the issue's
grids. Inputs are float32-representable (rounded once, given to both sides), so a float32
error is the kernel's arithmetic, not the rounding of the input. The wide sweeps (more
values, more cells) are in ``jaxlight/bench/bench_accuracy.py``'s report.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import jaxlight as jl
from jaxlight.scene import scene_from_dict
from jaxlight.vertex import _shade_vertices
from jaxlight.reference import reference_shade


@pytest.fixture(autouse=True, scope="module")
def _read_the_compilation_cache_only():
    """This module reads JAX's persistent compilation cache but writes nothing to it.

    With the whole suite in one process, jaxlib 0.10.2's XLA:CPU crashed (SIGSEGV or
    SIGABRT inside ``Executable.serialize``, called by the cache write) on one of this
    module's executables, reproducibly at ``test_light_at_the_vertex[1e-08-float64]``
    after every earlier module had passed; the module on its own passes with a cold or a
    warm cache. Its kernels are small and compile in well under a second, so skipping
    the writes costs nothing worth keeping."""
    key = "jax_persistent_cache_min_compile_time_secs"
    old = getattr(jax.config, key)
    jax.config.update(key, 1e9)
    yield
    jax.config.update(key, old)

DTYPES = ["float32", "float64"]
NO_TRIANGLES = np.zeros((0, 3), np.int32)
# n·ĥ or v·ŝ "just above 0": 2^-23 (exactly representable in float32)
TINY = 2.0**-23


def f32(x):
    return np.asarray(np.asarray(x, np.float64).astype(np.float32), np.float64)


def _cast(state, dtype):
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, dtype) if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating) else x, state)


def _front(features, state, P, N):
    return _shade_vertices(features, state, jnp.eye(4, dtype=P.dtype), P, N, None).front


# Module-level programs, cached by JAX on (features, state structure, shapes, dtype): every
# case of a grid reuses them (a new lambda per case would compile again).
_front_jit = jax.jit(_front, static_argnums=0)
_jacobians = jax.jit(jax.jacrev(_front, argnums=(1, 2, 3)), static_argnums=0)
_loss = jax.jit(lambda features, state, P, N, w: jnp.sum(w * _front(features, state, P, N)), static_argnums=0)
_loss_grad = jax.jit(jax.grad(lambda features, state, P, N, w: jnp.sum(w * _front(features, state, P, N)),
                              argnums=(1, 2, 3)), static_argnums=0)


class Kernel:
    """jaxlight's front colours of a scene dict, in float32 or float64 (all terms kept live
    unless ``keep`` says otherwise), its Jacobians, and a flat view of the state for finite
    differences."""

    def __init__(self, scene: dict, dtype: str, keep=("*",)):
        self.dtype = jnp.dtype(dtype)
        with self.precision():
            sc = scene_from_dict(scene)
            self.features = jl.features_of(sc.state, keep)
            self.state = _cast(sc.state, self.dtype)
            self.flat, self.unravel = ravel_pytree(self.state)
            self.P = jnp.asarray(sc.mesh.positions, self.dtype)
            self.N = jnp.asarray(sc.mesh.normals, self.dtype)
        self.names = []
        for path, leaf in jax.tree_util.tree_leaves_with_path(self.state):
            self.names += [jax.tree_util.keystr(path)] * int(np.size(leaf))

    def precision(self):
        return jax.enable_x64(self.dtype == jnp.float64)

    def __call__(self) -> np.ndarray:
        with self.precision():
            return np.asarray(_front_jit(self.features, self.state, self.P, self.N), np.float64)

    def jacobians(self):
        """d front / d (state, positions, normals), every entry (the state's as one flat array)."""
        with self.precision():
            js, jp, jn = _jacobians(self.features, self.state, self.P, self.N)
            flat = np.concatenate([np.asarray(x).reshape(x.shape[:2] + (-1,)) for x in jax.tree_util.tree_leaves(js)],
                                  axis=-1) if jax.tree_util.tree_leaves(js) else np.zeros((1,))
            return [flat, np.asarray(jp), np.asarray(jn)]

    def index(self, name: str) -> list[int]:
        idx = [i for i, n in enumerate(self.names) if n == name]
        assert idx, f"{name} not in {sorted(set(self.names))}"
        return idx


def assert_jacobians_finite(k: Kernel):
    for what, j in zip(("state", "positions", "normals"), k.jacobians()):
        assert np.isfinite(j).all(), f"non-finite d front / d {what}"


def check_gradients(k: Kernel, params: list[str], vertices: list[int], rtol=1e-5, atol=1e-9, rel_step=1e-5,
                    zero_step=1e-9, param_step=None, abs_step=None):
    """float64: reverse-mode gradient of a weighted sum of the front colours of ``vertices``
    w.r.t. the named state leaves and those vertices' positions and normals, against central
    differences (step rel_step x |value|, or zero_step at 0; param_step, when given, for the
    state leaves: an exponent's effect on x^s is x^s log x, too small to difference with a
    relative step when x is near 1; abs_step, when given, for the positions and normals)."""
    assert k.dtype == jnp.float64
    rng = np.random.default_rng(5)
    w = np.zeros((k.P.shape[0], 4))
    w[vertices] = rng.uniform(0.5, 1.5, (len(vertices), 4))
    with jax.enable_x64(True):
        w = jnp.asarray(w)
        g_state, g_P, g_N = _loss_grad(k.features, k.state, k.P, k.N, w)
        g_flat = ravel_pytree(g_state)[0]

        def loss(flat, P, N):
            return float(_loss(k.features, k.unravel(jnp.asarray(flat)), jnp.asarray(P), jnp.asarray(N), w))

        args = [np.asarray(k.flat), np.asarray(k.P), np.asarray(k.N)]
        loss0 = loss(*args)
        checks = [(0, i, f"{k.names[i]}") for p in params for i in k.index(p)]
        checks += [(a, (v, c), f"{'positions' if a == 1 else 'normals'}[{v}, {c}]")
                   for a in (1, 2) for v in vertices for c in range(3)]
        for a, i, name in checks:
            x0 = args[a][i]
            h = rel_step * abs(x0) if x0 != 0 else zero_step
            if a == 0 and param_step is not None:
                h = param_step
            if a > 0 and abs_step is not None:
                h = abs_step
            lo, hi = [x.copy() for x in args], [x.copy() for x in args]
            lo[a][i] -= h
            hi[a][i] += h
            fd = (loss(*hi) - loss(*lo)) / (2 * h)
            ad = float(np.asarray((g_flat, g_P, g_N)[a])[i])
            assert np.isfinite(ad)
            noise = 8 * np.finfo(np.float64).eps * abs(loss0) / h  # what the difference can resolve
            np.testing.assert_allclose(ad, fd, rtol=rtol, atol=atol + noise, err_msg=name)


def scene(positions, normals, lights, material, **extra) -> dict:
    return {"lighting": True, "clamp_vertex_color": False, "light_model": {"ambient": [0, 0, 0, 1]},
            "mesh": {"positions": f32(positions), "normals": f32(normals), "triangles": NO_TRIANGLES},
            "lights": lights, "material": material, **extra}


def rel_error(out, ref):
    return np.abs(out - ref) / np.maximum(1.0, np.abs(ref))


# ============================================================================ specular exponent
# Directional light along +x, viewer at infinity: ĥ = (c, 0, c) with c = fl(1/√2). The normal
# (1, 0, -1) has n·VP = 1 > 0 (so f = 1) and n·ĥ = c - c = 0 *exactly* (its products are exact);
# (1, 0, -1 + 2^-23) gives n·ĥ = c 2^-23, just above 0; ĥ itself gives n·ĥ = 1 (to rounding);
# (-1, 0, 0) faces away from the light (f = 0).
SPEC_NORMALS = [[1.0, 0.0, -1.0], [1.0, 0.0, -1.0 + TINY], [0.5**0.5, 0.0, 0.5**0.5], [-1.0, 0.0, 0.0]]
SHININESS = [0.0, 1e-6, 1.0, 128.0]


def specular_scene(shininess):
    return scene([[0.0, 0.0, -1.0]] * 4, SPEC_NORMALS, [{"enabled": True, "position": [1.0, 0.0, 0.0, 0.0]}],
                 {"ambient": [0, 0, 0, 1], "diffuse": [0, 0, 0, 1], "specular": [1, 1, 1, 1], "shininess": shininess})


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("s", SHININESS)
def test_specular_exponent_against_n_dot_h(s, dtype):
    d = specular_scene(s)
    out = Kernel(d, dtype)()
    ref = reference_shade(d)["front"]
    assert np.isfinite(out).all()
    tol = 1e-12 if dtype == "float64" else (2e-5 if s >= 64 else 2e-6)
    np.testing.assert_allclose(out, ref, rtol=0, atol=tol)
    # the documented choices: pow(0, 0) = 1 and 0^s = 0 at n·ĥ = 0 exactly; no highlight where
    # the surface faces away from the light
    np.testing.assert_array_equal(out[0, :3], 1.0 if s == 0 else 0.0)
    np.testing.assert_array_equal(out[3, :3], 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("s", SHININESS)
def test_specular_exponent_gradients(s):
    k = Kernel(specular_scene(s), "float64")
    assert_jacobians_finite(k)
    # where pow(n·ĥ, s) is differentiable (n·ĥ > 0): finite differences, with steps far below
    # n·ĥ = 8e-8 at the vertex just above 0 (a step across 0 would difference the kink; such
    # steps resolve derivatives above ~1e-4 only)
    check_gradients(k, [".front.shininess"], [2], rtol=1e-5, param_step=1e-4)
    check_gradients(k, [".front.shininess"], [1], rtol=1e-4, atol=1e-4, abs_step=1e-11, param_step=1e-4)
    # at n·ĥ = 0 exactly: d/ds is 0 (x^s log x -> 0), the documented one-sided choice
    J_state = k.jacobians()[0]  # (vertices, 4, state entries)
    np.testing.assert_array_equal(J_state[0, :3][:, k.index(".front.shininess")], 0.0)


# ============================================================================ spot exponent, cutoff
# A spot light at the origin along -z; vertices at distance ~1. Material: ambient only, so the
# colour is att * spot = spot (k_c = 1). With cutoff 90: v·ŝ = 0 exactly at (1, 0, 0) (on the
# cone edge: inside by the spec), 2^-23 at (1, 0, -2^-23), 1 on the axis, -1 behind the light.
SPOT_POSITIONS = [[1.0, 0.0, 0.0], [1.0, 0.0, -TINY], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [0.3, 0.2, -0.9]]
SPOT_VERTICES = 5  # every spot scene has 5 vertices: one shape, one compiled program per features
SPOT_EXPONENTS = [0.0, 1e-6, 1.0, 128.0]


def spot_scene(positions, cutoff, exponent, direction=(0.0, 0.0, -1.0)):
    light = {"enabled": True, "position": [0.0, 0.0, 0.0, 1.0], "ambient": [1, 1, 1, 1], "diffuse": [0, 0, 0, 1],
             "specular": [0, 0, 0, 1], "spot_direction": list(direction), "spot_cutoff": cutoff,
             "spot_exponent": exponent}
    return scene(positions, [[0.0, 0.0, 1.0]] * len(positions), [light],
                 {"ambient": [1, 1, 1, 1], "diffuse": [0, 0, 0, 1], "specular": [0, 0, 0, 1]})


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("e", SPOT_EXPONENTS)
def test_spot_exponent_against_v_dot_s(e, dtype):
    d = spot_scene(SPOT_POSITIONS, 90.0, e)
    out = Kernel(d, dtype)()
    ref = reference_shade(d)["front"]
    tol = 1e-12 if dtype == "float64" else (2e-5 if e >= 64 else 2e-6)
    np.testing.assert_allclose(out, ref, rtol=0, atol=tol)
    # on the 90° cone edge (v·ŝ = 0): inside (the spec; Mesa says outside), and 0^0 = 1
    np.testing.assert_array_equal(out[0, :3], 1.0 if e == 0 else 0.0)
    np.testing.assert_array_equal(out[2, :3], 1.0)  # on the axis: 1^e
    np.testing.assert_array_equal(out[3, :3], 0.0)  # behind the light: outside


@pytest.mark.slow
@pytest.mark.parametrize("e", SPOT_EXPONENTS)
def test_spot_exponent_gradients(e):
    d = spot_scene(SPOT_POSITIONS, 90.0, e)
    k = Kernel(d, "float64")
    assert_jacobians_finite(k)
    # inside the cone, off the edge (v·ŝ = 1, ~0.95; and 2^-23 with steps far below it)
    check_gradients(k, [".lights[0].spot_exponent"], [2, 4], rtol=1e-5, param_step=1e-4)
    check_gradients(k, [".lights[0].spot_exponent"], [1], rtol=1e-4, atol=1e-4, abs_step=1e-11,
                    param_step=1e-4)


def _unit_at(angle_deg, dtype):
    a = np.deg2rad(angle_deg)
    p = [np.sin(a), 0.0, -np.cos(a)]
    return f32(p) if dtype == "float32" else p


# cutoff -> (angles that are inside, angles that are outside), each resolvable in float32: the
# cone test compares 2 sin²(c/2) with |v × ŝ|² / (1 + v · ŝ) (jaxlight.lighting.cone_margin), so
# float32 resolves angles near the axis that cos cannot (cos is 1.0f below ~0.02°)
CUTOFFS = {0.0: ([0.0], [1e-4, 1e-2, 1.0, 90.0]), 1e-4: ([0.0, 0.5e-4], [2e-4, 1.0, 90.0]),
           0.01: ([0.0, 0.005], [0.02, 1.0]), 89.9999: ([0.0, 45.0, 89.9998], [90.0, 135.0]),
           90.0: ([0.0, 45.0, 90.0], [90.001, 180.0]), 180.0: ([0.0, 90.0, 135.0, 180.0], [])}


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("cutoff", sorted(CUTOFFS))
def test_spot_cutoff_grid(cutoff, dtype):
    inside, outside = CUTOFFS[cutoff]
    inside = inside + [0.0] * (SPOT_VERTICES - len(inside) - len(outside))
    d = spot_scene([_unit_at(a, dtype) for a in inside + outside], cutoff, 2.0)
    # (real features: a cutoff of 180 means no spot term; the test below keeps one live)
    out = Kernel(d, dtype, keep=())()
    ref = reference_shade(d)["front"]
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12 if dtype == "float64" else 2e-6)
    assert np.all(out[: len(inside), 0] > 0) and np.all(out[len(inside):, 0] == 0)
    if cutoff in (0.0, 90.0):  # a vertex exactly on the cone: inside (the spec; Mesa: outside)
        edge = inside.index(cutoff)
        np.testing.assert_allclose(out[edge, :3], 1.0 if cutoff == 0 else 0.0, atol=1e-7)


@pytest.mark.parametrize("dtype", DTYPES)
def test_spot_cutoff_tiny_cone(dtype):
    """A 1e-4° cone: 0.5e-4° is inside and 2e-4° outside, in float64 and in float32 (where cos
    is 1.0f for both, so the test must not compare cosines), as the float64 reference says."""
    d = spot_scene([_unit_at(a, "float64") for a in (0.5e-4, 2e-4, 0.0, 180.0, 0.0)], 1e-4, 0.0)
    out = Kernel(d, dtype)()
    np.testing.assert_allclose(out, reference_shade(d)["front"], atol=1e-12 if dtype == "float64" else 2e-6)
    assert out[0, 0] == 1.0 and out[1, 0] == 0.0
    assert out[2, 0] == 1.0 and out[3, 0] == 0.0


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", [1e-6, 1e-5, 1e-4, 1e-3])
def test_cutoff_0_lights_only_the_axis(angle, dtype):
    """A cutoff-0 spot (the issue's case): a vertex ``angle`` rad off the axis is outside (cos of
    1e-4 rad is 1.0f, which a cosine test took for the axis), the axis itself inside."""
    a = np.rad2deg(angle)
    d = spot_scene([_unit_at(x, "float64") for x in (a, 0.0, -a, 0.0, 180.0)], 0.0, 0.0)
    out = Kernel(d, dtype)()
    np.testing.assert_allclose(out, reference_shade(d)["front"], atol=1e-12 if dtype == "float64" else 2e-6)
    assert list(out[:, 0]) == [0.0, 1.0, 0.0, 1.0, 0.0]


@pytest.mark.parametrize("cutoff", [30.0, 60.0, 89.0])
@pytest.mark.parametrize("dtype", DTYPES)
def test_grazing_angles_near_the_cone_edge(cutoff, dtype):
    """Vertices 1e-7 rad inside and outside the cone's edge (float64 positions). float64 decides
    both correctly; float32 cannot resolve 1e-7 rad there (cos changes by < 1 ulp), so each
    vertex gets one of the two sides' exact values, never anything in between or non-finite."""
    delta = np.rad2deg(1e-7)
    angles = (cutoff - delta, cutoff + delta, 0.0, 180.0, 0.0)  # (+ the axis and behind)
    d = spot_scene([_unit_at(a, "float64") for a in angles], cutoff, 2.0)
    out = Kernel(d, dtype)()
    ref = reference_shade(d)["front"]
    assert ref[0, 0] > 0 and ref[1, 0] == 0
    if dtype == "float64":
        np.testing.assert_allclose(out, ref, atol=1e-12)
    else:
        np.testing.assert_allclose(out[2:], ref[2:], atol=2e-6)
        inside_value = np.cos(np.deg2rad(cutoff)) ** 2
        for v in out[:2, 0]:
            assert v == 0 or abs(v - inside_value) < 1e-6, v


@pytest.mark.parametrize("keep", [("*",), ("lights[0].spot_cutoff",)])
def test_cutoff_180_with_the_spot_term_kept_live(keep):
    d = spot_scene([_unit_at(a, "float64") for a in (0.0, 60.0, 135.0, 180.0, 30.0)], 180.0, 3.0)
    out = Kernel(d, "float64", keep=keep)()
    np.testing.assert_allclose(out, reference_shade(d)["front"], atol=1e-12)


# ============================================================================ attenuation, distance
ATT = [0.0, 1e-8, 1.0, 1e8]
DISTANCES = [0.0, 1e-6, 1.0, 1e6]
# Negative light colours are legal in GL: they subtract.
NEG_LIGHT = {"enabled": True, "position": [0.0, 0.0, 0.0, 1.0], "ambient": [-0.2, 0.3, 0.5, 1.0],
             "diffuse": [-0.5, 1.0, 2.0, 1.0], "specular": [1.0, -1.0, 0.5, 1.0]}
ATT_MATERIAL = {"ambient": [0.5, 0.5, 0.5, 1], "diffuse": [0.8, 0.8, 0.8, 1], "specular": [1, 1, 1, 1],
                "emission": [0.1, 0.1, 0.1, 1], "shininess": 10.0}


def attenuation_scene(kc, kl, kq, distances=DISTANCES, clamp=False):
    light = {**NEG_LIGHT, "constant_attenuation": kc, "linear_attenuation": kl, "quadratic_attenuation": kq}
    return scene([[0.0, 0.0, -dd] for dd in distances], [[0.0, 0.3, 1.0]] * len(distances), [light],
                 ATT_MATERIAL, clamp_vertex_color=clamp)


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES)
def test_attenuation_grid_against_reference(dtype):
    """Every (k_c, k_l, k_q) in {0, 1e-8, 1, 1e8}^3 at distances 0, 1e-6, 1, 1e6, unclamped and
    with negative light colours: the relative error (absolute below 1) against float64."""
    tol = 1e-12 if dtype == "float64" else 2e-6
    worst = 0.0
    for kc, kl, kq in itertools.product(ATT, ATT, ATT):
        dist = [x for x in DISTANCES if kc + kl * x + kq * x * x > 0]  # where the equation is defined
        if not dist:
            continue
        d = attenuation_scene(kc, kl, kq, dist + [dist[-1]] * (len(DISTANCES) - len(dist)))
        out = Kernel(d, dtype)()
        assert np.isfinite(out).all(), (kc, kl, kq)
        err = rel_error(out, reference_shade(d)["front"]).max()
        worst = max(worst, err)
        assert err < tol, (kc, kl, kq, dist, err)
    assert worst > 0  # the comparison compared something


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kc", [1e-8, 1.0, 1e8])
def test_light_at_the_vertex(kc, dtype):
    """d = 0 (documented: VP = 0, so diffuse and specular vanish; the ambient term times the
    attenuation 1/k_c remains), with finite derivatives, clamped and unclamped."""
    for clamp in (False, True):
        d = attenuation_scene(kc, 0.5, 2.0, clamp=clamp)  # the light at vertex 0
        k = Kernel(d, dtype)
        out = k()
        m, L = ATT_MATERIAL, NEG_LIGHT
        expected = np.asarray(m["emission"][:3]) + np.asarray(m["ambient"][:3]) * np.asarray(L["ambient"][:3]) / kc
        if clamp:
            expected = np.clip(expected, 0, 1)
        np.testing.assert_allclose(out[0, :3], expected, rtol=1e-12 if dtype == "float64" else 1e-6)
        np.testing.assert_allclose(out, reference_shade(d)["front"], rtol=1e-12 if dtype == "float64" else 1e-6)
        assert_jacobians_finite(k)


@pytest.mark.slow
@pytest.mark.parametrize("kc, kl, kq", [(1.0, 0.0, 0.0), (1e-8, 1e-8, 1e-8), (1.0, 1e8, 0.0), (0.0, 0.0, 1e8),
                                        (0.0, 1.0, 0.0), (1e-8, 0.0, 1.0)])
def test_attenuation_gradients(kc, kl, kq):
    """Finite differences at d = 1e-6, 1, 1e6 w.r.t. the coefficients that are not 0 (a
    coefficient is >= 0: at 0 only the one-sided derivative exists), the light's colour and the
    vertices. At d = 0 (vertex 0, where k_c > 0) there is no derivative w.r.t. the vertex (VP
    jumps from 0 to a unit vector): the documented one is 0."""
    k = Kernel(attenuation_scene(kc, kl, kq, DISTANCES if kc > 0 else [1e-6] + DISTANCES[1:]), "float64")
    assert_jacobians_finite(k)
    names = [n for n, v in (("constant", kc), ("linear", kl), ("quadratic", kq)) if v > 0]
    check_gradients(k, [f".lights[0].{n}_attenuation" for n in names] + [".lights[0].diffuse"], [1, 2, 3],
                    rtol=1e-5, atol=1e-12)
    if kc > 0:
        np.testing.assert_array_equal(k.jacobians()[1][0, :, 0], 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES)
def test_all_zero_attenuation_saturates_with_finite_gradients(dtype):
    """k_c = k_l = k_q = 0 (legal; GL divides by 0): the documented choice is 1/float_min, so
    with GL's default clamping every channel with a positive ambient or diffuse product
    saturates at 1, and every derivative is finite."""
    d = attenuation_scene(0.0, 0.0, 0.0, clamp=True)
    k = Kernel(d, dtype)
    out = k()
    # each channel saturates to the sign of the attenuated sum: that of k_c = 1, without emission
    unit = reference_shade(attenuation_scene(1.0, 0.0, 0.0))["front"][:, :3] - ATT_MATERIAL["emission"][0]
    np.testing.assert_array_equal(out[:, :3], (unit > 0).astype(float))
    assert_jacobians_finite(k)
    # unclamped the colour is huge but finite
    assert np.isfinite(Kernel(attenuation_scene(0.0, 0.0, 0.0, clamp=False), dtype)()).all()


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "KNOWN: with clamp_vertex_color false and k_c = k_l = k_q = 0, the colour is ~1/float_min "
    "(finite, documented) but d colour / d vertex position = att x d VP/dV overflows (NaN/inf) a "
    "micrometre from the light; GL itself gives inf there. Keep the clamp or a k > 0"))
@pytest.mark.parametrize("dtype", DTYPES)
def test_all_zero_attenuation_unclamped_gradients(dtype):
    assert_jacobians_finite(Kernel(attenuation_scene(0.0, 0.0, 0.0, clamp=False), dtype))


# ============================================================================ normals
MAGNITUDES = {"zero": 0.0, "denormal": 1e-40, "tiny": 1e-30, "unit": 1.0, "huge": 1e30}
NORMAL_DIR = f32([0.48, 0.6, 0.64])  # unit to float32 rounding


def normal_scene(normalize, magnitudes=tuple(MAGNITUDES.values())):
    """One vertex per normal length, all along NORMAL_DIR, GL's default clamping."""
    n = len(magnitudes)
    return {"lighting": True, "normalize": normalize,
            "mesh": {"positions": f32([[0.1, 0.2, -1.0]] * n), "normals": np.outer(magnitudes, NORMAL_DIR),
                     "triangles": NO_TRIANGLES},
            "material": {"specular": [1, 1, 1, 1], "shininess": 10.0, "diffuse": [0.6, 0.5, 0.4, 1]},
            "lights": [{"enabled": True, "position": [0.2, 0.3, 1.0, 0.0]}]}


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("normalize", [False, True], ids=["raw", "NORMALIZE"])
def test_normals_zero_denormal_huge(normalize, dtype):
    d = normal_scene(normalize)
    k = Kernel(d, dtype)
    out = k()
    ref = reference_shade(d)["front"]
    assert np.isfinite(out).all()
    row = {name: i for i, name in enumerate(MAGNITUDES)}
    tol = 1e-12 if dtype == "float64" else 2e-6
    ftz = dtype == "float32" and jax.default_backend() == "cpu"
    for name, i in row.items():
        if name == "denormal" and ftz:
            # documented: XLA:CPU flushes denormals to zero, so this is the zero normal
            np.testing.assert_array_equal(out[i], out[row["zero"]])
        else:
            np.testing.assert_allclose(out[i], ref[i], atol=tol, err_msg=name)
    # n = 0 (NORMALIZE keeps it 0): only a_cm a_cs = 0.2 x 0.2 remains
    np.testing.assert_allclose(out[row["zero"], :3], 0.04, atol=1e-7)
    if normalize:  # every non-zero length gives the unit normal's colour
        for name in ("tiny", "huge") + (() if ftz else ("denormal",)):
            np.testing.assert_allclose(out[row[name]], out[row["unit"]], atol=tol, err_msg=name)
    else:  # used as given: the huge normal saturates, the tiny ones light like the zero normal
        np.testing.assert_array_equal(out[row["huge"], :3], 1.0)
    if not normalize and dtype == "float32":  # the huge normal: its own test below
        k = Kernel(normal_scene(False, (0.0, 1e-40, 1e-30, 1.0, 0.5)), dtype)
    assert_jacobians_finite(k)


def test_huge_raw_normal_gradients_float32():
    """(n·ĥ)^s overflows float32 for a huge normal without NORMALIZE: pow0 caps it, so the
    clamped colour and every derivative stay finite."""
    assert_jacobians_finite(Kernel(normal_scene(False), "float32"))


@pytest.mark.slow
@pytest.mark.parametrize("mag", [1e-30, 1.0, 1e30])
def test_normalize_gradients(mag):
    d = normal_scene(True, (mag,) * 5)
    d["clamp_vertex_color"] = False
    check_gradients(Kernel(d, "float64"), [".front.shininess", ".lights[0].position"], [0], rtol=1e-5, atol=1e-40,
                    param_step=1e-5)


# ============================================================================ rasterizers
# Eye space = object space (modelview identity), glFrustum projections. One mesh for every
# scene (so one rasterizer program serves them all):
#   0 an ordinary triangle          1 zero area: a repeated vertex   2 zero area: collinear
#   3 a needle (a sliver 5e-4 high) 4 edge-on: in the plane x = 0.3 z through the eye
#   5 crossing the near plane       6 entirely behind the eye        7, 8 two overlapping
#   triangles far away (z = -500, -900), visible only in the near/far = 1e6 scene
RASTER_TRIANGLES = [
    [(-0.8, -0.7, -2.0), (0.9, -0.5, -2.2), (0.0, 0.9, -1.8)],
    [(-0.5, 0.5, -1.5), (0.5, -0.5, -1.5), (0.5, -0.5, -1.5)],
    [(-0.6, -0.6, -1.6), (0.0, 0.0, -1.6), (0.6, 0.6, -1.6)],
    [(-0.9, 0.8, -1.2), (0.9, 0.78, -1.2), (0.9, 0.7805, -1.2)],
    [(-0.6, -0.5, -2.0), (-0.9, 0.5, -3.0), (-0.66, 0.3, -2.2)],
    [(-0.3, -0.3, -1.0), (0.4, -0.2, -1.2), (0.1, 0.3, 0.5)],
    [(-0.3, -0.3, 1.0), (0.3, -0.3, 1.0), (0.0, 0.3, 1.5)],
    [(-400.0, -300.0, -500.0), (300.0, -350.0, -500.0), (0.0, 400.0, -500.0)],
    [(-600.0, 500.0, -900.0), (700.0, 400.0, -900.0), (-100.0, -700.0, -900.0)],
]
NEVER_DRAWN = (1, 2, 6)  # zero area, zero area, behind the eye: OpenGL draws no pixel of them
RASTER_SIZE = 32
CLEAR_A, CLEAR_B = (0.0625, -1.0, 0.5, -2.0), (0.75, 0.125, -1.0, -3.0)  # as test_render_mesa


def raster_scene(scale=1.0, near=0.5, far=20.0) -> dict:
    from tests.render_scenes import frustum

    P = np.asarray(RASTER_TRIANGLES, np.float64).reshape(-1, 3) * scale
    colors = np.random.default_rng(11).uniform(0.1, 0.9, (len(P), 4))
    colors[:, 3] = 1.0
    w = 0.6 * near * scale
    return {"viewport": [RASTER_SIZE, RASTER_SIZE], "projection": frustum(-w, w, -w, w, near * scale, far * scale).tolist(),
            "mesh": {"positions": f32(P).astype(np.float32), "colors": f32(colors).astype(np.float32),
                     "triangles": np.arange(len(P), dtype=np.int32).reshape(-1, 3)}}


RASTER_SCENES = {"degenerate": raster_scene(), "coordinates 1e-4": raster_scene(1e-4),
                 "coordinates 1e5": raster_scene(1e5), "near/far 1e6": raster_scene(near=1e-3, far=1e3)}


@pytest.fixture(scope="module")
def raster_results():
    from tests.mesa_required import require_mesa

    require_mesa()
    from jaxlight import raster, transform
    from jaxlight.raster import RasterPlan
    from jaxlight.pipeline import rasterize_scene, render
    from jaxlight.mesa import render_images

    variants = [{**s, "clear_color": list(c)} for s in RASTER_SCENES.values() for c in (CLEAR_A, CLEAR_B)]
    mesa = render_images(variants)
    scenes = [scene_from_dict(s) for s in RASTER_SCENES.values()]
    plans = []
    for sc in scenes:
        clip = transform.clip_positions(sc.camera.projection, sc.camera.modelview, jnp.asarray(sc.mesh.positions))
        plans.append(raster.plan_rasterize(clip, jnp.asarray(sc.mesh.triangles), RASTER_SIZE, RASTER_SIZE))
    faces = max(p.max_faces_per_tile for p in plans)
    plan = RasterPlan(tile_size=plans[0].tile_size, pair_capacity=max(p.pair_capacity for p in plans),
                      clip_capacity=max(p.clip_capacity for p in plans),
                      classes=((faces, max(p.tiles_capacity for p in plans)),))
    out = {}
    for k, (name, sc) in enumerate(zip(RASTER_SCENES, scenes)):
        frags = rasterize_scene(sc, "hard", plan=plan)
        img = np.asarray(render(sc, "hard", fragments=frags), np.float64)
        a, b = mesa[2 * k], mesa[2 * k + 1]
        out[name] = {"image": img, "face_id": np.asarray(frags.face_id), "mesa": a,
                     "mesa_covered": np.any(a != np.asarray(CLEAR_A), -1) | np.any(b != np.asarray(CLEAR_B), -1)}
    return out


@pytest.mark.slow
@pytest.mark.mesa
@pytest.mark.parametrize("name", list(RASTER_SCENES))
def test_degenerate_and_extreme_triangles_match_mesa(raster_results, name):
    r = raster_results[name]
    covered = r["face_id"] >= 0
    assert not np.isin(r["face_id"], NEVER_DRAWN).any(), "a zero-area or behind-the-eye triangle was drawn"
    agree = np.mean(covered == r["mesa_covered"])
    assert agree >= 0.999, f"coverage agrees with Mesa on {agree:.2%} of the pixels"
    both = covered & r["mesa_covered"]
    assert both.sum() > 0.05 * covered.size  # the scene draws something
    err = np.abs(r["image"] - r["mesa"]).max(-1)[both]
    assert err.max() <= 1e-4, err.max()
    assert np.isfinite(r["image"]).all()
    if name == "near/far 1e6":  # the nearer of the two far triangles wins where they overlap
        ids = set(np.unique(r["face_id"]))
        assert {7, 8} <= ids


@pytest.mark.slow
def test_scaled_scenes_cover_the_same_pixels(raster_results):
    """Scaling every coordinate and the frustum by 1e-4 or 1e5 leaves the normalised device
    coordinates unchanged in exact arithmetic: the same pixels, the same faces."""
    base = raster_results["degenerate"]["face_id"]
    for name in ("coordinates 1e-4", "coordinates 1e5"):
        assert np.mean(raster_results[name]["face_id"] == base) >= 0.999, name


SIGMAS = [1e-2, 1e-4, 1e-6, 1e-8]
GAMMAS = [1.0, 1e-2, 1e-4, 1e-8]


@pytest.fixture(scope="module")
def soft_programs():
    """One forward and one backward program for every (sigma, gamma): both are traced."""
    from jaxlight import raster, transform
    from jaxlight.raster import blend_soft, default_blur_radius, interpolate, rasterize_soft, soft_coverage

    sc = scene_from_dict(RASTER_SCENES["degenerate"])
    clip = transform.clip_positions(sc.camera.projection, sc.camera.modelview, jnp.asarray(sc.mesh.positions))
    tris = jnp.asarray(sc.mesh.triangles)
    colors = jnp.asarray(sc.mesh.colors)
    radius = default_blur_radius(max(SIGMAS))  # the widest blur: one candidate set serves all
    plan = raster.plan_rasterize_soft(clip, tris, RASTER_SIZE, RASTER_SIZE, blur_radius=radius)
    K = len(RASTER_TRIANGLES)  # every face fits: the comparison sees all candidates

    def forward(clip, colors, sigma, gamma):
        fr = rasterize_soft(clip, tris, RASTER_SIZE, RASTER_SIZE, blur_radius=radius, faces_per_pixel=K, plan=plan)
        c = interpolate(colors, fr)
        return blend_soft(c, fr, sigma, gamma, 0.25, znear=0.5, zfar=20.0), soft_coverage(fr, sigma), fr, c

    def loss(clip, colors, sigma, gamma):
        img, alpha, _, _ = forward(clip, colors, sigma, gamma)
        w = jnp.linspace(-1.0, 1.0, img.size).reshape(img.shape)
        return jnp.sum(w * img) + jnp.sum(alpha)

    return clip, colors, jax.jit(forward), jax.jit(jax.grad(loss, argnums=(0, 1)))


@pytest.mark.slow
@pytest.mark.parametrize("gamma", GAMMAS)
@pytest.mark.parametrize("sigma", SIGMAS)
def test_soft_rasterizer_extreme_sigma_gamma_float32(soft_programs, sigma, gamma):
    from tests.test_raster_soft import _pytorch3d_blend

    clip, colors, forward, grad = soft_programs
    s, g = jnp.float32(sigma), jnp.float32(gamma)
    img, alpha, fr, c = forward(clip, colors, s, g)
    img, alpha = np.asarray(img), np.asarray(alpha)
    assert img.dtype == np.float32 and np.isfinite(img).all() and np.isfinite(alpha).all()
    fid, dist, zbuf, c = (np.asarray(x, np.float64) for x in (fr.face_id, fr.dist, fr.zbuf, c))
    # a convex combination of the candidates' colours and the background (exact expectation)
    live = np.where((fid >= 0)[..., None], c, np.nan)
    lo = np.fmin(np.nanmin(live, axis=-2, initial=np.inf), 0.25)
    hi = np.fmax(np.nanmax(live, axis=-2, initial=-np.inf), 0.25)
    assert np.all(img >= lo - 1e-6) and np.all(img <= hi + 1e-6)
    # against a float64 transcription of PyTorch3D's softmax_rgb_blend on the same fragments
    with np.errstate(over="ignore"):
        rgb, a = _pytorch3d_blend(c, fid, dist, zbuf, sigma, gamma, np.full(4, 0.25), 0.5, 20.0)
    np.testing.assert_allclose(img, rgb, rtol=1e-4, atol=2e-5)
    np.testing.assert_allclose(alpha, a, rtol=1e-4, atol=2e-5)
    # the backward pass: finite everywhere (no overflow in the softmax), and not all zero
    g_clip, g_col = (np.asarray(x) for x in grad(clip, colors, s, g))
    assert np.isfinite(g_clip).all() and np.isfinite(g_col).all()
    assert np.abs(g_col).sum() > 0
