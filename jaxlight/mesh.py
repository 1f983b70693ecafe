"""Triangle meshes as plain numpy data: primitives, area-weighted normals, file loading.

A :class:`Mesh` is a ``NamedTuple`` of numpy arrays (the JAX side converts them):

* ``positions``  ``(N, 3)`` float32, object-space vertex positions
* ``normals``    ``(N, 3)`` float32, per-vertex normals (used as given by the lighting)
* ``triangles``  ``(M, 3)`` int32, vertex indices, counter-clockwise seen from outside
* ``colors``     ``(N, 4)`` float32 RGBA in [0, 1], or ``None`` (then ``current_color`` applies)

Every primitive here is built with counter-clockwise winding seen from outside, so that
the cross product ``(p1 - p0) x (p2 - p0)`` of every triangle points the same way as its
vertex normals (outward), which is what ``front_face = CCW`` and back-face culling expect.

Primitives (all centred at the origin):

==========  ================================================================================
sphere      UV sphere around the z axis (poles at +-z, like ``gluSphere``): ``radius``,
            ``segments`` (around the axis, >= 3), ``rings`` (pole to pole, >= 2)
torus       around the z axis: ``major_radius`` (centre of the tube to the axis),
            ``minor_radius`` (of the tube, < major_radius), ``segments`` (around the axis,
            >= 3), ``sides`` (around the tube, >= 3)
plane       in z = 0, normal +z: ``width`` (along x), ``height`` (along y),
            ``segments_x``, ``segments_y`` (>= 1)
box         axis-aligned, 24 vertices with flat face normals: ``size`` (a number for a cube
            or ``[sx, sy, sz]``)
cylinder    around the z axis from z = -height/2 to height/2: ``radius``, ``height``,
            ``segments`` (>= 3), ``caps`` (bool: close both ends with flat discs)
==========  ================================================================================

Scene files name a primitive as ``{"type": "sphere", "radius": 2, ...}``; see
:func:`primitive_from_spec`.
"""

from __future__ import annotations

import math
import numbers
import typing

import numpy as np

__all__ = [
    "Mesh",
    "sphere",
    "torus",
    "plane",
    "box",
    "cylinder",
    "primitive_from_spec",
    "PRIMITIVES",
    "vertex_normals",
    "load_mesh",
    "MESH_EXTENSIONS",
]


class Mesh(typing.NamedTuple):
    """A triangle mesh as plain numpy arrays (see the module docstring for shapes)."""

    positions: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray | None = None


def _make(positions, normals, triangles, colors=None) -> Mesh:
    positions = np.ascontiguousarray(positions, dtype=np.float32)
    normals = np.ascontiguousarray(normals, dtype=np.float32)
    triangles = np.ascontiguousarray(triangles, dtype=np.int32).reshape(-1, 3)
    if colors is not None:
        colors = np.ascontiguousarray(colors, dtype=np.float32)
    return Mesh(positions, normals, triangles, colors)


# --------------------------------------------------------------------------------------
# area-weighted normals


def vertex_normals(positions, triangles) -> np.ndarray:
    """Area-weighted vertex normals.

    Every triangle adds its unnormalised face normal ``(p1 - p0) x (p2 - p0)`` (whose
    length is twice its area) to each of its three vertices; the sums are then normalised.
    A vertex whose sum is zero (unreferenced, or only in degenerate triangles) keeps the
    zero vector. Returns an ``(N, 3)`` array of the positions' float dtype (float64 for
    integer input); sums are accumulated in float64.
    """
    p = np.asarray(positions)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {p.shape}")
    t = np.asarray(triangles)
    if t.size == 0:
        t = t.reshape(0, 3)
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"triangles must have shape (M, 3), got {t.shape}")
    out_dtype = p.dtype if p.dtype.kind == "f" else np.float64
    p64 = p.astype(np.float64, copy=False)
    t = t.astype(np.intp, copy=False)
    n = len(p64)
    if len(t) and (t.min() < 0 or t.max() >= n):
        raise ValueError(f"triangle indices must lie in [0, {n}), got [{t.min()}, {t.max()}]")
    p0, p1, p2 = p64[t[:, 0]], p64[t[:, 1]], p64[t[:, 2]]
    face = np.cross(p1 - p0, p2 - p0)
    acc = np.zeros((n, 3), dtype=np.float64)
    idx = t.reshape(-1)
    weights = np.repeat(face, 3, axis=0)
    for k in range(3):
        acc[:, k] = np.bincount(idx, weights=weights[:, k], minlength=n)
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    acc = np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)
    return acc.astype(out_dtype)


# --------------------------------------------------------------------------------------
# primitives

_MAX_VERTICES = 2**31 - 1


def _grid_triangles(nu: int, nv: int) -> np.ndarray:
    """Two triangles per cell of a (nu+1) x (nv+1) vertex grid, index ``i * (nv + 1) + j``.

    The triangles are ``(i,j), (i+1,j), (i,j+1)`` and ``(i,j+1), (i+1,j), (i+1,j+1)``: they
    are counter-clockwise seen from the side that ``d/di x d/dj`` points to.
    """
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = i * (nv + 1) + j
    b = a + (nv + 1)  # (i+1, j)
    c = a + 1  # (i, j+1)
    d = b + 1  # (i+1, j+1)
    tri = np.stack([np.stack([a, b, c], -1), np.stack([c, b, d], -1)], axis=2)
    return tri.reshape(-1, 3)


def _sphere(radius, segments, rings) -> Mesh:
    theta = np.linspace(0.0, math.pi, rings + 1)  # polar angle from +z: rows
    phi = np.linspace(0.0, 2.0 * math.pi, segments + 1)  # azimuth: columns (seam doubled)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    st = np.sin(th)
    n = np.stack([st * np.cos(ph), st * np.sin(ph), np.cos(th)], axis=-1)
    n[0] = (0.0, 0.0, 1.0)  # exact poles and seam
    n[-1] = (0.0, 0.0, -1.0)
    n[:, -1] = n[:, 0]
    n = n.reshape(-1, 3)
    # d/dtheta x d/dphi points outward; the first and last ring are poles, where one of
    # each cell's two triangles is degenerate: drop it.
    tri = _grid_triangles(rings, segments).reshape(rings, segments, 2, 3)
    keep = np.ones((rings, segments, 2), dtype=bool)
    keep[0, :, 0] = False  # (0,j), (1,j), (0,j+1): two pole vertices
    keep[-1, :, 1] = False  # (i,j+1), (i+1,j), (i+1,j+1): two pole vertices
    tri = tri[keep]
    return _make(n * radius, n, tri)


def _torus(major_radius, minor_radius, segments, sides) -> Mesh:
    u = np.linspace(0.0, 2.0 * math.pi, segments + 1)  # around the z axis: rows
    v = np.linspace(0.0, 2.0 * math.pi, sides + 1)  # around the tube: columns
    uu, vv = np.meshgrid(u, v, indexing="ij")
    cu, su, cv, sv = np.cos(uu), np.sin(uu), np.cos(vv), np.sin(vv)
    n = np.stack([cv * cu, cv * su, sv], axis=-1)
    n[-1] = n[0]  # exact seams
    n[:, -1] = n[:, 0]
    ring = np.stack([cu, su, np.zeros_like(cu)], axis=-1)
    ring[-1] = ring[0]
    p = major_radius * ring + minor_radius * n
    # d/du x d/dv points outward
    return _make(p.reshape(-1, 3), n.reshape(-1, 3), _grid_triangles(segments, sides))


def _plane(width, height, segments_x, segments_y) -> Mesh:
    x = np.linspace(-0.5 * width, 0.5 * width, segments_x + 1)  # rows
    y = np.linspace(-0.5 * height, 0.5 * height, segments_y + 1)  # columns
    xx, yy = np.meshgrid(x, y, indexing="ij")
    p = np.stack([xx, yy, np.zeros_like(xx)], axis=-1).reshape(-1, 3)
    n = np.zeros_like(p)
    n[:, 2] = 1.0
    # d/dx x d/dy = +z
    return _make(p, n, _grid_triangles(segments_x, segments_y))


def _box(size) -> Mesh:
    half = 0.5 * np.asarray(size, dtype=np.float64)
    positions, normals, tris = [], [], []
    # (normal axis, sign): tangents u, v with u x v = normal
    for axis in range(3):
        for sign in (1.0, -1.0):
            nrm = np.zeros(3)
            nrm[axis] = sign
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            v = np.cross(nrm, u)
            base = len(positions) * 4
            corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)]  # CCW seen from outside (u x v = n)
            positions.append([(nrm + a * u + b * v) * half for a, b in corners])
            normals.append([nrm] * 4)
            tris += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return _make(np.concatenate(positions), np.concatenate(normals), tris)


def _cylinder(radius, height, segments, caps) -> Mesh:
    phi = np.linspace(0.0, 2.0 * math.pi, segments + 1)  # rows (seam doubled)
    c, s = np.cos(phi), np.sin(phi)
    c[-1], s[-1] = c[0], s[0]
    z = np.array([-0.5 * height, 0.5 * height])  # columns
    cc, zz = np.meshgrid(c, z, indexing="ij")
    ss, _ = np.meshgrid(s, z, indexing="ij")
    n_side = np.stack([cc, ss, np.zeros_like(cc)], axis=-1).reshape(-1, 3)
    p_side = np.stack([radius * cc, radius * ss, zz], axis=-1).reshape(-1, 3)
    tri = [_grid_triangles(segments, 1)]  # d/dphi x d/dz points outward
    positions, normals = [p_side], [n_side]
    if caps:
        k = np.arange(segments)
        for sign in (1.0, -1.0):
            base = sum(len(q) for q in positions)
            ring = np.stack(
                [radius * c[:segments], radius * s[:segments], np.full(segments, sign * 0.5 * height)],
                axis=-1,
            )
            centre = np.array([[0.0, 0.0, sign * 0.5 * height]])
            positions.append(np.concatenate([centre, ring]))
            normals.append(np.tile([0.0, 0.0, sign], (segments + 1, 1)))
            a, b = base + 1 + k, base + 1 + (k + 1) % segments
            centre_idx = np.full(segments, base)
            # increasing phi is counter-clockwise seen from +z
            cap = np.stack([centre_idx, a, b] if sign > 0 else [centre_idx, b, a], axis=-1)
            tri.append(cap)
    return _make(np.concatenate(positions), np.concatenate(normals), np.concatenate(tri))


# --------------------------------------------------------------------------------------
# strict parameter validation shared by the functions and primitive_from_spec


def _is_real(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))


def _positive(path, name, value):
    if not _is_real(value) or not math.isfinite(float(value)) or float(value) <= 0:
        raise ValueError(f"{path}.{name}: got {value!r}; allowed: a finite number > 0")
    return float(value)


def _int_at_least(minimum):
    def check(path, name, value):
        if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{path}.{name}: got {value!r}; allowed: an integer >= {minimum}")
        if int(value) < minimum:
            raise ValueError(f"{path}.{name}: got {value!r}; allowed: an integer >= {minimum}")
        return int(value)

    check.minimum = minimum
    return check


def _boolean(path, name, value):
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{path}.{name}: got {value!r}; allowed: true or false")
    return bool(value)


def _size3(path, name, value):
    allowed = "a finite number > 0 or a list of 3 finite numbers > 0"
    if _is_real(value):
        v = float(value)
        if math.isfinite(v) and v > 0:
            return (v, v, v)
        raise ValueError(f"{path}.{name}: got {value!r}; allowed: {allowed}")
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ValueError(f"{path}.{name}: got {value!r}; allowed: {allowed}")
    out = []
    for k, x in enumerate(value):
        if not _is_real(x) or not math.isfinite(float(x)) or float(x) <= 0:
            raise ValueError(f"{path}.{name}[{k}]: got {x!r}; allowed: {allowed}")
        out.append(float(x))
    return tuple(out)


# type -> (builder, {parameter: (checker, default)}, vertex count from checked params)
PRIMITIVES: dict[str, tuple] = {
    "sphere": (
        _sphere,
        {"radius": (_positive, 1.0), "segments": (_int_at_least(3), 32), "rings": (_int_at_least(2), 16)},
        lambda q: (q["segments"] + 1) * (q["rings"] + 1),
    ),
    "torus": (
        _torus,
        {
            "major_radius": (_positive, 1.0),
            "minor_radius": (_positive, 0.3),
            "segments": (_int_at_least(3), 48),
            "sides": (_int_at_least(3), 24),
        },
        lambda q: (q["segments"] + 1) * (q["sides"] + 1),
    ),
    "plane": (
        _plane,
        {
            "width": (_positive, 2.0),
            "height": (_positive, 2.0),
            "segments_x": (_int_at_least(1), 1),
            "segments_y": (_int_at_least(1), 1),
        },
        lambda q: (q["segments_x"] + 1) * (q["segments_y"] + 1),
    ),
    "box": (_box, {"size": (_size3, (1.0, 1.0, 1.0))}, lambda q: 24),
    "cylinder": (
        _cylinder,
        {
            "radius": (_positive, 1.0),
            "height": (_positive, 2.0),
            "segments": (_int_at_least(3), 32),
            "caps": (_boolean, True),
        },
        lambda q: 2 * (q["segments"] + 1) + 2 * (q["segments"] + 1),
    ),
}


def _build(kind: str, params: dict, path: str) -> Mesh:
    builder, schema, count = PRIMITIVES[kind]
    checked = {}
    for name in params:
        if name not in schema:
            raise ValueError(
                f"{path}.{name}: unknown parameter {name!r} for primitive {kind!r}; "
                f"allowed: {', '.join(schema)}"
            )
    for name, (check, default) in schema.items():
        checked[name] = check(path, name, params[name]) if name in params else default
    if kind == "torus" and checked["minor_radius"] >= checked["major_radius"]:
        major, minor = checked["major_radius"], checked["minor_radius"]
        if "minor_radius" in params:
            raise ValueError(
                f"{path}.minor_radius: got {params['minor_radius']!r}; "
                f"allowed: a number > 0 and < major_radius ({major!r})"
            )
        raise ValueError(
            f"{path}.major_radius: got {params['major_radius']!r}; "
            f"allowed: a number > minor_radius (default {minor!r})"
        )
    n = count(checked)
    if n > _MAX_VERTICES:
        raise ValueError(f"{path}: {n} vertices exceed the int32 index range; lower the segment counts")
    return builder(**checked)


def sphere(radius: float = 1.0, segments: int = 32, rings: int = 16) -> Mesh:
    """UV sphere around the z axis with analytic unit normals.

    ``segments`` (>= 3) vertices around the axis (the seam is doubled), ``rings`` (>= 2)
    bands from the +z pole to the -z pole; ``(segments+1)*(rings+1)`` vertices and
    ``2*segments*(rings-1)`` triangles (no degenerate triangles at the poles).
    """
    return _build("sphere", dict(radius=radius, segments=segments, rings=rings), "sphere")


def torus(major_radius: float = 1.0, minor_radius: float = 0.3, segments: int = 48, sides: int = 24) -> Mesh:
    """Torus around the z axis: tube of radius ``minor_radius`` whose centre circle has radius
    ``major_radius`` (> minor_radius) in z = 0; ``segments`` around the axis, ``sides``
    around the tube (both >= 3). Analytic unit normals."""
    return _build(
        "torus",
        dict(major_radius=major_radius, minor_radius=minor_radius, segments=segments, sides=sides),
        "torus",
    )


def plane(width: float = 2.0, height: float = 2.0, segments_x: int = 1, segments_y: int = 1) -> Mesh:
    """Rectangle in z = 0 centred at the origin, ``width`` along x and ``height`` along y,
    split into ``segments_x * segments_y`` cells; normal +z, counter-clockwise seen from +z."""
    return _build(
        "plane", dict(width=width, height=height, segments_x=segments_x, segments_y=segments_y), "plane"
    )


def box(size=(1.0, 1.0, 1.0)) -> Mesh:
    """Axis-aligned box centred at the origin; ``size`` is a number (cube edge) or
    ``(sx, sy, sz)``. 24 vertices (4 per face) with flat face normals, 12 triangles."""
    return _build("box", dict(size=size), "box")


def cylinder(radius: float = 1.0, height: float = 2.0, segments: int = 32, caps: bool = True) -> Mesh:
    """Cylinder around the z axis from z = -height/2 to +height/2 with ``segments`` (>= 3)
    around. The side has radial normals; with ``caps`` both ends are closed by discs with
    their own vertices and flat normals (+z / -z)."""
    return _build("cylinder", dict(radius=radius, height=height, segments=segments, caps=caps), "cylinder")


def primitive_from_spec(spec: dict, path: str = "mesh.primitive") -> Mesh:
    """Build a primitive from a scene file's ``mesh.primitive`` object.

    ``spec`` is ``{"type": NAME, **parameters}`` with NAME one of :data:`PRIMITIVES` and the
    parameters of the function of that name (missing ones take its defaults). Validation is
    strict: an unknown type or parameter, a wrong type (``segments`` must be an integer,
    ``caps`` a boolean), a non-positive or non-finite size, too few segments or a torus whose
    tube is not thinner than its ring raise ``ValueError`` naming the field path (e.g.
    ``mesh.primitive.segments``), the value and what is allowed.
    """
    if not isinstance(spec, dict):
        raise ValueError(f"{path}: got {spec!r}; allowed: an object with a 'type' and size parameters")
    allowed_types = ", ".join(repr(k) for k in PRIMITIVES)
    if "type" not in spec:
        raise ValueError(f"{path}.type: missing; allowed: one of {allowed_types}")
    kind = spec["type"]
    if not isinstance(kind, str) or kind not in PRIMITIVES:
        raise ValueError(f"{path}.type: got {kind!r}; allowed: one of {allowed_types}")
    params = {k: v for k, v in spec.items() if k != "type"}
    for k in params:
        if not isinstance(k, str):
            raise ValueError(f"{path}: parameter name {k!r} is not a string")
    return _build(kind, params, path)


# --------------------------------------------------------------------------------------
# files

MESH_EXTENSIONS = (".obj", ".ply", ".stl", ".glb", ".off")


def _file_normals(geom) -> np.ndarray | None:
    """The vertex normals the file gave, or None when trimesh would have to compute them.

    trimesh keeps loaded normals only in its cache: ``geom.vertex_normals`` silently computes
    (angle-weighted) ones when the file had none, so look in the cache, not at the property.
    """
    cache = geom._cache  # trimesh's own exporters test `"vertex_normals" in mesh._cache`
    if "vertex_normals" not in cache:
        return None
    vn = np.asarray(cache["vertex_normals"], dtype=np.float64)
    if vn.shape != np.shape(geom.vertices):
        return None
    return vn


def _file_colors(geom) -> np.ndarray | None:
    """Per-vertex RGBA in [0, 1] when the file had vertex colours (never trimesh's default)."""
    visual = getattr(geom, "visual", None)
    if visual is None:
        return None
    raw = None
    if getattr(visual, "kind", None) == "vertex" and type(visual).__name__ == "ColorVisuals":
        raw = visual.vertex_colors
    else:
        attrs = getattr(visual, "vertex_attributes", None)  # TextureVisuals + COLOR_0 in glTF
        if attrs is not None and "color" in attrs:
            raw = attrs["color"]
    if raw is None:
        return None
    raw = np.asarray(raw)
    if raw.ndim != 2 or len(raw) != len(geom.vertices) or raw.shape[1] not in (3, 4):
        return None
    if raw.dtype.kind == "u":  # normalised unsigned integers (uint8 in ColorVisuals)
        col = raw.astype(np.float64) / float(np.iinfo(raw.dtype).max)
    elif raw.dtype.kind == "i":  # plain integers: 0..255 by trimesh's convention
        col = raw.astype(np.float64) / 255.0
    else:
        col = raw.astype(np.float64)
    if col.shape[1] == 3:
        col = np.concatenate([col, np.ones((len(col), 1))], axis=1)
    return np.clip(col, 0.0, 1.0)


def _merge_identical(positions, normals, colors, triangles):
    """Merge vertices whose position (and file normal and colour, where present) are equal."""
    key = [positions] + [a for a in (normals, colors) if a is not None]
    key = np.ascontiguousarray(np.concatenate(key, axis=1))
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(first)  # keep the file's order of first appearance
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    keep = first[order]
    pick = lambda a: None if a is None else a[keep]  # noqa: E731
    return positions[keep], pick(normals), pick(colors), remap[inverse][triangles]


def load_mesh(path, merge_vertices: bool | None = None) -> Mesh:
    """Read an OBJ, PLY, STL, GLB or OFF file with trimesh into a :class:`Mesh`.

    * Nothing is reprocessed: trimesh is called with ``process=False`` so vertices are not
      merged, reordered or dropped and the file's vertex normals are kept exactly as written
      (not renormalised). A file without vertex normals (STL, OFF, an OBJ without ``vn``) gets
      area-weighted ones (:func:`vertex_normals`).
    * Several geometries (GLB nodes, OBJ objects or materials) are concatenated, each with
      its node's world transform applied: positions by the 4x4, normals by the inverse
      transpose of its 3x3 (keeping each normal's length); a mirroring transform (negative
      determinant) reverses the triangles so that they stay counter-clockwise, as glTF says.
    * Vertex colours (RGBA in [0, 1]) when the file has them; trimesh stores them as 8-bit,
      so float colours in a GLB come back quantised to 1/255. If only some geometries have
      colours, the others get opaque white. ``None`` when no geometry has any.
    * ``merge_vertices``: merge vertices with identical position (and file normal and colour).
      Default (None): only for STL, which stores every triangle's corners separately, so that
      the computed normals are smooth rather than per facet.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` naming the file for an
    unsupported extension, an unreadable file or one with no triangles.
    """
    from .io import existing_file

    path, ext = existing_file(path, "mesh", MESH_EXTENSIONS)
    import trimesh  # imported lazily: it is slow to import and only files need it

    try:
        scene = trimesh.load_scene(path, file_type=ext[1:], process=False)
    except Exception as e:  # trimesh raises anything from ValueError to IndexError
        raise ValueError(f"mesh file {path!r}: cannot be read as {ext[1:].upper()}: {e}") from e

    parts = []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geom = scene.geometry.get(name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue  # point clouds, paths, empty meshes
        pos = np.array(geom.vertices, dtype=np.float64)
        tri = np.array(geom.faces, dtype=np.int64)
        nrm = _file_normals(geom)
        col = _file_colors(geom)
        m = np.asarray(transform, dtype=np.float64)
        if not np.array_equal(m, np.eye(4)):
            pos = pos @ m[:3, :3].T + m[:3, 3]
            if nrm is not None:
                length = np.linalg.norm(nrm, axis=1, keepdims=True)
                moved = nrm @ np.linalg.inv(m[:3, :3])  # (M^-T n) for row vectors
                mlen = np.linalg.norm(moved, axis=1, keepdims=True)
                nrm = np.divide(moved * length, mlen, out=np.zeros_like(moved), where=mlen > 0)
            if np.linalg.det(m[:3, :3]) < 0:
                tri = tri[:, ::-1]
        parts.append((pos, nrm, col, tri))
    if not parts:
        raise ValueError(f"mesh file {path!r}: contains no triangles")

    any_colors = any(c is not None for _, _, c, _ in parts)
    do_merge = ext == ".stl" if merge_vertices is None else bool(merge_vertices)
    positions, normals, colors, triangles = [], [], [], []
    offset = 0
    for pos, nrm, col, tri in parts:
        if any_colors and col is None:
            col = np.ones((len(pos), 4))
        if do_merge:
            pos, nrm, col, tri = _merge_identical(pos, nrm, col, tri)
        if nrm is None:
            nrm = vertex_normals(pos, tri)
        positions.append(pos)
        normals.append(nrm)
        colors.append(col)
        triangles.append(tri + offset)
        offset += len(pos)
    positions = np.concatenate(positions)
    if not np.all(np.isfinite(positions)):
        raise ValueError(f"mesh file {path!r}: vertex positions contain NaN or infinity")
    if offset > _MAX_VERTICES:
        raise ValueError(f"mesh file {path!r}: {offset} vertices exceed the int32 index range")
    return _make(
        positions,
        np.concatenate(normals),
        np.concatenate(triangles),
        np.concatenate(colors) if any_colors else None,
    )
