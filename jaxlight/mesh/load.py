"""Mesh files (OBJ, PLY, STL, GLB, OFF) read through trimesh into a :class:`Mesh`, with the
file's normals and vertex colours where it has them."""

from __future__ import annotations

import io
import os

import numpy as np

from .. import limits
from ..files import read_regular_file
from .arrays import Mesh, _make, vertex_normals
from .headers import declared_counts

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


def load_mesh(path, merge_vertices: bool | None = None, *, within: str | None = None) -> Mesh:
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

    * Limits (:mod:`jaxlight.limits`): a regular file (a FIFO or a device is refused without
      blocking) of at most ``MESH_FILE_BYTES``, read once; at most ``MESH_VERTICES`` vertices
      and ``MESH_TRIANGLES`` triangles, checked from the file's header or line counts before
      trimesh parses it and again, over every instance of a geometry, before the arrays are
      concatenated. trimesh reads the bytes, never the path, so no other file (an OBJ's
      ``mtllib``, its textures) is opened. ``within``: a folder the opened file must lie in
      (:func:`jaxlight.files.read_regular_file`).

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` naming the file for an
    unsupported extension, an unreadable file, one over the limits or one with no triangles.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in MESH_EXTENSIONS:
        raise ValueError(
            f"mesh file {path!r}: unsupported extension {ext or '(none)'!r}; allowed: {', '.join(MESH_EXTENSIONS)}"
        )
    try:
        data = read_regular_file(path, limits.MESH_FILE_BYTES, what=f"mesh file {path!r}", within=within)
    except FileNotFoundError:
        raise FileNotFoundError(f"mesh file {path!r} does not exist") from None
    counts = declared_counts(data, ext)
    problem = counts and limits.mesh_budget_problem(*counts)
    if problem:
        raise ValueError(f"mesh file {path!r}: declares {problem}")
    import trimesh  # imported lazily: it is slow to import and only files need it

    try:
        scene = trimesh.load_scene(io.BytesIO(data), file_type=ext[1:], process=False)
    except Exception as e:  # trimesh raises anything from ValueError to IndexError
        why = " ".join(str(e).split())  # shortened: it may quote the file's contents
        why = why if len(why) <= 120 else why[:117] + "..."
        raise ValueError(f"mesh file {path!r}: cannot be read as {ext[1:].upper()}: {why}") from e
    del data

    instances = [(node, scene.geometry.get(scene.graph[node][1])) for node in scene.graph.nodes_geometry]
    instances = [(node, g) for node, g in instances if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    problem = limits.mesh_budget_problem(sum(len(g.vertices) for _, g in instances),
                                         sum(len(g.faces) for _, g in instances))
    if problem:
        raise ValueError(f"mesh file {path!r}: holds {problem}")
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
    return _make(
        positions,
        np.concatenate(normals),
        np.concatenate(triangles),
        np.concatenate(colors) if any_colors else None,
    )
