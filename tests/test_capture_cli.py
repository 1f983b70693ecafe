"""``jaxlight fit --views``: user errors are one line naming the file, field or option (exit
status 2, nothing written); a scene's own camera is ignored with a warning."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from fit.capture.synthetic import albedo_pattern, icosphere, lit_scene, orbit_views, write_capture
from jaxlight.cli import main


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("small"))
    P, N, T = icosphere(1)
    info = write_capture(folder, lit_scene((2.4, 2.2, 2.6)), P, N, T, albedo_pattern(P),
                         orbit_views(2, 24, 24, seed=1), 24, 24, samples=2, colmap=False)
    return folder, info


def _fit(info, *extra, out=None):
    out = out or os.path.join(os.path.dirname(info["scene"]), "out", "FITTED.json")
    return main(["fit", info["scene"], "--views", info["transforms"], "--free", "mesh.colors", "-o", out,
                 "--no-progress", *extra])


@pytest.mark.parametrize("argv, words", [
    (["--images", "x"], ["--images needs --views"]),
    (["--report", "x"], ["--report needs --views"]),
    ([], ["--target: missing", "--views"]),
])
def test_capture_options_without_views(small, capsys, argv, words):
    folder, info = small
    assert main(["fit", info["scene"], "--free", "front.diffuse", "-o", os.path.join(folder, "F.json"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and all(w in err for w in words), err


@pytest.mark.parametrize("edit, words", [
    (lambda i, o: ["--views", os.path.join(os.path.dirname(i["scene"]), "nope.json")], ["nope.json", "does not exist"]),
    (lambda i, o: ["--loss", "cauchy"], ["--loss cauchy", "l2, huber"]),
    (lambda i, o: ["--target", i["scene"]], ["--target and --views"]),
    (lambda i, o: ["--masks", os.path.join(os.path.dirname(i["scene"]), "nomasks")], ["--masks", "not a folder"]),
    (lambda i, o: ["--free", "lights[0].positoin"], ["lights[0].positoin", "did you mean", "and mesh.colors"]),
    (lambda i, o: ["--gain"], ["--gain is not used with --views"]),
    (lambda i, o: ["--mode", "soft"], ["--mode soft", "allowed with --views: hard"]),
    (lambda i, o: ["--solver", "adam"], ["--solver adam", "allowed with --views: lm"]),
])
def test_capture_user_errors(small, tmp_path, capsys, edit, words):
    folder, info = small
    out = str(tmp_path / "FITTED.json")
    argv = ["fit", info["scene"], "--views", info["transforms"], "--free", "mesh.colors", "-o", out, "--no-progress"]
    extra = edit(info, out)
    if "--views" in extra:  # replace the views file
        argv[argv.index("--views") + 1] = extra[1]
        extra = []
    assert main(argv + extra) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("jaxlight: error: ") and all(w in last for w in words), last
    assert os.listdir(tmp_path) == []  # nothing written


def test_output_folder_must_exist(small, capsys):
    folder, info = small
    assert _fit(info, out=os.path.join(folder, "no", "such", "FITTED.json")) == 2
    assert "does not exist" in capsys.readouterr().err


def test_colours_need_colour_material(small, tmp_path, capsys):
    folder, info = small
    d = json.load(open(info["scene"]))
    d["color_material"] = {"enabled": False}
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(d))
    out = tmp_path / "FITTED.json"
    assert main(["fit", str(scene), "--views", info["transforms"], "--free", "mesh.colors", "-o", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "color_material.enabled is false" in err and "AMBIENT_AND_DIFFUSE" in err
    assert not out.exists()


@pytest.mark.slow
def test_scene_camera_is_ignored_with_a_warning(small, tmp_path, capsys):
    folder, info = small
    d = json.load(open(info["scene"]))
    d["camera"] = {"eye": [0, 0, 5], "center": [0, 0, 0], "fovy": 30, "near": 0.5, "far": 50}
    d["viewport"] = [64, 64]
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(d))
    out = tmp_path / "FITTED.json"
    assert main(["fit", str(scene), "--views", info["transforms"], "--free", "mesh.colors", "-o", str(out),
                 "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "camera, viewport ignored with --views" in err and "except camera.near/far" in err
    assert sorted(os.listdir(tmp_path)) == ["FITTED.fit.json", "FITTED.json", "FITTED.vertices.npz", "scene.json"]
    v = np.load(tmp_path / "FITTED.vertices.npz")
    assert set(v.files) == {"colors", "stderr", "pixels", "views", "seen"}


def test_report_never_replaces_a_photo(small, tmp_path, capsys):
    """--report DIR pointing at the photos' folder: a report file that would replace a photo
    (here view 1's photo is named as view 0's report is) is refused before the fit (exit 2,
    the photo untouched, nothing written)."""
    import shutil

    from fit.capture.output import report_paths

    folder, info = small
    capture = tmp_path / "capture"
    shutil.copytree(folder, capture)
    transforms = json.loads((capture / "transforms.json").read_text())
    images = capture / "images"
    names = [f["file_path"] for f in transforms["frames"]]
    clash = os.path.basename(report_paths(str(images), names)[0])  # where view 0's report would go
    second = transforms["frames"][1]
    os.replace(capture / (second["file_path"] + ".png"), images / clash)
    second["file_path"] = "images/" + os.path.splitext(clash)[0]
    (capture / "transforms.json").write_text(json.dumps(transforms))
    photo = (images / clash).read_bytes()
    out = str(tmp_path / "FITTED.json")
    code = main(["fit", str(capture / "scene.json"), "--views", str(capture / "transforms.json"), "--free",
                 "mesh.colors", "-o", out, "--no-progress", "--report", str(images)])
    assert code == 2
    assert "--report names the input file" in capsys.readouterr().err
    assert (images / clash).read_bytes() == photo and not os.path.exists(out)


@pytest.mark.slow
def test_report_folder_is_made_or_must_be_a_folder(small, tmp_path, capsys):
    """--report names a folder: a missing one is made (with its parents) and filled; a file
    there is refused before the fit (exit 2, the file untouched, nothing written)."""
    folder, info = small
    out = str(tmp_path / "FITTED.json")
    args = ["fit", info["scene"], "--views", info["transforms"], "--free", "mesh.colors", "-o", out,
            "--no-progress", "--report"]
    blocker = tmp_path / "report.txt"
    blocker.write_text("keep")
    assert main(args + [str(blocker)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--report {blocker}: is not a folder" in err, err
    assert blocker.read_text() == "keep" and not os.path.exists(out)
    report = tmp_path / "new" / "report"
    assert main(args + [str(report)]) == 0
    from fit.capture.output import report_paths

    frames = json.loads(open(info["transforms"]).read())["frames"]
    expected = report_paths(str(report), [f["file_path"] for f in frames])
    assert sorted(os.listdir(report)) == sorted(os.path.basename(p) for p in expected)
    assert all(os.path.getsize(p) > 0 for p in expected)
