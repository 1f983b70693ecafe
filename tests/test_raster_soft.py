"""Soft rasterization: PyTorch3D conventions, convergence to hard mode, gradients."""

from __future__ import annotations

import numpy as np
import pytest

import jax
import jax.numpy as jnp

from jaxlight.raster import (
    RasterPlan,
    SoftFragments,
    blend,
    blend_soft,
    default_blur_radius,
    interpolate,
    rasterize,
    rasterize_soft,
    soft_coverage,
)

f32 = np.float32
M_PAD = 8
W = H = 24


def perspective(eye):
    n, fa = 0.5, 10.0
    A, B = (fa + n) / (n - fa), 2 * fa * n / (n - fa)
    eye = np.asarray(eye, np.float64)
    return np.stack([eye[:, 0] * 1.5, eye[:, 1] * 1.5, A * eye[:, 2] + B, -eye[:, 2]], 1)


def scene():
    """Three overlapping triangles at different depths, per-vertex colours."""
    eye = np.array([
        [-1.0, -1.0, -3.0], [1.0, -0.8, -3.2], [0.0, 1.0, -2.8],      # back
        [-0.6, 0.5, -2.0], [-0.2, -0.9, -2.1], [0.9, 0.2, -1.9],      # front, clockwise
        [0.2, 0.2, -2.5], [1.1, 0.4, -2.5], [0.5, 1.1, -2.4],          # middle
    ])
    clip = perspective(eye).astype(f32)
    tris = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]], np.int32)
    col = np.random.default_rng(0).uniform(0, 1, (9, 3)).astype(f32)
    return clip, tris, col


def pad(clip, tris, col=None, M=M_PAD):
    n = clip.shape[0]
    clip = np.concatenate([clip, np.tile(np.array([[0, 0, 0, 1]], clip.dtype), (3 * M + 1 - n, 1))])
    tris = np.concatenate([tris, np.full((M - tris.shape[0], 3), n, np.int32)])
    if col is not None:
        col = np.concatenate([col, np.zeros((clip.shape[0] - col.shape[0], col.shape[1]), col.dtype)])
    return clip, tris, col


PLAN = RasterPlan(tile_size=8, pair_capacity=1024, clip_capacity=64, classes=((16, 9),))


def soft(clip, tris, sigma, K=4, plan=PLAN, **kw):
    return rasterize_soft(clip, tris, W, H, sigma=sigma, faces_per_pixel=K, plan=plan, **kw)


@pytest.mark.slow
def test_soft_fragments_conventions():
    clip, tris, col = pad(*scene())
    sigma = 1e-3
    fr = soft(clip, tris, sigma)
    fid, d = np.asarray(fr.face_id), np.asarray(fr.dist)
    hard = np.asarray(rasterize(clip, tris, W, H, plan=PLAN).face_id)
    assert np.all(d[fid >= 0] <= default_blur_radius(sigma))
    # the nearest candidate whose outline contains the pixel is the hard face (away from edges)
    ins = (d < 0) & (fid >= 0)
    first_in = np.where(ins.any(-1), np.take_along_axis(fid, np.argmax(ins, -1)[..., None], -1)[..., 0], -1)
    clear = np.all((np.abs(d) > 1e-3 * (2 / W) ** 2) | (fid < 0), axis=-1)
    np.testing.assert_array_equal(first_in[clear], hard[clear])
    assert (hard >= 0).sum() > 100
    # nearest first, empties last, clipped barycentrics on the simplex
    z = np.where(fid >= 0, np.asarray(fr.depth), 2.0)
    assert np.all(np.diff(z, axis=-1) >= -1e-6)
    b = np.asarray(fr.bary)[fid >= 0]
    np.testing.assert_allclose(b.sum(-1), 1, atol=1e-5)
    assert np.all(b >= 0)
    assert np.all(np.asarray(fr.zbuf)[fid >= 0] > 0)
    assert np.all(np.asarray(fr.dist)[fid < 0] == -1)


def _pytorch3d_blend(colors, fid, dist, zbuf, sigma, gamma, bg, znear, zfar, eps=1e-10):
    # torch-free transcription of pytorch3d.renderer.blending.softmax_rgb_blend (RGB part)
    mask = (fid >= 0).astype(np.float64)
    prob = 1 / (1 + np.exp(dist / sigma)) * mask
    z_inv = (zfar - zbuf) / (zfar - znear) * mask
    z_inv_max = np.maximum(z_inv.max(-1, keepdims=True), eps)
    w = prob * np.exp((z_inv - z_inv_max) / gamma)
    delta = np.maximum(np.exp((eps - z_inv_max) / gamma), eps)
    denom = w.sum(-1, keepdims=True) + delta
    rgb = ((w[..., None] * colors).sum(-2) + delta * bg) / denom
    alpha = 1 - np.prod(1 - prob, axis=-1)
    return rgb, alpha


@pytest.mark.slow
def test_blend_soft_is_pytorch3d_softmax_rgb_blend():
    rng = np.random.default_rng(1)
    h, w, K = 5, 6, 3
    fid = rng.integers(-1, 4, (h, w, K)).astype(np.int32)
    dist = rng.uniform(-0.01, 0.01, (h, w, K)).astype(f32)
    zbuf = rng.uniform(1, 5, (h, w, K)).astype(f32)
    colors = rng.uniform(0, 1, (h, w, K, 3)).astype(f32)
    fr = SoftFragments(face_id=jnp.asarray(fid), bary=jnp.zeros((h, w, K, 3)), dist=jnp.asarray(dist),
                       zbuf=jnp.asarray(zbuf), depth=jnp.asarray(zbuf), triangles=jnp.zeros((4, 3), jnp.int32))
    bg = np.array([0.1, 0.2, 0.3], f32)
    for sigma, gamma in [(1e-3, 1e-1), (1e-2, 1e-2)]:
        rgb, alpha = _pytorch3d_blend(colors, fid, dist, zbuf, sigma, gamma, bg, 1.0, 10.0)
        got = blend_soft(jnp.asarray(colors), fr, sigma, gamma, bg, znear=1.0, zfar=10.0)
        np.testing.assert_allclose(np.asarray(got), rgb, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(np.asarray(soft_coverage(fr, sigma)), alpha, rtol=1e-4, atol=1e-5)
    # a pixel without candidates is the background, alpha 0
    fr0 = SoftFragments(face_id=-jnp.ones((1, 1, K), jnp.int32), bary=jnp.zeros((1, 1, K, 3)),
                        dist=-jnp.ones((1, 1, K)), zbuf=-jnp.ones((1, 1, K)), depth=-jnp.ones((1, 1, K)),
                        triangles=jnp.zeros((1, 3), jnp.int32))
    np.testing.assert_allclose(np.asarray(blend_soft(jnp.ones((1, 1, K, 3)), fr0, 1e-4, 1e-4, bg))[0, 0], bg)
    assert float(soft_coverage(fr0)[0, 0]) == 0.0


@pytest.mark.slow
def test_soft_converges_to_hard():
    clip, tris, col = pad(*scene())
    hf = rasterize(clip, tris, W, H, plan=PLAN)
    hard = np.asarray(blend(interpolate(col, hf), hf))
    errs, bands = [], []
    for s in [1e-3, 1e-5, 1e-7]:
        fr = soft(clip, tris, s)
        img = np.asarray(blend_soft(interpolate(col, fr), fr, s, s))
        d = np.asarray(fr.dist)
        band = np.any((np.abs(d) < default_blur_radius(s)) & (np.asarray(fr.face_id) >= 0), axis=-1)
        err = np.abs(img - hard).max(-1)
        assert np.all(err[~band] < 1e-3), (s, err[~band].max())
        errs.append(err.mean())
        bands.append(band.sum())
    assert errs[0] > errs[1] > errs[2] or errs[2] < 1e-4
    assert bands[2] <= bands[1] <= bands[0] and bands[2] <= 0.01 * W * H


@pytest.mark.slow
def test_soft_gradients_match_finite_differences():
    with jax.enable_x64(True):
        eye = np.array([[-0.9, -0.8, -3.0], [0.9, -0.6, -3.1], [0.1, 0.9, -2.9],
                        [-0.3, 0.2, -2.5], [0.6, -0.2, -2.4], [0.4, 0.7, -2.6]])
        clip = jnp.asarray(perspective(eye))
        tris = jnp.asarray([[0, 1, 2], [3, 4, 5]], jnp.int32)
        col = jnp.asarray(np.random.default_rng(2).uniform(0, 1, (6, 3)))
        wgt = jnp.asarray(np.random.default_rng(3).uniform(-1, 1, (12, 12, 3)))
        sigma, gamma = 2e-2, 5e-2
        plan = RasterPlan(tile_size=4, pair_capacity=64, clip_capacity=0, classes=((8, 9),))

        def loss(c):
            fr = rasterize_soft(c, tris, 12, 12, sigma=sigma, faces_per_pixel=2, plan=plan)
            img = blend_soft(interpolate(col, fr), fr, sigma, gamma, 0.3, znear=0.5, zfar=10.0)
            return jnp.sum(wgt * img) + jnp.sum(soft_coverage(fr, sigma))

        f = jax.jit(loss)
        g = np.asarray(jax.jit(jax.grad(loss))(clip))
        assert g.dtype == np.float64 and np.abs(g[:, :2]).max() > 1e-3
        eps = 1e-6
        fd = np.zeros_like(g)
        for i in range(6):
            for j in (0, 1, 3):
                e = np.zeros(g.shape); e[i, j] = eps
                fd[i, j] = (float(f(clip + e)) - float(f(clip - e))) / (2 * eps)
        np.testing.assert_allclose(g[:, [0, 1, 3]], fd[:, [0, 1, 3]], rtol=1e-4, atol=1e-6)


@pytest.mark.slow
def test_no_nan_gradients_in_degenerate_cases():
    eye = np.array([
        [-0.5, -0.5, -2.0], [0.5, -0.5, -2.0], [0.5, -0.5, -2.0],     # zero area: repeated vertex
        [-0.8, 0.0, -2.0], [0.8, 0.0, -3.0], [0.0, 0.0, -2.5],        # edge-on: collinear on screen
        [-0.7, -0.6, -2.0], [0.7, -0.4, -2.0], [0.0, 0.6, 1.0],        # a corner behind the eye
        [-0.4, 0.3, -1.5], [0.4, 0.3, -1.5], [0.0, 0.8, -1.5],         # an ordinary one
    ])
    clip = jnp.asarray(perspective(eye).astype(f32))
    assert clip[8, 3] < 0
    tris = jnp.asarray(np.arange(12).reshape(4, 3), jnp.int32)
    col = jnp.asarray(np.random.default_rng(4).uniform(0, 1, (12, 3)).astype(f32))
    cp, tp, colp = pad(np.asarray(clip), np.asarray(tris), np.asarray(col))
    cp, tp, colp = jnp.asarray(cp), jnp.asarray(tp), jnp.asarray(colp)
    for sigma, gamma in [(1e-7, 1e-8), (1e-4, 1e-4)]:
        def loss(c):
            fr = soft(c, tp, sigma)
            img = blend_soft(interpolate(colp, fr), fr, sigma, gamma)
            return jnp.sum(img ** 2) + jnp.sum(soft_coverage(fr, sigma)) + jnp.sum(fr.zbuf * (fr.face_id >= 0))
        v, g = jax.value_and_grad(loss)(cp)
        assert np.isfinite(float(v)) and np.all(np.isfinite(np.asarray(g)))

    def hard_loss(c):
        fr = rasterize(c, tp, W, H, plan=PLAN)
        return jnp.sum(interpolate(colp, fr) ** 2) + jnp.sum(fr.depth)
    g = jax.grad(hard_loss)(cp)
    assert np.all(np.isfinite(np.asarray(g))) and np.abs(np.asarray(g)).sum() > 0


def _geometry_inputs(rng, n=4096):
    """Per-entry inputs of the soft kernel's geometry, float64: outlines with a degenerate
    (zero-length) closing edge and pixels inside, outside and on corners; triangles with
    corners behind the eye, edge-on and zero-area ones."""
    xs = [jnp.asarray(rng.uniform(-3, 3, n)) for _ in range(4)]
    ys = [jnp.asarray(rng.uniform(-3, 3, n)) for _ in range(4)]
    xs[3] = jnp.where(jnp.arange(n) % 3 == 0, xs[0], xs[3])  # 3-corner outlines repeat corner 0
    ys[3] = jnp.where(jnp.arange(n) % 3 == 0, ys[0], ys[3])
    orient = jnp.asarray(rng.choice([-1.0, 0.0, 1.0], n, p=[0.45, 0.1, 0.45]))
    corners = [tuple(jnp.asarray(rng.uniform(-1.5, 1.5, n)) for _ in range(3)) + (jnp.asarray(rng.uniform(-0.3, 2.0, n)),)
               for _ in range(3)]
    x1, y1, z1, w1 = corners[1]
    corners[1] = (jnp.where(jnp.arange(n) % 7 == 0, corners[0][0], x1), jnp.where(jnp.arange(n) % 7 == 0, corners[0][1], y1),
                  z1, jnp.where(jnp.arange(n) % 7 == 0, corners[0][3], w1))  # zero area
    px = jnp.asarray(rng.uniform(0, 16, n))
    py = jnp.asarray(rng.uniform(0, 16, n))
    return xs, ys, orient, corners, px, py


@pytest.mark.slow
def test_soft_geometry_derivatives_are_autodiffs():
    """The hand-written derivatives of the per-entry geometry (outline distance by the
    nearest edge alone, the barycentric chain written out, with their cotangents
    materialised) equal autodiff of the plain formulas, forward and reverse, in float64."""
    from jaxlight.raster import soft_geometry as S

    with jax.enable_x64(True):
        rng = np.random.default_rng(7)
        xs, ys, orient, corners, px, py = _geometry_inputs(rng)
        n = px.shape[0]
        padded = jnp.arange(n) % 3 == 0  # corner 3 is corner 0 there (as near_polygons pads)
        tx = [jnp.asarray(rng.normal(size=n)) for _ in range(8)]
        tx[3], tx[7] = jnp.where(padded, tx[0], tx[3]), jnp.where(padded, tx[4], tx[7])

        def fold(g):  # a padded corner 3's cotangent belongs to corner 0 (a tie splits it)
            g = [list(c) for c in g]
            for c in g:
                c[0], c[3] = c[0] + jnp.where(padded, c[3], 0.0), jnp.where(padded, 0.0, c[3])
            return g
        np.testing.assert_array_equal(np.asarray(S.outline_distance(xs, ys, orient)),
                                      np.asarray(S._outline_distance(xs, ys, orient)[0]))

        def plain_dist(xs, ys):
            # the minimum over edges as jnp.minimum has it (autodiff's reference)
            d = None
            inside = orient != 0
            for k in range(4):
                ax, ay, bx, by = xs[k], ys[k], xs[(k + 1) % 4], ys[(k + 1) % 4]
                ex, ey = bx - ax, by - ay
                ee = ex * ex + ey * ey
                t = jnp.clip(jnp.where(ee > 0, -(ax * ex + ay * ey) / jnp.where(ee > 0, ee, 1.0), 0.0), 0, 1)
                d2 = (ax + t * ex) ** 2 + (ay + t * ey) ** 2
                d = d2 if d is None else jnp.minimum(d, d2)
                inside = inside & (orient * (ex * -ay - ey * -ax) >= 0)
            return jnp.where(inside, -d, d)

        def custom_dist(xs, ys):
            return S.outline_distance(xs, ys, orient)

        for f in (plain_dist, custom_dist):
            np.testing.assert_allclose(np.asarray(f(xs, ys)), np.asarray(plain_dist(xs, ys)), rtol=1e-13, atol=1e-13)
        t_plain = jax.jvp(plain_dist, (xs, ys), (tx[:4], tx[4:]))[1]
        t_custom = jax.jvp(custom_dist, (xs, ys), (tx[:4], tx[4:]))[1]
        np.testing.assert_allclose(np.asarray(t_custom), np.asarray(t_plain), rtol=1e-10, atol=1e-10)
        ct = jnp.asarray(rng.normal(size=n))
        g_plain = fold(jax.grad(lambda a, b: jnp.sum(ct * plain_dist(a, b)), argnums=(0, 1))(xs, ys))
        g_custom = fold(jax.grad(lambda a, b: jnp.sum(ct * custom_dist(a, b)), argnums=(0, 1))(xs, ys))
        np.testing.assert_allclose(np.concatenate([np.asarray(v) for g in g_custom for v in g]),
                                   np.concatenate([np.asarray(v) for g in g_plain for v in g]), rtol=1e-10, atol=1e-10)

        def bary(f):
            def out(corners):
                bc, zw, wc = f(corners, px, py, 16, 16)
                return jnp.stack(list(bc) + [zw, wc])
            return out

        plain, custom = bary(S._soft_barycentrics), bary(S.soft_barycentrics)
        np.testing.assert_array_equal(np.asarray(custom(corners)), np.asarray(plain(corners)))
        tc = [tuple(jnp.asarray(rng.normal(size=n)) for _ in range(4)) for _ in range(3)]
        np.testing.assert_allclose(np.asarray(jax.jvp(custom, (corners,), (tc,))[1]),
                                   np.asarray(jax.jvp(plain, (corners,), (tc,))[1]), rtol=1e-9, atol=1e-9)
        ct = jnp.asarray(rng.normal(size=(5, n)))
        g = [np.concatenate([np.asarray(v) for c in jax.grad(lambda c: jnp.sum(ct * f(c)))(corners) for v in c])
             for f in (custom, plain)]
        np.testing.assert_allclose(g[0], g[1], rtol=1e-9, atol=1e-9)
        assert np.all(np.isfinite(g[0])) and np.abs(g[0]).max() > 1e-3


def test_materialize_cotangent_is_the_identity_and_a_backward_boundary():
    """materialize_cotangent changes no value or derivative, and its transpose is a
    scatter in the compiled backward pass (the fusion boundary it exists for)."""
    from jaxlight.raster._common import materialize_cotangent

    x = jnp.linspace(0.0, 2.0, 96).reshape(8, 12)
    f = lambda x: jnp.sum(jnp.cos(x) * materialize_cotangent(jnp.sin(x) * 3.0))
    g = jax.grad(f)(x)
    np.testing.assert_allclose(np.asarray(g), np.asarray(jax.grad(lambda x: jnp.sum(jnp.cos(x) * jnp.sin(x) * 3.0))(x)),
                               rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(materialize_cotangent(x)), np.asarray(x))
    assert " scatter(" in jax.jit(jax.grad(f)).lower(x).compile().as_text()


@pytest.mark.slow
def test_soft_forward_mode_matches_finite_differences():
    """Forward mode (JVP; optimistix builds Jacobians with it) through the soft rasterizer
    and its blend, against central differences in float64."""
    with jax.enable_x64(True):
        clip, tris, col = scene()
        clip, tris, col = pad(clip.astype(np.float64), tris, col.astype(np.float64))
        clip, tris, col = jnp.asarray(clip), jnp.asarray(tris), jnp.asarray(col)
        sigma, gamma = 2e-2, 5e-2
        wgt = jnp.asarray(np.random.default_rng(5).uniform(-1, 1, (H, W, 3)))

        def loss(c):
            fr = soft(c, tris, sigma)
            img = blend_soft(interpolate(col, fr), fr, sigma, gamma, 0.3, znear=0.5, zfar=10.0)
            return jnp.sum(wgt * img) + jnp.sum(soft_coverage(fr, sigma))

        d = jnp.asarray(np.random.default_rng(6).normal(size=clip.shape)) * (jnp.arange(clip.shape[0]) < 9)[:, None]
        t = float(jax.jit(lambda c, d: jax.jvp(loss, (c,), (d,))[1])(clip, d))
        f = jax.jit(loss)
        eps = 1e-6
        fd = (float(f(clip + eps * d)) - float(f(clip - eps * d))) / (2 * eps)
        assert abs(t) > 1e-3
        np.testing.assert_allclose(t, fd, rtol=1e-5)


@pytest.mark.slow
def test_channel_by_channel_equals_stacked():
    """interpolate_channels / blend_soft_channels (what render's soft path uses) give what
    interpolate / blend_soft give, values and gradients."""
    from jaxlight.raster import blend_soft_channels, interpolate_channels

    clip, tris, col = scene()
    clip, tris, col = (jnp.asarray(x) for x in pad(clip, tris, col))
    fr = soft(clip, tris, 1e-3)
    for flat in (False, True):
        stacked = interpolate(col, fr, flat=flat, background=0.25)
        chans = interpolate_channels(col, fr, flat=flat, background=0.25)
        np.testing.assert_array_equal(np.asarray(jnp.stack(chans, -1)), np.asarray(stacked))

    def both(c):
        a = blend_soft(interpolate(c, fr), fr, 1e-3, 1e-2, 0.3)
        b = blend_soft_channels(interpolate_channels(c, fr), fr, 1e-3, 1e-2, 0.3)
        return a, b

    a, b = both(col)
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-6, atol=1e-7)
    w = jnp.asarray(np.random.default_rng(8).normal(size=a.shape).astype(f32))
    ga = jax.grad(lambda c: jnp.sum(w * both(c)[0]))(col)
    gb = jax.grad(lambda c: jnp.sum(w * both(c)[1]))(col)
    np.testing.assert_allclose(np.asarray(gb), np.asarray(ga), rtol=1e-5, atol=1e-6)


def test_sorting_network_orders_as_top_k():
    """The candidates of a tile with no more faces than K are sorted by a network of selects
    (soft.sort_candidates): a sorting network for every n up to 16 (0-1 principle,
    exhaustive to n = 10), and the same order as lax.top_k, ties and empty (-inf) keys
    included."""
    from jaxlight.raster.soft import _merge_sort_network, sort_candidates

    for n in range(1, 17):
        net = _merge_sort_network(n)
        bits = range(1 << n) if n <= 10 else np.random.default_rng(n).integers(0, 1 << n, 2000)
        for b in bits:
            x = [(int(b) >> i) & 1 for i in range(n)]
            for i, j in net:
                if x[j] > x[i]:
                    x[i], x[j] = x[j], x[i]
            assert all(x[i] >= x[i + 1] for i in range(n - 1)), (n, b)
    rng = np.random.default_rng(1)
    for n in (1, 3, 8, 13, 16):
        k = rng.integers(0, 4, (n, 300)).astype(f32)
        k[k == 0] = -np.inf
        _, ids = sort_candidates([jnp.asarray(r) for r in k], [jnp.full(300, 10 * j) for j in range(n)])
        _, slot = jax.lax.top_k(jnp.asarray(k.T), n)
        np.testing.assert_array_equal(np.stack([np.asarray(i) for i in ids], -1), 10 * np.asarray(slot))
