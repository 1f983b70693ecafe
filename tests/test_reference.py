"""Hand-checked tests of the float64 reference (jaxlight/reference/equation.py) and a check
of the float32 NumPy benchmark baseline (jaxlight/reference/numpy_float32.py) against it.

Every expected number below is worked out by hand from SPEC.md's equation; the defaults
used throughout are material ambient 0.2, diffuse 0.8, LIGHT_MODEL_AMBIENT 0.2, so the
global ambient term is 0.2 * 0.2 = 0.04 per channel.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from jaxlight.reference import (
    numpy_shade,
    reference_attenuation_spot,
    reference_eye_space,
    reference_shade,
    spot_cos_cutoff,
)

COS_22_5 = math.sqrt(2.0 + math.sqrt(2.0)) / 2.0  # cos(pi / 8): the half vector at 45 deg
S2 = 1.0 / math.sqrt(2.0)


def make_scene(positions=((0.0, 0.0, 0.0),), normals=None, lights=({"enabled": True},),
               **fields):
    mesh = {"positions": [list(p) for p in positions], "triangles": [[0, 0, 0]]}
    if normals is not None:
        mesh["normals"] = [list(n) for n in normals]
    if "colors" in fields:
        mesh["colors"] = [list(c) for c in fields.pop("colors")]
    scene = {"lighting": True, "lights": [dict(light) for light in lights], "mesh": mesh}
    scene.update(fields)
    return scene


def grey(v, alpha=1.0):
    return [v, v, v, alpha]


def front(scene, vertex=0):
    return reference_shade(scene)["front"][vertex]


def assert_rgba(actual, expected, tol=1e-12):
    np.testing.assert_allclose(actual, expected, rtol=0, atol=tol)


# ---------------------------------------------------------------------------------------
# Diffuse and defaults
# ---------------------------------------------------------------------------------------


def test_directional_light_facing_normal():
    # e + a_cm a_cs + a_cm a_cl + (n.VP) d_cm d_cl = 0 + 0.2*0.2 + 0.2*0 + 1*0.8*1
    out = reference_shade(make_scene())
    assert_rgba(out["front"][0], grey(0.84))
    assert_rgba(out["back"][0], grey(0.84))  # no two_side: back = front
    assert_rgba(out["front_secondary"][0], [0, 0, 0, 0])
    assert_rgba(out["back_secondary"][0], [0, 0, 0, 0])
    assert all(a.dtype == np.float64 and a.shape == (1, 4) for a in out.values())


def test_light_1_defaults_are_black():
    # Light 1's default diffuse and specular are (0,0,0,1): only the global ambient is left.
    scene = make_scene(lights=[{"enabled": False}, {"enabled": True}])
    assert_rgba(front(scene), grey(0.04))


def test_diffuse_at_60_degrees_and_lighting_off():
    scene = make_scene(normals=[(0.0, math.sin(math.radians(60)), math.cos(math.radians(60)))])
    assert_rgba(front(scene), grey(0.04 + 0.8 * 0.5))
    scene["lighting"] = False
    assert_rgba(front(scene), [1, 1, 1, 1])  # the default current colour


# ---------------------------------------------------------------------------------------
# Specular
# ---------------------------------------------------------------------------------------

SPEC_ONLY = {"ambient": [0, 0, 0, 1], "diffuse": [0, 0, 0, 1], "specular": [1, 1, 1, 1],
             "shininess": 10}


def test_specular_highlight_shininess_10_at_45_degrees():
    # VP = (0,1,1)/sqrt2, VP_e = (0,0,1): h is 22.5 deg from n = (0,0,1); cos^10 = 0.45306
    scene = make_scene(lights=[{"enabled": True, "position": [0, 1, 1, 0]}],
                       material=SPEC_ONLY)
    assert_rgba(front(scene), grey(COS_22_5 ** 10))
    assert COS_22_5 ** 10 == pytest.approx(0.4530576, abs=1e-7)
    # Full default material with specular 0.5: 0.04 + 0.8 / sqrt2 + 0.5 * 0.45306
    scene["material"] = {"specular": grey(0.5), "shininess": 10}
    assert_rgba(front(scene), grey(0.04 + 0.8 * S2 + 0.5 * COS_22_5 ** 10))


def test_local_viewer_changes_half_vector():
    # Vertex (1,0,-1): VP_e = (-1,0,1)/sqrt2; light along (1,0,1)/sqrt2 -> h = (0,0,1).
    scene = make_scene(positions=[(1.0, 0.0, -1.0)],
                       lights=[{"enabled": True, "position": [1, 0, 1, 0]}],
                       material=SPEC_ONLY, light_model={"local_viewer": True})
    assert_rgba(front(scene), grey(1.0))
    scene["light_model"]["local_viewer"] = False  # h back at 22.5 deg
    assert_rgba(front(scene), grey(COS_22_5 ** 10))


def test_no_highlight_when_facing_away_from_light():
    # VP = normalize(0, 1, -0.1): n.VP < 0, so f = 0, although n.h > 0 (h ~ 48 deg off n).
    scene = make_scene(lights=[{"enabled": True, "position": [0, 1, -0.1, 0]}],
                       material=dict(SPEC_ONLY, shininess=1))
    assert_rgba(front(scene), grey(0.0))


def test_shininess_zero_with_attenuated_light_is_one():
    # Positional light at (0,0,2), k_q = 0.25 -> att = 1 / (1 + 0.25 * 4) = 0.5.
    # n.VP = 0.6 > 0 -> specular factor 1 (not Mesa's 0.6^0.6): 0.5 * 0.5 * 1.
    scene = make_scene(normals=[(0.8, 0.0, 0.6)],
                       lights=[{"enabled": True, "position": [0, 0, 2, 1],
                                "quadratic_attenuation": 0.25}],
                       material={"ambient": [0, 0, 0, 1], "diffuse": [0, 0, 0, 1],
                                 "specular": grey(0.5), "shininess": 0})
    assert_rgba(front(scene), grey(0.25))


def test_pow_zero_zero_is_one():
    # n = (0,1,-1)/sqrt2, VP = (0,1,0): n.VP > 0 but n.h = 0 exactly; 0^0 = 1, 0^5 = 0.
    scene = make_scene(normals=[(0.0, S2, -S2)],
                       lights=[{"enabled": True, "position": [0, 1, 0, 0]}],
                       material=dict(SPEC_ONLY, shininess=0))
    assert_rgba(front(scene), grey(1.0))
    scene["material"]["shininess"] = 5
    assert_rgba(front(scene), grey(0.0))


# ---------------------------------------------------------------------------------------
# Attenuation, positions, transforms
# ---------------------------------------------------------------------------------------

ATT_LIGHT = {"enabled": True, "position": [0, 0, 2, 1], "ambient": grey(0.3),
             "constant_attenuation": 1.0, "linear_attenuation": 0.5,
             "quadratic_attenuation": 0.25}


def test_attenuation_at_distance_2():
    # att = 1 / (1 + 0.5*2 + 0.25*4) = 1/3; c = 0.04 + (0.2*0.3 + 1*0.8) / 3
    expected = grey(0.04 + (0.2 * 0.3 + 0.8) / 3.0)
    assert_rgba(front(make_scene(lights=[ATT_LIGHT])), expected)
    # The same light point written with w = 2.
    assert_rgba(front(make_scene(lights=[dict(ATT_LIGHT, position=[0, 0, 4, 2])])), expected)
    # The light set at the origin under a light_modelview that translates by (0,0,2).
    lm = np.eye(4)
    lm[2, 3] = 2.0
    scene = make_scene(lights=[dict(ATT_LIGHT, position=[0, 0, 0, 1])],
                       light_modelview=lm.tolist())
    assert_rgba(front(scene), expected)
    # A homogeneous vertex (0,0,1,1) moved back to the origin by the modelview.
    mv = np.eye(4)
    mv[2, 3] = -1.0
    scene = make_scene(positions=[(0.0, 0.0, 2.0, 2.0)], lights=[ATT_LIGHT],
                       modelview=mv.tolist())
    assert_rgba(front(scene), expected)
    att, spot = reference_attenuation_spot(ATT_LIGHT, np.zeros((1, 3)))
    assert_rgba(att, [1.0 / 3.0])
    assert_rgba(spot, [1.0])


def test_camera_equals_modelview():
    # gluLookAt from (0,0,5) at the origin is a translation by (0,0,-5).
    mv = np.eye(4)
    mv[2, 3] = -5.0
    base = make_scene(positions=[(0.3, -0.2, 1.0)], normals=[(0.0, 0.6, 0.8)],
                      lights=[dict(ATT_LIGHT, position=[1, 2, 3, 1])])
    a = reference_shade(dict(base, modelview=mv.tolist()))["front"]
    b = reference_shade(dict(base, camera={"eye": [0, 0, 5], "center": [0, 0, 0],
                                           "up": [0, 1, 0], "fovy": 45, "near": 1,
                                           "far": 10}))["front"]
    assert_rgba(b, a)
    V, _ = reference_eye_space(dict(base, modelview=mv.tolist()))
    assert_rgba(V[0], [0.3, -0.2, -4.0])


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def test_rescale_normal_undoes_uniform_scale():
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(20, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    positions = rng.uniform(-1, 1, size=(20, 3))
    mv = np.eye(4)
    mv[:3, :3] = 2.5 * _rotation([1, 2, 3], 0.7)
    mv[:3, 3] = [0.1, -0.3, -4.0]
    lights = [{"enabled": True, "position": [1, 1, 1, 0], "specular": grey(1)},
              dict(ATT_LIGHT, position=[0, 1, -2, 1])]
    base = make_scene(positions=positions, normals=normals, lights=lights,
                      modelview=mv.tolist(), material={"specular": grey(0.7), "shininess": 20},
                      light_model={"local_viewer": True})
    rescaled = reference_shade(dict(base, rescale_normal=True))
    normalized = reference_shade(dict(base, normalize=True))
    for key in rescaled:
        assert_rgba(rescaled[key], normalized[key], tol=1e-12)
    _, n = reference_eye_space(dict(base, rescale_normal=True))
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    _, n_raw = reference_eye_space(base)  # neither: the scale leaves |n| = 1 / 2.5
    np.testing.assert_allclose(np.linalg.norm(n_raw, axis=1), 0.4, atol=1e-12)


def test_rescale_factor_uses_third_row_of_inverse():
    # OpenGL 2.1 eq. 2.1 with a shear: M3 = [[1,0,0],[0,1,0],[0,1,2]],
    # inverse(M3) = [[1,0,0],[0,1,0],[0,-1/2,1/2]]. n = (0,0,1) -> n_eye = (0,-1/2,1/2);
    # f = 1 / |third row of the inverse| = sqrt2 (the third column would give 2).
    mv = np.eye(4)
    mv[2, 1], mv[2, 2] = 1.0, 2.0
    _, n = reference_eye_space(make_scene(modelview=mv.tolist()))
    assert_rgba(n[0], [0.0, -0.5, 0.5])
    _, n = reference_eye_space(make_scene(modelview=mv.tolist(), rescale_normal=True))
    assert_rgba(n[0], [0.0, -S2, S2])
    # NORMALIZE wins over RESCALE_NORMAL when both are on.
    _, n = reference_eye_space(make_scene(modelview=(2 * mv).tolist(), normalize=True,
                                          rescale_normal=True))
    assert_rgba(n[0], [0.0, -S2, S2])


def test_unnormalised_normals_are_used_as_they_are():
    scaled = np.diag([2.0, 2.0, 2.0, 1.0]).tolist()
    # n_eye = (0,0,0.5): 0.04 + 0.5 * 0.8; with RESCALE_NORMAL the full 0.84.
    assert_rgba(front(make_scene(modelview=scaled)), grey(0.44))
    assert_rgba(front(make_scene(modelview=scaled, rescale_normal=True)), grey(0.84))
    assert_rgba(front(make_scene(modelview=scaled, normalize=True)), grey(0.84))
    # A long normal (0,0,2): 0.04 + 1.6, clamped to 1, or kept raw without clamping.
    assert_rgba(front(make_scene(normals=[(0, 0, 2)])), grey(1.0))
    assert_rgba(front(make_scene(normals=[(0, 0, 2)], clamp_vertex_color=False)), grey(1.64))
    # NORMALIZE leaves a zero normal zero: only the ambient terms remain.
    assert_rgba(front(make_scene(normals=[(0, 0, 0)], normalize=True)), grey(0.04))


# ---------------------------------------------------------------------------------------
# Spot lights
# ---------------------------------------------------------------------------------------

SPOT = {"enabled": True, "position": [0, 0, 0, 1], "spot_direction": [0, 0, -1],
        "spot_cutoff": 90}


def test_spot_cone_edge_is_inside():
    # Vertex (1,0,0) seen from a light at the origin pointing along -z: v.s = 0 = cos 90.
    on_edge = make_scene(positions=[(1.0, 0.0, 0.0)], normals=[(-1.0, 0.0, 0.0)],
                         lights=[SPOT])
    assert spot_cos_cutoff(90) == 0.0
    assert_rgba(front(on_edge), grey(0.84))  # inside, exponent 0: spot = 0^0 = 1
    on_edge["lights"][0]["spot_exponent"] = 1  # inside, but max(0,0)^1 = 0
    assert_rgba(front(on_edge), grey(0.04))
    # Just outside (v.s < 0) and just inside (v.s > 0).
    outside = make_scene(positions=[(1.0, 0.0, 0.01)], normals=[(-1.0, 0.0, 0.0)],
                         lights=[SPOT])
    assert_rgba(front(outside), grey(0.04))
    inside = make_scene(positions=[(1.0, 0.0, -0.01)], normals=[(-1.0, 0.0, 0.0)],
                        lights=[SPOT])
    n_dot_vp = 1.0 / math.hypot(1.0, 0.01)
    assert_rgba(front(inside), grey(0.04 + 0.8 * n_dot_vp))


def test_spot_exponent_inside_and_outside_a_45_degree_cone():
    light = dict(SPOT, spot_cutoff=45, spot_exponent=2)
    for angle, spot in ((30.0, math.cos(math.radians(30)) ** 2), (50.0, 0.0)):
        a = math.radians(angle)
        v = np.array([math.sin(a), 0.0, -math.cos(a)])
        scene = make_scene(positions=[2 * v], normals=[-v], lights=[light])
        assert_rgba(front(scene), grey(0.04 + spot * 0.8))  # d = 2, att = 1
        _, s = reference_attenuation_spot(light, (2 * v)[None, :])
        assert_rgba(s, [spot])
    assert math.cos(math.radians(30)) ** 2 == pytest.approx(0.75)


def test_directional_spot_and_spot_scales_ambient():
    light = {"enabled": True, "position": [0, 0, 1, 0], "ambient": grey(0.5),
             "spot_direction": [0, 0, -1], "spot_cutoff": 10, "spot_exponent": 3}
    # v = -normalize(position) = (0,0,-1) = s: inside, spot = 1: 0.04 + 0.1 + 0.8
    assert_rgba(front(make_scene(lights=[light])), grey(0.94))
    # Spot direction 60 deg off, cutoff 45: outside; the light's ambient goes too.
    tilted = dict(light, spot_cutoff=45,
                  spot_direction=[0, math.sin(math.radians(60)), -0.5])
    assert_rgba(front(make_scene(lights=[tilted])), grey(0.04))


def test_spot_direction_follows_light_modelview():
    # Rotation by +90 deg about y maps (0,0,-1) to (-1,0,0): the spot points at (-1,0,0).
    lm = np.eye(4)
    lm[:3, :3] = _rotation([0, 1, 0], math.pi / 2)
    light = dict(SPOT, spot_cutoff=10)
    scene = make_scene(positions=[(-1.0, 0.0, 0.0)], normals=[(1.0, 0.0, 0.0)],
                       lights=[light], light_modelview=lm.tolist())
    assert_rgba(front(scene), grey(0.84))
    del scene["light_modelview"]
    assert_rgba(front(scene), grey(0.04))


def test_light_exactly_at_the_vertex():
    # d = 0: VP = 0, no diffuse or specular; ambient * att = 0.2 * 0.5 / k_c(2) remains.
    light = {"enabled": True, "position": [0, 0, 0, 1], "ambient": grey(0.5),
             "constant_attenuation": 2.0, "linear_attenuation": 1.0}
    material = {"specular": grey(1.0), "shininess": 0}
    out = reference_shade(make_scene(lights=[light], material=material))
    assert_rgba(out["front"][0], grey(0.04 + 0.05))
    assert np.all(np.isfinite(out["front"]))
    # A spot light at the vertex: v = 0, v.s = 0, inside only for cutoff 90.
    for cutoff, exponent, expected in ((45, 0, 0.04), (90, 0, 0.09), (90, 1, 0.04)):
        spot_light = dict(light, spot_cutoff=cutoff, spot_exponent=exponent)
        scene = make_scene(lights=[spot_light], material=material)
        assert_rgba(front(scene), grey(expected))


# ---------------------------------------------------------------------------------------
# Colour material, two-sided lighting, separate specular, clamping, enums
# ---------------------------------------------------------------------------------------

COL = (0.5, 0.25, 0.1, 0.5)


@pytest.mark.parametrize("mode, dark_light, expected", [
    ("AMBIENT_AND_DIFFUSE", False, [0.6, 0.3, 0.12, 0.5]),   # 0.2 col + col
    ("AMBIENT", False, [0.9, 0.85, 0.82, 1.0]),              # 0.2 col + 0.8
    ("DIFFUSE", False, [0.54, 0.29, 0.14, 0.5]),             # 0.04 + col
    ("EMISSION", True, [0.54, 0.29, 0.14, 1.0]),             # col + 0.04
    ("SPECULAR", True, [0.54, 0.29, 0.14, 1.0]),             # 0.04 + col * 1^0
])
def test_color_material_modes(mode, dark_light, expected):
    light = {"enabled": True}
    if dark_light:  # light 0 without diffuse, so that only the replaced term shows
        light["diffuse"] = [0, 0, 0, 1]
    cm = {"enabled": True, "mode": mode}
    # Per-vertex colours: vertex 1 has white, so it shows the property as if at 1.
    scene = make_scene(positions=[(0, 0, 0), (1, 0, 0)], lights=[light],
                       colors=[COL, (1, 1, 1, 1)], color_material=cm)
    out = reference_shade(scene)
    assert_rgba(out["front"][0], expected)
    assert_rgba(out["back"][0], expected)
    # The same through current_color instead of mesh.colors.
    scene2 = make_scene(lights=[light], current_color=list(COL), color_material=cm)
    assert_rgba(front(scene2), expected)


def test_color_material_default_mode_and_disabled():
    scene = make_scene(current_color=list(COL), color_material={"enabled": True})
    assert_rgba(front(scene), [0.6, 0.3, 0.12, 0.5])
    scene["color_material"]["enabled"] = False
    assert_rgba(front(scene), grey(0.84))


def test_color_material_faces():
    # Normal (0,0,-1): the front faces away from the light, the back (normal negated) faces it.
    def shade(face):
        scene = make_scene(normals=[(0, 0, -1)], current_color=list(COL),
                           light_model={"two_side": True},
                           color_material={"enabled": True, "face": face, "mode": "DIFFUSE"})
        out = reference_shade(scene)
        return out["front"][0], out["back"][0]

    f, b = shade("FRONT")
    assert_rgba(f, [0.04, 0.04, 0.04, 0.5])
    assert_rgba(b, grey(0.84))
    f, b = shade("BACK")
    assert_rgba(f, grey(0.04))
    assert_rgba(b, [0.54, 0.29, 0.14, 0.5])
    f, b = shade("FRONT_AND_BACK")
    assert_rgba(f, [0.04, 0.04, 0.04, 0.5])
    assert_rgba(b, [0.54, 0.29, 0.14, 0.5])


def test_two_side_back_colour():
    scene = make_scene(normals=[(0, 0, -1)], light_model={"two_side": True},
                       material={"back": {"diffuse": [0, 0.5, 0, 0.5]}})
    out = reference_shade(scene)
    assert_rgba(out["front"][0], grey(0.04))
    assert_rgba(out["back"][0], [0.04, 0.54, 0.04, 0.5])
    scene["light_model"]["two_side"] = False  # back = front, back material unused
    out = reference_shade(scene)
    assert_rgba(out["back"][0], out["front"][0])
    # Top-level material keys apply to both faces; front/back override them.
    scene = make_scene(light_model={"two_side": True},
                       material={"ambient": [1, 0, 0, 1], "back": {"ambient": [0, 0, 1, 1]},
                                 "emission": [0, 0.1, 0, 1]})
    out = reference_shade(scene)
    assert_rgba(out["front"][0], [0.2 + 0.8, 0.1 + 0.8, 0.8, 1.0])
    assert_rgba(out["back"][0], [0.0, 0.1, 0.2, 1.0])  # back faces away: no diffuse


def test_separate_specular_colour():
    light = {"enabled": True, "position": [0, 1, 1, 0]}
    material = {"specular": grey(0.5), "shininess": 10}
    spec = 0.5 * COS_22_5 ** 10
    single = reference_shade(make_scene(lights=[light], material=material))
    assert_rgba(single["front"][0], grey(0.04 + 0.8 * S2 + spec))
    assert_rgba(single["front_secondary"][0], [0, 0, 0, 0])
    separate = reference_shade(make_scene(
        lights=[light], material=material,
        light_model={"color_control": "gl_separate_specular_color"}))
    assert_rgba(separate["front"][0], grey(0.04 + 0.8 * S2))
    assert_rgba(separate["front_secondary"][0], [spec, spec, spec, 0.0])
    assert_rgba(separate["back_secondary"][0], [spec, spec, spec, 0.0])
    # The secondary colour is clamped on its own (specular 3: 1.359 -> 1).
    loud = dict(material, specular=grey(3.0))
    scene = make_scene(lights=[light], material=loud,
                       light_model={"color_control": "SEPARATE_SPECULAR_COLOR"})
    assert_rgba(reference_shade(scene)["front_secondary"][0], [1, 1, 1, 0])
    assert_rgba(reference_shade(scene)["front"][0], grey(0.04 + 0.8 * S2))
    scene["clamp_vertex_color"] = False
    raw = 3.0 * COS_22_5 ** 10
    assert_rgba(reference_shade(scene)["front_secondary"][0], [raw, raw, raw, 0.0])


def test_two_side_separate_specular_back():
    # Back normal = -(0,0,-1) = +z faces the light at 45 deg: the highlight is on the back.
    scene = make_scene(normals=[(0, 0, -1)], lights=[{"enabled": True, "position": [0, 1, 1, 0]}],
                       material={"specular": grey(0.5), "shininess": 10},
                       light_model={"two_side": True, "color_control": "SEPARATE_SPECULAR_COLOR"})
    out = reference_shade(scene)
    spec = 0.5 * COS_22_5 ** 10
    assert_rgba(out["front_secondary"][0], [0, 0, 0, 0])
    assert_rgba(out["back_secondary"][0], [spec, spec, spec, 0])
    assert_rgba(out["back"][0], grey(0.04 + 0.8 * S2))


def test_lighting_disabled_uses_current_colour():
    scene = make_scene(positions=[(0, 0, 0), (1, 0, 0)],
                       colors=[(1.5, 0.5, -0.2, 1.0), (0.1, 0.2, 0.3, 0.4)], lighting=False)
    out = reference_shade(scene)
    assert_rgba(out["front"], [[1.0, 0.5, 0.0, 1.0], [0.1, 0.2, 0.3, 0.4]])
    assert_rgba(out["back"], out["front"])
    assert_rgba(out["front_secondary"], np.zeros((2, 4)))
    scene["clamp_vertex_color"] = False
    assert_rgba(reference_shade(scene)["front"][0], [1.5, 0.5, -0.2, 1.0])
    del scene["lighting"]  # GL_LIGHTING is off by default
    assert_rgba(reference_shade(scene)["front"][1], [0.1, 0.2, 0.3, 0.4])


def test_unclamped_sum_and_negative_colours():
    light = {"enabled": True, "diffuse": grey(2.0), "ambient": [-1, 0, 0, 1]}
    scene = make_scene(lights=[light], clamp_vertex_color=False)
    assert_rgba(front(scene), [0.04 - 0.2 + 1.6, 0.04 + 1.6, 0.04 + 1.6, 1.0])
    scene["clamp_vertex_color"] = True
    assert_rgba(front(scene), grey(1.0))


def test_enum_spelling():
    a = make_scene(current_color=list(COL),
                   color_material={"enabled": True, "face": "gl_front_and_back",
                                   "mode": "Ambient_And_Diffuse"})
    b = make_scene(current_color=list(COL),
                   color_material={"enabled": True, "face": "FRONT_AND_BACK",
                                   "mode": "GL_AMBIENT_AND_DIFFUSE"})
    assert_rgba(front(a), front(b))
    assert_rgba(front(a), [0.6, 0.3, 0.12, 0.5])  # 0.2 col + col (as in test_color_material_modes)
    # values other than the defaults, so that a spelling the parser ignored would show:
    # EMISSION on the back only, the normal facing away (the front is the material's)
    def scene(face, mode):
        return make_scene(normals=[(0, 0, -1)], current_color=list(COL), light_model={"two_side": True},
                          color_material={"enabled": True, "face": face, "mode": mode})
    for face, mode in (("gl_Back", "emission"), ("Back", "GL_EMISSION"), ("BACK", "EMISSION")):
        out = reference_shade(scene(face, mode))
        assert_rgba(out["front"][0], grey(0.04))
        assert_rgba(out["back"][0], [1.0, 1.0, 0.94, 1.0])  # clamp(col + 0.04 + 0.8)


@pytest.mark.parametrize("patch, match", [
    ({"material": {"shininess": -1}}, r"material\.front\.shininess: -1\.0 is outside \[0, 128\]"),
    ({"material": {"shininess": 129}}, r"material\.front\.shininess: 129\.0 is outside"),
    ({"lights": [{"enabled": True, "spot_cutoff": 95}]}, r"lights\[0\]\.spot_cutoff: 95\.0 is not in \[0, 90\]"),
    ({"lights": [{"enabled": True, "spot_exponent": 200}]}, r"lights\[0\]\.spot_exponent: 200\.0 is outside"),
    ({"lights": [{"enabled": True, "linear_attenuation": -0.5}]}, r"lights\[0\]\.linear_attenuation: -0\.5"),
    ({"lights": [{"enabled": True, "position": [0, 0, 0, 0]}]}, r"lights\[0\]\.position: .*nonzero xyz"),
    ({"lights": [{"enabled": True, "colour": [1, 1, 1, 1]}]}, r"lights\[0\]: unknown keys \['colour'\]"),
    ({"light_model": {"color_control": "SEPARATE"}}, r"light_model\.color_control: .*got 'SEPARATE'"),
    ({"color_material": {"enabled": True, "mode": "SHININESS"}}, r"color_material\.mode: .*got 'SHININESS'"),
    ({"modelview": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, r"modelview: expected shape 4x4"),
    ({"modelview": np.diag([1.0, 1.0, 0.0, 1.0]).tolist()}, r"modelview: the upper-left 3x3 is singular"),
    ({"camera": {"eye": [0, 0, 5], "center": [0, 0, 0], "up": [0, 1, 0]},
      "modelview": np.eye(4).tolist()}, r"camera: give either camera or modelview"),
    ({"current_color": [1, 1, 1]}, r"current_color: expected shape 4"),
    ({"lights": [{"enabled": True, "position": [0, 0, 0, 1],
                  "constant_attenuation": 0.0}]}, r"lights\[0\]: attenuation denominator .* is 0"),
])
def test_invalid_input_raises(patch, match):
    # the message names the field: a ValueError from elsewhere (numpy's LinAlgError is one)
    # does not count
    scene = make_scene()
    scene.update(patch)
    with pytest.raises(ValueError, match=match):
        reference_shade(scene)


def test_invalid_mesh_raises():
    with pytest.raises(ValueError, match=r"mesh\.normals: expected shape 1x3"):
        reference_shade(make_scene(normals=[(0, 0, 1), (0, 0, 1)]))
    with pytest.raises(ValueError, match=r"mesh\.positions: required"):
        reference_shade({"lighting": True, "mesh": {"primitive": {"type": "sphere"}}})


# ---------------------------------------------------------------------------------------
# The float32 NumPy benchmark baseline against the float64 reference
# ---------------------------------------------------------------------------------------


def _random_lights(rng):
    def rgba(lo, hi):
        return list(rng.uniform(lo, hi, 3)) + [1.0]

    return [
        # directional, no spot
        {"enabled": True, "position": list(rng.normal(size=3)) + [0.0],
         "ambient": rgba(0, 0.2), "diffuse": rgba(0.3, 1), "specular": rgba(0.3, 1)},
        # positional, attenuated spot
        {"enabled": True, "position": [0.5, 2.0, 1.0, 1.0], "ambient": rgba(0, 0.3),
         "diffuse": rgba(0.3, 1), "specular": rgba(0.3, 1),
         "spot_direction": [-0.2, -1.0, -0.5], "spot_cutoff": 40.0, "spot_exponent": 3.0,
         "constant_attenuation": 0.5, "linear_attenuation": 0.2,
         "quadratic_attenuation": 0.1},
        # positional, plain, light written with w = 2
        {"enabled": True, "position": [-4.0, 1.0, 6.0, 2.0], "ambient": rgba(0, 0.2),
         "diffuse": rgba(0.3, 1), "specular": rgba(0.3, 1)},
        # directional spot, cutoff 90, shining straight at everything
        {"enabled": True, "position": [0.0, 0.3, 1.0, 0.0], "ambient": rgba(0, 0.2),
         "diffuse": rgba(0.0, 0.5), "specular": rgba(0.0, 0.5),
         "spot_direction": [0.0, -0.3, -1.0], "spot_cutoff": 90.0, "spot_exponent": 2.0},
    ]


def _baseline_light(light):
    return {"position": light["position"], "ambient": light["ambient"],
            "diffuse": light["diffuse"], "specular": light["specular"],
            "spot_direction": light.get("spot_direction", [0, 0, -1]),
            "spot_exponent": light.get("spot_exponent", 0.0),
            "spot_cutoff": light.get("spot_cutoff", 180.0),
            "attenuation": (light.get("constant_attenuation", 1.0),
                            light.get("linear_attenuation", 0.0),
                            light.get("quadratic_attenuation", 0.0))}


@pytest.mark.parametrize("seed, local_viewer, shininess", [
    (1, False, 12.0), (2, True, 30.0), (3, True, 0.0), (4, False, 1.0)])
def test_numpy_baseline_matches_reference(seed, local_viewer, shininess):
    rng = np.random.default_rng(seed)
    num = 2000
    V = rng.uniform([-2, -2, -6], [2, 2, -1], size=(num, 3))
    n = rng.normal(size=(num, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    lights = _random_lights(rng)
    # Keep vertices clear of the positional spot's cone edge, where float32 and float64
    # may decide differently (a discontinuity, not a rounding error).
    spot = lights[1]
    s = np.asarray(spot["spot_direction"]) / np.linalg.norm(spot["spot_direction"])
    v = V - np.asarray(spot["position"][:3])
    v_dot_s = (v / np.linalg.norm(v, axis=1, keepdims=True)) @ s
    keep = np.abs(v_dot_s - math.cos(math.radians(spot["spot_cutoff"]))) > 1e-4
    V, n = V[keep], n[keep]
    material = {"ambient": [0.2, 0.3, 0.1, 1.0], "diffuse": [0.6, 0.5, 0.7, 0.75],
                "specular": [0.5, 0.6, 0.4, 1.0], "emission": [0.05, 0.0, 0.02, 1.0],
                "shininess": shininess}
    global_ambient = [0.1, 0.2, 0.15, 1.0]
    scene = {"lighting": True, "lights": lights,
             "mesh": {"positions": V.tolist(), "normals": n.tolist(), "triangles": [[0, 0, 0]]},
             "material": material,
             "light_model": {"ambient": global_ambient, "local_viewer": local_viewer}}
    expected = reference_shade(scene)["front"]
    got = numpy_shade(V.T.astype(np.float32), n.T.astype(np.float32),
                      [_baseline_light(light) for light in lights], material, global_ambient,
                      local_viewer=local_viewer)
    assert got.dtype == np.float32 and got.shape == (4, V.shape[0])
    # The scene is not trivially clamped or dark everywhere.
    assert 0.05 < np.mean((expected[:, :3] > 0.01) & (expected[:, :3] < 0.99))
    np.testing.assert_allclose(got.T, expected, rtol=0, atol=1e-5)


def test_numpy_baseline_edge_cases_match_reference():
    # Light at a vertex, cone edge at 90 deg, 0^0, a vertex at the eye with local viewer.
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
    n = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, S2, -S2], [0.0, 1.0, 0.0]])
    lights = [dict(SPOT, ambient=grey(0.5), diffuse=grey(1.0), specular=grey(1.0),
                   constant_attenuation=2.0),
              {"enabled": True, "position": [0, 1, 0, 0], "ambient": grey(0.1),
               "diffuse": grey(0.2), "specular": grey(0.3)}]
    material = {"ambient": grey(0.2), "diffuse": grey(0.8), "specular": grey(1.0),
                "emission": grey(0.0), "shininess": 0.0}
    for local_viewer in (False, True):
        scene = {"lighting": True, "lights": lights, "material": material,
                 "mesh": {"positions": V.tolist(), "normals": n.tolist(),
                          "triangles": [[0, 1, 2]]},
                 "light_model": {"local_viewer": local_viewer}}
        expected = reference_shade(scene)["front"]
        got = numpy_shade(V.T.astype(np.float32), n.T.astype(np.float32),
                          [_baseline_light(light) for light in lights], material,
                          [0.2, 0.2, 0.2, 1.0], local_viewer=local_viewer)
        np.testing.assert_allclose(got.T, expected, rtol=0, atol=1e-6)
