"""The lighting equation (jaxlight.lighting, the reference evaluation) against the float64
NumPy reference of SPEC.md: fixed conformance scenes and random valid scenes (hypothesis),
float64 to 1e-12 and float32 to 1e-5 relative; batching with vmap. The CPU evaluation
(jaxlight.lighting_cpu) is held to the same on the conformance scenes here and to the
reference evaluation in tests/test_lighting_cpu.py."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings

import jaxlight as jl
from jaxlight.scene import load_scene
from jaxlight.reference import reference_attenuation_spot, reference_eye_space, reference_shade
from tests.scenes import conformance_scenes, random_scene

KEYS = ("front", "back", "front_secondary", "back_secondary")


def jaxlight_shade(scene: dict, x64: bool, evaluation: str = "reference") -> dict[str, np.ndarray]:
    with jax.enable_x64(x64):
        s = load_scene(scene)
        m = s.mesh
        out = jl.shade_vertices(s.state, m.positions, m.normals, m.colors, modelview=s.camera.modelview,
                                evaluation=evaluation)
        result = {"front": np.asarray(out.front, np.float64), "back": np.asarray(out.back, np.float64)}
        zeros = np.zeros_like(result["front"])
        result["front_secondary"] = zeros if out.front_secondary is None else np.asarray(out.front_secondary, np.float64)
        result["back_secondary"] = zeros if out.back_secondary is None else np.asarray(out.back_secondary, np.float64)
        return result


def decision_margin(scene: dict) -> np.ndarray:
    """Per vertex, the distance of the discrete decisions (n · VP > 0, inside the cone) from
    their thresholds: float32 and float64 may legitimately decide differently within
    rounding of a threshold, and those vertices are left out of float32 comparisons."""
    V, n = reference_eye_space(scene)
    margin = np.full(len(V), np.inf)
    lm = np.asarray(scene.get("light_modelview", np.eye(4)), dtype=float)
    for i, light in enumerate(scene.get("lights", [])):
        p = lm @ np.asarray(light.get("position", [0, 0, 1, 0]), float)
        VP = (p[:3] / p[3] - V) if p[3] != 0 else np.broadcast_to(p[:3], V.shape)
        VP = VP / np.maximum(np.linalg.norm(VP, axis=1, keepdims=True), 1e-300)
        margin = np.minimum(margin, np.abs(np.sum(n * VP, axis=1)))
        margin = np.minimum(margin, np.abs(np.sum(-n * VP, axis=1)))
        cutoff = light.get("spot_cutoff", 180)
        if cutoff != 180:
            s = lm[:3, :3] @ np.asarray(light.get("spot_direction", [0, 0, -1]), float)
            s = s / np.linalg.norm(s)
            v_dot_s = np.sum(-VP * s, axis=1)
            margin = np.minimum(margin, np.abs(v_dot_s - np.cos(np.radians(cutoff))))
    return margin


def assert_close(actual, expected, rtol, atol, mask=None, name=""):
    for key in KEYS:
        a, e = actual[key], expected[key]
        if mask is not None:
            a, e = a[mask], e[mask]
        np.testing.assert_allclose(a, e, rtol=rtol, atol=atol, err_msg=f"{name}: {key}")


SCENES = conformance_scenes()

_SEPARATE_SPECULAR_COLOR_MATERIAL = {
    "lighting": True,
    "lights": [{"enabled": True, "position": [0.4, 0.9, 0.2, 1.0], "specular": [0, 0, 1, 0], "diffuse": [0, 0, 0, 0],
                "spot_direction": [-0.38, -0.19, -0.99], "spot_cutoff": 10.0}],
    "material": {"ambient": [0, 0, 0, 0], "diffuse": [0, 0, 0, 0], "specular": [0, 0, 0, 0], "shininess": 0.0},
    "light_model": {"ambient": [0, 0, 0, 0], "color_control": "SEPARATE_SPECULAR_COLOR"},
    "clamp_vertex_color": False,
    "color_material": {"enabled": True, "face": "FRONT", "mode": "SPECULAR"},
    "mesh": {"positions": [[-1.127, 0.512, -2.558], [0.3, 0.2, -2.0], [0.0, 0.5, -3.0]],
             "normals": [[0.457, -0.777, 0.434], [0, 0, 1], [0.3, 0.3, 0.9]],
             "colors": [[0.7, 0.06, 0.73, 0.5], [0.2, 0.3, 0.4, 1.0], [0.9, 0.8, 0.7, 0.6]],
             "triangles": [[0, 1, 2]]},
}


@pytest.mark.slow
@pytest.mark.parametrize("evaluation", ["reference", "cpu"])
@pytest.mark.parametrize("name,scene", [(n, s) for n, s, _ in SCENES], ids=[n for n, _, _ in SCENES])
def test_conformance_scenes_match_reference(name, scene, evaluation):
    expected = reference_shade(scene)
    assert_close(jaxlight_shade(scene, x64=True, evaluation=evaluation), expected, rtol=1e-12, atol=1e-12, name=name)
    mask = decision_margin(scene) > 1e-4
    assert_close(jaxlight_shade(scene, x64=False, evaluation=evaluation), expected, rtol=1e-5, atol=1e-5, mask=mask,
                 name=name)


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_scene())
def test_random_scenes_float64_match_reference_to_1e12(scene):
    assert_close(jaxlight_shade(scene, x64=True), reference_shade(scene), rtol=1e-12, atol=1e-12)


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_scene())
@example(_SEPARATE_SPECULAR_COLOR_MATERIAL)  # found by hypothesis: per-vertex specular went to the primary
def test_random_scenes_float32_match_reference_to_1e5(scene):
    mask = decision_margin(scene) > 1e-4
    assert_close(jaxlight_shade(scene, x64=False), reference_shade(scene), rtol=1e-5, atol=1e-5, mask=mask)


def test_documented_edge_cases_follow_the_spec():
    """The decisions of SPEC.md / MESA_NOTES.md's jaxlight column, value by value."""
    by_name = {n: s for n, s, _ in SCENES}
    # A vertex exactly on a 90° cone is inside: exponent 0 gives the full light.
    on_cone = jaxlight_shade(by_name["vertex_on_cone_edge"], x64=False)["front"]
    np.testing.assert_allclose(on_cone[:2, 0], 0.2 * 0.2 + 0.8 * 1.0, rtol=1e-6)
    # pow(0, 0) = 1: shininess 0 with n · h <= 0 but n · VP > 0 gives the full specular.
    pow00 = jaxlight_shade(by_name["pow_0_0"], x64=False)["front"]
    assert pow00[0, 0] == pytest.approx(min(1.0, 0.04 + 0.8 * 0.6 + 1.0))
    # Light at the vertex: diffuse and specular vanish, ambient * 1/k_c remains.
    at_vertex = jaxlight_shade(by_name["light_at_vertex"], x64=False)["front"]
    assert at_vertex[0, 0] == pytest.approx(0.2 * 0.2 + 0.2 * 0.5 / 2, rel=1e-6)
    # Shininess 0 with an attenuated light: specular factor 1 where n · VP > 0 (not (n.L)^(n.L)).
    s = by_name["shininess_0_attenuated"]
    ref = reference_shade(s)["front"]
    np.testing.assert_allclose(jaxlight_shade(s, x64=False)["front"], ref, atol=1e-6)


def test_reference_attenuation_and_spot_agree_with_kernel_terms():
    """The attenuation and spot factors alone (ambient-only light, black material
    elsewhere), against the reference's factor function."""
    light = {"enabled": True, "position": [0.3, 0.2, 0.5, 1], "ambient": [1, 1, 1, 1], "diffuse": [0, 0, 0, 1],
             "specular": [0, 0, 0, 1], "spot_cutoff": 50, "spot_exponent": 6, "spot_direction": [0, 0, -1],
             "constant_attenuation": 0.7, "linear_attenuation": 0.4, "quadratic_attenuation": 0.2}
    scene = {"lighting": True, "lights": [light], "material": {"ambient": [1, 1, 1, 1], "diffuse": [0, 0, 0, 1]},
             "light_model": {"ambient": [0, 0, 0, 1]}, "clamp_vertex_color": False,
             "mesh": {"positions": np.random.default_rng(0).uniform(-1, 1, (40, 3)).tolist(), "triangles": []}}
    V, _ = reference_eye_space(scene)
    att, spot = reference_attenuation_spot(light, V)
    np.testing.assert_allclose(jaxlight_shade(scene, x64=True)["front"][:, 0], att * spot, rtol=1e-12, atol=1e-15)


def test_vmap_over_materials_and_lights():
    """A batch of states (one static key) under vmap equals shading each state alone."""
    base = jl.LightingState.default(lighting=True, front=jl.Material(specular=(1, 1, 1, 1), shininess=10.0))
    base = base.with_light(0, enabled=True, position=(1, 1, 1, 1), linear_attenuation=0.1)
    rng = np.random.default_rng(0)
    diffuse = jnp.asarray(rng.uniform(size=(5, 4)), jnp.float32)
    positions = jnp.asarray(np.concatenate([rng.uniform(-1, 1, (5, 3)), np.ones((5, 1))], axis=1), jnp.float32)
    P = rng.uniform(-1, 1, (20, 3)) + np.array([0, 0, -2])
    N = rng.normal(size=(20, 3))
    features = jl.features_of(base)

    def one(d, p):
        state = base.with_light(0, position=p)
        state = jl.LightingState(**{**{f: getattr(state, f) for f in state.__dataclass_fields__},
                                    "front": jl.Material(diffuse=d, specular=(1, 1, 1, 1), shininess=10.0)})
        return jl.shade_vertices(state, P, N, features=features).front

    batched = jax.vmap(one)(diffuse, positions)
    for k in range(5):
        np.testing.assert_allclose(batched[k], one(diffuse[k], positions[k]), rtol=1e-6, atol=1e-7)


def test_compiler_options_follow_the_cpu_and_the_environment(monkeypatch):
    """512-bit vectors exactly where /proc/cpuinfo reports AVX-512F; JAXLIGHT_VECTOR_WIDTH
    overrides (0 = XLA's default); a bad value is an error that names it; the options
    compile and give the same colours."""
    from jaxlight import xla

    flags = next((line.split() for line in open("/proc/cpuinfo") if line.startswith("flags")), [])
    monkeypatch.delenv("JAXLIGHT_VECTOR_WIDTH", raising=False)
    assert xla.compiler_options() == ({"xla_cpu_prefer_vector_width": 512} if "avx512f" in flags else {})
    monkeypatch.setenv("JAXLIGHT_VECTOR_WIDTH", "256")
    assert xla.compiler_options() == {"xla_cpu_prefer_vector_width": 256}
    monkeypatch.setenv("JAXLIGHT_VECTOR_WIDTH", "0")
    assert xla.compiler_options() == {}
    monkeypatch.setenv("JAXLIGHT_VECTOR_WIDTH", "wide")
    with pytest.raises(ValueError, match="JAXLIGHT_VECTOR_WIDTH = 'wide'"):
        xla.compiler_options()
    state = jl.LightingState.default(lighting=True).with_light(0, enabled=True)
    f = jl.features_of(state)
    n = jnp.asarray(np.random.default_rng(0).normal(size=(64, 3)), jnp.float32)
    outs = [np.asarray(jax.jit(lambda s, V, n: jl.shade(f, s, V, n).front, compiler_options=o)(state, n, n))
            for o in ({}, {"xla_cpu_prefer_vector_width": 512}, {"xla_cpu_prefer_vector_width": 256})]
    for o in outs[1:]:
        np.testing.assert_allclose(o, outs[0], rtol=1e-6, atol=1e-7)


def test_top_level_jit_uses_the_options_only_at_the_top(monkeypatch):
    """jaxlight's jitted entry points compile with compiler_options() when called with
    concrete arrays, and inline (no options: JAX refuses them there) inside a jit or a
    transformation; both give the same numbers."""
    from jaxlight import xla

    monkeypatch.setenv("JAXLIGHT_VECTOR_WIDTH", "512")
    @xla.top_level_jit(static_argnums=1)
    def f(x, k):
        return jnp.sin(x) * k

    assert f.top is not f.plain
    x = jnp.linspace(0.0, 1.0, 32)
    top = f(x, 2)
    inner = jax.jit(lambda x: f(x, 3))(x)  # would raise if the options reached a nested jit
    g = jax.grad(lambda x: jnp.sum(f(x, 2)))(x)
    np.testing.assert_allclose(top, 2 * np.sin(np.asarray(x)), rtol=1e-6)
    np.testing.assert_allclose(inner, 3 * np.sin(np.asarray(x)), rtol=1e-6)
    np.testing.assert_allclose(g, 2 * np.cos(np.asarray(x)), rtol=1e-6)
