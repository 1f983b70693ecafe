"""Binning: equal to the dense evaluation, and overflow never drops a face."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import jax.numpy as jnp

from jaxlight.raster import CapacityError, RasterPlan, plan_rasterize, plan_rasterize_soft, rasterize, rasterize_soft
from jaxlight.raster.binning import make_pairs, plan_from_counts, stable_argsort

from .test_raster import pad_scene, random_scene, ref_rasterize

W = H = 32


def _scene(seed=11, kind="viewport"):
    return pad_scene(*random_scene(np.random.default_rng(seed), kind, W, H, M=40))


@pytest.mark.slow
def test_binned_hard_equals_dense():
    clip, tris = _scene()
    dense = RasterPlan(tile_size=32, pair_capacity=512, clip_capacity=64, classes=((512, 1),))
    ref = rasterize(clip, tris, W, H, plan=dense)
    for ts in (8,):
        fr = rasterize(clip, tris, W, H, plan=plan_rasterize(clip, tris, W, H, tile_size=ts))
        np.testing.assert_array_equal(np.asarray(fr.face_id), np.asarray(ref.face_id))
        np.testing.assert_array_equal(np.asarray(fr.bary), np.asarray(ref.bary))
        np.testing.assert_array_equal(np.asarray(fr.front_facing), np.asarray(ref.front_facing))


@pytest.mark.slow
def test_binned_soft_equals_dense():
    clip, tris = _scene(12, "inside")
    kw = dict(sigma=1e-4, faces_per_pixel=6)
    dense = RasterPlan(tile_size=32, pair_capacity=64, clip_capacity=0, classes=((64, 1),))
    ref = rasterize_soft(clip, tris, W, H, plan=dense, **kw)
    fr = rasterize_soft(clip, tris, W, H, plan=plan_rasterize_soft(clip, tris, W, H, sigma=1e-4, tile_size=8), **kw)
    for a, b in zip((fr.face_id, fr.dist, fr.bary), (ref.face_id, ref.dist, ref.bary)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
def test_overflow_raises_and_names_the_setting():
    clip, tris = _scene()
    good = plan_rasterize(clip, tris, W, H)
    assert good.clip_capacity > 0
    small = [
        ("pair_capacity", RasterPlan(8, good.pair_capacity // 4, good.clip_capacity, good.classes)),
        ("classes", RasterPlan(8, good.pair_capacity, good.clip_capacity, ((2, good.tiles_capacity),))),
        ("clip_capacity", RasterPlan(8, good.pair_capacity, 1, good.classes)),
    ]
    for field, plan in small:
        with pytest.raises(CapacityError, match=rf"RasterPlan\.{field} is too small"):
            rasterize(clip, tris, W, H, plan=plan).face_id.block_until_ready()


@pytest.mark.slow
def test_crowded_tile_grows_the_plan():
    """200 triangles stacked over one tile: the measured plan grows, nothing is dropped."""
    rng = np.random.default_rng(3)
    M = 180
    pts = rng.uniform(10, 14, (M, 1, 2)) + rng.uniform(-2, 2, (M, 3, 2))
    xy = pts.reshape(-1, 2) / [W, H] * 2 - 1
    z = np.repeat(np.linspace(-0.9, 0.9, M), 3)[:, None]  # the last face is the farthest
    clip = np.concatenate([xy, z, np.ones((3 * M, 1))], 1).astype(np.float32)
    tris = np.arange(3 * M, dtype=np.int32).reshape(M, 3)[::-1].copy()  # nearest submitted last
    plan = plan_rasterize(clip, tris, W, H)
    assert plan.max_faces_per_tile >= 128
    fr = rasterize(clip, tris, W, H, plan=plan)
    np.testing.assert_array_equal(np.asarray(fr.face_id), ref_rasterize(clip, tris, W, H)["face_id"])
    grown = plan.union(RasterPlan(8, 1, 0, ((8, 3),)))
    assert grown.pair_capacity == plan.pair_capacity and grown.max_faces_per_tile == plan.max_faces_per_tile


def _assign_ok(counts, plan):
    order = np.sort(counts)[::-1]
    r = 0
    for f, t in plan.classes:
        if np.any(order[r : r + t] > f):
            return False
        r += t
    return not np.any(order[r:] > 0)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 300), min_size=1, max_size=64), st.floats(1.0, 2.0))
def test_plan_from_counts_always_fits(counts, margin):
    counts = np.array(counts)
    plan = plan_from_counts(counts, int(counts.sum()), 0, 8, margin=margin)
    assert _assign_ok(counts, plan)
    assert plan.pair_capacity >= counts.sum() and plan.tiles_capacity <= len(counts)
    # the union of two sufficient plans is sufficient for both
    other = plan_from_counts(counts[::-1] // 2, int(counts.sum()) // 2, 3, 8)
    u = plan.union(other)
    assert _assign_ok(counts, u) and u.clip_capacity >= 3


@pytest.mark.slow
def test_eager_kernels_have_no_host_callback_and_jit_still_checks():
    """Called eagerly, the capacity checks run on the host, so the compiled kernels hold no
    host callback (JAX's persistent cache refuses programs with one); under an outer jit the
    check is on the device and an overflow still fails."""
    import jax

    from jaxlight.raster import hard, soft
    from jaxlight.raster._common import face_flags

    clip, tris = _scene()
    clip, tris = jnp.asarray(clip), jnp.asarray(tris, jnp.int32)
    flags = face_flags(None, "CCW")
    plan = plan_rasterize(clip, tris, W, H)
    def callbacks(text):
        return re.findall(r'custom_call_target="[^"]*callback[^"]*"', text)

    text = hard._rasterize_kernel.lower(clip, tris, W, H, flags, True, plan, False).compile().as_text()
    assert not callbacks(text)
    splan = plan_rasterize_soft(clip, tris, W, H, sigma=1e-4)
    for compact in (False, True):
        text = soft._soft_kernel.lower(clip, tris, W, H, 2, jnp.float32(1e-3), flags, splan, False, compact,
                                        soft.CHUNK_ROWS).compile().as_text()
        assert not callbacks(text)
    traced = hard._rasterize_kernel.lower(clip, tris, W, H, flags, True, plan, True).compile().as_text()
    assert callbacks(traced)  # the device-side check is really there when traced

    small = RasterPlan(8, plan.pair_capacity // 4, plan.clip_capacity, plan.classes)
    with pytest.raises(Exception, match="pair_capacity"):
        jax.jit(lambda c: rasterize(c, tris, W, H, plan=small).face_id)(clip).block_until_ready()


@pytest.mark.parametrize("key_bound", [7, 2**20])  # packed int32 sort; and the argsort fallback
def test_stable_argsort_is_numpys_stable_order(key_bound):
    rng = np.random.default_rng(3)
    keys = rng.integers(0, 8, 5000).astype(np.int32)  # many ties: stability decides
    keys[:3] = [0, key_bound, 0] if key_bound < 2**20 else [0, 7, 0]
    keys = np.minimum(keys, key_bound)
    got = np.asarray(stable_argsort(jnp.asarray(keys), key_bound))
    np.testing.assert_array_equal(got, np.argsort(keys, kind="stable"))


def test_pairs_are_sorted_by_tile_in_primitive_order():
    # 3 primitives on a 4 x 2 tile grid: boxes (tx0, ty0, nx, ny)
    tx0, ty0 = jnp.asarray([1, 0, 2], jnp.int32), jnp.asarray([0, 0, 1], jnp.int32)
    nx, ny = jnp.asarray([2, 4, 1], jnp.int32), jnp.asarray([2, 1, 1], jnp.int32)
    sorted_prim, total = make_pairs(tx0, ty0, nx, nx * ny, 4, 8, 16)
    tiles = {}
    for p in range(3):
        for j in range(int(ny[p])):
            for i in range(int(nx[p])):
                tiles.setdefault((int(ty0[p]) + j) * 4 + int(tx0[p]) + i, []).append(p)
    expected = [p for t in sorted(tiles) for p in tiles[t]]
    assert int(total) == len(expected) == 9
    np.testing.assert_array_equal(np.asarray(sorted_prim)[:9], expected)


def test_class_tile_counts_are_quarter_octaves():
    """A class's tile count: n itself rounded up to a power of two (n <= 64), above that to
    1, 1.25, 1.5 or 1.75 times one, so at most a fifth of the class is empty tiles."""
    from jaxlight.raster.binning import _tile_count

    counts = [_tile_count(n) for n in range(1, 5000)]
    assert all(t >= n for n, t in zip(range(1, 5000), counts))
    assert all(a <= b for a, b in zip(counts, counts[1:]))  # monotone
    assert all(t & (t - 1) == 0 for t in counts[:64])
    assert all(t < 1.25 * n for n, t in zip(range(65, 5000), counts[64:]))
    octave = {t: 1 << (t.bit_length() - 1) for t in counts[64:]}  # the power of two at or below t
    assert all(4 * t % p == 0 and 4 * t // p in (4, 5, 6, 7) for t, p in octave.items())


@pytest.mark.slow
def test_a_single_class_plan_gives_the_same_fragments():
    """``RasterPlan.single_class`` (one tile kernel, for a draw call rasterized once) holds the
    same draw call and covers the same pixels as the measured plan's classes."""
    import jaxlight as jl

    scene = jl.scene_from_dict({"viewport": [32, 32], "camera": {"eye": [0, 0, 3], "center": [0, 0, 0], "fovy": 45,
                                                                "near": 0.5, "far": 10},
                                "mesh": {"primitive": {"type": "sphere", "segments": 16, "rings": 8}}})
    plan = jl.plan_scene(scene)
    assert len(plan.classes) > 1
    one = plan.single_class()
    assert one.classes == ((plan.max_faces_per_tile, plan.tiles_capacity),)
    assert (one.pair_capacity, one.clip_capacity, one.tile_size) == (plan.pair_capacity, plan.clip_capacity,
                                                                     plan.tile_size)
    assert one.single_class() is one
    a, b = jl.rasterize_scene(scene, plan=plan), jl.rasterize_scene(scene, plan=one)
    assert int((np.asarray(a.face_id) >= 0).sum()) > 100
    for x, y in zip((a.face_id, a.bary, a.depth, a.front_facing), (b.face_id, b.bary, b.depth, b.front_facing)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
