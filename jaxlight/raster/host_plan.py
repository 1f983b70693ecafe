"""The hard rasterizer's counting pass on the host (NumPy), for draw calls that need no
clipping: the common case, measured without compiling a counting program.

:func:`jaxlight.raster.plan_rasterize` needs, per screen tile, how many primitives' pixel
boxes touch it. The device pass (``hard._count_tiles``) computes them exactly, but it is a
program of its own to compile (seconds on a 2-core CPU, for every new mesh size). Here the
same counts are bounded from above in float64: each face's window corners snapped to the
1/256 grid with one sub-pixel of slack on each side (the device computes them in float32
with fused multiply-adds), its facing decided only where the sign of its snapped area is
certain (an undecided face is counted, culled or not). Counts that are at least the
device's everywhere give a plan that holds the draw call (``plan_from_counts`` sorts them:
an elementwise upper bound stays one after sorting); the kernel still checks every capacity.

Faces that need clipping make fan triangles whose boxes this does not bound tightly:
:func:`count_tiles` returns None when there is one, and the device pass counts.
"""

from __future__ import annotations

import numpy as np

from .setup import SUBPIXEL

__all__ = ["count_tiles"]


def _outcodes(clip32: np.ndarray) -> np.ndarray:
    """``setup.clip_masks`` in float32 (each plane distance is one IEEE add, as on the device)."""
    x, y, z, w = clip32.T
    planes = (w - x, x + w, w - y, y + w, z + w, w - z)
    bits = np.zeros(len(clip32), np.int32)
    for i, d in enumerate(planes):
        bits |= (d < 0).astype(np.int32) << i
    return bits


def count_tiles(clip, triangles, width: int, height: int, tile_size: int, *, cull_front: bool,
                cull_back: bool, ccw_front: bool) -> tuple[np.ndarray, int] | None:
    """Upper bounds of the candidates per tile (flattened ``ty * ntx + tx``) and their
    total, or None when a face needs clipping (see the module docstring)."""
    clip32 = np.asarray(clip, np.float32)
    tri = np.asarray(triangles, np.int64).reshape(-1, 3)
    codes = _outcodes(clip32)[tri]
    union = codes[:, 0] | codes[:, 1] | codes[:, 2]
    inter = codes[:, 0] & codes[:, 1] & codes[:, 2]
    if ((union != 0) & (inter == 0)).any():
        return None
    drawn = union == 0  # inside the view volume (the rest is rejected whole)

    c = clip32.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_w = 1.0 / c[:, 3]
        xw = (c[:, 0] * inv_w) * (width / 2) + width / 2
        yw = (c[:, 1] * inv_w) * (height / 2) + height / 2
    X, Y = xw[tri], yw[tri]  # (M, 3)
    finite = np.isfinite(X).all(axis=1) & np.isfinite(Y).all(axis=1)
    drawn &= finite  # not finite on the device either: never drawn
    Xs = np.round(np.where(finite[:, None], X - 0.5, 0.0) * SUBPIXEL)
    Ys = np.round(np.where(finite[:, None], Y - 0.5, 0.0) * SUBPIXEL)

    # the snapped area's sign, where one sub-pixel per coordinate cannot change it
    a, b = Xs[:, 1] - Xs[:, 0], Ys[:, 2] - Ys[:, 0]
    cc, d = Xs[:, 2] - Xs[:, 0], Ys[:, 1] - Ys[:, 0]
    det = a * b - cc * d
    slack = 2 * (np.abs(a) + np.abs(b) + np.abs(cc) + np.abs(d)) + 8
    certain = np.abs(det) > slack
    ccw = det > 0
    front = ccw == ccw_front
    culled = (cull_front & cull_back) | (certain & ((cull_front & front) | (cull_back & ~front)))
    drawn &= ~culled  # (a zero snapped area here may be a sliver on the device: counted)
    # a repeated corner is a zero area on the device too, exactly (it is never drawn)
    drawn &= (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])

    lo_x, hi_x = Xs.min(axis=1) - 1, Xs.max(axis=1) + 1
    lo_y, hi_y = Ys.min(axis=1) - 1, Ys.max(axis=1) + 1
    imin = np.maximum(np.ceil(lo_x / SUBPIXEL), 0).astype(np.int64)
    imax = np.minimum(np.floor(hi_x / SUBPIXEL), width - 1).astype(np.int64)
    jmin = np.maximum(np.ceil(lo_y / SUBPIXEL), 0).astype(np.int64)
    jmax = np.minimum(np.floor(hi_y / SUBPIXEL), height - 1).astype(np.int64)
    drawn &= (imin <= imax) & (jmin <= jmax)

    ntx, nty = -(-width // tile_size), -(-height // tile_size)
    tx0, tx1 = imin[drawn] // tile_size, imax[drawn] // tile_size + 1
    ty0, ty1 = jmin[drawn] // tile_size, jmax[drawn] // tile_size + 1
    diff = np.zeros((nty + 1, ntx + 1), np.int64)  # a 2-D difference array, as binning.tile_counts
    np.add.at(diff, (ty0, tx0), 1)
    np.add.at(diff, (ty0, tx1), -1)
    np.add.at(diff, (ty1, tx0), -1)
    np.add.at(diff, (ty1, tx1), 1)
    counts = np.cumsum(np.cumsum(diff, axis=0), axis=1)[:nty, :ntx].reshape(-1)
    total = int(((tx1 - tx0) * (ty1 - ty0)).sum())
    return counts, total
