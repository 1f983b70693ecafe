"""Soft rasterization (SoftRas / PyTorch3D): K nearest candidate faces per pixel, blended.

Conventions are PyTorch3D's (``RasterizationSettings`` / ``BlendParams``):

* distances are squared, in NDC units where the shorter image side spans [-1, 1]
  (one pixel = ``2 / min(H, W)``), negative inside the face;
* ``blur_radius`` is a threshold on that squared distance (the face's box grows by
  ``sqrt(blur_radius)``); by default ``blur_radius = log(1/1e-4 - 1) * sigma``, where the
  face's probability ``sigmoid(-d / sigma)`` has fallen to 1e-4;
* ``faces_per_pixel`` K nearest faces (by depth) are kept per pixel;
* blending is ``softmax_rgb_blend`` (see :func:`~jaxlight.raster.blend_soft`).

Scaling: candidates come from screen tiles exactly as in hard mode; there is no
pixels x faces array.  The selection (which K faces) is discrete and computed without
gradients; distances, barycentrics and depths of the K selected faces are then recomputed
differentiably per pixel (:mod:`~jaxlight.raster.soft_geometry`, with hand-written JVPs),
so gradients w.r.t. clip-space positions flow through them. That per-entry work runs over
chunks of ``CHUNK_ROWS`` pixels (:func:`~jaxlight.raster._common.chunked_rows`), so its
arrays stay in cache.
"""

from __future__ import annotations

import contextlib
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ._common import (Capacity, check_capacities, chunked_rows, face_flags, is_traced, materialize, norm_enum,
                      raise_on_overflow, split_points)
from .binning import (gather_classes, make_pairs, plan_from_counts, tile_counts, tile_grid, tile_ranges,
                      worst_case_plan)
from .fragments import RasterPlan, SoftFragments
from .setup import depth_plane
from .soft_geometry import (
    _ndc_per_px,
    _poly_area2,
    near_polygons,
    outline_distance,
    soft_barycentrics,
    soft_primitives,
)

CULL_MODES = ("FRONT", "BACK", "FRONT_AND_BACK")
FRONT_FACES = ("CCW", "CW")
SORT_NETWORK_MAX = 16  # candidates per tile sorted by a network of selects (16: 63 pairs)
CHUNK_ROWS = 4096  # pixels (rows of K entries) per chunk of the per-entry work (chunked_rows)


def default_blur_radius(sigma: float) -> float:
    """PyTorch3D's choice: the squared distance where ``sigmoid(-d/sigma)`` is 1e-4."""
    return math.log(1.0 / 1e-4 - 1.0) * sigma


def _soft_tiles(prims, plane, tiles, cand, ntx, ts, K, r2_px):
    """K nearest candidates (by window depth) within the blur radius, per tile pixel.

    Layout (T, F, P) with the tile's pixels contiguous and every polygon edge unrolled
    into its own arrays (structure of arrays: a trailing axis of 4 corners is an XLA:CPU
    cliff, see PERF_NOTES.md).
    """
    T, F = cand.shape
    valid = (cand >= 0) & prims["valid"][jnp.maximum(cand, 0)]
    c = jnp.maximum(cand, 0)
    i0 = ((tiles % ntx) * ts).astype(jnp.float32)
    j0 = ((tiles // ntx) * ts).astype(jnp.float32)
    p = jnp.arange(ts * ts, dtype=jnp.int32)
    di = (p % ts).astype(jnp.float32) + 0.5
    dj = (p // ts).astype(jnp.float32) + 0.5
    win = prims["win"][c]  # (T,F,4,3)
    orient = prims["orient"][c][..., None]  # (T,F,1)
    # corner coordinates relative to the tile origin, (T,F,1) each
    xs = [(win[:, :, k, 0] - i0[:, None])[..., None] for k in range(4)]
    ys = [(win[:, :, k, 1] - j0[:, None])[..., None] for k in range(4)]
    dmin = None
    inside = valid[..., None]
    for k in range(4):
        ax, ay, bx, by = xs[k], ys[k], xs[(k + 1) % 4], ys[(k + 1) % 4]
        ex, ey = bx - ax, by - ay
        ee = ex * ex + ey * ey
        inv = jnp.where(ee > 0, 1.0 / jnp.where(ee > 0, ee, 1.0), 0.0)
        dx, dy = di - ax, dj - ay  # (T,F,P)
        t = jnp.clip((dx * ex + dy * ey) * inv, 0.0, 1.0)
        qx, qy = dx - t * ex, dy - t * ey
        d2 = qx * qx + qy * qy
        dmin = d2 if dmin is None else jnp.minimum(dmin, d2)
        inside = inside & (orient * (ex * dy - ey * dx) >= 0)
    pl = {k: v[c] for k, v in plane.items()}
    zt = pl["z0"] + pl["zx"] * (i0[:, None] - pl["x0"]) + pl["zy"] * (j0[:, None] - pl["y0"])
    z = zt[..., None] + pl["zx"][..., None] * di + pl["zy"][..., None] * dj
    ok = valid[..., None] & (inside | (dmin < r2_px)) & (z >= 0) & (z <= 1)
    key = jnp.where(ok, -z, -jnp.inf)  # (T,F,P)
    if F <= K and F <= SORT_NETWORK_MAX:
        # every candidate is kept: sort them by a network of selects, since XLA:CPU runs
        # top_k with k = n as a general sort
        keys, ids = sort_candidates([key[:, j] for j in range(F)], [jnp.broadcast_to(cand[:, j, None], key.shape[::2])
                                                                      for j in range(F)])
        ids = [jnp.where(k > -jnp.inf, i, -1) for k, i in zip(keys, ids)]
        ids += [jnp.full(key.shape[::2], -1, cand.dtype)] * (K - F)
        return jnp.stack(ids, axis=-1)  # (T,P,K)
    key = jnp.swapaxes(key, 1, 2)  # (T,P,F) for top_k
    vals, slot = jax.lax.top_k(key, K)  # (T,P,K)
    ids = jnp.take_along_axis(cand[:, None, :], slot, axis=-1)
    return jnp.where(vals > -jnp.inf, ids, -1)


def _merge_sort_network(n: int) -> list[tuple[int, int]]:
    """Batcher's odd-even merge sort: the compare-exchange pairs (i, j), i < j, that sort n
    items (the network for the next power of two, without the pairs that reach past n: the
    missing items would sort last, so those pairs never exchange)."""
    size = 1 << max(n - 1, 0).bit_length()
    pairs, p = [], 1
    while p < size:
        k = p
        while k >= 1:
            for j in range(k % p, size - k, 2 * k):
                for i in range(min(k, size - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p):
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return [(a, b) for a, b in pairs if b < n]


def sort_candidates(keys: list, ids: list) -> tuple[list, list]:
    """The n items (keys[j], ids[j]) sorted by key, largest first, ties by position (as
    ``lax.top_k`` orders them), elementwise over the arrays: a sorting network of
    selects, which XLA fuses into a few loops."""
    keys, ids = list(keys), list(ids)
    pos = [jnp.full(jnp.shape(keys[0]), j, jnp.int32) for j in range(len(keys))]
    for a, b in _merge_sort_network(len(keys)):
        swap = (keys[b] > keys[a]) | ((keys[b] == keys[a]) & (pos[b] < pos[a]))
        for xs in (keys, ids, pos):
            xs[a], xs[b] = jnp.where(swap, xs[b], xs[a]), jnp.where(swap, xs[a], xs[b])
    return keys, ids


@functools.partial(jax.jit, static_argnums=(2, 3, 6))
def _count_soft(clip, triangles, width, height, blur_radius, flags, tile_size):
    prims = soft_primitives(
        jnp.asarray(clip, jnp.float32), triangles, width, height, blur_radius=blur_radius, face_flags=flags
    )
    ntx, nty = tile_grid(width, height, tile_size)
    tx0, ty0, nx, ny, cnt = tile_ranges(prims["imin"], prims["imax"], prims["jmin"], prims["jmax"], prims["valid"], tile_size)
    return tile_counts(tx0, ty0, nx, ny, ntx, nty), jnp.sum(cnt)


def _resolve_blur(sigma, blur_radius):
    """The blur radius (a traced value is fine: it never changes a static shape)."""
    if blur_radius is None:
        if sigma is None:
            raise ValueError("give sigma or blur_radius")
        blur_radius = math.log(1.0 / 1e-4 - 1.0) * sigma
    if not is_traced(blur_radius):
        blur_radius = float(blur_radius)
        if not blur_radius >= 0:
            raise ValueError(f"blur_radius must be >= 0, got {blur_radius}")
    return blur_radius


def plan_rasterize_soft(
    clip, triangles, width, height, *, sigma=1e-4, blur_radius=None, cull=None, front_face="CCW",
    tile_size: int = 8, margin: float = 1.0, min_faces_per_tile: int = 8,
) -> RasterPlan:
    """Measure a draw call for :func:`rasterize_soft` (boxes grown by the blur radius)."""
    if is_traced(clip, triangles):
        raise TypeError("plan_rasterize_soft needs concrete arrays; call it outside jax.jit")
    cull = norm_enum(cull, CULL_MODES, "cull", allow_none=True)
    front_face = norm_enum(front_face, FRONT_FACES, "front_face")
    blur_radius = _resolve_blur(sigma, blur_radius)
    with jax.ensure_compile_time_eval():  # concrete inputs are measured now, also inside a jit being traced
        counts, total = _count_soft(
            jnp.asarray(clip, jnp.float32), jnp.asarray(triangles, jnp.int32), width, height,
            jnp.asarray(blur_radius, jnp.float32), face_flags(cull, front_face), tile_size,
        )
        return plan_from_counts(
            np.asarray(counts), int(total), 0, tile_size, min_faces_per_tile=min_faces_per_tile, margin=margin
        )


def _capacities(plan: RasterPlan) -> tuple[Capacity, ...]:
    return (
        Capacity(plan.pair_capacity, "pair_capacity", "plan_rasterize_soft"),
        Capacity(0, "classes", "plan_rasterize_soft", "a tile has more candidate faces than its class's faces_per_tile"),
        Capacity(0, "classes", "plan_rasterize_soft", "more non-empty tiles than the classes' n_tiles add up to"),
    )


@functools.partial(jax.jit, static_argnums=(2, 3, 4, 7, 8, 9, 10))
def _soft_kernel(clip, triangles, width, height, K, blur_radius, flags, plan: RasterPlan, on_device: bool,
                 compact: bool, chunk_rows: int | None):
    clip = jnp.asarray(clip)
    if not jnp.issubdtype(clip.dtype, jnp.floating):
        clip = clip.astype(jnp.float32)
    ts = plan.tile_size
    ntx, nty = tile_grid(width, height, ts)
    ntiles = ntx * nty
    ndc = _ndc_per_px(width, height)
    r2_px = blur_radius / (ndc * ndc)
    prims = soft_primitives(
        jax.lax.stop_gradient(clip).astype(jnp.float32), triangles, width, height,
        blur_radius=blur_radius, face_flags=flags,
    )
    tx0, ty0, nx, ny, cnt = tile_ranges(prims["imin"], prims["imax"], prims["jmin"], prims["jmax"], prims["valid"], ts)
    counts = tile_counts(tx0, ty0, nx, ny, ntx, nty)
    sorted_prim, total = make_pairs(tx0, ty0, nx, cnt, ntx, ntiles, plan.pair_capacity)
    classes, excess, unassigned = gather_classes(counts, sorted_prim, plan.classes)
    plane = depth_plane(prims["win"])  # the same window-depth plane as hard mode's
    # read per tile candidate by gathers: computed once (see materialize)
    tables, plane = materialize(({k: prims[k] for k in ("win", "orient", "valid")}, plane))
    tile_parts, id_parts = [jnp.zeros((0,), jnp.int32)], [jnp.zeros((0, ts * ts, K), jnp.int32)]
    for tiles, cand in classes:
        # in independent parts, one per core, as in hard mode (XLA:CPU runs a fusion, and
        # the top-k custom call, on one thread)
        cuts = split_points(tiles.shape[0])
        for a, b in zip(cuts, cuts[1:]):
            tile_parts.append(tiles[a:b])
            id_parts.append(_soft_tiles(tables, plane, tiles[a:b], cand[a:b], ntx, ts, K, r2_px))
    # The compact layout: the pixels of the plan's tiles (each tile at most once), where a
    # candidate can be; the per-entry work below runs on these rows only.
    tiles = jnp.concatenate(tile_parts)
    p = jnp.arange(ts * ts, dtype=jnp.int32)
    col = (tiles % ntx)[:, None] * ts + p % ts  # (T, P) window x and y of each tile pixel
    yw = (tiles // ntx)[:, None] * ts + p // ts
    in_image = (col < width) & (yw < height)
    pixels = jnp.where(in_image, (height - 1 - yw) * width + col, height * width).reshape(-1)
    face_id = jnp.where(in_image[..., None], jnp.concatenate(id_parts), -1).reshape(-1, K)  # (Q, K)
    face_id, overflow = check_capacities(face_id, (total, excess, unassigned), _capacities(plan), on_device)

    # differentiable per (pixel, k) quantities of the selected faces (structure of arrays)
    pwin, _, _ = near_polygons(clip[triangles], width, height)  # (M,4,3)
    pwin = materialize(pwin)  # read by 8 gathers per (pixel, k)
    orient_f = materialize(jnp.sign(_poly_area2(jax.lax.stop_gradient(pwin))))
    # structure of arrays: one gather of a (N,) / (M,) column per scalar (and one scatter-add
    # of a (H,W,K) cotangent per scalar in the backward pass), because XLA:CPU handles a row
    # gather of a packed (M, 20) table, and its row scatter-add, poorly
    table = materialize([tuple(clip[:, c][triangles[:, k]] for c in range(4)) for k in range(3)])
    pcols = ([pwin[:, k, 0] for k in range(4)], [pwin[:, k, 1] for k in range(4)])

    def entries(face_id, col, yw):  # (rows, K) entries, (rows,) pixels
        pxs, pys = pcols
        f = jnp.maximum(face_id, 0)
        corners = [tuple(c[f] for c in corner) for corner in table]
        px = (col[:, None] + 0.5).astype(clip.dtype)  # window coordinates of the pixel centres
        py = (yw[:, None] + 0.5).astype(clip.dtype)
        xs = [x[f] - px for x in pxs]
        ys = [y[f] - py for y in pys]
        dist = outline_distance(xs, ys, orient_f[f]) * (ndc * ndc)
        bc, zw, wc = soft_barycentrics(corners, px, py, width, height)
        hit = face_id >= 0
        neg = -jnp.ones_like(dist)
        return ([jnp.where(hit, b, -1.0) for b in bc], jnp.where(hit, dist, neg), jnp.where(hit, wc, neg),
                jnp.where(hit & (wc > 0), zw, neg))

    # chunked, so that the entries' intermediates and cotangents stay in cache
    bc, dist, zbuf, depth = chunked_rows(entries, (face_id, col.reshape(-1), yw.reshape(-1)), chunk_rows)
    fragments = SoftFragments(
        face_id=face_id,
        bary=jnp.stack(bc, axis=-1),
        dist=dist,
        zbuf=zbuf,
        depth=depth,
        triangles=triangles,
        pixels=pixels,
        image_shape=(height, width),
    )
    return (fragments if compact else fragments.dense()), overflow


def rasterize_soft(
    clip: Float[Array, "N 4"],
    triangles: Int[Array, "M 3"],
    width: int,
    height: int,
    *,
    sigma: float = 1e-4,
    blur_radius: float | None = None,
    faces_per_pixel: int = 8,
    cull=None,
    front_face="CCW",
    tile_size: int = 8,
    plan: RasterPlan | None = None,
    compact: bool = False,
) -> SoftFragments:
    """The ``faces_per_pixel`` nearest faces within ``blur_radius`` of every pixel centre.

    A face is a candidate at a pixel when the pixel centre is inside its (near-clipped)
    window-space outline or its squared NDC distance to it is below ``blur_radius``
    (default from ``sigma``, see :func:`default_blur_radius`), and its depth plane there is
    within [0, 1].  Candidates are ordered by window depth, nearest first.  ``cull`` and
    ``front_face`` as in :func:`~jaxlight.raster.rasterize`.  Static: sizes, K, blur
    radius, plan.  See :class:`SoftFragments` for the outputs; ``compact=True`` returns
    them in the compact layout (the pixels of the tiles a candidate can reach, the rest not
    computed), which :func:`~jaxlight.render` uses.
    """
    cull = norm_enum(cull, CULL_MODES, "cull", allow_none=True)
    front_face = norm_enum(front_face, FRONT_FACES, "front_face")
    blur_radius = _resolve_blur(sigma, blur_radius)
    K = int(faces_per_pixel)
    if K < 1:
        raise ValueError(f"faces_per_pixel must be >= 1, got {faces_per_pixel}")
    if plan is None and is_traced(clip, triangles, blur_radius):
        plan = worst_case_plan(int(jnp.shape(triangles)[0]), width, height, tile_size, 0,
                               "jaxlight.raster.plan_rasterize_soft")
    if plan is None:
        plan = plan_rasterize_soft(
            clip, triangles, width, height, blur_radius=blur_radius, cull=cull,
            front_face=front_face, tile_size=tile_size,
        )
    traced = is_traced(clip, triangles, blur_radius)  # eager: checked on the host (see rasterize)
    # concrete inputs are rasterized now, also inside a jit being traced (their result is its constant)
    with contextlib.nullcontext() if traced else jax.ensure_compile_time_eval():
        fragments, overflow = _soft_kernel(
            jnp.asarray(clip), jnp.asarray(triangles, jnp.int32), int(width), int(height), K,
            jnp.asarray(blur_radius, jnp.float32), face_flags(cull, front_face), plan, traced, bool(compact),
            CHUNK_ROWS,
        )
        if not traced:
            raise_on_overflow(overflow, _capacities(plan))
    return fragments
