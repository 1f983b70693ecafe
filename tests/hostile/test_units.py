"""The pieces behind the hostile-input table, one by one: the JSON pre-scan, the safe reader,
atomic writes under interruption, mesh-file headers, the budgets, images' pixel checks,
message escaping, exit statuses of internal failures, the spot cone's margin and an
interrupted fit."""

from __future__ import annotations

import io
import json
import math
import os
import struct

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlight import files, limits
from jaxlight.cli import main
from jaxlight.cli.shared import printable
from jaxlight.lighting import cone_margin
from jaxlight.mesh import primitives
from jaxlight.mesh.headers import declared_counts
from jaxlight.scene import SceneError, load_scene, scene_from_dict
from jaxlight.scene.json_text import parse_json_bytes

from .harness import BASE, OBJ, TRI


# ------------------------------------------------------------------------------ JSON pre-scan
@pytest.mark.parametrize("depth, ok", [(limits.JSON_DEPTH, True), (limits.JSON_DEPTH + 1, False)])
def test_the_depth_limit_is_exact(depth, ok):
    text = ("[" * depth + "]" * depth).encode()
    if ok:
        assert parse_json_bytes(text, "x.json") == json.loads(text)
    else:
        with pytest.raises(SceneError, match=r"x.json: not valid JSON: nested too deeply \(33 levels"):
            parse_json_bytes(text, "x.json")


def test_brackets_in_strings_and_escaped_quotes_do_not_count():
    text = json.dumps({"a": '\\"' + "[" * 500 + '"{{', "b": ["]]]\\\\", "\"[["]}).encode()
    assert parse_json_bytes(text, "x.json")["b"][1] == '"[['


def test_integers_beyond_the_digit_limit_become_markers():
    data = parse_json_bytes(("[" + "9" * (limits.INTEGER_DIGITS + 1) + ", " + "9" * limits.INTEGER_DIGITS + "]").encode(), "x")
    assert isinstance(data[0], limits.TooLongNumber) and data[0].digits == limits.INTEGER_DIGITS + 1
    assert data[1] == int("9" * limits.INTEGER_DIGITS)


# ------------------------------------------------------------------------------ safe reading
def test_a_fifo_is_refused_without_opening_it(tmp_path):
    os.mkfifo(tmp_path / "pipe")
    with pytest.raises(files.InputFileError, match="is a FIFO"):
        files.read_regular_file(tmp_path / "pipe", 100)


def test_the_size_cap_holds_for_files_that_grow(tmp_path):
    p = tmp_path / "f"
    p.write_bytes(b"x" * 101)
    with pytest.raises(files.InputFileError, match="at most 100 bytes"):
        files.read_regular_file(p, 100)
    assert files.read_regular_file(p, 101) == b"x" * 101


def test_atomic_write_interrupted_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.npy"
    target.write_bytes(b"old")

    def write(f):
        f.write(b"half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        files.atomic_write({target: write})
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["out.npy"]
    assert not files.writing()


def test_atomic_write_names_the_target_when_the_folder_refuses(tmp_path):
    with pytest.raises(OSError) as e:
        files.atomic_write({"/proc/out.npy": lambda f: None})
    assert e.value.filename == "/proc/out.npy" and "/proc" in e.value.strerror


# ------------------------------------------------------------------------------ mesh files
def _glb(accessor_count: int) -> bytes:
    doc = json.dumps({"asset": {"version": "2.0"}, "accessors": [{"count": accessor_count}],
                      "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}]}).encode()
    doc += b" " * (-len(doc) % 4)
    return b"glTF" + struct.pack("<II", 2, 20 + len(doc)) + struct.pack("<I4s", len(doc), b"JSON") + doc


@pytest.mark.parametrize("ext, data, counts", [
    (".ply", b"ply\nformat ascii 1.0\nelement vertex 7\nproperty float x\nelement face 3\nend_header\n", (7, 3)),
    (".off", b"# c\nOFF\n10 4 0\n", (10, 4)),
    (".off", b"OFF 5 2 0\n", (5, 2)),
    (".stl", b"\0" * 80 + struct.pack("<I", 2) + b"\0" * 100, (6, 2)),
    (".stl", b"solid a\n vertex 0 0 0\n vertex 1 0 0\n vertex 0 1 0\nendsolid\n", (3, 1)),
    (".obj", OBJ.encode() * 2, (6, 2)),
    (".glb", _glb(12345), (12345, 4115)),
])
def test_declared_counts(ext, data, counts):
    assert declared_counts(data, ext) == counts


def test_a_glb_instancing_a_mesh_is_counted_over_its_instances(tmp_path, monkeypatch):
    import trimesh

    scene = trimesh.Scene()
    tri = trimesh.Trimesh(vertices=np.array(TRI["positions"], float), faces=[[0, 1, 2]], process=False)
    for i in range(5):
        scene.add_geometry(tri, geom_name="t", node_name=f"n{i}", transform=np.eye(4))
    path = tmp_path / "m.glb"
    path.write_bytes(scene.export(file_type="glb"))
    monkeypatch.setattr(limits, "MESH_VERTICES", 12)
    with pytest.raises(SceneError, match="(declares|holds) 15 vertices"):
        load_scene({"mesh": {"file": str(path)}}, allow_outside=True)


# ------------------------------------------------------------------------------ containment
def test_scene_from_dict_confines_mesh_file_to_base_dir(tmp_path):
    (tmp_path / "m.obj").write_text(OBJ)
    (tmp_path / "sub").mkdir()
    with pytest.raises(SceneError, match="outside the scene's folder"):
        scene_from_dict({"mesh": {"file": "../m.obj"}}, base_dir=tmp_path / "sub")
    read = []
    s = scene_from_dict({"mesh": {"file": "../m.obj"}}, base_dir=tmp_path / "sub", allow_outside=True, files=read)
    assert len(s.mesh.positions) == 3 and read == [str(tmp_path / "sub" / "../m.obj")]


def test_load_scene_lists_the_files_it_read(tmp_path):
    (tmp_path / "m.obj").write_text(OBJ)
    (tmp_path / "s.json").write_text(json.dumps({"mesh": {"file": "m.obj"}}))
    read = []
    load_scene(tmp_path / "s.json", files=read)
    assert read == [str(tmp_path / "s.json"), str(tmp_path / "m.obj")]


# ------------------------------------------------------------------------------ budgets
def test_primitive_budget_is_checked_before_building_and_names_the_parameters(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("built before the check")

    monkeypatch.setitem(primitives.PRIMITIVES, "sphere", (refuse, *primitives.PRIMITIVES["sphere"][1:]))
    with pytest.raises(ValueError, match=r"sphere.segments = 5000 and sphere.rings = 5000 give 25010001 vertices"):
        primitives.sphere(segments=5000, rings=5000)


@pytest.mark.parametrize("kind", ["sphere", "torus", "plane", "box", "cylinder"])
def test_primitive_counts_are_the_built_ones(kind):
    _, schema, count, _ = primitives.PRIMITIVES[kind]
    m = getattr(primitives, kind)()
    assert count({k: d for k, (_, d) in schema.items()}) == (len(m.positions), len(m.triangles))


def test_images_are_refused_by_their_header(tmp_path, monkeypatch):
    from jaxlight.io import read_image, write_image

    write_image(tmp_path / "a.exr", np.ones((16, 16, 4), np.float32))
    write_image(tmp_path / "a.png", np.ones((16, 16, 4), np.float32), bit_depth=16)
    np.save(tmp_path / "a.npy", np.ones((16, 16, 4), np.float32))
    monkeypatch.setattr(limits, "VIEWPORT_PIXELS", 255)
    for ext in ("exr", "png", "npy"):
        with pytest.raises(ValueError, match="16x16 pixels"):
            read_image(tmp_path / f"a.{ext}")
    monkeypatch.setattr(limits, "VIEWPORT_PIXELS", 256)
    assert read_image(tmp_path / "a.exr").shape == (16, 16, 4)


# ------------------------------------------------------------------------------ float ranges
def test_x64_scenes_take_float64_ranges():
    scene = {**BASE, "material": {"emission": [1e39, 0, 0, 1]}}
    with pytest.raises(SceneError, match="beyond the range of float32"):
        load_scene(scene)
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        assert float(load_scene(scene).state.front.emission[0]) == 1e39
    finally:
        jax.config.update("jax_enable_x64", previous)


def test_colour_material_vertex_colours_enter_the_overflow_bound():
    scene = {**BASE, "clamp_vertex_color": False, "mesh": {**TRI, "colors": [[1e38, 0, 0, 1]] * 3},
             "color_material": {"enabled": True, "mode": "EMISSION"}, "material": {"ambient": [1e38, 0, 0, 1]},
             "light_model": {"ambient": [1, 1, 1, 1]}}
    with pytest.raises(SceneError, match="the vertex colour"):
        load_scene(scene)


# ------------------------------------------------------------------------------ the command line
def test_messages_escape_control_characters():
    assert printable("a\x1b[31mb\nc\u0007 d\ud800") == "a\\x1b[31mb\\nc\\x07 d\\ud800"


def test_an_internal_failure_is_exit_1_in_one_line(tmp_path, capsys, monkeypatch):
    (tmp_path / "s.json").write_text(json.dumps(BASE))
    import jaxlight.vertex

    def broken(*a, **k):
        raise RuntimeError("XLA fell over\nsecond line")

    monkeypatch.setattr(jaxlight.vertex, "shade_vertices", broken)
    assert main(["shade", str(tmp_path / "s.json"), "-o", str(tmp_path / "o.npy")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("jaxlight: internal error: RuntimeError: XLA fell over second line") and err.count("\n") == 1
    monkeypatch.setattr(jaxlight.vertex, "shade_vertices", lambda *a, **k: (_ for _ in ()).throw(MemoryError()))
    assert main(["shade", str(tmp_path / "s.json"), "-o", str(tmp_path / "o.npy")]) == 1
    assert "out of memory" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]


# ------------------------------------------------------------------------------ the spot cone
def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("cutoff", [0.0, 1e-3, 0.5, 10.0, 45.0, 89.9, 90.0])
def test_cone_margin_is_v_dot_s_minus_cos_cutoff_to_float32_precision(cutoff):
    """Against float64 cos θ - cos c = 2 sin²(c/2) - 2 sin²(θ/2) of the same float32 vectors,
    θ from atan2 (no cancellation): to float32's precision relative to the terms, and θ to
    a few float32 epsilons (where a cosine test resolves θ only to about 3e-4 rad)."""
    rng = np.random.default_rng(int(cutoff * 10))
    s = _unit(rng, 1)[0].astype(np.float32)
    ang = np.concatenate([np.deg2rad(cutoff) * rng.uniform(0, 2, 48), rng.uniform(0, 1e-4, 8), rng.uniform(1.6, 3.1, 8)])
    perp = np.cross(s, _unit(rng, len(ang)))
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    v = (np.cos(ang)[:, None] * s + np.sin(ang)[:, None] * perp).astype(np.float32)
    v64, s64 = v.astype(np.float64), s.astype(np.float64)
    theta = np.arctan2(np.linalg.norm(np.cross(v64, s64), axis=1), v64 @ s64)
    half_c = math.sin(math.radians(cutoff) / 2)
    exact = 2 * half_c**2 - 2 * np.sin(theta / 2) ** 2
    if cutoff == 90.0:
        exact = v64 @ s64  # the plain form, exactly the half-space
    g = np.asarray(cone_margin(tuple(jnp.asarray(v[:, k]) for k in range(3)), tuple(jnp.float32(x) for x in s),
                               jnp.float32(cutoff)), np.float64)
    terms = 2 * half_c**2 + 2 * np.sin(theta / 2) ** 2
    eps = float(np.finfo(np.float32).eps)
    np.testing.assert_array_less(np.abs(g - exact), 2e-6 * terms + 4 * eps * np.sin(theta) + 1e-13)
    assert np.all((g >= 0) == (exact >= 0))


def test_cone_margin_derivative_in_the_cutoff_is_sin_cutoff():
    v = (jnp.float32(0.0), jnp.float32(0.0), jnp.float32(-1.0))
    s = (jnp.float32(0.0), jnp.float32(0.6), jnp.float32(-0.8))
    for c in (0.0, 0.5, 20.0, 60.0, 90.0):
        d = jax.grad(lambda c: cone_margin(v, s, c))(jnp.float32(c))
        assert math.isclose(float(d), math.sin(math.radians(c)) * math.pi / 180, rel_tol=1e-5), c
    dv = jax.grad(lambda x: cone_margin((x, v[1], v[2]), s, jnp.float32(30.0)))(jnp.float32(0.01))
    assert np.isfinite(float(dv))


# ------------------------------------------------------------------------------ an interrupted fit
@pytest.mark.slow
def test_an_interrupted_fit_keeps_the_last_completed_step():
    import fit

    scene = load_scene({**BASE, "viewport": [8, 8], "camera": {"eye": [0, 0, 3], "center": [0, 0, 0]},
                        "mesh": {"primitive": {"type": "sphere", "segments": 8, "rings": 4}}})
    problem = fit.Problem([fit.View(scene, np.full((8, 8, 3), 0.3, np.float32))], fit.free(scene.state, ["front.diffuse"]))

    def stop(step, loss, values):
        if step == 2:
            raise KeyboardInterrupt
        return False

    r = fit.solve(problem, max_steps=50, progress=False, callback=stop)
    assert r.code == "interrupted" and r.steps == 2 == len(r.history)
    np.testing.assert_array_equal(r.values["front.diffuse"], r.history[-1][2]["front.diffuse"])
    assert r.rmse > 0 and np.isfinite(r.rmse) and "interrupted" in r.message


def test_the_opened_file_is_checked_against_the_folder(tmp_path):
    """A symlink swapped in after the path check still cannot lead outside: the descriptor's
    real path is checked."""
    (tmp_path / "in").mkdir()
    (tmp_path / "secret.obj").write_text(OBJ)
    os.symlink(tmp_path / "secret.obj", tmp_path / "in" / "m.obj")
    with pytest.raises(files.InputFileError, match="outside"):
        files.read_regular_file(tmp_path / "in" / "m.obj", 1000, within=str(tmp_path / "in"))
    assert files.read_regular_file(tmp_path / "in" / "m.obj", 1000, within=str(tmp_path)) == OBJ.encode()
