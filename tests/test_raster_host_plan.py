"""The hard rasterizer's counting pass on the host (jaxlight.raster.host_plan): its counts
bound the device's counting pass from above in every tile, closely, for random draw calls
with ties on the pixel grid, every culling mode and both windings; it steps aside when a
face needs clipping; a plan made from it rasterizes the same fragments."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxlight.raster import hard, host_plan, plan_rasterize, rasterize
from jaxlight.raster._common import face_flags
from jaxlight.raster.binning import plan_from_counts

CULLS = (None, "BACK", "FRONT", "FRONT_AND_BACK")


def _device_counts(clip, tri, w, h, cull, front_face):
    counts, total, _ = hard._count_tiles(jnp.asarray(clip, jnp.float32), jnp.asarray(tri, jnp.int32), w, h,
                                         face_flags(cull, front_face), 8, 0)
    return np.asarray(counts), int(total)


def _host_counts(clip, tri, w, h, cull, front_face):
    return host_plan.count_tiles(clip, tri, w, h, 8, cull_front=cull in ("FRONT", "FRONT_AND_BACK"),
                                 cull_back=cull in ("BACK", "FRONT_AND_BACK"), ccw_front=front_face == "CCW")


def _draw_call(rng, grid: bool):
    w, h = int(rng.integers(5, 70)), int(rng.integers(5, 70))
    n, m = int(rng.integers(3, 50)), int(rng.integers(1, 70))
    cw = rng.uniform(0.5, 3.0, n)
    xy = rng.uniform(-0.95, 0.95, (n, 2))
    if grid:  # corners on pixel centres and edges: the ties of the coverage rule
        xy = np.clip(np.round((xy + 1) * np.array([w, h]) * 2) / (np.array([w, h]) * 2) - 1, -1, 1)
    z = rng.uniform(-0.9, 0.9, n)
    clip = np.concatenate([xy * cw[:, None], (z * cw)[:, None], cw[:, None]], axis=1).astype(np.float32)
    return clip, rng.integers(0, n, (m, 3)), w, h


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(12))
def test_host_counts_bound_the_device_counts_closely(seed):
    rng = np.random.default_rng(seed)
    clip, tri, w, h = _draw_call(rng, grid=seed % 2 == 0)
    for cull in CULLS:
        for front_face in ("CCW", "CW"):
            host = _host_counts(clip, tri, w, h, cull, front_face)
            assert host is not None  # every corner inside the view volume: nothing to clip
            counts, total = _device_counts(clip, tri, w, h, cull, front_face)
            assert np.all(host[0] >= counts), (cull, front_face)
            assert host[1] >= total
            # close: the slack is a sub-pixel per corner, so at most a row or column of tiles more per face
            assert host[1] <= 1.5 * total + 3 * len(tri)


def test_a_face_to_clip_leaves_the_counting_to_the_device():
    clip = np.array([[0, 0, 0, 1], [3, 0, 0, 1], [0, 0.5, 0, 1]], np.float32)  # x = 3 > w: clipped
    assert _host_counts(clip, np.array([[0, 1, 2]]), 16, 16, None, "CCW") is None
    plan = plan_rasterize(clip, np.array([[0, 1, 2]]), 16, 16)
    assert plan.clip_capacity >= 1  # the device pass measured it


@pytest.mark.slow
@pytest.mark.parametrize("cull", CULLS)
def test_a_plan_from_host_counts_rasterizes_the_device_plan_s_fragments(cull):
    rng = np.random.default_rng(5)
    clip, tri, w, h = _draw_call(rng, grid=True)
    host_made = plan_rasterize(clip, tri, w, h, cull=cull)  # the host pass
    counts, total = _device_counts(clip, tri, w, h, cull, "CCW")
    device_made = plan_from_counts(counts, total, 0, 8)
    a = rasterize(clip, tri, w, h, cull=cull, plan=host_made)
    b = rasterize(clip, tri, w, h, cull=cull, plan=device_made)
    for x, y in zip((a.face_id, a.bary, a.depth, a.front_facing), (b.face_id, b.bary, b.depth, b.front_facing)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    if cull != "FRONT_AND_BACK":
        assert (np.asarray(a.face_id) >= 0).any()
