"""Hard rasterization: OpenGL's coverage, depth test LESS, one fragment per pixel."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .. import program_cache

from ._common import (
    bary_soa,
    Capacity,
    materialize,
    check_capacities,
    raise_on_overflow,
    split_points,
    face_flags,
    gather_corners,
    zw_soa,
    is_traced,
    norm_enum,
    pixel_centres,
    tiles_to_image,
)
from .binning import (gather_classes, make_pairs, plan_from_counts, tile_counts, tile_grid, tile_ranges,
                      worst_case_plan)
from .fragments import Fragments, RasterPlan
from .host_plan import count_tiles as count_tiles_on_host
from .setup import N_SUB, clip_masks, depth_plane, edge_setup, edge_thresholds, hard_primitives

CULL_MODES = ("FRONT", "BACK", "FRONT_AND_BACK")
FRONT_FACES = ("CCW", "CW")
_BIG = np.int32(2**31 - 1)


def _norm_args(cull, front_face):
    cull = norm_enum(cull, CULL_MODES, "cull", allow_none=True)
    front_face = norm_enum(front_face, FRONT_FACES, "front_face")
    return cull, front_face


def _check_inputs(clip, triangles, width, height):
    if clip.ndim != 2 or clip.shape[-1] != 4:
        raise ValueError(f"clip must be (N, 4) clip-space positions, got shape {clip.shape}")
    if triangles.ndim != 2 or triangles.shape[-1] != 3:
        raise ValueError(f"triangles must be (M, 3) vertex indices, got shape {triangles.shape}")
    if triangles.shape[0] == 0:
        raise ValueError("triangles is empty")
    for n, v in (("width", width), ("height", height)):
        if not isinstance(v, (int, np.integer)) or not 1 <= v <= 16384:
            raise ValueError(f"{n} must be an int in [1, 16384], got {v!r}")


# --------------------------------------------------------------------------- planning
@jax.jit
def _count_clipped(clip, triangles):
    m = clip_masks(jnp.asarray(clip, jnp.float32))[triangles]
    u = m[:, 0] | m[:, 1] | m[:, 2]
    i = m[:, 0] & m[:, 1] & m[:, 2]
    return jnp.sum(((u != 0) & (i == 0)).astype(jnp.int32))


@functools.partial(jax.jit, static_argnums=(2, 3, 5, 6))
def _count_tiles(clip, triangles, width, height, flags, tile_size, clip_capacity):
    prims = hard_primitives(clip, triangles, width, height, clip_capacity=clip_capacity, face_flags=flags)
    ntx, nty = tile_grid(width, height, tile_size)
    tx0, ty0, nx, ny, cnt = tile_ranges(
        prims["imin"], prims["imax"], prims["jmin"], prims["jmax"], prims["valid"], tile_size
    )
    return tile_counts(tx0, ty0, nx, ny, ntx, nty), jnp.sum(cnt), prims["n_clipped"]


def plan_rasterize(
    clip: Float[Array, "N 4"],
    triangles: Int[Array, "M 3"],
    width: int,
    height: int,
    *,
    cull=None,
    front_face="CCW",
    tile_size: int = 8,
    margin: float = 1.0,
    min_faces_per_tile: int = 8,
) -> RasterPlan:
    """Measure a draw call and return a :class:`RasterPlan` that holds it (power-of-two capacities).

    Runs two cheap counting passes (faces to clip; candidates per tile) and brings the
    counts to the host, so it needs concrete arrays: call it outside ``jit`` and pass the
    plan to :func:`rasterize` inside.  ``margin > 1`` leaves room for geometry that moves
    (e.g. while fitting).
    """
    if is_traced(clip, triangles):
        raise TypeError(
            "plan_rasterize needs concrete arrays (it measures the geometry); call it outside "
            "jax.jit and pass plan=... to rasterize"
        )
    with jax.ensure_compile_time_eval():  # concrete inputs are measured now, also inside a jit being traced
        cull, front_face = _norm_args(cull, front_face)
        clip = jnp.asarray(clip, jnp.float32)
        triangles = jnp.asarray(triangles, jnp.int32)
        _check_inputs(clip, triangles, width, height)
        # without faces to clip, the counts are bounded on the host: no counting program to compile
        host = count_tiles_on_host(clip, triangles, width, height, tile_size, cull_front=cull in ("FRONT", "FRONT_AND_BACK"),
                                   cull_back=cull in ("BACK", "FRONT_AND_BACK"), ccw_front=front_face == "CCW")
        if host is not None:
            counts, total = host
            return plan_from_counts(counts, total, 0, tile_size, min_faces_per_tile=min_faces_per_tile, margin=margin)
        n_clip = int(_count_clipped(clip, triangles))
        ccap = 0 if n_clip == 0 else 1 << max(0, int(np.ceil(n_clip * margin)) - 1).bit_length()
        flags = face_flags(cull, front_face)
        counts, total, _ = _count_tiles(clip, triangles, width, height, flags, tile_size, ccap)
        return plan_from_counts(
            np.asarray(counts), int(total), n_clip, tile_size,
            min_faces_per_tile=min_faces_per_tile, margin=margin,
        )


# --------------------------------------------------------------------------- kernel
def _float_array(x):
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.float32)


def _hard_tiles(prims, edges, plane, tiles, cand, ntx, ts, depth_test):
    """The nearest covering primitive of every pixel of ``tiles`` (T,) given candidates
    (T, F), as ``2 face + front`` (-1 where none covers the pixel).

    Depth test LESS keeps the nearest fragment and, among equally near ones, the first
    submitted face; without it the last submitted covering face wins. The face and its
    facing come out of one integer min (or max) over the candidates, which XLA:CPU runs
    faster than an argmin and a gather of the winner. (The sub-triangles of one clipped face
    share its winding, so the facing bit never decides between them.)
    """
    valid = cand >= 0
    c = jnp.maximum(cand, 0)
    i0 = (tiles % ntx) * ts
    j0 = (tiles // ntx) * ts
    e = {k: v[c] for k, v in edges.items()}  # (T,F,3)
    thr = edge_thresholds(e, i0[:, None], j0[:, None])  # (T,F,3)
    p = jnp.arange(ts * ts, dtype=jnp.int32)
    di, dj = p % ts, p // ts  # pixel offsets inside the tile (window orientation)
    inside = valid[..., None] & (prims["valid"][c])[..., None]
    for k in range(3):
        s = (-e["dy"][..., k, None]) * di + e["dx"][..., k, None] * dj
        inside = inside & (s > thr[..., k, None])
    key = (2 * prims["face"][c] + prims["front"][c].astype(jnp.int32))[..., None]  # (T,F,1)
    if not depth_test:
        return jnp.max(jnp.where(inside, key, -1), axis=1)
    pl = {k: v[c] for k, v in plane.items()}
    zt = (
        pl["z0"]
        + pl["zx"] * ((i0[:, None] + 0.5) - pl["x0"])
        + pl["zy"] * ((j0[:, None] + 0.5) - pl["y0"])
    )
    z = zt[..., None] + pl["zx"][..., None] * di.astype(jnp.float32) + pl["zy"][..., None] * dj.astype(jnp.float32)
    inside = inside & (z < 1.0)  # LESS against the cleared depth 1
    zm = jnp.where(inside, z, jnp.inf)
    zmin = jnp.min(zm, axis=1, keepdims=True)
    nearest = jnp.min(jnp.where(inside & (zm == zmin), key, _BIG), axis=1)
    return jnp.where(nearest == _BIG, -1, nearest)


def _capacities(plan: RasterPlan) -> tuple[Capacity, ...]:
    return (
        Capacity(plan.pair_capacity, "pair_capacity", "plan_rasterize"),
        Capacity(0, "classes", "plan_rasterize", "a tile has more candidate primitives than its class's faces_per_tile"),
        Capacity(0, "classes", "plan_rasterize", "more non-empty tiles than the classes' n_tiles add up to"),
        Capacity(plan.clip_capacity, "clip_capacity", "plan_rasterize"),
    )


@functools.partial(jax.jit, static_argnums=(2, 3, 5, 6, 7))
def _rasterize_kernel(clip, triangles, width, height, flags, depth_test, plan: RasterPlan, on_device: bool):
    clip = _float_array(clip)  # the differentiable path keeps the caller's precision
    triangles = jnp.asarray(triangles, jnp.int32)
    ts = plan.tile_size
    ntx, nty = tile_grid(width, height, ts)
    ntiles = ntx * nty
    prims = hard_primitives(
        jax.lax.stop_gradient(clip).astype(jnp.float32), triangles, width, height,
        clip_capacity=plan.clip_capacity, face_flags=flags,
    )
    tx0, ty0, nx, ny, cnt = tile_ranges(
        prims["imin"], prims["imax"], prims["jmin"], prims["jmax"], prims["valid"], ts
    )
    counts = tile_counts(tx0, ty0, nx, ny, ntx, nty)
    sorted_prim, total = make_pairs(tx0, ty0, nx, cnt, ntx, ntiles, plan.pair_capacity)
    classes, excess, unassigned = gather_classes(counts, sorted_prim, plan.classes)
    edges = edge_setup(prims["X"], prims["Y"])
    plane = depth_plane(prims["win"])
    # read per tile candidate and per pixel by gathers: computed once (see materialize)
    n_clipped = prims["n_clipped"]
    prims, edges, plane = materialize(({k: prims[k] for k in ("face", "valid", "front")}, edges, plane))

    winner = jnp.full((ntiles, ts * ts), -1, jnp.int32)
    for tiles, cand in classes:
        # in independent parts, one per core (XLA:CPU runs one fusion on one thread)
        cuts = split_points(tiles.shape[0])
        for a, b in zip(cuts, cuts[1:]):
            w = _hard_tiles(prims, edges, plane, tiles[a:b], cand[a:b], ntx, ts, depth_test)
            winner = winner.at[tiles[a:b]].set(w)
    prim_img = tiles_to_image(winner, ntx, nty, ts, width, height)  # 2 face + front, or -1

    prim_img, overflow = check_capacities(
        prim_img, (total, excess, unassigned, n_clipped), _capacities(plan), on_device)

    hit = prim_img >= 0
    face_id = jnp.where(hit, prim_img >> 1, -1)
    front = hit & ((prim_img & 1) == 1)
    corners = gather_corners(clip, triangles, face_id)  # differentiable
    px, py = pixel_centres(width, height)
    b, ok = bary_soa(corners, px.astype(clip.dtype), py.astype(clip.dtype), width, height)
    z, _ = zw_soa(corners, b)
    bary = jnp.where(hit[..., None], jnp.stack(b, axis=-1), 0.0)
    depth = jnp.where(hit, z, 1.0)
    return Fragments(face_id=face_id, bary=bary, depth=depth, front_facing=front, triangles=triangles), overflow


def rasterize(
    clip: Float[Array, "N 4"],
    triangles: Int[Array, "M 3"],
    width: int,
    height: int,
    *,
    cull=None,
    front_face="CCW",
    depth_test: bool = True,
    tile_size: int = 8,
    plan: RasterPlan | None = None,
) -> Fragments:
    """Rasterize triangles exactly as OpenGL (Mesa llvmpipe) covers pixels.

    Args:
        clip: clip-space vertex positions ``(x, y, z, w)`` (after modelview and projection).
        triangles: ``(M, 3)`` vertex indices, GL_TRIANGLES submission order.
        width, height: viewport = framebuffer size in pixels (static).
        cull: None (GL_CULL_FACE disabled), "FRONT", "BACK" or "FRONT_AND_BACK".
        front_face: "CCW" (default) or "CW": the winding that is front-facing in window
            space (y up).
        depth_test: True: LESS against a buffer cleared to 1, ties keep the first submitted
            face; False: the last submitted covering face wins.
        tile_size: binning tile in pixels (ignored when ``plan`` is given).
        plan: static capacities; measured with :func:`plan_rasterize` when omitted and the
            inputs are concrete, sized from the shapes alone when they are traced (every
            primitive in every tile: fine for small inputs; pass a measured plan for large ones).

    Viewport: ``x_w = (x/w + 1) W/2``, ``y_w = (y/w + 1) H/2``, ``z_w = (z/w + 1)/2``; pixel
    centres at half-integers; output row 0 is the top row (window y = H - 1/2).  Coverage,
    clipping and culling follow Mesa bit for bit (see :mod:`jaxlight.raster.setup`).
    Triangles crossing the near plane (even with ``w <= 0`` corners) are clipped; fragments
    keep barycentrics w.r.t. the original corners.

    Gradients flow to ``clip`` through ``bary`` and ``depth`` only (visibility is discrete).
    """
    cull, front_face = _norm_args(cull, front_face)
    if plan is None:
        if is_traced(clip, triangles):
            m = int(jnp.shape(triangles)[0])  # any face may need clipping: N_SUB fan triangles each
            plan = worst_case_plan(m * (1 + N_SUB), width, height, tile_size, m, "jaxlight.raster.plan_rasterize")
        else:
            plan = plan_rasterize(clip, triangles, width, height, cull=cull, front_face=front_face,
                                  tile_size=tile_size)
    flags = face_flags(cull, front_face)
    traced = is_traced(clip, triangles)
    if traced:  # the capacities are checked on the device (a host callback)
        clip = jnp.asarray(clip)
        triangles = jnp.asarray(triangles, jnp.int32)
        _check_inputs(clip, triangles, width, height)
        fragments, _ = _rasterize_kernel(clip, triangles, int(width), int(height), flags, bool(depth_test), plan, True)
        return fragments
    # Called eagerly, the capacities are checked here on the host, so the compiled kernel has
    # no host callback and goes to JAX's persistent compilation cache (and the program cache).
    # concrete inputs are rasterized now, also inside a jit being traced (their result is its constant)
    with jax.ensure_compile_time_eval():
        clip = clip if isinstance(clip, jax.Array) else np.asarray(clip)
        triangles = triangles.astype(jnp.int32) if isinstance(triangles, jax.Array) else np.asarray(triangles, np.int32)
        _check_inputs(clip, triangles, width, height)
        face_id, bary, depth, front, tris, overflow = program_cache.call(
            "rasterize", _kernel_program, (int(width), int(height), bool(depth_test), plan), clip, triangles, flags)
        raise_on_overflow(overflow, _capacities(plan))
    return Fragments(face_id=face_id, bary=bary, depth=depth, front_facing=front, triangles=tris)


def _kernel_program(static, clip, triangles, flags):
    """:func:`_rasterize_kernel` as a program of :mod:`jaxlight.program_cache` (flat outputs)."""
    width, height, depth_test, plan = static
    fr, overflow = _rasterize_kernel(clip, triangles, width, height, flags, depth_test, plan, False)
    return fr.face_id, fr.bary, fr.depth, fr.front_facing, fr.triangles, overflow
