"""The command line, run in-process (``main(argv)``) so that it shares JAX's compile cache."""

import json

import jax
import numpy as np
import pytest

from jaxlight import shade_vertices
from jaxlight.cli import main
from jaxlight.scene import load_scene

SCENE = {
    "lighting": True,
    "lights": [{"enabled": True, "position": [1, 1, 2, 0]}, {"enabled": True, "diffuse": [0, 0.5, 1, 1], "position": [0, -1, 1, 1]}],
    "material": {"specular": [1, 1, 1, 1], "shininess": 16, "back": {"diffuse": [0.2, 0.9, 0.2, 1]}},
    "light_model": {"two_side": True, "color_control": "SEPARATE_SPECULAR_COLOR"},
    "modelview": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -3], [0, 0, 0, 1]],
    "mesh": {"primitive": {"type": "sphere", "segments": 6, "rings": 4}},
}


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(SCENE))
    return path


def test_shade_writes_what_shade_vertices_computes(tmp_path, scene_file, capsys):
    out, back, sec = tmp_path / "c.npy", tmp_path / "b.npy", tmp_path / "s.npy"
    assert main(["shade", str(scene_file), "-o", str(out), "--back", str(back), "--secondary", str(sec)]) == 0
    err = capsys.readouterr().err
    assert "first call (compile + run)" in err and "second call (run)" in err

    s = load_scene(scene_file)
    m = s.mesh
    ref = shade_vertices(s.state, m.positions, m.normals, m.colors, modelview=s.camera.modelview)
    for path, expected in ((out, ref.front), (back, ref.back), (sec, ref.front_secondary)):
        got = np.load(path)
        assert got.dtype == np.float32 and got.shape == (len(m.positions), 4)
        np.testing.assert_array_equal(got, np.asarray(expected))
    assert not np.array_equal(np.load(out), np.load(back))  # two-sided: the back differs
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.npy", "c.npy", "s.npy", "scene.json"]


def test_x64_computes_in_float64_and_restores_the_setting(tmp_path, scene_file, capsys):
    assert main(["shade", str(scene_file), "-o", str(tmp_path / "c.npy"), "--x64"]) == 0
    assert "float64" in capsys.readouterr().err
    assert not jax.config.jax_enable_x64
    got = np.load(tmp_path / "c.npy")
    assert got.dtype == np.float32
    s = load_scene(scene_file)
    ref = shade_vertices(s.state, s.mesh.positions, s.mesh.normals, modelview=s.camera.modelview).front
    np.testing.assert_allclose(got, ref, atol=1e-5)
    # computed in float64 and rounded once to float32: within half an ulp of the float64
    # reference (2^-24 relative); a float32 computation misses that on a third of the entries
    from jaxlight.reference import reference_shade

    arrays = {"positions": np.asarray(s.mesh.positions, np.float64), "normals": np.asarray(s.mesh.normals, np.float64),
              "triangles": np.asarray(s.mesh.triangles)}
    exact = reference_shade({**SCENE, "mesh": arrays})["front"]
    np.testing.assert_allclose(got, exact, rtol=2.0**-24, atol=1e-12)


def _assert_one_line_error(capsys, *fragments):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxlight: error: "), err
    assert "Traceback" not in err[0]
    for f in fragments:
        assert f in err[0], err[0]


@pytest.mark.parametrize(
    "scene, extra, fragments",
    [
        ({**SCENE, "lights": [{"spot_cutoff": 95}]}, [], ["lights[0].spot_cutoff = 95", "allowed"]),
        ({**SCENE, "light_model": {}}, ["--secondary", "SEC"], ["--secondary", "no separate specular"]),
        ({**SCENE, "lighting": False}, ["--secondary", "SEC"], ["lighting is off"]),
        (SCENE, ["--back", "OUT"], ["different files"]),
        (SCENE, ["--bogus"], ["unrecognized arguments: --bogus"]),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, scene, extra, fragments):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene))
    out = tmp_path / "c.npy"
    extra = [str(out) if a == "OUT" else str(tmp_path / "sec.npy") if a == "SEC" else a for a in extra]
    assert main(["shade", str(path), "-o", str(out)] + extra) == 2
    _assert_one_line_error(capsys, *fragments)
    assert [p.name for p in tmp_path.iterdir()] == ["scene.json"]


def test_missing_scene_and_folder(tmp_path, scene_file, capsys):
    assert main(["shade", str(tmp_path / "none.json"), "-o", str(tmp_path / "c.npy")]) == 2
    _assert_one_line_error(capsys, "none.json")
    assert main(["shade", str(scene_file), "-o", str(tmp_path / "no" / "c.npy")]) == 2
    _assert_one_line_error(capsys, "does not exist")
    assert main(["shade", str(scene_file)]) == 2
    _assert_one_line_error(capsys, "-o/--output")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.json"]


@pytest.mark.slow
def test_render_writes_the_image_render_computes(tmp_path, scene_file, capsys):
    from jaxlight.io import read_image
    from jaxlight.pipeline import render

    small = dict(SCENE, viewport=[24, 16], projection=[[1.5, 0, 0, 0], [0, 1.5, 0, 0], [0, 0, -1.2, -2.2], [0, 0, -1, 0]])
    path = tmp_path / "small.json"
    path.write_text(json.dumps(small))
    for ext in ("npy", "exr", "png"):
        out = tmp_path / f"image.{ext}"
        assert main(["render", str(path), "-o", str(out)]) == 0
        err = capsys.readouterr().err
        assert "first frame (compile + run)" in err and "per frame" not in err  # one frame
        image = read_image(out)
        assert image.shape == (16, 24, 4)
    expected = np.asarray(render(load_scene(path)))
    np.testing.assert_array_equal(np.load(tmp_path / "image.npy"), expected)
    np.testing.assert_array_equal(read_image(tmp_path / "image.exr"), expected)  # EXR: linear
    assert np.any(expected[..., :3] > 0.1)  # the sphere is there
    # PNG: sRGB-encoded (the codes), alpha as it is
    codes = read_image(tmp_path / "image.png", srgb=False)
    c = np.clip(expected.astype(np.float64), 0, 1)
    srgb = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    np.testing.assert_allclose(codes[..., :3], np.round(srgb[..., :3] * 255) / 255, atol=1e-6)
    np.testing.assert_allclose(codes[..., 3], np.round(c[..., 3] * 255) / 255, atol=1e-6)
    # --linear: the framebuffer's codes as glReadPixels gives them; --timing: a second frame
    assert main(["render", str(path), "-o", str(tmp_path / "lin.png"), "--linear", "--timing"]) == 0
    assert "per frame" in capsys.readouterr().err
    lin = read_image(tmp_path / "lin.png", srgb=False)
    np.testing.assert_allclose(lin, np.round(c * 255) / 255, atol=1e-6)


def test_render_bad_extension_and_soft_options_fail_cleanly(tmp_path, scene_file, capsys):
    assert main(["render", str(scene_file), "-o", str(tmp_path / "x.bmp")]) == 2
    _assert_one_line_error(capsys, "allowed")
    assert main(["render", str(scene_file), "-o", str(tmp_path / "x.png"), "--mode", "soft", "--sigma", "-1"]) == 2
    _assert_one_line_error(capsys, "--sigma")
    assert not list(tmp_path.glob("x.*"))


def test_help_and_no_command(capsys):
    assert main(["--help"]) == 0
    assert "shade" in capsys.readouterr().out
    assert main([]) == 2
    _assert_one_line_error(capsys)


def test_version(capsys):
    import importlib.metadata

    import jaxlight

    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"jaxlight {jaxlight.__version__}\n"
    # the one place the version is written is jaxlight/_version.py; the installed metadata reads it
    assert jaxlight.__version__ == importlib.metadata.version("jaxlight")
    assert jaxlight.__version__.count(".") >= 2 and jaxlight.__version__[0].isdigit()


def test_help_and_usage_errors_do_not_import_the_subcommands_heavy_parts():
    """``jaxlight --help`` and a usage error need only the dispatcher: the subcommand modules
    import ``fit`` (optimistix), the demo scene, the benchmarks and the Mesa harness only when
    they run."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import sys
        import jaxlight
        before = set(sys.modules)
        from jaxlight.cli import main
        assert main(["render"]) == 2
        assert main(["fit", "--help"]) == 0
        heavy = ("fit", "optimistix", "jaxlight.demo", "jaxlight.bench", "jaxlight.mesa", "matplotlib")
        new = sorted(m for m in set(sys.modules) - before if m.split(".")[0] in heavy or m in heavy
                     or m.startswith(("jaxlight.bench", "jaxlight.mesa")))
        assert not new, new
        print("ok")
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stdout + proc.stderr
