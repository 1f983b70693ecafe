"""A term the static key leaves out is absent from the compiled program.

Every optional term of the kernel runs under a ``jax.named_scope`` (light<i>, attenuation,
spot, specular, eye_vector, back_color); XLA keeps those names in the compiled HLO's
``op_name`` metadata. These tests read the *optimised, compiled* program, so they see what
actually runs after dead-code elimination, and also count the transcendental ops that each
term needs (cosine for the cone, power for exponents, sqrt for distance).
"""

import re

import jax.numpy as jnp
import numpy as np
import pytest

import jaxlight as jl
from jaxlight.vertex import _shade_vertices

N = 16


def compiled(state, keep=()):
    features = jl.features_of(state, keep)
    args = (
        state,
        jnp.eye(4),
        jnp.ones((N, 3)),
        jnp.ones((N, 3)),
        None,
    )
    text = _shade_vertices.lower(features, *args).compile().as_text()
    scopes = set(re.findall(r'op_name="([^"]*)"', text))
    return features, text, scopes


def has_scope(scopes, name):
    return any(f"/{name}/" in s or s.endswith(f"/{name}") for s in scopes)


def count(text, op, per_vertex=True):
    """How many ``op`` instructions the compiled program has (per-vertex ones only, unless
    ``per_vertex=False``: the cone's cosine, say, is one scalar per light)."""
    shape = r"\d[^\]]*" if per_vertex else r"[^\]]*"
    return len(re.findall(rf"= f32\[{shape}\]\{{?[^ ]*\s{op}\(", text))


def lit(**kw):
    return jl.LightingState.default(lighting=True, **kw)


SHINY = jl.Material(specular=(1, 1, 1, 1), shininess=20.0)


def test_disabled_lights_are_absent():
    state = lit().with_light(0, enabled=True)
    features, text, scopes = compiled(state)
    assert [k.index for k in features.lights] == [0]
    assert has_scope(scopes, "light0")
    assert not any(has_scope(scopes, f"light{i}") for i in range(1, 8))
    state2 = state.with_light(3, enabled=True, diffuse=(1, 0, 0, 1))
    _, _, scopes2 = compiled(state2)
    assert has_scope(scopes2, "light3")


def test_enabled_light_with_nothing_to_contribute_is_absent():
    # GL_LIGHT1's defaults are black: enabling it adds nothing, so nothing is compiled.
    state = lit().with_light(0, enabled=True).with_light(1, enabled=True)
    features, _, scopes = compiled(state)
    assert [k.index for k in features.lights] == [0]
    assert not has_scope(scopes, "light1")


def test_directional_light_has_no_attenuation_even_with_coefficients_set():
    state = lit().with_light(0, enabled=True, linear_attenuation=0.5)  # ignored by GL for w = 0
    features, text, scopes = compiled(state)
    assert not features.lights[0].attenuated
    assert not has_scope(scopes, "attenuation")
    assert count(text, "sqrt") == 0


def test_unattenuated_point_light_has_no_attenuation():
    state = lit().with_light(0, enabled=True, position=(1, 2, 3, 1))
    _, text, scopes = compiled(state)
    assert not has_scope(scopes, "attenuation")
    # VP = P_light - V is normalised per vertex: the count sees that square root (so the
    # "no sqrt" assertions of the directional light and of lighting off are not vacuous)
    assert count(text, "sqrt") >= 1
    state_att = state.with_light(0, quadratic_attenuation=0.1)
    _, text_att, scopes_att = compiled(state_att)
    assert has_scope(scopes_att, "attenuation")
    # 1 / (k_c + k_l d + k_q d²): one more per-vertex division (d itself comes with VP)
    assert count(text_att, "divide") > count(text, "divide")


def test_spot_term_only_for_spot_lights():
    state = lit().with_light(0, enabled=True, position=(0, 0, 5, 1))
    _, text, scopes = compiled(state)
    assert not has_scope(scopes, "spot") and count(text, "cosine", per_vertex=False) == 0
    _, text_spot, scopes_spot = compiled(state.with_light(0, spot_cutoff=30.0))
    assert has_scope(scopes_spot, "spot") and count(text_spot, "cosine", per_vertex=False) >= 1
    # A spot with exponent 0 is a plain cone test: no exp(s log x).
    assert count(text_spot, "exponential") == 0
    _, text_exp, _ = compiled(state.with_light(0, spot_cutoff=30.0, spot_exponent=8.0))
    assert count(text_exp, "exponential") >= 1


def test_specular_path_absent_when_no_specular_can_arise():
    # Default material specular is black: no half vector, no exp(s log x).
    state = lit().with_light(0, enabled=True)
    _, text, scopes = compiled(state)
    assert not has_scope(scopes, "specular") and count(text, "exponential") == 0
    _, text_s, scopes_s = compiled(lit(front=SHINY).with_light(0, enabled=True))
    assert has_scope(scopes_s, "specular") and count(text_s, "exponential") >= 1
    # A black light specular removes it too.
    _, _, scopes_l = compiled(lit(front=SHINY).with_light(0, enabled=True, specular=(0, 0, 0, 1)))
    assert not has_scope(scopes_l, "specular")


def test_keep_keeps_a_term_live_at_its_default_value():
    state = lit().with_light(0, enabled=True, position=(0, 0, 5, 1))
    f, _, scopes = compiled(state, keep={"front.specular", "lights[0].linear_attenuation", "lights[0].spot_cutoff"})
    key = f.lights[0]
    assert key.specular and key.attenuated and key.spot
    assert has_scope(scopes, "specular") and has_scope(scopes, "attenuation") and has_scope(scopes, "spot")
    with pytest.raises(jl.StateError, match="lights\\[9\\]"):
        jl.features_of(state, keep={"lights[9].diffuse"})
    with pytest.raises(jl.StateError, match="not a state path"):
        jl.features_of(state, keep={"bogus"})


def test_eye_vector_only_with_local_viewer_and_specular():
    base = dict(front=SHINY)
    _, _, scopes = compiled(lit(**base).with_light(0, enabled=True))
    assert not has_scope(scopes, "eye_vector")
    lv = jl.LightModel(local_viewer=True)
    _, _, scopes_lv = compiled(lit(light_model=lv, **base).with_light(0, enabled=True))
    assert has_scope(scopes_lv, "eye_vector")
    # Local viewer changes only the half vector: without specular it is left out.
    f, _, scopes_d = compiled(lit(light_model=lv).with_light(0, enabled=True))
    assert not f.local_viewer and not has_scope(scopes_d, "eye_vector")


def test_back_colour_only_with_two_side():
    _, _, scopes = compiled(lit().with_light(0, enabled=True))
    assert not has_scope(scopes, "back_color")
    _, _, scopes2 = compiled(lit(light_model=jl.LightModel(two_side=True)).with_light(0, enabled=True))
    assert has_scope(scopes2, "back_color")


def test_lighting_disabled_compiles_no_light():
    _, text, scopes = compiled(jl.LightingState.default().with_light(0, enabled=True))
    assert not has_scope(scopes, "light0")
    assert count(text, "exponential") == 0 and count(text, "sqrt") == 0


def test_specialised_and_general_kernels_agree():
    """Leaving terms out changes the program, not the result."""
    rng = np.random.default_rng(0)
    P = rng.normal(size=(N, 3))
    n = rng.normal(size=(N, 3))
    state = lit().with_light(0, enabled=True, position=(1, 1, 1, 1))
    a = jl.shade_vertices(state, P, n)
    b = jl.shade_vertices(state, P, n, keep={"*"})
    np.testing.assert_allclose(a.front, b.front, rtol=1e-6, atol=1e-7)
