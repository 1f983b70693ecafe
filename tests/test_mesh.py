"""Meshes: primitives (normals, winding), spec validation, area-weighted normals, file loading."""

import math
import struct

import numpy as np
import pytest

from jaxlight import mesh as jm


def _face_normals(m):
    p, t = m.positions.astype(np.float64), m.triangles
    return np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])


def _signed_volume(m):
    p, t = m.positions.astype(np.float64), m.triangles
    return np.einsum("ij,ij->i", p[t[:, 0]], np.cross(p[t[:, 1]], p[t[:, 2]])).sum() / 6.0


# (mesh, outward reference point for each vertex, enclosed volume or None)
def _torus_axis_points(p, major):
    ring = p.copy()
    ring[:, 2] = 0.0
    ring *= major / np.linalg.norm(ring, axis=1, keepdims=True)
    return ring


CASES = {
    "sphere": (lambda: jm.sphere(1.5, 24, 12), lambda p: np.zeros_like(p), 4 / 3 * math.pi * 1.5**3),
    "sphere_min": (lambda: jm.sphere(1.0, 3, 2), lambda p: np.zeros_like(p), None),
    "torus": (lambda: jm.torus(2.0, 0.5, 40, 20), lambda p: _torus_axis_points(p, 2.0), 2 * math.pi**2 * 2.0 * 0.5**2),
    "plane": (lambda: jm.plane(3.0, 1.0, 4, 2), lambda p: p - [0.0, 0.0, 1.0], None),
    "box": (lambda: jm.box((1.0, 2.0, 3.0)), lambda p: np.zeros_like(p), 6.0),
    "cube": (lambda: jm.box(2.0), lambda p: np.zeros_like(p), 8.0),
    "cylinder": (lambda: jm.cylinder(0.5, 3.0, 64), None, math.pi * 0.25 * 3.0),
    "tube": (lambda: jm.cylinder(1.0, 1.0, 16, caps=False), None, None),
}


@pytest.mark.parametrize("name", list(CASES))
def test_primitive_normals_unit_outward_and_ccw(name):
    make, inside, volume = CASES[name]
    m = make()
    assert isinstance(m, jm.Mesh) and m.colors is None
    assert m.positions.dtype == np.float32 and m.normals.dtype == np.float32
    assert m.triangles.dtype == np.int32 and m.triangles.shape[1] == 3
    assert m.positions.shape == m.normals.shape
    assert m.triangles.min() >= 0 and m.triangles.max() < len(m.positions)
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-6)
    fn = _face_normals(m)
    area = np.linalg.norm(fn, axis=1)
    assert area.min() > 1e-6, "degenerate triangle"
    fn /= area[:, None]
    # every corner's vertex normal is on the side the CCW face normal points to
    for k in range(3):
        dots = np.einsum("ij,ij->i", fn, m.normals[m.triangles[:, k]])
        assert dots.min() > 0.1, f"corner {k}: face normal disagrees with vertex normal"
    if inside is not None:
        p = m.positions.astype(np.float64)
        used = np.unique(m.triangles)
        assert np.all(np.einsum("ij,ij->i", m.normals[used], (p - inside(p))[used]) > 0)
    if volume is not None:  # closed and outward: divergence theorem gives +volume
        assert _signed_volume(m) == pytest.approx(volume, rel=0.05)  # inscribed polyhedra


def test_sphere_normals_are_analytic():
    m = jm.sphere(radius=2.0, segments=16, rings=8)
    np.testing.assert_allclose(m.normals * 2.0, m.positions, atol=1e-6)
    assert len(m.positions) == 17 * 9 and len(m.triangles) == 2 * 16 * 7
    assert m.normals[:, 2].max() == 1.0 and m.normals[:, 2].min() == -1.0


def test_plane_and_box_layout():
    p = jm.plane(width=4.0, height=2.0)
    assert len(p.positions) == 4 and len(p.triangles) == 2
    np.testing.assert_array_equal(p.normals, np.tile([0, 0, 1], (4, 1)))
    np.testing.assert_allclose(p.positions.min(0), [-2, -1, 0])
    np.testing.assert_allclose(p.positions.max(0), [2, 1, 0])
    b = jm.box((1.0, 2.0, 3.0))
    assert len(b.positions) == 24 and len(b.triangles) == 12
    np.testing.assert_allclose(np.abs(b.positions).max(0), [0.5, 1.0, 1.5])
    # flat: the 4 vertices of each face share its normal, and it is the face's own
    for f in range(6):
        n = b.normals[4 * f : 4 * f + 4]
        assert np.all(n == n[0]) and np.abs(n[0]).sum() == 1.0
    fn = _face_normals(b)
    np.testing.assert_allclose(fn / np.linalg.norm(fn, axis=1, keepdims=True), b.normals[b.triangles[:, 0]], atol=1e-7)


def test_cylinder_caps():
    with_caps, without = jm.cylinder(segments=8), jm.cylinder(segments=8, caps=False)
    assert len(with_caps.triangles) == len(without.triangles) + 16
    assert set(np.round(with_caps.normals[:, 2], 6)) == {-1.0, 0.0, 1.0}
    np.testing.assert_allclose(with_caps.positions[:, 2].min(), -1.0)


# ---------------------------------------------------------------------------- spec


def test_primitive_from_spec_builds():
    """Each parameter a spec gives reaches the builder (the rest are the documented
    defaults): the vertex and triangle counts of the docstrings' formulas and the extents
    the sizes imply, and the same arrays as the function of that name."""
    cases = [
        # spec, function, (vertices, triangles), max |x|, |y|, |z|, max radius in xy
        ({"type": "sphere", "radius": 2, "segments": 8, "rings": 4}, lambda: jm.sphere(2.0, 8, 4),
         (9 * 5, 2 * 8 * 3), (2.0, 2.0, 2.0), 2.0),
        ({"type": "box", "size": [1, 2, 3]}, lambda: jm.box((1.0, 2.0, 3.0)), (24, 12), (0.5, 1.0, 1.5), None),
        ({"type": "torus"}, jm.torus, (49 * 25, 2 * 48 * 24), (1.3, 1.3, 0.3), 1.3),
        ({"type": "torus", "major_radius": 2.0, "minor_radius": 0.5, "segments": 6, "sides": 5},
         lambda: jm.torus(2.0, 0.5, 6, 5), (7 * 6, 2 * 6 * 5), (2.5, None, None), 2.5),
        ({"type": "cylinder", "caps": False, "height": 0.5}, lambda: jm.cylinder(height=0.5, caps=False),
         (2 * 33, 2 * 32), (1.0, 1.0, 0.25), 1.0),
        ({"type": "cylinder", "radius": 0.3, "segments": 5}, lambda: jm.cylinder(radius=0.3, segments=5),
         (4 * 6, 2 * 5 + 2 * 5), (0.3, None, 1.0), 0.3),
        ({"type": "plane", "segments_x": 3, "width": 1.0}, lambda: jm.plane(width=1.0, segments_x=3),
         (4 * 2, 2 * 3), (0.5, 1.0, 0.0), None),
        ({"type": "plane", "height": 4.0, "segments_y": 2}, lambda: jm.plane(height=4.0, segments_y=2),
         (2 * 3, 2 * 2), (1.0, 2.0, 0.0), None),
    ]
    for spec, make, (nv, nt), extent, radius in cases:
        m = jm.primitive_from_spec(spec)
        p = m.positions.astype(np.float64)
        assert (len(p), len(m.triangles)) == (nv, nt), spec
        for axis, e in enumerate(extent):
            if e is not None:
                np.testing.assert_allclose(np.abs(p[:, axis]).max(), e, atol=1e-6, err_msg=f"{spec}: axis {axis}")
        if radius is not None:
            np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 1]).max(), radius, atol=1e-6, err_msg=str(spec))
        ref = make()
        for name in ("positions", "normals", "triangles"):
            np.testing.assert_array_equal(getattr(m, name), getattr(ref, name), err_msg=f"{spec}: {name}")


@pytest.mark.parametrize(
    "spec,match",
    [
        ({"type": "cone"}, r"mesh\.primitive\.type: got 'cone'.*'sphere'"),
        ({"radius": 1}, r"mesh\.primitive\.type: missing"),
        ({"type": "sphere", "radius": 1, "slices": 8}, r"mesh\.primitive\.slices: unknown.*radius, segments, rings"),
        ({"type": "sphere", "segments": 2}, r"mesh\.primitive\.segments: got 2; allowed: an integer >= 3"),
        ({"type": "sphere", "segments": 8.0}, r"mesh\.primitive\.segments: got 8\.0; allowed: an integer"),
        ({"type": "sphere", "segments": "32"}, r"mesh\.primitive\.segments: got '32'"),
        ({"type": "sphere", "rings": True}, r"mesh\.primitive\.rings: got True"),
        ({"type": "sphere", "rings": 1}, r"mesh\.primitive\.rings: got 1; allowed: an integer >= 2"),
        ({"type": "sphere", "radius": 0}, r"mesh\.primitive\.radius: got 0; allowed: a finite number > 0"),
        ({"type": "sphere", "radius": -1.5}, r"mesh\.primitive\.radius: got -1\.5"),
        ({"type": "sphere", "radius": float("nan")}, r"mesh\.primitive\.radius: got nan"),
        ({"type": "sphere", "radius": "1"}, r"mesh\.primitive\.radius: got '1'"),
        ({"type": "plane", "segments_y": 0}, r"mesh\.primitive\.segments_y: got 0; allowed: an integer >= 1"),
        ({"type": "plane", "width": None}, r"mesh\.primitive\.width: got None"),
        ({"type": "torus", "sides": 2}, r"mesh\.primitive\.sides: got 2"),
        ({"type": "torus", "minor_radius": 1.0}, r"mesh\.primitive\.minor_radius: got 1\.0.*< major_radius"),
        ({"type": "torus", "major_radius": 0.2}, r"mesh\.primitive\.major_radius: got 0\.2.*> minor_radius"),
        ({"type": "box", "size": [1, 2]}, r"mesh\.primitive\.size: got \[1, 2\]; allowed"),
        ({"type": "box", "size": [1, -2, 3]}, r"mesh\.primitive\.size\[1\]: got -2"),
        ({"type": "box", "size": 0}, r"mesh\.primitive\.size: got 0"),
        ({"type": "cylinder", "caps": 1}, r"mesh\.primitive\.caps: got 1; allowed: true or false"),
        ({"type": "cylinder", "height": -2}, r"mesh\.primitive\.height: got -2"),
        ({"type": "Sphere"}, r"mesh\.primitive\.type: got 'Sphere'"),
        ("sphere", r"mesh\.primitive: got 'sphere'"),
    ],
)
def test_primitive_from_spec_rejects(spec, match):
    with pytest.raises(ValueError, match=match):
        jm.primitive_from_spec(spec)


def test_spec_path_and_function_validation():
    with pytest.raises(ValueError, match=r"scene\.mesh\.primitive\.segments"):
        jm.primitive_from_spec({"type": "sphere", "segments": 1}, path="scene.mesh.primitive")
    with pytest.raises(ValueError, match=r"^sphere\.radius: got -1"):
        jm.sphere(radius=-1)
    with pytest.raises(ValueError, match=r"^cylinder\.segments"):
        jm.cylinder(segments=2)


# ---------------------------------------------------------------------------- area-weighted normals


def test_vertex_normals_area_weighted():
    # vertex 0 is shared by a big triangle facing +z and a small one facing +x
    p = np.array(
        [[0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 1], [0, 1, 0], [5, 5, 5]],
        dtype=np.float64,
    )
    t = np.array([[0, 1, 2], [0, 4, 3]])
    n = jm.vertex_normals(p, t)
    big, small = np.array([0, 0, 4.0]), np.array([1.0, 0, 0])  # cross products
    expect0 = (big + small) / np.linalg.norm(big + small)
    np.testing.assert_allclose(n[0], expect0)
    np.testing.assert_allclose(n[1], [0, 0, 1])
    np.testing.assert_allclose(n[3], [1, 0, 0])
    np.testing.assert_array_equal(n[5], [0, 0, 0])  # unreferenced stays zero
    assert n.dtype == np.float64
    assert jm.vertex_normals(p.astype(np.float32), t).dtype == np.float32


def test_vertex_normals_degenerate_and_cancelling():
    p = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], float)
    n = jm.vertex_normals(p, [[0, 1, 2], [0, 1, 3], [0, 3, 1]])  # collinear; two opposite faces
    np.testing.assert_array_equal(n, np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"\[0, 4\)"):
        jm.vertex_normals(p, [[0, 1, 4]])


def test_vertex_normals_of_sphere_match_analytic():
    s = jm.sphere(1.0, 48, 24)
    n = jm.vertex_normals(s.positions.astype(np.float64), s.triangles)
    column = np.arange(len(s.positions)) % 49
    inner = (column != 0) & (column != 48) & (np.abs(s.normals[:, 2]) < 0.999)
    assert inner.sum() == 47 * 23  # the seam and the poles are split vertices: one-sided
    np.testing.assert_allclose(n[inner], s.normals[inner], atol=0.03)  # area weights tilt near poles


# ---------------------------------------------------------------------------- files

# non-unit, non-geometric normals: the flat quad's geometry says +z everywhere
CUSTOM_NORMALS = np.array([[0.6, 0.0, 0.8], [0.0, 0.3, 0.4], [0.1, 0.2, 0.3], [-1.0, 2.0, 5.0]])
QUAD = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
QUAD_TRIS = np.array([[0, 1, 2], [1, 3, 2]])


def test_obj_keeps_custom_normals_exactly(tmp_path):
    lines = [f"v {x} {y} {z}" for x, y, z in QUAD]
    lines += [f"vn {x!r} {y!r} {z!r}" for x, y, z in CUSTOM_NORMALS.tolist()]
    lines += ["f 1//1 2//2 3//3", "f 2//2 4//4 3//3"]
    path = tmp_path / "quad.obj"
    path.write_text("\n".join(lines) + "\n")
    m = jm.load_mesh(path)
    np.testing.assert_array_equal(m.positions, QUAD.astype(np.float32))
    np.testing.assert_array_equal(m.normals, CUSTOM_NORMALS.astype(np.float32))
    np.testing.assert_array_equal(m.triangles, QUAD_TRIS)
    assert m.colors is None


def test_obj_split_normal_indices_and_vertex_colours(tmp_path):
    # one position with two different normals must become two vertices
    text = """v 0 0 0 1 0 0
v 1 0 0 0 1 0
v 0 1 0 0 0 1
v 0 0 1 1 1 1
vn 0 0 -1
vn 0 -1 0
f 1//1 3//1 2//1
f 1//2 2//2 4//2
"""
    (tmp_path / "split.obj").write_text(text)
    m = jm.load_mesh(tmp_path / "split.obj")
    assert len(m.positions) == 6 and len(m.triangles) == 2
    for tri, normal in zip(m.triangles, [[0, 0, -1], [0, -1, 0]]):
        np.testing.assert_array_equal(m.normals[tri], np.tile(normal, (3, 1)))
    assert m.colors is not None and m.colors.shape == (6, 4)
    at_origin = np.all(m.positions == 0, axis=1)
    np.testing.assert_array_equal(m.colors[at_origin], [[1, 0, 0, 1]] * 2)


def test_obj_without_normals_gets_area_weighted(tmp_path):
    text = "\n".join(f"v {x} {y} {z}" for x, y, z in QUAD) + "\nf 1 2 3\nf 2 4 3\n"
    (tmp_path / "plain.obj").write_text(text)
    m = jm.load_mesh(tmp_path / "plain.obj")
    np.testing.assert_allclose(m.normals, np.tile([0, 0, 1.0], (4, 1)))


def test_ply_keeps_custom_normals_and_colours(tmp_path):
    colors = np.array([[255, 0, 0, 255], [0, 255, 0, 128], [0, 0, 255, 255], [10, 20, 30, 40]])
    header = [
        "ply",
        "format ascii 1.0",
        "element vertex 4",
        *[f"property float {k}" for k in ("x", "y", "z", "nx", "ny", "nz")],
        *[f"property uchar {k}" for k in ("red", "green", "blue", "alpha")],
        "element face 2",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    body = [
        " ".join(map(repr, [*p, *n])) + " " + " ".join(map(str, c))
        for p, n, c in zip(QUAD.tolist(), CUSTOM_NORMALS.tolist(), colors.tolist())
    ]
    body += ["3 0 1 2", "3 1 3 2"]
    path = tmp_path / "quad.ply"
    path.write_text("\n".join(header + body) + "\n")
    m = jm.load_mesh(path)
    np.testing.assert_array_equal(m.normals, CUSTOM_NORMALS.astype(np.float32))
    np.testing.assert_array_equal(m.triangles, QUAD_TRIS)
    np.testing.assert_allclose(m.colors, colors / 255.0, rtol=1e-7)


def _write_binary_stl(path, positions, triangles):
    p = np.asarray(positions, np.float32)[np.asarray(triangles)]
    with open(path, "wb") as f:
        f.write(b"jaxlight test".ljust(80, b"\0") + struct.pack("<I", len(p)))
        for tri in p:
            f.write(struct.pack("<3f", 0, 0, 0) + tri.tobytes() + b"\0\0")  # zero facet normals


def test_stl_gets_computed_smooth_normals(tmp_path):
    s = jm.sphere(1.0, 12, 6)
    # the sphere's seam and poles are separate vertices; make a soup with shared positions
    path = tmp_path / "ball.stl"
    _write_binary_stl(path, s.positions, s.triangles)
    m = jm.load_mesh(path)
    # merged: one vertex per distinct position
    assert len(m.positions) == len(np.unique(s.positions[np.unique(s.triangles)], axis=0))
    assert len(m.triangles) == len(s.triangles)
    np.testing.assert_allclose(m.normals, jm.vertex_normals(m.positions, m.triangles), atol=1e-7)
    # smooth and outward: close to the analytic normal p / |p|
    radial = m.positions / np.linalg.norm(m.positions, axis=1, keepdims=True)
    assert np.einsum("ij,ij->i", m.normals, radial).min() > 0.97
    # without merging every corner keeps its facet's normal
    flat = jm.load_mesh(path, merge_vertices=False)
    assert len(flat.positions) == 3 * len(s.triangles)
    fn = _face_normals(flat)
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    np.testing.assert_allclose(flat.normals[flat.triangles[:, 0]], fn, atol=1e-6)


def test_off_gets_computed_normals(tmp_path):
    b = jm.box(2.0)
    lines = ["OFF", f"{len(b.positions)} {len(b.triangles)} 0"]
    lines += [" ".join(map(repr, p.tolist())) for p in b.positions]
    lines += ["3 " + " ".join(map(str, t)) for t in b.triangles]
    (tmp_path / "box.off").write_text("\n".join(lines) + "\n")
    m = jm.load_mesh(tmp_path / "box.off")
    np.testing.assert_array_equal(m.triangles, b.triangles)
    np.testing.assert_allclose(m.normals, b.normals, atol=1e-7)  # 24 separate vertices: flat


def test_glb_two_geometries_with_transforms(tmp_path):
    import trimesh

    a = trimesh.Trimesh(
        vertices=QUAD[:3],
        faces=[[0, 1, 2]],
        vertex_normals=CUSTOM_NORMALS[:3] / np.linalg.norm(CUSTOM_NORMALS[:3], axis=1, keepdims=True),
        vertex_colors=[[255, 0, 0, 255], [0, 255, 0, 128], [0, 0, 255, 255]],
        process=False,
    )
    b = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [0, 0, 1]], faces=[[0, 2, 1]], process=False)
    scene = trimesh.Scene()
    move = np.eye(4)
    move[:3, 3] = [5.0, 0.0, 0.0]
    turn = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 0, 1])
    turn[:3, 3] = [0.0, 2.0, 0.0]
    scene.add_geometry(a, node_name="A", geom_name="a", transform=move)
    scene.add_geometry(b, node_name="B", geom_name="b", transform=turn)
    path = tmp_path / "two.glb"
    path.write_bytes(scene.export(file_type="glb"))

    m = jm.load_mesh(path)
    assert len(m.positions) == 6 and len(m.triangles) == 2
    assert m.colors is not None and m.colors.shape == (6, 4)
    # find each part by its colour: b had none and gets opaque white
    is_a = ~np.all(m.colors == 1.0, axis=1)
    assert is_a.sum() == 3
    pa, na = m.positions[is_a], m.normals[is_a]
    np.testing.assert_allclose(pa, QUAD[:3] + [5, 0, 0], atol=1e-6)
    np.testing.assert_allclose(na, a.vertex_normals, atol=1e-6)  # translation: file normals kept
    np.testing.assert_allclose(m.colors[is_a][:, 3], [1, 128 / 255, 1], atol=1e-7)
    pb, nb = m.positions[~is_a], m.normals[~is_a]
    expect_b = np.array([[0, 0, 0], [0, 1, 0], [0, 0, 1]]) + [0, 2, 0]  # x -> y
    np.testing.assert_allclose(pb, expect_b, atol=1e-6)
    # b's computed normal: geometry (x, z) face with winding 0,2,1 -> +y, rotated to -x
    np.testing.assert_allclose(nb, np.tile([-1, 0, 0], (3, 1)), atol=1e-6)
    tri_b = m.triangles[np.isin(m.triangles, np.flatnonzero(~is_a)).all(axis=1)]
    fn = np.cross(*(m.positions[tri_b[0, 1:]] - m.positions[tri_b[0, 0]]))
    assert fn @ [-1, 0, 0] > 0  # still CCW around its normal


def test_glb_mirror_transform_keeps_ccw(tmp_path):
    import trimesh

    q = trimesh.Trimesh(vertices=QUAD, faces=QUAD_TRIS, vertex_normals=np.tile([0, 0, 1.0], (4, 1)), process=False)
    scene = trimesh.Scene()
    scene.add_geometry(q, node_name="M", geom_name="q", transform=np.diag([1.0, 1.0, -1.0, 1.0]))
    path = tmp_path / "mirror.glb"
    path.write_bytes(scene.export(file_type="glb"))
    m = jm.load_mesh(path)
    np.testing.assert_allclose(m.normals, np.tile([0, 0, -1.0], (4, 1)), atol=1e-7)
    fn = _face_normals(m)
    assert np.all(fn[:, 2] < 0)


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match=r"x\.fbx.*allowed: \.obj, \.ply, \.stl, \.glb, \.off"):
        jm.load_mesh(tmp_path / "x.fbx")
    with pytest.raises(FileNotFoundError, match="nothere.obj"):
        jm.load_mesh(tmp_path / "nothere.obj")
    for name, data in [("empty.obj", b""), ("empty.stl", b""), ("points.obj", b"v 0 0 0\nv 1 0 0\n")]:
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ValueError, match=f"{name}.*no triangles"):
            jm.load_mesh(tmp_path / name)
    for name in ("bad.ply", "bad.glb", "bad.off"):
        (tmp_path / name).write_bytes(b"this is not a mesh")
        with pytest.raises(ValueError, match=name):
            jm.load_mesh(tmp_path / name)
