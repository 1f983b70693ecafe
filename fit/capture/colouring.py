"""The sparsity of the colour Jacobian, and a colouring that recovers it in a few JVPs.

With hard rasterization every pixel p shows one triangle ``t(p)`` (or none), and its colour
depends on the colours of that triangle's three vertices only (smooth or flat shading, per
vertex or per fragment). So the Jacobian ``J = d r / d C`` of the residuals with respect to
the per-vertex colours has at most 3 non-zeros per pixel and channel, at
``(p, T[t(p), k])``, k = 0, 1, 2, and channels do not mix (a vertex colour's channel feeds
only the same channel of the image).

Colour the vertices so that the three corners of every triangle differ (a proper colouring
of the mesh's edge graph, greedy, largest degree first: about 5-7 colours on a triangle
mesh). The JVP of the residuals along the indicator ``e_c`` of colour c is then, at pixel
p, exactly the entry of the one corner of ``t(p)`` that has colour c (Curtis, Powell and
Reid, 1974): K JVPs give every non-zero of J, which is stored as ``(rows, 3 corners, 3
channels)`` weights next to the ``(rows, 3)`` corner vertex ids. Nothing of size pixels x
vertices is ever formed.

The normal matrix ``J^T H J`` has the sparsity of the mesh: ``(J^T H J)[a, b] != 0`` only
for a = b or an edge (a, b). It is stored row by row in a fixed table (ELLPACK):
``neighbour_table`` lists each vertex itself (slot 0) and its neighbours, padded with the
vertex itself, and ``pair_slots`` gives, for each pixel's corner pair (k, l), the flat
index ``a * D + slot(a, b)`` into that table, so that one segment sum per linearisation
assembles the matrix.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Int

__all__ = ["vertex_colouring", "corner_vertices", "neighbour_table", "pair_slots"]


def vertex_colouring(triangles: Int[np.ndarray, "M 3"], num_vertices: int) -> Int[np.ndarray, " N"]:
    """A colour per vertex (0..K-1) such that the corners of every triangle differ (greedy,
    vertices in decreasing order of degree). Vertices in no triangle get colour 0."""
    t = np.asarray(triangles, np.int64).reshape(-1, 3)
    a = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    a = a[a[:, 0] != a[:, 1]]
    edges = np.unique(np.sort(a, axis=1), axis=0)
    both = np.concatenate([edges, edges[:, ::-1]])
    order = np.argsort(both[:, 0], kind="stable")
    nb = both[order, 1]
    start = np.searchsorted(both[order, 0], np.arange(num_vertices + 1))
    degree = np.diff(start)
    colour = np.full(num_vertices, -1, np.int64)
    for v in np.argsort(-degree, kind="stable"):
        used = colour[nb[start[v]:start[v + 1]]]
        free = np.ones(len(used) + 2, bool)
        free[used[(used >= 0) & (used < len(free))]] = False
        colour[v] = int(np.argmax(free))
    return np.maximum(colour, 0).astype(np.int32)


def corner_vertices(face_id: Int[np.ndarray, "*P"], triangles: Int[np.ndarray, "M 3"]) -> Int[np.ndarray, "*P 3"]:
    """The three vertex ids of each pixel's triangle (0 where ``face_id < 0``)."""
    t = np.asarray(triangles)
    f = np.asarray(face_id)
    return np.where((f >= 0)[..., None], t[np.maximum(f, 0)], 0).astype(np.int32)


def neighbour_table(triangles: Int[np.ndarray, "M 3"], num_vertices: int) -> Int[np.ndarray, "N D"]:
    """Each vertex (slot 0) and its edge neighbours, padded with the vertex itself."""
    t = np.asarray(triangles, np.int64).reshape(-1, 3)
    a = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    a = a[a[:, 0] != a[:, 1]]
    e = np.unique(np.concatenate([a, a[:, ::-1]]), axis=0)
    deg = np.bincount(e[:, 0], minlength=num_vertices)
    D = int(deg.max(initial=0)) + 1
    table = np.repeat(np.arange(num_vertices)[:, None], D, axis=1)
    start = np.concatenate([[0], np.cumsum(deg)])
    pos = np.arange(len(e)) - start[e[:, 0]]
    table[e[:, 0], 1 + pos] = e[:, 1]
    return table.astype(np.int32)


def pair_slots(corners: Int[np.ndarray, "*P 3"], table: Int[np.ndarray, "N D"]) -> Int[np.ndarray, "*P 3 3"]:
    """Flat index ``a * D + slot(a, b)`` for every corner pair (a = corner k, b = corner l)."""
    n, D = table.shape
    a = np.asarray(corners, np.int64)[..., :, None]
    b = np.asarray(corners, np.int64)[..., None, :]
    key = np.arange(n)[:, None] * n + table.astype(np.int64)  # (N, D), sorted per row? not needed
    flat = key.reshape(-1)
    order = np.argsort(flat, kind="stable")
    want = (a * n + b).reshape(-1)
    hit = order[np.searchsorted(flat[order], want)]  # the first slot holding (a, b)
    assert np.all(flat[hit] == want), "a corner pair that is not an edge of the mesh"
    return hit.reshape(np.broadcast_shapes(a.shape, b.shape)).astype(np.int32)
