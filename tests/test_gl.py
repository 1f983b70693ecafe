"""The GL-style facade: the lecture's commands build the same state as OpenGL would."""

import numpy as np
import pytest

import jaxlight as jl
from jaxlight import gl
from jaxlight.reference import reference_shade


def test_lecture_sequence_builds_the_state():
    ctx = gl.Context()
    ctx.enable(gl.LIGHTING)
    ctx.enable(gl.LIGHT0)
    ctx.light(gl.LIGHT0, gl.POSITION, (1.0, 1.0, 1.0, 0.0))
    ctx.light(gl.LIGHT0, gl.DIFFUSE, (1.0, 0.5, 0.2, 1.0))
    ctx.material(gl.FRONT, gl.SHININESS, 50)
    ctx.material(gl.FRONT_AND_BACK, gl.SPECULAR, (1, 1, 1, 1))
    ctx.light_model(gl.LIGHT_MODEL_TWO_SIDE, gl.TRUE)
    ctx.color_material(gl.FRONT, gl.DIFFUSE)
    ctx.enable(gl.COLOR_MATERIAL)
    ctx.shade_model(gl.FLAT)
    s = ctx.state()
    assert s.lighting and s.lights[0].enabled and not s.lights[1].enabled
    np.testing.assert_allclose(s.lights[0].position, (1, 1, 1, 0))
    np.testing.assert_allclose(s.lights[0].diffuse, (1, 0.5, 0.2, 1))
    assert float(s.front.shininess) == 50 and float(s.back.shininess) == 0
    np.testing.assert_allclose(s.back.specular, (1, 1, 1, 1))
    assert s.light_model.two_side and s.shade_model == "FLAT"
    assert s.color_material.enabled and s.color_material.face == "FRONT" and s.color_material.mode == "DIFFUSE"


def test_defaults_are_opengl_defaults():
    s = gl.Context().state()
    assert not s.lighting and len(s.lights) == 8
    np.testing.assert_allclose(s.lights[0].diffuse, (1, 1, 1, 1))
    np.testing.assert_allclose(s.lights[0].specular, (1, 1, 1, 1))
    for light in s.lights[1:]:
        np.testing.assert_allclose(light.diffuse, (0, 0, 0, 1))
        np.testing.assert_allclose(light.specular, (0, 0, 0, 1))
    for light in s.lights:
        np.testing.assert_allclose(light.position, (0, 0, 1, 0))
        np.testing.assert_allclose(light.spot_direction, (0, 0, -1))
        assert float(light.spot_cutoff) == 180 and float(light.constant_attenuation) == 1
    np.testing.assert_allclose(s.front.ambient, (0.2, 0.2, 0.2, 1))
    np.testing.assert_allclose(s.front.diffuse, (0.8, 0.8, 0.8, 1))
    np.testing.assert_allclose(s.light_model.ambient, (0.2, 0.2, 0.2, 1))
    assert s.color_material.face == "FRONT_AND_BACK" and s.color_material.mode == "AMBIENT_AND_DIFFUSE"


def test_light_position_goes_through_the_modelview_in_effect_when_set():
    ctx = gl.Context()
    ctx.light(gl.LIGHT1, gl.POSITION, (0, 0, 1, 1))  # under the identity: fixed to the camera
    ctx.translate(1, 2, 3)
    ctx.rotate(90, 0, 0, 1)
    ctx.light(gl.LIGHT0, gl.POSITION, (1, 0, 0, 1))
    ctx.light(gl.LIGHT0, gl.SPOT_DIRECTION, (1, 0, 0))
    ctx.light(gl.LIGHT2, gl.POSITION, (1, 0, 0, 0))  # directional: translation does not apply
    s = ctx.state()
    np.testing.assert_allclose(s.lights[0].position, (1, 3, 3, 1), atol=1e-6)
    np.testing.assert_allclose(s.lights[0].spot_direction, (0, 1, 0), atol=1e-6)
    np.testing.assert_allclose(s.lights[1].position, (0, 0, 1, 1))
    np.testing.assert_allclose(s.lights[2].position, (0, 1, 0, 0), atol=1e-6)


def test_matrix_stack_push_pop_and_underflow():
    ctx = gl.Context()
    ctx.push_matrix()
    ctx.translate(1, 0, 0)
    np.testing.assert_allclose(ctx.modelview[:3, 3], (1, 0, 0))
    ctx.pop_matrix()
    np.testing.assert_allclose(ctx.modelview, np.eye(4))
    with pytest.raises(jl.StateError, match="underflow"):
        ctx.pop_matrix()
    ctx.matrix_mode(gl.PROJECTION)
    ctx.perspective(60, 1, 0.1, 10)
    assert ctx.projection[3, 2] == -1 and np.allclose(ctx.modelview, np.eye(4))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda c: c.material(gl.FRONT, gl.SHININESS, 129), r"glMaterial\(FRONT, SHININESS\): 129 is out of range; allowed: \[0, 128\]"),
        (lambda c: c.light(gl.LIGHT0, gl.SPOT_CUTOFF, 95), r"SPOT_CUTOFF\): 95 is out of range; allowed: \[0, 90\] or exactly 180"),
        (lambda c: c.light(gl.LIGHT0, gl.SPOT_EXPONENT, -1), r"SPOT_EXPONENT\): -1 is out of range"),
        (lambda c: c.light(gl.LIGHT0, gl.LINEAR_ATTENUATION, -0.5), r"LINEAR_ATTENUATION\): -0.5 is out of range; allowed: >= 0"),
        (lambda c: c.light("LIGHT8", gl.DIFFUSE, (1, 1, 1, 1)), r"LIGHT8"),
        (lambda c: c.enable("FOG"), r"'FOG' is not allowed"),
        (lambda c: c.material(gl.FRONT, gl.POSITION, (1, 1, 1, 1)), r"'POSITION' is not allowed"),
        (lambda c: c.color_material(gl.FRONT, "SHININESS"), r"mode 'SHININESS' is not allowed"),
        (lambda c: c.shade_model("PHONG"), r"'PHONG' is not allowed; allowed: SMOOTH, FLAT"),
        (lambda c: c.light(gl.LIGHT0, gl.DIFFUSE, (1, 1, 1)), r"must be 4 finite numbers"),
        (lambda c: c.light(gl.LIGHT0, gl.DIFFUSE, (1, 1, float("nan"), 1)), r"must be 4 finite numbers"),
    ],
)
def test_bad_commands_raise_clear_errors(call, match):
    with pytest.raises(jl.StateError, match=match):
        call(gl.Context())


def test_enums_with_gl_prefix_and_any_case():
    ctx = gl.Context()
    ctx.enable("gl_lighting")
    ctx.enable("GL_LIGHT3")
    ctx.shade_model("gl_flat")
    s = ctx.state()
    assert s.lighting and s.lights[3].enabled and s.shade_model == "FLAT"


def test_module_level_commands_read_like_the_lecture():
    ctx = gl.reset()
    gl.enable(gl.LIGHTING)
    gl.enable(gl.LIGHT0)
    gl.light(gl.LIGHT0, gl.AMBIENT, (0.1, 0.1, 0.1, 1))
    gl.material(gl.FRONT, gl.EMISSION, (0.3, 0, 0, 1))
    assert gl.state().lighting and gl.current_context() is ctx
    np.testing.assert_allclose(gl.state().front.emission, (0.3, 0, 0, 1))
    assert gl.reset() is not ctx and not gl.state().lighting


def test_immediate_mode_mesh_shades_like_the_reference():
    ctx = gl.Context()
    ctx.enable(gl.LIGHTING)
    ctx.enable(gl.LIGHT0)
    ctx.material(gl.FRONT, gl.SPECULAR, (1, 1, 1, 1))
    ctx.material(gl.FRONT, gl.SHININESS, 16)
    ctx.light(gl.LIGHT0, gl.POSITION, (1, 2, 2, 1))
    ctx.translate(0, 0, -3)
    ctx.begin(gl.TRIANGLES)
    for x, y, nz in [(0, 0, 1), (1, 0, 0.8), (0, 1, 0.6)]:
        ctx.normal(0.3, 0.0, nz)
        ctx.vertex(x, y, 0)
    ctx.end()
    P, N, C, T = ctx.vertex_arrays()
    out = jl.shade_vertices(ctx.state(), P, N)
    scene = {"lighting": True, "lights": [{"enabled": True, "position": [1, 2, 2, 1]}],
             "material": {"specular": [1, 1, 1, 1], "shininess": 16},
             "mesh": {"positions": P[:, :3].tolist(), "normals": N.tolist(), "triangles": T.tolist()}}
    np.testing.assert_allclose(out.front, reference_shade(scene)["front"], atol=2e-6)
