"""Scene files: GL defaults, strict errors naming the field path, enums, light_modelview,
camera, meshes (arrays, primitives, files) and the save / load round trip."""

import copy
import json
import os
import re

import jax
import numpy as np
import pytest

from jaxlight import mesh as meshes
from jaxlight import transform
from jaxlight.scene import (
    Camera,
    RenderSettings,
    Scene,
    SceneError,
    load_scene,
    save_scene,
    scene_to_dict,
)
from jaxlight.state import LightingState

# 4 vertices, 6 triangles (so that mesh.triangles[5][1] exists)
QUAD = {
    "positions": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],
    "normals": [[0, 0, 1]] * 4,
    "triangles": [[0, 1, 2], [0, 2, 3], [0, 1, 3], [1, 2, 3], [0, 1, 2], [0, 2, 3]],
}


def base(**fields):
    d = {"mesh": copy.deepcopy(QUAD)}
    d.update(fields)
    return d


def trees_equal(a, b, close=False) -> bool:
    if jax.tree.structure(a) != jax.tree.structure(b):
        return False
    same = np.allclose if close else np.array_equal

    def equal(x, y):
        if isinstance(x, str) or isinstance(y, str):  # a scene's name and description
            return x == y
        return (x is None and y is None) or same(np.asarray(x), np.asarray(y))

    return all(equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


# ---------------------------------------------------------------------------------------------
# defaults


def test_defaults_are_opengl_s():
    s = load_scene({"mesh": {"positions": [[0, 0, 0]], "triangles": []}})
    st = s.state
    assert trees_equal(st, LightingState.default())
    assert len(st.lights) == 8 and not st.lighting
    assert np.array_equal(st.lights[0].diffuse, [1, 1, 1, 1]) and np.array_equal(st.lights[0].specular, [1, 1, 1, 1])
    for light in st.lights[1:]:
        assert np.array_equal(light.diffuse, [0, 0, 0, 1]) and np.array_equal(light.specular, [0, 0, 0, 1])
    for light in st.lights:
        assert not light.enabled
        assert np.array_equal(light.ambient, [0, 0, 0, 1])
        assert np.array_equal(light.position, [0, 0, 1, 0])
        assert np.array_equal(light.spot_direction, [0, 0, -1])
        assert float(light.spot_exponent) == 0 and float(light.spot_cutoff) == 180
        assert (float(light.constant_attenuation), float(light.linear_attenuation), float(light.quadratic_attenuation)) == (1, 0, 0)
    for m in (st.front, st.back):
        np.testing.assert_array_equal(m.ambient, np.float32([0.2, 0.2, 0.2, 1]))
        np.testing.assert_array_equal(m.diffuse, np.float32([0.8, 0.8, 0.8, 1]))
        np.testing.assert_array_equal(m.specular, [0, 0, 0, 1])
        np.testing.assert_array_equal(m.emission, [0, 0, 0, 1])
        assert float(m.shininess) == 0
    np.testing.assert_array_equal(st.light_model.ambient, np.float32([0.2, 0.2, 0.2, 1]))
    assert (st.light_model.local_viewer, st.light_model.two_side, st.light_model.color_control) == (False, False, "SINGLE_COLOR")
    assert (st.color_material.enabled, st.color_material.face, st.color_material.mode) == (False, "FRONT_AND_BACK", "AMBIENT_AND_DIFFUSE")
    np.testing.assert_array_equal(st.current_color, [1, 1, 1, 1])
    assert (st.shade_model, st.normalize, st.rescale_normal, st.clamp_vertex_color) == ("SMOOTH", False, False, True)
    assert s.settings == RenderSettings()
    assert s.settings.clear_color == (0, 0, 0, 0) and s.settings.cull_face is False and s.settings.cull_face_mode == "BACK"
    assert (s.settings.front_face, s.settings.depth_test, s.settings.provoking_vertex) == ("CCW", True, "LAST")
    assert s.settings.clamp_fragment_color is True and s.settings.shading == "PER_VERTEX"
    assert (s.camera.width, s.camera.height) == (64, 64)
    np.testing.assert_array_equal(s.camera.modelview, np.eye(4))
    np.testing.assert_array_equal(s.camera.projection, np.eye(4))
    np.testing.assert_array_equal(s.light_modelview, np.eye(4))
    np.testing.assert_array_equal(s.mesh.normals, [[0, 0, 1]])
    assert s.mesh.colors is None and s.mesh.triangles.shape == (0, 3)
    assert (s.name, s.description) == ("", "")


def test_lights_get_their_index_and_max_lights():
    s = load_scene(base(lights=[{}, {"enabled": True}], max_lights=10))
    assert len(s.state.lights) == 10
    assert s.state.lights[1].enabled and np.array_equal(s.state.lights[1].diffuse, [0, 0, 0, 1])
    assert np.array_equal(s.state.lights[0].diffuse, [1, 1, 1, 1])


def test_material_top_level_and_faces():
    s = load_scene(base(material={"shininess": 10, "diffuse": [1, 0, 0, 1], "back": {"shininess": 20}}))
    assert float(s.state.front.shininess) == 10 and float(s.state.back.shininess) == 20
    assert np.array_equal(s.state.back.diffuse, [1, 0, 0, 1])
    np.testing.assert_array_equal(s.state.front.ambient, np.float32([0.2, 0.2, 0.2, 1]))


# ---------------------------------------------------------------------------------------------
# errors name the path, the value and what is allowed

BAD = [
    # (fields merged into the base scene, path, value as written in the message)
    ({"lights": [{}, {}, {"spot_cutoff": 95}]}, "lights[2].spot_cutoff", "95"),
    ({"lights": [{"spot_exponent": 129}]}, "lights[0].spot_exponent", "129"),
    ({"lights": [{}, {"linear_attenuation": -1}]}, "lights[1].linear_attenuation", "-1"),
    ({"lights": [{"diffuse": [1, 1, 1]}]}, "lights[0].diffuse", "[1, 1, 1]"),
    ({"lights": [{"enabled": 1}]}, "lights[0].enabled", "1"),
    ({"lights": [{"colour": [1, 1, 1, 1]}]}, "lights[0].colour", None),
    ({"lights": [{}] * 9}, "lights", None),
    ({"lights": {"enabled": True}}, "lights", None),
    ({"material": {"front": {"shininess": "10"}}}, "material.front.shininess", '"10"'),
    ({"material": {"shininess": True}}, "material.shininess", "true"),
    ({"material": {"back": {"emission": [0, 0, "x", 1]}}}, "material.back.emission[2]", '"x"'),
    ({"light_model": {"color_control": "separate"}}, "light_model.color_control", '"separate"'),
    ({"light_model": {"two_side": "yes"}}, "light_model.two_side", '"yes"'),
    ({"color_material": {"mode": 3}}, "color_material.mode", "3"),
    ({"shade_model": "PHONG"}, "shade_model", '"PHONG"'),
    ({"cull_face": {"mode": "SIDE"}}, "cull_face.mode", '"SIDE"'),
    ({"cull_face": True}, "cull_face", "true"),
    ({"front_face": "cw "}, "front_face", '"cw "'),
    ({"viewport": {"width": 0}}, "viewport.width", "0"),
    ({"viewport": [64.0, 64]}, "viewport[0]", "64.0"),
    ({"modelview": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1]]}, "modelview[3]", "[0, 0, 1]"),
    ({"camera": {"fovy": 180}}, "camera.fovy", "180"),
    ({"camera": {"eye": [0, 0, 1], "center": [0, 0, 1]}}, "camera.center", None),
    ({"current_color": [1, 1, 1, 1, 1]}, "current_color", "[1, 1, 1, 1, 1]"),
    ({"name": 5}, "name", "5"),
    ({"lightning": True}, "lightning", None),
    ({"max_lights": 0}, "max_lights", "0"),
    ({"normalize": None}, "normalize", "null"),
]
BAD_MESH = [
    ({"triangles": QUAD["triangles"][:5] + [[0, 4, 1]]}, "mesh.triangles[5][1]", "4"),
    ({"triangles": [[0, 1, 2.0]]}, "mesh.triangles[0][2]", "2.0"),
    ({"triangles": [[0, 1]]}, "mesh.triangles[0]", "[0, 1]"),
    ({"positions": [[0, 0, 0], [1, 0], [1, 1, 0], [0, 1, 0]]}, "mesh.positions[1]", "[1, 0]"),
    ({"positions": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 1e400]]}, "mesh.positions[3][2]", None),
    ({"normals": [[0, 0, 1]] * 3}, "mesh.normals", None),
    ({"colors": [[1, 1, 1, True]] * 4}, "mesh.colors[0][3]", "true"),
    ({"file": "x.obj"}, "mesh", None),  # two sources
    ({"smooth": True}, "mesh.smooth", None),
]


@pytest.mark.parametrize("fields, path, value", BAD + [({"mesh": {**QUAD, **m}}, p, v) for m, p, v in BAD_MESH])
def test_error_names_path_value_and_allowed(fields, path, value):
    with pytest.raises(SceneError) as info:
        load_scene(base(**fields))
    message = str(info.value)
    assert re.match(re.escape(path) + r"( = |: )", message), message
    if value is not None:
        assert f"{path} = {value}" in message
    assert "allowed" in message


def test_mesh_errors():
    with pytest.raises(SceneError, match=r"^mesh: missing"):
        load_scene({"lighting": True})
    with pytest.raises(SceneError, match=r"^mesh\.triangles: missing"):
        load_scene({"mesh": {"positions": [[0, 0, 0]]}})
    with pytest.raises(SceneError, match=r"^mesh\.primitive\.radius"):
        load_scene({"mesh": {"primitive": {"type": "sphere", "radius": -1}}})
    with pytest.raises(SceneError, match=r"^mesh\.primitive\.type"):
        load_scene({"mesh": {"primitive": {"type": "teapot"}}})


def test_singular_modelview_is_an_error():
    with pytest.raises(SceneError, match=r"^modelview = .* singular"):
        load_scene(base(modelview=np.diag([1.0, 1.0, 0.0, 1.0]).tolist()))


def test_camera_and_modelview_are_exclusive():
    for other in ("modelview", "projection"):
        with pytest.raises(SceneError, match=rf"^camera: given together with {other}"):
            load_scene(base(camera={"eye": [0, 0, 5]}, **{other: np.eye(4).tolist()}))


def test_camera_is_glu_look_at_and_perspective():
    cam = {"eye": [1, 2, 5], "center": [0, 0, 0], "up": [0, 1, 0], "fovy": 40, "near": 0.5, "far": 20}
    s = load_scene(base(camera=cam, viewport=[80, 40]))
    np.testing.assert_allclose(s.camera.modelview, transform.look_at([1, 2, 5], [0, 0, 0], [0, 1, 0]), atol=1e-6)
    np.testing.assert_allclose(s.camera.projection, transform.perspective(40, 2.0, 0.5, 20), rtol=1e-6)
    assert (s.camera.width, s.camera.height) == (80, 40)
    # independently of jaxlight.transform: gluLookAt moves the eye to the origin, looks down
    # -z at the centre, keeps the up vector in the upper half of the y-z plane and is a rotation
    mv = np.asarray(s.camera.modelview, np.float64)
    np.testing.assert_allclose(mv @ [1, 2, 5, 1], [0, 0, 0, 1], atol=1e-6)
    forward = -np.array([1.0, 2.0, 5.0]) / np.sqrt(30.0)
    np.testing.assert_allclose(mv[:3, :3] @ forward, [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(mv[:3, :3] @ mv[:3, :3].T, np.eye(3), atol=1e-6)
    assert np.linalg.det(mv[:3, :3]) > 0
    up = mv[:3, :3] @ [0.0, 1.0, 0.0]
    assert abs(up[0]) < 1e-6 and up[1] > 0
    # gluPerspective as its manual writes it: f = cot(fovy / 2)
    f = 1 / np.tan(np.radians(20.0))
    expected = np.array([[f / 2, 0, 0, 0], [0, f, 0, 0],
                         [0, 0, (20 + 0.5) / (0.5 - 20), 2 * 20 * 0.5 / (0.5 - 20)], [0, 0, -1, 0]])
    np.testing.assert_allclose(s.camera.projection, expected, rtol=1e-6, atol=1e-7)


# ---------------------------------------------------------------------------------------------
# enums


@pytest.mark.parametrize("spelling", ["FLAT", "flat", "Flat", "GL_FLAT", "gl_flat"])
def test_enum_any_case_with_or_without_gl(spelling):
    s = load_scene(
        base(
            shade_model=spelling,
            light_model={"color_control": "gl_" + "Separate_Specular_Color"},
            color_material={"enabled": True, "face": "gl_back", "mode": "Emission"},
            cull_face={"enabled": True, "mode": "GL_front_and_back"},
            front_face="cw",
            provoking_vertex="gl_first",
            shading="per_fragment",
        )
    )
    assert s.state.shade_model == "FLAT"
    assert s.state.light_model.color_control == "SEPARATE_SPECULAR_COLOR"
    assert (s.state.color_material.face, s.state.color_material.mode) == ("BACK", "EMISSION")
    assert s.settings == RenderSettings(
        cull_face=True, cull_face_mode="FRONT_AND_BACK", front_face="CW", provoking_vertex="FIRST", shading="PER_FRAGMENT"
    )


# ---------------------------------------------------------------------------------------------
# light_modelview

L = np.array([[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, 0.0, 2.0], [0.0, 0.0, 1.0, -3.0], [0.0, 0.0, 0.0, 1.0]])


def test_light_modelview_transforms_positions_and_directions():
    lights = [
        {"position": [1, 0, 0, 1], "spot_direction": [1, 0, 0]},
        {"position": [1, 0, 0, 0]},
        {"position": [2, 4, 6, 2]},
        {},  # listed: the defaults are set under light_modelview too
    ]
    s = load_scene(base(light_modelview=L.tolist(), lights=lights))
    ls = s.state.lights
    np.testing.assert_allclose(ls[0].position, [1, 3, -3, 1])  # w = 1: rotated and translated
    np.testing.assert_allclose(ls[0].spot_direction, [0, 1, 0])  # upper 3x3 only
    np.testing.assert_allclose(ls[1].position, [0, 1, 0, 0])  # w = 0: no translation
    np.testing.assert_allclose(ls[2].position, L @ [2, 4, 6, 2])
    np.testing.assert_allclose(ls[3].position, [0, 0, 1, 0])
    np.testing.assert_allclose(ls[3].spot_direction, [0, 0, -1])
    np.testing.assert_array_equal(ls[4].position, [0, 0, 1, 0])  # unlisted: GL's initial value
    np.testing.assert_array_equal(s.light_modelview, L)


def test_shading_matches_the_reference():
    from jaxlight import shade_vertices
    from jaxlight.reference import reference_shade

    d = base(
        lighting=True,
        light_modelview=L.tolist(),
        modelview=[[1, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, -4], [0, 0, 0, 1]],
        lights=[{"enabled": True, "position": [0, 0, 2, 1], "spot_direction": [0, 0, -1], "spot_cutoff": 60}],
        material={"specular": [1, 1, 1, 1], "shininess": 8},
    )
    s = load_scene(d)
    out = shade_vertices(s.state, s.mesh.positions, s.mesh.normals, s.mesh.colors, modelview=s.camera.modelview)
    np.testing.assert_allclose(out.front, reference_shade(d)["front"], atol=1e-5)


# ---------------------------------------------------------------------------------------------
# meshes


def test_primitive_mesh():
    s = load_scene({"mesh": {"primitive": {"type": "torus", "segments": 6, "sides": 4}}})
    ref = meshes.torus(segments=6, sides=4)
    for a, b in zip(s.mesh, ref):
        np.testing.assert_array_equal(a, b)


def test_file_mesh_relative_to_the_scene_file(tmp_path, monkeypatch):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvn 0 0 1\nvn 0 0 1\nf 1//1 2//2 3//3\n")
    (tmp_path / "sub" / "scene.json").write_text(json.dumps({"mesh": {"file": "tri.obj"}}))
    monkeypatch.chdir(tmp_path)
    s = load_scene(os.path.join("sub", "scene.json"))
    np.testing.assert_array_equal(s.mesh.positions, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(s.mesh.triangles, [[0, 1, 2]])
    np.testing.assert_array_equal(s.mesh.normals, [[0, 0, 1]] * 3)
    (tmp_path / "sub" / "bad.json").write_text(json.dumps({"mesh": {"file": "missing.obj"}}))
    with pytest.raises(SceneError, match=r'^mesh\.file = "missing\.obj"'):
        load_scene(tmp_path / "sub" / "bad.json")


def test_homogeneous_positions_and_colors():
    s = load_scene({"mesh": {"positions": [[0, 0, 0, 1], [2, 0, 0, 2]], "colors": [[1, 0, 0, 1], [0, 1, 0, 1]], "triangles": []}})
    assert s.mesh.positions.shape == (2, 4) and s.mesh.colors.shape == (2, 4)
    # kept as written: w is the lighting's and the rasterizer's business, not the loader's
    np.testing.assert_array_equal(s.mesh.positions, [[0, 0, 0, 1], [2, 0, 0, 2]])
    np.testing.assert_array_equal(s.mesh.colors, [[1, 0, 0, 1], [0, 1, 0, 1]])


# ---------------------------------------------------------------------------------------------
# JSON strictness


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_nan_and_infinity_literals_are_rejected(tmp_path, literal):
    p = tmp_path / "s.json"
    p.write_text('{"current_color": [1, 1, %s, 1], "mesh": {"positions": [[0,0,0]], "triangles": []}}' % literal)
    with pytest.raises(SceneError, match=literal):
        load_scene(p)


def test_duplicate_keys_and_bad_json_are_rejected(tmp_path):
    p = tmp_path / "s.json"
    p.write_text('{"lighting": true, "lighting": false, "mesh": {"positions": [[0,0,0]], "triangles": []}}')
    with pytest.raises(SceneError, match="lighting: the field is given twice"):
        load_scene(p)
    p.write_text('{"lighting": true,')
    with pytest.raises(SceneError, match="not valid JSON"):
        load_scene(p)
    p.write_text("[1, 2]")
    with pytest.raises(SceneError, match="allowed: a JSON object"):
        load_scene(p)


# ---------------------------------------------------------------------------------------------
# round trip


def rich_scene(**fields):
    return base(
        name="rich",
        description="every section",
        viewport={"width": 32, "height": 24},
        clear_color=[0.1, 0.2, 0.3, 1.0],
        projection=transform.perspective(50, 32 / 24, 0.1, 10).tolist(),
        modelview=[[2, 0, 0, 0.1], [0, 2, 0, 0.2], [0, 0, 2, -5], [0, 0, 0, 1]],
        max_lights=10,
        lights=[
            {"enabled": True, "position": [1, 2, 3, 1], "spot_cutoff": 45, "spot_exponent": 3.5, "quadratic_attenuation": 0.1},
            {},
            {"enabled": True, "ambient": [0.1, 0.1, 0.1, 1], "diffuse": [0.3, 0.7, 0.2, 1], "position": [0, 1, 1, 0]},
        ],
        lighting=True,
        current_color=[0.5, 0.25, 1, 1],
        material={"shininess": 12.5, "front": {"diffuse": [0.9, 0.1, 0.1, 1]}, "back": {"emission": [0, 0, 0.3, 1]}},
        light_model={"ambient": [0.1, 0.1, 0.1, 1], "local_viewer": True, "two_side": True, "color_control": "SEPARATE_SPECULAR_COLOR"},
        color_material={"enabled": True, "face": "FRONT", "mode": "DIFFUSE"},
        shade_model="FLAT",
        provoking_vertex="FIRST",
        normalize=True,
        cull_face={"enabled": True, "mode": "FRONT"},
        front_face="CW",
        depth_test=False,
        clamp_vertex_color=False,
        clamp_fragment_color=False,
        shading="PER_FRAGMENT",
        **fields,
    ) | {"mesh": {**QUAD, "colors": [[0.1, 0.2, 0.3, 0.4]] * 4}}


def test_round_trip_is_exact(tmp_path):
    s = load_scene(rich_scene())
    path = tmp_path / "out.json"
    save_scene(s, path)
    assert os.listdir(tmp_path) == ["out.json"]  # no temporary file left behind
    t = load_scene(path)
    assert scene_to_dict(t) == scene_to_dict(s)
    assert trees_equal(t, s) and t.settings == s.settings and (t.name, t.description) == ("rich", "every section")
    assert json.loads(path.read_text())["lights"][1] == scene_to_dict(s)["lights"][1]
    assert len(t.state.lights) == 10 and len(json.loads(path.read_text())["lights"]) == 3


def test_round_trip_keeps_light_modelview(tmp_path):
    s = load_scene(rich_scene(light_modelview=L.tolist()))
    save_scene(s, tmp_path / "out.json")
    written = json.loads((tmp_path / "out.json").read_text())
    assert written["light_modelview"] == L.tolist()
    np.testing.assert_allclose(written["lights"][0]["position"], [1, 2, 3, 1], atol=1e-6)
    t = load_scene(tmp_path / "out.json")
    assert trees_equal(t, s, close=True)


def test_singular_light_modelview_saves_eye_space(tmp_path):
    flat = np.diag([1.0, 1.0, 0.0, 1.0])
    s = load_scene(base(light_modelview=flat.tolist(), lights=[{"enabled": True, "position": [1, 2, 3, 1]}]))
    save_scene(s, tmp_path / "out.json")
    t = load_scene(tmp_path / "out.json")
    np.testing.assert_array_equal(t.light_modelview, np.eye(4))
    assert trees_equal(t.state, s.state)


def test_python_built_scene_saves(tmp_path):
    state = LightingState.default(2, lighting=True).with_light(1, enabled=True, position=(0, 1, 0, 0))
    scene = Scene(state=state, mesh=meshes.box(), camera=Camera(width=16, height=8))
    save_scene(scene, tmp_path / "box.json")
    t = load_scene(tmp_path / "box.json")
    assert len(t.state.lights) == 2 and t.state.lights[1].enabled
    assert trees_equal(t, scene)
