"""Screen-space binning with static shapes: (tile, primitive) pairs, sorted by tile.

Given each primitive's inclusive pixel bounding box, every primitive emits one pair per
tile its box touches (``pair_capacity`` static).  Pairs are made in primitive order and
stably sorted by tile, so each tile's candidates are contiguous and in submission order.
Tiles are ranked by candidate count (fullest first) and dealt out to the plan's classes:
class ``c`` evaluates ``n_tiles_c`` tiles with room for ``faces_per_tile_c`` candidates
each, so a few crowded tiles do not make every tile pay for the worst one.

Nothing is ever dropped silently: :func:`bin_primitives` reports every capacity it needs and
the kernels turn an overflow into an error that names the plan field to raise.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .fragments import RasterPlan


def tile_grid(width: int, height: int, tile_size: int) -> tuple[int, int]:
    return -(-width // tile_size), -(-height // tile_size)


def tile_ranges(imin, imax, jmin, jmax, valid, tile_size):
    """Tile index ranges of each primitive's box and its pair count (0 if invalid/empty)."""
    ok = valid & (imin <= imax) & (jmin <= jmax)
    tx0, tx1 = imin // tile_size, imax // tile_size
    ty0, ty1 = jmin // tile_size, jmax // tile_size
    nx = jnp.where(ok, tx1 - tx0 + 1, 0)
    ny = jnp.where(ok, ty1 - ty0 + 1, 0)
    return tx0, ty0, nx, ny, nx * ny


def tile_counts(tx0, ty0, nx, ny, ntx, nty):
    """Candidates per tile (flattened ``ty * ntx + tx``) by a 2-D difference array: O(P + tiles)."""
    ok = (nx > 0).astype(jnp.int32)
    d = jnp.zeros((nty + 1, ntx + 1), jnp.int32)
    tx1, ty1 = tx0 + nx, ty0 + ny
    tx0c, ty0c = jnp.where(ok > 0, tx0, 0), jnp.where(ok > 0, ty0, 0)
    tx1c, ty1c = jnp.where(ok > 0, tx1, 0), jnp.where(ok > 0, ty1, 0)
    d = d.at[ty0c, tx0c].add(ok).at[ty0c, tx1c].add(-ok).at[ty1c, tx0c].add(-ok).at[ty1c, tx1c].add(ok)
    c = jnp.cumsum(jnp.cumsum(d, axis=0), axis=1)
    return c[:nty, :ntx].reshape(-1)


def stable_argsort(keys, key_bound: int):
    """``jnp.argsort(keys, stable=True)`` for int32 keys in ``[0, key_bound]``.

    Where a key and an index fit in 31 bits together, this sorts the one int32 array
    ``key << b | index`` (unique values, so the order is stable by construction) and keeps
    the low bits: XLA:CPU sorts a single int32 array much faster than a key and a payload.
    Otherwise it is jnp.argsort.
    """
    n = keys.shape[0]
    b = max(1, (n - 1).bit_length())
    if int(key_bound).bit_length() + b <= 31:
        packed = jax.lax.sort((keys.astype(jnp.int32) << b) | jnp.arange(n, dtype=jnp.int32))
        return packed & ((1 << b) - 1)
    return jnp.argsort(keys, stable=True).astype(jnp.int32)


def make_pairs(tx0, ty0, nx, cnt, ntx, ntiles, pair_capacity):
    """All (tile, primitive) pairs in primitive order, padded to ``pair_capacity``.

    Returns the primitives sorted by tile (stable) and the total number of pairs.
    """
    ends = jnp.cumsum(cnt)
    total = ends[-1] if cnt.shape[0] else jnp.int32(0)
    starts = ends - cnt
    q = jnp.arange(pair_capacity, dtype=jnp.int32)
    # the primitive of pair q: the last one that starts at or before q (each primitive with
    # pairs marks its first slot; a running max fills the rest: a binary search would loop
    # over all pairs once per step on XLA:CPU)
    first = jnp.where(cnt > 0, starts, pair_capacity)
    marks = jnp.zeros((pair_capacity,), jnp.int32).at[first].max(
        jnp.arange(cnt.shape[0], dtype=jnp.int32), mode="drop")
    prim = jax.lax.cummax(marks)
    local = q - starts[prim]
    nxp = jnp.maximum(nx[prim], 1)
    tx = tx0[prim] + local % nxp
    ty = ty0[prim] + local // nxp
    key = jnp.where(q < total, ty * ntx + tx, ntiles)
    return prim[stable_argsort(key, ntiles)], total


def gather_classes(counts, sorted_prim, classes):
    """Deal the tiles, fullest first, to the plan's classes.

    Returns, per class, ``(tile_ids (T,), candidates (T, F) primitive ids or -1)``, and the
    overflow diagnostics: the largest count that did not fit its class
    (``worst_excess``) and the number of non-empty tiles that got no class.
    """
    ntiles = counts.shape[0]
    cap = sorted_prim.shape[0]  # fullest first; a count above it is an overflow, reported apart
    order = stable_argsort(cap - jnp.clip(counts, 0, cap), cap)
    starts = jnp.cumsum(counts) - counts
    out = []
    rank = 0
    excess = jnp.int32(0)
    for f, t in classes:
        t = min(t, ntiles - rank)
        if t <= 0:
            break
        tiles = order[rank : rank + t]
        c = counts[tiles]
        s = jnp.arange(f, dtype=jnp.int32)
        idx = starts[tiles][:, None] + s[None, :]
        idx = jnp.minimum(idx, sorted_prim.shape[0] - 1)
        cand = jnp.where(s[None, :] < c[:, None], sorted_prim[idx], -1)
        excess = jnp.maximum(excess, jnp.max(c) - f)
        out.append((tiles, cand))
        rank += t
    if rank < ntiles:
        unassigned = jnp.sum((counts[order[rank:]] > 0).astype(jnp.int32))
    else:
        unassigned = jnp.int32(0)
    return out, excess, unassigned


def _pow2(n: int) -> int:
    return 1 if n <= 1 else 1 << (int(n) - 1).bit_length()


def _tile_count(n: int) -> int:
    """A class's tile count: n rounded up to a power of two, and above 64 to a quarter
    octave (1, 1.25, 1.5 or 1.75 times a power of two): few distinct static shapes, and at
    most 25% of a class's tiles empty instead of 50% (20k faces at 512²: the plan's 2580
    tiles became 2388, for 2360 with candidates)."""
    if n <= 64:
        return _pow2(n)
    p = _pow2(n) // 2
    return next(p * m // 4 for m in (5, 6, 7, 8) if n <= p * m // 4)


def plan_from_counts(
    counts: np.ndarray,
    total_pairs: int,
    n_clipped: int,
    tile_size: int,
    *,
    min_faces_per_tile: int = 8,
    margin: float = 1.0,
) -> RasterPlan:
    """Smallest plan that holds the measured counts (times ``margin``): power-of-two
    capacities and faces per tile, tile counts by :func:`_tile_count`."""
    counts = np.asarray(counts).reshape(-1)
    ntiles = counts.shape[0]
    nz = np.sort(counts[counts > 0])[::-1]
    need = np.maximum(
        min_faces_per_tile,
        np.array([_pow2(int(math.ceil(c * margin))) for c in nz], dtype=np.int64),
    ) if nz.size else np.zeros(0, np.int64)
    classes = []
    rank = 0
    n_need = int(min(ntiles, math.ceil(nz.size * margin))) if nz.size else 0
    for f in sorted(set(need.tolist()), reverse=True):
        # tiles whose need is >= f and not yet covered
        covered_up_to = int(np.sum(need >= f))
        extra = covered_up_to - rank
        if f == need.min():
            extra = max(extra, n_need - rank)
        if extra <= 0:
            continue
        t = min(_tile_count(extra), ntiles - rank)
        classes.append((int(f), int(t)))
        rank += t
        if rank >= ntiles:
            break
    pairs = _pow2(max(1, int(math.ceil(total_pairs * margin))))
    clip = 0 if n_clipped == 0 else _pow2(int(math.ceil(n_clipped * margin)))
    return RasterPlan(tile_size=tile_size, pair_capacity=pairs, clip_capacity=clip, classes=tuple(classes))


# a plan sized from shapes alone evaluates every primitive against every pixel of every tile
WORST_CASE_PAIRS = 1 << 25


def worst_case_plan(n_primitives: int, width: int, height: int, tile_size: int, clip_capacity: int,
                    planner: str) -> RasterPlan:
    """A plan that holds any geometry of these shapes: every primitive in every tile (for
    traced geometry, which cannot be measured). Refused with a clear error when it would
    evaluate more than ``WORST_CASE_PAIRS`` (pixel, primitive) pairs."""
    ntx, nty = tile_grid(width, height, tile_size)
    tiles = ntx * nty
    per_tile = _pow2(n_primitives)
    pairs = tiles * tile_size * tile_size * per_tile
    if pairs > WORST_CASE_PAIRS:
        from ._common import CapacityError

        raise CapacityError(
            f"the geometry is traced (inside jax.jit, jax.grad or jax.vmap) and no plan was given: a plan "
            f"sized from the shapes alone ({n_primitives} primitives in each of {tiles} tiles of "
            f"{width}x{height} pixels) would evaluate {pairs:.3g} pixel-primitive pairs (allowed: at most "
            f"{WORST_CASE_PAIRS:.3g}); pass plan=... measured outside the transformation with {planner} "
            "(or jaxlight.plan_scene(scene, mode, margin=1.5) for render)")
    return RasterPlan(tile_size=tile_size, pair_capacity=_pow2(n_primitives * tiles), clip_capacity=clip_capacity,
                      classes=((per_tile, tiles),))
