"""save_scene keeps a mesh that came from a file as that file reference (relative to the
saved file's folder) and a primitive as its spec, while the mesh is unchanged; a changed
mesh, inline_mesh=True or a scene built in Python write the arrays; the result reads back
to the same scene."""

import json

import equinox as eqx
import numpy as np
import trimesh

from jaxlight.mesh import sphere
from jaxlight.scene import Scene, load_scene, save_scene

SCENE = {"lighting": True, "lights": [{"enabled": True}]}


def _mesh_file(folder):
    m = sphere(segments=40, rings=20)
    trimesh.Trimesh(m.positions, m.triangles, vertex_normals=m.normals, process=False).export(folder / "ball.obj")
    return folder / "ball.obj"


def test_a_mesh_file_stays_a_reference_relative_to_the_saved_file(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "out").mkdir()
    _mesh_file(tmp_path / "meshes")
    (tmp_path / "scene.json").write_text(json.dumps({**SCENE, "mesh": {"file": "meshes/ball.obj"}}))
    s = load_scene(tmp_path / "scene.json")
    save_scene(s, tmp_path / "beside.json")
    text = (tmp_path / "beside.json").read_text()
    assert json.loads(text)["mesh"] == {"file": "meshes/ball.obj"}
    assert len(text) < 4000  # not the 800 vertices
    t = load_scene(tmp_path / "beside.json")
    for a, b in zip(t.mesh, s.mesh):
        assert (a is None and b is None) or np.array_equal(a, b)
    # out/ cannot reach ../meshes (load_scene refuses mesh files outside a scene's folder):
    # the arrays are written, and the copy reads back on its own
    save_scene(s, tmp_path / "out" / "copy.json")
    mesh = json.loads((tmp_path / "out" / "copy.json").read_text())["mesh"]
    assert "file" not in mesh and len(mesh["positions"]) == len(s.mesh.positions)
    t = load_scene(tmp_path / "out" / "copy.json")
    for a, b in zip(t.mesh, s.mesh):
        assert (a is None and b is None) or np.array_equal(a, b)


def test_a_changed_mesh_or_inline_mesh_writes_the_arrays(tmp_path):
    _mesh_file(tmp_path)
    (tmp_path / "scene.json").write_text(json.dumps({**SCENE, "mesh": {"file": "ball.obj"}}))
    s = load_scene(tmp_path / "scene.json")
    save_scene(s, tmp_path / "inline.json", inline_mesh=True)
    mesh = json.loads((tmp_path / "inline.json").read_text())["mesh"]
    assert set(mesh) == {"positions", "normals", "triangles"} and len(mesh["positions"]) == len(s.mesh.positions)
    moved = eqx.tree_at(lambda x: x.mesh, s, s.mesh._replace(positions=s.mesh.positions * 2))
    save_scene(moved, tmp_path / "moved.json")
    written = json.loads((tmp_path / "moved.json").read_text())["mesh"]
    assert "file" not in written
    np.testing.assert_array_equal(load_scene(tmp_path / "moved.json").mesh.positions, moved.mesh.positions)


def test_a_primitive_stays_a_spec_and_python_built_meshes_are_written_out(tmp_path):
    spec = {"type": "sphere", "segments": 12, "rings": 6}
    (tmp_path / "p.json").write_text(json.dumps({**SCENE, "mesh": {"primitive": spec}}))
    s = load_scene(tmp_path / "p.json")
    save_scene(s, tmp_path / "q.json")
    assert json.loads((tmp_path / "q.json").read_text())["mesh"] == {"primitive": spec}
    built = Scene(state=s.state, mesh=sphere(segments=12, rings=6))
    assert built.mesh_source is None
    save_scene(built, tmp_path / "r.json")
    assert "positions" in json.loads((tmp_path / "r.json").read_text())["mesh"]
