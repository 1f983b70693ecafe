"""``jaxlight fit``, run in-process (``main(argv)``) on a tiny scene (32x32).

The targets are rendered by jaxlight itself: these tests check the command's plumbing (files
in and out, options, messages, exit status); the recovery accuracy against Mesa-rendered
targets is ``tests/test_fit_mesa.py``'s."""

import json

import numpy as np
import pytest

from jaxlight import io as jio
from jaxlight import render
from jaxlight.cli import main
from jaxlight.scene import load_scene, scene_from_dict

W = H = 32
TRUE_DIFFUSE = [0.6, 0.35, 0.2]
SCENE = {
    "viewport": [W, H],
    "clear_color": [0, 0, 0, 1],  # opaque background: the targets' alpha does not mask
    "camera": {"eye": [0, 0, 3.2], "center": [0, 0, 0], "fovy": 40, "near": 0.5, "far": 10},
    "lighting": True,
    "lights": [{"enabled": True, "position": [1, 1, 2, 0]}],
    "light_model": {"ambient": [0.1, 0.1, 0.1, 1]},
    "material": {"specular": [0.4, 0.4, 0.4, 1], "shininess": 12},
    "mesh": {"primitive": {"type": "sphere", "segments": 12, "rings": 7}},
}


SCENE2 = {**SCENE, "lights": [{"enabled": True, "position": [-1, 0.5, 2, 0], "diffuse": [0.9, 0.9, 1, 1]}]}


def _true_image(scene=SCENE):
    truth = json.loads(json.dumps(scene))
    truth["material"]["diffuse"] = TRUE_DIFFUSE + [1]
    return np.asarray(render(scene_from_dict(truth)), np.float32)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit_cli")
    (d / "scene.json").write_text(json.dumps(SCENE))
    (d / "scene2.json").write_text(json.dumps(SCENE2))
    img = _true_image()
    jio.write_image(d / "target.exr", img)
    jio.write_image(d / "target.png", img, srgb=True)
    jio.write_image(d / "target2.exr", _true_image(SCENE2))
    return d, img


def _diffuse(path):
    return np.asarray(load_scene(path).state.front.diffuse)


@pytest.mark.slow
def test_fit_exr_writes_the_fitted_scene_and_a_side_by_side(tmp_path, files, capsys):
    d, img = files
    out = tmp_path / "fitted.json"
    rc = main(["fit", str(d / "scene.json"), "--target", str(d / "target.exr"), "--free", "front.diffuse",
               "-o", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    # the result table with standard errors, the summary and where the files went
    assert "front.diffuse" in cap.out and "rmse" in cap.out and "psnr" in cap.out
    assert "target.exr: 32x32, linear" in cap.err and "wrote the fitted scene" in cap.err
    assert "fit [lm]" in cap.err and "loss=" in cap.err  # the progress bar (tqdm, on stderr)
    side = tmp_path / "fitted_side_by_side.png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fitted.json", side.name]
    # float target, noise-free: the diffuse is recovered (alpha and everything fixed untouched)
    got = _diffuse(out)
    np.testing.assert_allclose(got[:3], TRUE_DIFFUSE, rtol=1e-3)
    assert got[3] == 1.0
    fitted = load_scene(out)
    start = load_scene(d / "scene.json")
    np.testing.assert_array_equal(fitted.state.front.specular, start.state.front.specular)
    np.testing.assert_array_equal(fitted.mesh.triangles, start.mesh.triangles)
    # side by side: target | fit | |difference| scaled, sRGB-encoded target panel as the file shows it
    s = jio.read_image(side, srgb=False)  # the file's codes
    assert s.shape == (H, 3 * W + 4, 4)
    np.testing.assert_allclose(s[:, :W, :3], jio.quantize(jio.srgb_encode(np.clip(img[..., :3], 0, 1)))
                               / 255.0, atol=1e-6)
    np.testing.assert_allclose(s[:, W + 2 : 2 * W + 2, :3], s[:, :W, :3], atol=2 / 255)  # the fit matches
    assert np.all(s[:, W : W + 2] == 1.0)  # the white gaps


@pytest.mark.slow
def test_fit_two_views_png_srgb_with_mask_bounds_init(tmp_path, files, capsys):
    d, img = files
    mask = np.zeros((H, W), np.uint8)
    mask[4:28, 4:28] = 255
    from PIL import Image

    Image.fromarray(mask, mode="L").save(tmp_path / "mask.png")
    out, side = tmp_path / "f.json", tmp_path / "sbs.png"
    # view 0: an 8-bit sRGB PNG of SCENE; view 1: a float EXR of SCENE2 (another light); the
    # diffuse is shared
    rc = main(["fit", str(d / "scene.json"), "--target", str(d / "target.png"), "--target", str(d / "target2.exr"),
               "--scene", str(d / "scene2.json"), "--mask", str(tmp_path / "mask.png"), "--free", "front.diffuse",
               "--bounds", "front.diffuse=0:0.9", "--init", "front.diffuse=0.5,0.5,0.5", "--solver", "lm",
               "--max-steps", "50", "--no-progress", "-o", str(out), "--side-by-side", str(side)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "target.png: 32x32, sRGB-decoded" in cap.err and f"{24 * 24} pixels in the mask" in cap.err
    assert "target2.exr: 32x32, linear" in cap.err
    # within the 8-bit quantisation of view 0
    np.testing.assert_allclose(_diffuse(out)[:3], TRUE_DIFFUSE, rtol=5e-3)
    # each view's scene is written, with its own light and the shared fitted diffuse
    view1 = load_scene(tmp_path / "f.view1.json")
    np.testing.assert_array_equal(view1.state.front.diffuse, load_scene(out).state.front.diffuse)
    np.testing.assert_array_equal(view1.state.lights[0].position, load_scene(d / "scene2.json").state.lights[0].position)
    s = jio.read_image(side, srgb=False)
    assert s.shape == (2 * H + 2, 3 * W + 4, 4)  # one row per target
    # outside the mask the difference panel is black
    assert np.all(s[:H, 2 * W + 4 :, :3][:4] == 0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.json", "f.view1.json", "mask.png", "sbs.png"]


def _assert_one_line_error(capsys, *fragments):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 1 and err[-1].startswith("jaxlight: error: "), err
    assert not any("Traceback" in e for e in err)
    for f in fragments:
        assert f in err[-1], err[-1]


@pytest.mark.slow
@pytest.mark.parametrize(
    "extra, fragments",
    [
        (["--target", "NOPE.png", "--free", "front.diffuse"], ["NOPE.png", "does not exist"]),
        (["--target", "SMALL", "--free", "front.diffuse"], ["small.png", "16x16", "viewport is 32x32"]),
        (["--target", "T", "--free", "front.difuse"], ["front.difuse"]),
        (["--target", "T", "--free", ","], ["--free: no parameter named"]),
        (["--target", "T", "--free", "front.diffuse", "--bounds", "front.diffuse=1"], ["--bounds", "LO:HI"]),
        (["--target", "T", "--free", "front.diffuse", "--bounds", "front.diffuse=0.5:0.1"], ["LO < HI"]),
        (["--target", "T", "--free", "front.diffuse", "--init", "front.diffuse=a"], ["--init front.diffuse", "a number"]),
        (["--target", "T", "--target", "T", "--scene", "S", "--scene", "S", "--free", "front.diffuse"],
         ["2 --target but 2 --scene"]),
        (["--target", "T", "--free", "front.diffuse", "--mask", "ZERO"], ["no pixel left to fit"]),
        (["--target", "T", "--free", "front.diffuse", "--max-steps", "0"], ["--max-steps = 0"]),
        (["--target", "T", "--free", "front.diffuse", "--solver", "newton"], ["invalid choice: 'newton'"]),
        (["--target", "T", "--free", "front.diffuse", "--srgb", "--linear"], ["not allowed with argument"]),
    ],
)
def test_user_errors_exit_2_and_write_nothing(tmp_path, files, capsys, extra, fragments):
    d, img = files
    jio.write_image(tmp_path / "small.png", np.ones((16, 16, 4), np.float32))
    jio.write_image(tmp_path / "zero.png", np.zeros((H, W, 4), np.float32) + np.array([0, 0, 0, 1], np.float32))
    subst = {"T": str(d / "target.exr"), "SMALL": str(tmp_path / "small.png"), "S": str(d / "scene.json"),
             "ZERO": str(tmp_path / "zero.png"), "NOPE.png": str(tmp_path / "NOPE.png")}
    argv = ["fit", str(d / "scene.json"), *[subst.get(a, a) for a in extra], "-o", str(tmp_path / "out.json")]
    assert main(argv) == 2
    _assert_one_line_error(capsys, *fragments)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["small.png", "zero.png"]


@pytest.mark.parametrize(
    "output, fragments",
    [("missing/out.json", ["the folder", "does not exist"]), ("out.png", ["-o", "allowed: a .json"])],
)
def test_bad_output_paths(tmp_path, files, capsys, output, fragments):
    d, _ = files
    assert main(["fit", str(d / "scene.json"), "--target", str(d / "target.exr"), "--free", "front.diffuse",
                 "-o", str(tmp_path / output)]) == 2
    _assert_one_line_error(capsys, *fragments)
    assert list(tmp_path.iterdir()) == []


def test_bad_scene_names_the_file_and_field(tmp_path, files, capsys):
    d, _ = files
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**SCENE, "lights": [{"enabled": True, "spot_cutoff": 95}]}))
    assert main(["fit", str(bad), "--target", str(d / "target.exr"), "--free", "front.diffuse",
                 "-o", str(tmp_path / "o.json")]) == 2
    _assert_one_line_error(capsys, "bad.json", "lights[0].spot_cutoff = 95")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json"]
