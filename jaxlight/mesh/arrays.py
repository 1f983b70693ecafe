"""A triangle mesh as numpy arrays (:class:`Mesh`) and its area-weighted vertex normals.

A :class:`Mesh` is a ``NamedTuple`` of numpy arrays (the JAX side converts them):

* ``positions``  ``(N, 3)`` float32, object-space vertex positions
* ``normals``    ``(N, 3)`` float32, per-vertex normals (used as given by the lighting)
* ``triangles``  ``(M, 3)`` int32, vertex indices, counter-clockwise seen from outside
* ``colors``     ``(N, 4)`` float32 RGBA in [0, 1], or ``None`` (then ``current_color`` applies)
"""

from __future__ import annotations

import typing

import numpy as np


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


_MAX_VERTICES = 2**31 - 1  # the int32 index range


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
