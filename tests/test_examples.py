"""The scenes in examples/ load, render, and show what each is there to teach."""

import json
import pathlib

import numpy as np
import pytest

import jaxlight as jl

EXAMPLES = pathlib.Path(__file__).parent.parent / "examples"


def render(name, **kw):
    return np.asarray(jl.render(jl.load_scene(EXAMPLES / f"{name}.json"), **kw))


def test_every_example_is_a_valid_scene_with_a_description():
    files = sorted(EXAMPLES.glob("*.json"))
    assert len(files) >= 5
    for f in files:
        scene = jl.load_scene(f)
        assert scene.description and json.loads(f.read_text())["name"] == scene.name


@pytest.mark.slow
def test_lit_sphere_highlight_faces_the_light():
    img = render("lit_sphere")
    lum = img[..., :3].sum(-1)
    row, col = np.unravel_index(np.argmax(lum), lum.shape)
    h, w = lum.shape
    assert row < h / 2 and col > w / 2  # the light is at (1, 1, 1): up and to the right
    assert img[..., 0].max() > 0.95 and img[h // 2, w // 2, 0] > img[h // 2, w // 2, 2]  # red, white highlight


@pytest.mark.slow
def test_spot_on_plane_is_bright_inside_the_cone_only():
    img = render("spot_on_plane")[..., 0]
    lit = img > 0.2
    assert 0.05 < lit.mean() < 0.5  # a disc of light, not the whole floor
    floor = img[img > 0]
    assert np.percentile(floor, 10) < 0.15  # outside the cone: the ambient term only


@pytest.mark.slow
def test_two_sided_inside_takes_the_back_material():
    img = render("two_sided")
    h, w = img.shape[:2]
    inside = img[int(0.15 * h), w // 2]  # through the open top: the far inner wall
    outside = img[int(0.75 * h), w // 2]  # the near outer wall
    assert inside[0] > inside[2] and outside[2] > outside[0]  # orange back, blue front


@pytest.mark.slow
def test_color_material_follows_the_vertex_colours():
    scene = jl.load_scene(EXAMPLES / "color_material.json")
    img = np.asarray(jl.render(scene))
    covered = img[..., 3] > 0
    hue = img[covered][:, :3]
    assert hue[:, 0].max() > 0.6 and hue[:, 1].max() > 0.6 and hue[:, 2].max() > 0.6  # all three ramps show
    lit = jl.shade_vertices(scene.state, scene.mesh.positions, scene.mesh.normals, scene.mesh.colors,
                            modelview=scene.camera.modelview).front
    corner = np.asarray(lit)[0]  # vertex 0 has colour (0, 0, 1): only blue can be lit there
    assert corner[2] > 0.2 and corner[0] < 0.05


@pytest.mark.slow
def test_per_fragment_keeps_the_highlight_gouraud_loses():
    per_fragment = render("per_fragment_highlight")
    per_vertex = render("per_fragment_highlight", shading="PER_VERTEX")
    assert per_fragment[..., 0].max() > 0.95  # a white highlight between the coarse vertices
    assert per_vertex[..., 0].max() < per_fragment[..., 0].max() - 0.1
