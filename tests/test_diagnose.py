"""jaxlight.diagnose (jaxlight.diagnostics): scenes OpenGL renders without a word but probably not as meant get one
line each that says what to change; the render itself stays OpenGL's (checked against the
same scene rendered with the warning's cause kept), and the command line prints the lines
as ``jaxlight: warning: ...``."""

import json
import warnings

import numpy as np
import pytest

import jaxlight as jl
from jaxlight.cli import main
from jaxlight.diagnostics import SceneWarning, coverage_message, warn_scene

CAMERA = {"eye": [0, 0, 3], "center": [0, 0, 0], "up": [0, 1, 0], "fovy": 45, "near": 0.5, "far": 10}
BASE = {
    "viewport": {"width": 16, "height": 16},
    "camera": CAMERA,
    "lighting": True,
    "lights": [{"enabled": True, "position": [1, 1, 1, 0]}],
    "material": {"diffuse": [0.8, 0.3, 0.2, 1]},
    "mesh": {"primitive": {"type": "sphere", "segments": 8, "rings": 4}},
}
PLANE = {"primitive": {"type": "plane"}}  # the z = 0 plane, normals +z, counter-clockwise seen from +z


def lines(**fields):
    return jl.diagnose(jl.load_scene({**BASE, **fields}))


def test_a_plain_lit_scene_has_nothing_to_say():
    assert lines() == []
    assert lines(mesh=PLANE) == []
    assert lines(lighting=False, lights=[]) == []  # unlit on purpose: nothing enabled


@pytest.mark.parametrize(
    "fields, expected",
    [
        ({"lighting": False}, ['lights[0] is enabled but lighting is off', 'set "lighting": true']),
        ({"lights": [{"enabled": False}]}, ["no light is enabled", '"enabled": true']),
        ({"lights": [{}, {"enabled": True, "position": [1, 1, 1, 0]}]},
         ["lights[1] is enabled but its diffuse and specular are 0", "lights 1 to 7", "lights[1].diffuse"]),
        # a spot behind the eye aimed away from the sphere
        ({"lights": [{"enabled": True, "position": [0, 0, 5, 1], "spot_direction": [0, 0, 1], "spot_cutoff": 20}]},
         ["lights[0]'s spot cone", "contains no vertex", "aim lights[0].spot_direction", "widen spot_cutoff"]),
        # a plane facing +z lit from -z
        ({"mesh": PLANE, "lights": [{"enabled": True, "position": [0, 0, -1, 0]}]},
         ["lights[0] lights no vertex", "faces away", "move lights[0].position"]),
        ({"camera": {**CAMERA, "center": [0, 0, 6]}}, ["the camera sees nothing", "behind the camera",
                                                        "its centre is [0, 0, 0]"]),
        ({"camera": {**CAMERA, "eye": [0, 0, 30]}}, ["the camera sees nothing", "beyond the far plane",
                                                     "raise camera.far"]),
        ({"camera": {**CAMERA, "center": [10, 0, 3]}}, ["the camera sees nothing", "outside the field of view"]),
        ({"mesh": PLANE, "cull_face": {"enabled": True, "mode": "BACK"}, "front_face": "CW"},
         ["every triangle in view is culled", "cull_face BACK", "set front_face to CCW"]),
    ],
)
def test_each_silent_case_gets_one_line_that_says_what_to_change(fields, expected):
    got = lines(**fields)
    assert len(got) == 1, got
    for fragment in expected:
        assert fragment in got[0], got[0]


def test_two_sided_lighting_lights_the_back_and_is_not_warned_about():
    away = [{"enabled": True, "position": [0, 0, -1, 0]}]
    assert len(lines(mesh=PLANE, lights=away)) == 1
    assert lines(mesh=PLANE, lights=away, light_model={"two_side": True}) == []


def test_a_spot_that_reaches_the_mesh_is_not_warned_about():
    spot = {"enabled": True, "position": [0, 0, 5, 1], "spot_direction": [0, 0, -1], "spot_cutoff": 20}
    assert lines(lights=[spot]) == []


@pytest.mark.slow
def test_warnings_are_scene_warnings_and_the_image_is_opengl_s():
    scene = jl.load_scene({**BASE, "lighting": False})
    with pytest.warns(SceneWarning, match="lighting is off"):
        assert len(warn_scene(scene)) == 1
    # the warning changes nothing: unlit means the current colour, flat white here
    image = np.asarray(jl.render(scene))
    covered = image[..., 3] > 0
    assert covered.any()
    np.testing.assert_allclose(image[covered], 1.0, rtol=1e-6)  # barycentrics sum to 1 in float32


@pytest.mark.slow
def test_coverage_message_from_fragments():
    seen = jl.load_scene(BASE)
    assert coverage_message(jl.rasterize_scene(seen)) is None
    # a sphere a hundredth of a pixel across between the pixel centres: in view, covers nothing
    tiny = jl.load_scene({**BASE, "mesh": {"primitive": {"type": "sphere", "radius": 1e-4, "segments": 6, "rings": 3}}})
    assert lines(mesh={"primitive": {"type": "sphere", "radius": 1e-4, "segments": 6, "rings": 3}}) == []
    assert "no triangle covers a pixel centre" in coverage_message(jl.rasterize_scene(tiny))


@pytest.mark.slow
def test_the_command_line_prints_one_warning_line_each(tmp_path, capsys):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({**BASE, "lighting": False}))
    assert main(["render", str(path), "-o", str(tmp_path / "a.npy")]) == 0
    err = capsys.readouterr().err.splitlines()
    warned = [e for e in err if e.startswith("jaxlight: warning: ")]
    assert len(warned) == 1 and "lighting is off" in warned[0], err
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), np.asarray(jl.render(jl.load_scene(path))))
    # a camera that sees nothing: one line, the image is the clear colour
    path.write_text(json.dumps({**BASE, "camera": {**CAMERA, "center": [0, 0, 6]}, "clear_color": [0.1, 0.2, 0.3, 1]}))
    assert main(["render", str(path), "-o", str(tmp_path / "b.npy")]) == 0
    warned = [e for e in capsys.readouterr().err.splitlines() if e.startswith("jaxlight: warning: ")]
    assert len(warned) == 1 and "the camera sees nothing" in warned[0]
    np.testing.assert_allclose(np.load(tmp_path / "b.npy"), np.broadcast_to([0.1, 0.2, 0.3, 1], (16, 16, 4)),
                               rtol=1e-6)
    # in view, but too small to cover a pixel centre: told after rasterizing
    path.write_text(json.dumps({**BASE, "mesh": {"primitive": {"type": "sphere", "radius": 1e-4, "segments": 6,
                                                                "rings": 3}}}))
    assert main(["render", str(path), "-o", str(tmp_path / "c.npy")]) == 0
    warned = [e for e in capsys.readouterr().err.splitlines() if e.startswith("jaxlight: warning: ")]
    assert len(warned) == 1 and "no triangle covers a pixel centre" in warned[0]
    # a clean scene: no warning at all
    path.write_text(json.dumps(BASE))
    with warnings.catch_warnings():
        warnings.simplefilter("error", SceneWarning)
        assert main(["render", str(path), "-o", str(tmp_path / "d.npy")]) == 0
    assert "warning" not in capsys.readouterr().err
