"""Hard rasterization against a plain NumPy reference that follows Mesa step by step.

The reference (`ref_rasterize`) is deliberately simple: every face against every pixel of
a small image, Python loops over faces, NumPy over pixels, int64 fixed point for coverage,
float64 for barycentrics and depth.  It clips a triangle explicitly (Sutherland-Hodgman,
Mesa's `draw_pipe_clip.c` arithmetic in float32), fans the polygon and rasterizes each fan
triangle with llvmpipe's snapped edge functions and fill rule.  It was checked pixel for pixel
against Mesa 22.3 (llvmpipe through OSMesa) on random scenes while this module was written.
"""

from __future__ import annotations

import numpy as np
import pytest

import jax
import jax.numpy as jnp

from jaxlight.raster import (
    RasterPlan,
    blend,
    interpolate,
    plan_rasterize,
    rasterize,
    select_facing,
)
from jaxlight.raster.rounding import fma_rn, mul_rn

f32 = np.float32
PLANES = np.array(
    [[-1, 0, 0, 1], [1, 0, 0, 1], [0, -1, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1], [0, 0, -1, 1]], f32
)


# ----------------------------------------------------------------------------- reference
def _dot4(a, b):
    return f32(f32(f32(f32(a[0] * b[0]) + f32(a[1] * b[1])) + f32(a[2] * b[2])) + f32(a[3] * b[3]))


def _win_unclipped(v, W, H):
    invw = f32(1) / f32(v[3])
    out = []
    for k, s in ((0, f32(W / 2)), (1, f32(H / 2)), (2, f32(0.5))):
        n = f32(f32(v[k]) * invw)
        out.append(f32(np.float64(n) * np.float64(s) + np.float64(s)))  # fused multiply-add
    return out


def _win_clipped(v, W, H):
    oow = f32(f32(1) / v[3])
    return [f32(f32(f32(v[k] * oow) * s) + s) for k, s in ((0, f32(W / 2)), (1, f32(H / 2)), (2, f32(0.5)))]


def _lerp(t, out, inn):
    return np.array([f32(out[i] + f32(t * f32(inn[i] - out[i]))) for i in range(4)], f32)


def ref_clip_polygon(tri, W, H):
    """Mesa's clipper: list of window-coordinate vertices of the clipped polygon."""
    tri = np.asarray(tri, f32)
    masks = [sum(1 << p for p in range(6) if _dot4(v, PLANES[p]) < 0) for v in tri]
    verts = [(v, _win_unclipped(v, W, H)) for v in tri]
    cm = masks[0] | masks[1] | masks[2]
    if cm == 0:
        return [w for _, w in verts]
    if masks[0] & masks[1] & masks[2]:
        return []
    poly = list(verts)
    for p in range(6):
        if not (cm >> p) & 1:
            continue
        if len(poly) < 3:
            break
        n = len(poly)
        poly = poly + [poly[0]]
        out = []
        vp = poly[0]
        dpp = _dot4(vp[0], PLANES[p])
        for i in range(1, n + 1):
            v = poly[i]
            dp = _dot4(v[0], PLANES[p])
            if dpp >= 0:
                out.append(vp)
                diff = dp < 0
            else:
                diff = not (dp < 0)
            if diff:
                den = f32(dp - dpp)
                if dp < 0:
                    a = -dp < dpp
                else:
                    a = not (-dpp < dp)
                if a:
                    c = _lerp(f32(dp / den), v[0], vp[0])
                else:
                    c = _lerp(f32(-dpp / den), vp[0], v[0])
                out.append((c, _win_clipped(c, W, H)))
            vp, dpp = v, dp
        poly = out
    return [w for _, w in poly] if len(poly) >= 3 else []


def _snap(x):
    return int(np.rint(f32(f32(x) - f32(0.5)) * f32(256)))


def ref_triangle_coverage(P, W, H):
    """(coverage (H, W) in window rows, signed area) of one window-space triangle."""
    X = [_snap(p[0]) for p in P]
    Y = [_snap(p[1]) for p in P]
    area = (X[1] - X[0]) * (Y[2] - Y[0]) - (X[2] - X[0]) * (Y[1] - Y[0])
    if area == 0:
        return np.zeros((H, W), bool), 0
    idx = [0, 1, 2] if area > 0 else [0, 2, 1]
    px = (np.arange(W, dtype=np.int64) * 256)[None, :]
    py = (np.arange(H, dtype=np.int64) * 256)[:, None]
    cov = np.ones((H, W), bool)
    for a in range(3):
        i, j = idx[a], idx[(a + 1) % 3]
        dx, dy = X[j] - X[i], Y[j] - Y[i]
        E = dx * (py - Y[i]) - dy * (px - X[i])
        own = dy < 0 or (dy == 0 and dx > 0)
        cov &= (E > 0) | ((E == 0) & own)
    return cov, int(np.sign(area))


def ref_rasterize(clip, tris, W, H, cull=None, front_face="CCW", depth_test=True):
    """Every face against every pixel. Returns dict of (H, W) arrays, row 0 = top."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _ref_rasterize(clip, tris, W, H, cull, front_face, depth_test)


def _ref_rasterize(clip, tris, W, H, cull, front_face, depth_test):
    clip = np.asarray(clip, f32)
    face = -np.ones((H, W), np.int64)
    zbuf = np.ones((H, W))
    bary = np.zeros((H, W, 3))
    front = np.zeros((H, W), bool)
    zall = []  # per face depth where covered (for tie analysis)
    px = np.arange(W) + 0.5
    py = np.arange(H) + 0.5
    PX, PY = np.meshgrid(px, py)  # window rows
    for f, t in enumerate(tris):
        poly = ref_clip_polygon(clip[t], W, H)
        cov = np.zeros((H, W), bool)
        fr = np.zeros((H, W), bool)
        for i in range(2, len(poly)):
            c, sgn = ref_triangle_coverage([poly[i - 1], poly[i], poly[0]], W, H)
            if sgn == 0:
                continue
            is_front = (sgn > 0) == (front_face == "CCW")
            if cull in ("FRONT", "FRONT_AND_BACK") and is_front:
                continue
            if cull in ("BACK", "FRONT_AND_BACK") and not is_front:
                continue
            assert not (cov & c).any(), "fan triangles overlap"
            cov |= c
            fr |= c & is_front
        # perspective-correct barycentrics: solve sum_k a_k P_k = (px, py, 1), P_k homogeneous window
        V = clip[t].astype(np.float64)
        P = np.stack([(V[:, 0] + V[:, 3]) * W / 2, (V[:, 1] + V[:, 3]) * H / 2, V[:, 3]], axis=1)
        rhs = np.stack([PX, PY, np.ones_like(PX)], axis=-1)
        if abs(np.linalg.det(P)) < 1e-30:
            continue
        a = rhs @ np.linalg.inv(P)  # (H,W,3): a @ P = rhs
        b = a / a.sum(-1, keepdims=True)
        z = ((b * V[:, 2]).sum(-1) / (b * V[:, 3]).sum(-1) + 1) / 2
        zall.append(np.where(cov, z, np.inf))
        if depth_test:
            upd = cov & (z < zbuf)
        else:
            upd = cov
        face[upd] = f
        zbuf[upd] = z[upd]
        bary[upd] = b[upd]
        front[upd] = fr[upd]
    zall = np.stack(zall) if zall else np.full((1, H, W), np.inf)
    zs = np.sort(zall, axis=0)
    with np.errstate(invalid="ignore"):
        gap = zs[1] - zs[0] if zs.shape[0] > 1 else np.full((H, W), np.inf)
    flip = lambda a: a[::-1]
    return dict(face_id=flip(face), depth=flip(zbuf), bary=flip(bary), front=flip(front), gap=flip(gap))


# ----------------------------------------------------------------------------- scenes
M_PAD = 48


def random_scene(rng, kind, W, H, M=None):
    M = M or int(rng.integers(1, M_PAD))
    N = 3 * M
    if kind == "inside":
        xy = rng.uniform(-1, 1, (N, 2)); w = rng.uniform(0.5, 2, (N, 1)); z = rng.uniform(-0.9, 0.9, (N, 1)) * w
        xy = xy * w
    elif kind == "viewport":
        xy = rng.uniform(-2, 2, (N, 2)); w = rng.uniform(0.5, 2, (N, 1)); z = rng.uniform(-1.5, 1.5, (N, 1)) * w
        xy = xy * w
    elif kind == "behind":
        xy = rng.uniform(-2, 2, (N, 2)); w = rng.uniform(-1, 2, (N, 1)); z = rng.uniform(-2, 2, (N, 1))
    elif kind == "grid":  # vertices on half-pixel positions: edges through pixel centres
        xy = rng.integers(0, 2 * W, (N, 2)) / 2 / np.array([W, H]) * 2 - 1
        w = np.ones((N, 1)); z = rng.uniform(-0.9, 0.9, (N, 1))
    else:
        raise ValueError(kind)
    clip = np.concatenate([xy, z, w], 1).astype(f32)
    tris = rng.permutation(N).reshape(M, 3).astype(np.int32)
    return clip, tris


N_PAD = 3 * M_PAD + 1


def pad_scene(clip, tris, M=M_PAD):
    """Pad with degenerate triangles (never drawn) to fixed shapes, so that one compiled
    kernel serves all scenes (each compile costs seconds on this machine)."""
    clip = np.asarray(clip, f32)
    n = clip.shape[0]
    clip = np.concatenate([clip, np.tile(np.array([[0, 0, 0, 1]], f32), (3 * M + 1 - n, 1))])
    extra = np.full((M - tris.shape[0], 3), n, np.int32)
    return clip, np.concatenate([np.asarray(tris, np.int32), extra])


def roomy_plan(W, H, ts=8, F=256):
    ntx, nty = -(-W // ts), -(-H // ts)
    return RasterPlan(tile_size=ts, pair_capacity=8192, clip_capacity=64, classes=((F, ntx * nty),))


def render(clip, tris, W=32, H=32, **kw):
    """rasterize() on the padded scene with the shared roomy plan."""
    return rasterize(*pad_scene(clip, tris), W, H, plan=roomy_plan(W, H), **kw)


def check_against_reference(clip, tris, W, H, plan, **kw):
    ref = ref_rasterize(clip, tris, W, H, **kw)
    fr = rasterize(clip, tris, W, H, plan=plan, **kw)
    fid = np.asarray(fr.face_id)
    amb = ref["gap"] < 1e-5  # two faces at (nearly) the same depth: float32 may decide either way
    bad = (fid != ref["face_id"]) & ~amb
    assert not bad.any(), f"{bad.sum()} face-id mismatches, e.g. {np.argwhere(bad)[:3].tolist()}"
    same = (fid == ref["face_id"]) & (fid >= 0)
    np.testing.assert_allclose(np.asarray(fr.bary)[same], ref["bary"][same], atol=2e-4)
    np.testing.assert_allclose(np.asarray(fr.depth)[same], ref["depth"][same], atol=2e-5)
    np.testing.assert_array_equal(np.asarray(fr.front_facing)[same], ref["front"][same])
    assert np.all(np.asarray(fr.depth)[fid < 0] == 1.0)
    return fr, ref


# ----------------------------------------------------------------------------- tests
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["inside", "viewport", "behind", "grid"])
def test_matches_reference_random(kind):
    W, H = 32, 32
    plan = roomy_plan(W, H)
    rng = np.random.default_rng({"inside": 1, "viewport": 2, "behind": 3, "grid": 4}[kind])
    for _ in range(3):
        clip, tris = pad_scene(*random_scene(rng, kind, W, H))
        check_against_reference(clip, tris, W, H, plan)


@pytest.mark.slow
def test_matches_reference_odd_size_and_modes():
    """Non-power-of-two viewport (fused vs unfused viewport rounding matters), culling,
    clockwise front faces and depth test off, one compiled kernel each."""
    W, H = 37, 29
    plan = roomy_plan(W, H)
    rng = np.random.default_rng(7)
    for cull, ff in [(None, "CCW"), ("BACK", "CCW"), ("FRONT", "CW"), ("FRONT_AND_BACK", "CCW")]:
        clip, tris = pad_scene(*random_scene(rng, "viewport", W, H))
        fr, _ = check_against_reference(clip, tris, W, H, plan, cull=cull, front_face=ff)
        if cull == "FRONT_AND_BACK":
            assert np.all(np.asarray(fr.face_id) == -1)
    clip, tris = pad_scene(*random_scene(rng, "inside", W, H))
    check_against_reference(clip, tris, W, H, plan, depth_test=False)


def _quad(x0, y0, x1, y1, W, H, split="diag"):
    """Two CCW triangles tiling the window-space rectangle, in clip coordinates (w = 1)."""
    def c(x, y):
        return [x / W * 2 - 1, y / H * 2 - 1, 0.0, 1.0]
    clip = np.array([c(x0, y0), c(x1, y0), c(x1, y1), c(x0, y1)], f32)
    tris = np.array([[0, 1, 2], [0, 2, 3]] if split == "diag" else [[0, 1, 3], [1, 2, 3]], np.int32)
    return clip, tris


def _coverage_counts(clip, tris, W, H):
    cnt = np.zeros((H, W), int)
    for t in tris:
        cnt += np.asarray(render(clip, np.array([t], np.int32), W, H).face_id) >= 0
    return cnt


@pytest.mark.slow
def test_shared_edges_cover_each_pixel_once():
    W, H = 32, 32
    # a fan of triangles around a vertex exactly on a pixel centre, edges through centres
    c = np.array([16.5, 15.5])
    ang = np.linspace(0, 2 * np.pi, 9)[:-1]
    ring = c + 11.0 * np.stack([np.cos(ang), np.sin(ang)], 1)
    ring = np.round(ring * 2) / 2  # half-pixel positions
    pts = np.concatenate([c[None], ring])
    clip = np.concatenate([pts / [W, H] * 2 - 1, np.zeros((9, 1)), np.ones((9, 1))], 1).astype(f32)
    tris = np.array([[0, 1 + i, 1 + (i + 1) % 8] for i in range(8)], np.int32)
    cnt = _coverage_counts(clip, tris, W, H)
    union = np.asarray(render(clip, tris, W, H).face_id) >= 0
    assert cnt.max() == 1
    np.testing.assert_array_equal(cnt == 1, union)
    assert cnt[H - 1 - 15, 16] == 1  # the shared vertex's pixel is covered exactly once
    # rectangles with edges exactly on pixel centres, both diagonals
    for split in ("diag", "anti"):
        clip, tris = _quad(3.5, 4.5, 20.5, 27.5, W, H, split)
        cnt = _coverage_counts(clip, tris, W, H)
        assert cnt.max() == 1
        # the rectangle [3.5, 20.5] x [4.5, 27.5] owns its left and bottom (window) edges
        exp = np.zeros((H, W), int)
        exp[H - 1 - np.arange(4, 27)[:, None], np.arange(3, 20)[None, :]] = 1
        np.testing.assert_array_equal(cnt, exp)


def test_fill_rule_on_pixel_centre_edges():
    """Mesa's GL rule, measured: a horizontal edge on a row of pixel centres belongs to the
    triangle above it in window y (below it in the top-first image); a vertical one to the
    triangle on its right."""
    W, H = 32, 32

    def c(x, y):
        return [x / W * 2 - 1, y / H * 2 - 1, 0.0, 1.0]

    clip = np.array([c(0, 2.5), c(8, 2.5), c(4, 7), c(4, -1)], f32)
    tris = np.array([[0, 1, 2], [0, 3, 1]], np.int32)  # 0: above y=2.5, 1: below
    fid = np.asarray(render(clip, tris).face_id)
    row = fid[H - 1 - 2, :8]  # window row 2: pixel centres exactly on the edge
    assert np.all(row == 0), row
    assert np.all(fid[H - 1 - 1, 1:7] == 1) and np.all(fid[H - 1 - 3, 1:7] == 0)
    clip = np.array([c(2.5, 0), c(2.5, 8), c(-2, 4), c(7, 4)], f32)
    tris = np.array([[0, 1, 2], [0, 3, 1]], np.int32)  # 0: left of x=2.5, 1: right
    fid = np.asarray(render(clip, tris).face_id)
    assert np.all(fid[H - 7 : H - 1, 2] == 1)


@pytest.mark.parametrize("ff", ["CCW", "CW"])
def test_culling_and_facing(ff):
    W, H = 32, 32
    ccw = np.array([[-0.9, -0.9, 0.1, 1], [-0.1, -0.9, 0.1, 1], [-0.5, -0.1, 0.1, 1]], f32)
    cw = ccw[[0, 2, 1]] + np.array([0.9, 0.9, 0, 0], f32)
    clip = np.concatenate([ccw, cw])
    tris = np.array([[0, 1, 2], [3, 4, 5]], np.int32)
    front_id = 0 if ff == "CCW" else 1
    for cull, visible in [(None, {0, 1}), ("BACK", {front_id}), ("FRONT", {1 - front_id}),
                          ("gl_front_and_back", set())]:
        fr = render(clip, tris, cull=cull, front_face=ff)
        fid = np.asarray(fr.face_id)
        assert set(np.unique(fid[fid >= 0]).tolist()) == visible
        ffl = np.asarray(fr.front_facing)
        assert np.all(ffl[fid == front_id]) and not np.any(ffl[fid == 1 - front_id])
    with pytest.raises(ValueError, match="cull"):
        render(clip, tris, cull="SIDEWAYS")


def test_near_plane_crossing_triangle():
    """A triangle with a corner behind the eye renders its visible part like the explicitly
    clipped reference, with barycentrics w.r.t. the original corners."""
    W, H = 32, 32
    plan = roomy_plan(W, H)
    n, fa = 0.5, 10.0
    A = (fa + n) / (n - fa); B = 2 * fa * n / (n - fa)
    eye = np.array([[-1.0, -0.5, -3.0], [1.2, -0.4, -2.0], [0.1, 0.6, 1.0]])  # last one behind
    clip = np.stack([eye[:, 0] * 1.5, eye[:, 1] * 1.5, A * eye[:, 2] + B, -eye[:, 2]], 1).astype(f32)
    assert clip[2, 3] < 0
    tris = np.array([[0, 1, 2]], np.int32)
    fr, ref = check_against_reference(*pad_scene(clip, tris), W, H, plan)
    clip, tris = pad_scene(clip, tris)
    fid = np.asarray(fr.face_id)
    assert (fid == 0).sum() > 50
    # the barycentric point, projected, lands on the pixel centre
    b = np.asarray(fr.bary)[fid == 0].astype(np.float64)
    P = b @ clip[:3].astype(np.float64)
    r, c = np.nonzero(fid == 0)
    np.testing.assert_allclose((P[:, 0] / P[:, 3] + 1) * W / 2, c + 0.5, atol=1e-3)
    np.testing.assert_allclose((P[:, 1] / P[:, 3] + 1) * H / 2, H - 1 - r + 0.5, atol=1e-3)
    assert np.all(P[:, 3] > 0) and np.all(np.asarray(fr.depth)[fid == 0] >= -1e-6)


def test_interpolate_flat_smooth_and_blend():
    W, H = 32, 32
    clip = np.array([[-0.9, -0.9, 0, 1], [0.9, -0.8, 0, 2], [0.0, 0.9, 0.5, 1.5]], f32)
    tris = np.array([[0, 1, 2]], np.int32)
    col = np.array([[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 0.5]], f32)
    fr = render(clip, tris)
    clip, tris = pad_scene(clip, tris)
    col = np.concatenate([col, np.zeros((clip.shape[0] - 3, 4), f32)])
    m = np.asarray(fr.mask)
    smooth = np.asarray(interpolate(col, fr))
    np.testing.assert_allclose(smooth[m], np.asarray(fr.bary)[m] @ col[:3], atol=1e-6)
    assert np.all(smooth[~m] == 0)
    flat = np.asarray(interpolate(col, fr, flat=True))
    np.testing.assert_array_equal(flat[m], np.broadcast_to(col[2], flat[m].shape))
    first = np.asarray(interpolate(col, fr, flat=True, provoking="FIRST"))
    np.testing.assert_array_equal(first[m], np.broadcast_to(col[0], first[m].shape))
    corner = col[tris]  # (M,3,C) per-corner attributes
    np.testing.assert_allclose(np.asarray(interpolate(corner, fr)), smooth, atol=1e-6)
    bg = np.array([0.25, 0.5, 0.75, 1.0], f32)
    img = np.asarray(blend(jnp.asarray(smooth), fr, background=bg))
    np.testing.assert_array_equal(img[~m], np.broadcast_to(bg, img[~m].shape))
    back = np.asarray(select_facing(jnp.ones((H, W, 1)), jnp.zeros((H, W, 1)), fr))[..., 0]
    np.testing.assert_array_equal(back == 1, np.asarray(fr.front_facing))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["viewport", "behind"])
def test_interpolate_from_clip_equals_the_barycentrics(kind):
    """interpolate(clip=...) (per-face planes) is the barycentric interpolation: the same
    values in float32, and in float64 the same values and gradients with respect to the
    attributes and the clip-space positions (corners behind the eye included)."""
    W, H = 32, 32
    rng = np.random.default_rng(5 if kind == "viewport" else 6)
    clip, tris = pad_scene(*random_scene(rng, kind, W, H, M=12))
    col = rng.uniform(0, 1, (clip.shape[0], 4)).astype(f32)
    fr = rasterize(clip, tris, W, H, plan=roomy_plan(W, H))
    m = np.asarray(fr.mask)
    assert m.sum() > 50
    np.testing.assert_allclose(np.asarray(interpolate(col, fr, clip=clip)), np.asarray(interpolate(col, fr)),
                               atol=3e-5, rtol=0)
    with jax.enable_x64(True):
        clip64, col64 = jnp.asarray(clip, jnp.float64), jnp.asarray(col, jnp.float64)
        weights = jnp.asarray(rng.uniform(-1, 1, (H, W, 4)))

        def loss(c, a, planes):
            fr64 = fr.__class__(face_id=fr.face_id, bary=bary64(c), depth=fr.depth, front_facing=fr.front_facing,
                                triangles=fr.triangles)
            return jnp.sum(weights * interpolate(a, fr64, clip=c if planes else None))

        def bary64(c):
            from jaxlight.raster._common import bary_soa, gather_corners, pixel_centres
            px, py = pixel_centres(W, H)
            b, _ = bary_soa(gather_corners(c, fr.triangles, fr.face_id), px.astype(c.dtype), py.astype(c.dtype), W, H)
            return jnp.where(fr.mask[..., None], jnp.stack(b, axis=-1), 0.0)

        v_planes, g_planes = jax.value_and_grad(loss, argnums=(0, 1))(clip64, col64, True)
        v_bary, g_bary = jax.value_and_grad(loss, argnums=(0, 1))(clip64, col64, False)
        np.testing.assert_allclose(float(v_planes), float(v_bary), rtol=1e-12)
        for gp, gb in zip(g_planes, g_bary):
            assert np.all(np.isfinite(np.asarray(gp)))
            np.testing.assert_allclose(np.asarray(gp), np.asarray(gb), rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(gb))))


def test_materialize_is_the_identity_and_a_fusion_boundary():
    """materialize returns its input (value and gradient) and keeps XLA:CPU from computing
    a producer again inside a gather that reads it (the reason it exists: if a new XLA
    fuses through the scatter, this fails and the rasterizer's speed needs another look)."""
    from jaxlight.raster._common import materialize

    def table(x):
        y = x.astype(jnp.int32)
        for _ in range(8):
            y = (y * 13 + (y >> 3)) & 0xFFFF
        return y

    x = jnp.arange(512, dtype=jnp.float32)
    idx = (jnp.arange(4096) * 7919) % 512
    for wrap, fused in ((lambda t: t, True), (materialize, False)):
        hlo = jax.jit(lambda x: wrap(table(x))[idx]).lower(x).compile().as_text()
        gather_fusions = [c for c in hlo.split("\n\n") if " gather(" in c and "fused_computation" in c]
        assert any("shift-right" in c for c in gather_fusions) == fused
    np.testing.assert_array_equal(np.asarray(materialize(table(x))), np.asarray(table(x)))
    g = jax.grad(lambda v: jnp.sum(materialize(jnp.sin(v)) * jnp.arange(512.0)))(x)
    np.testing.assert_allclose(np.asarray(g), np.cos(np.asarray(x)) * np.arange(512.0), rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_rasterize_inside_jit_and_gradients():
    W, H = 16, 16
    plan = roomy_plan(W, H)
    clip = jnp.array([[-0.9, -0.9, 0, 1], [0.9, -0.8, 0.2, 2], [0.0, 0.9, 0.5, 1.5]], jnp.float32)
    tris = jnp.array([[0, 1, 2]], jnp.int32)
    col = jnp.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])

    @jax.jit
    def loss(c):
        fr = rasterize(c, tris, W, H, plan=plan)
        return jnp.sum(interpolate(col, fr) ** 2) + jnp.sum(fr.depth)

    g = jax.grad(loss)(clip)
    assert np.all(np.isfinite(np.asarray(g))) and np.abs(np.asarray(g)).sum() > 0
    # without a plan, traced geometry is rasterized with one sized from the shapes: the same fragments
    no_plan = jax.jit(lambda c: rasterize(c, tris, W, H))(clip)
    measured = rasterize(clip, tris, W, H)
    np.testing.assert_array_equal(no_plan.face_id, measured.face_id)
    np.testing.assert_allclose(no_plan.bary, measured.bary, rtol=1e-6, atol=1e-7)
    assert int((measured.face_id >= 0).sum()) >= 40  # (the triangle covers 50 of the 256 pixels)


def test_unfused_and_fused_float_helpers():
    rng = np.random.default_rng(0)
    a, b, c = (rng.standard_normal(20000).astype(f32) for _ in range(3))
    got = np.asarray(jax.jit(lambda a, b, c: mul_rn(a, b) + c)(a, b, c))
    np.testing.assert_array_equal(got, (a * b).astype(f32) + c)  # XLA would fuse a*b+c
    got = np.asarray(jax.jit(fma_rn)(a, b, c))
    np.testing.assert_array_equal(got, (a.astype(np.float64) * b + c).astype(f32))
    s = np.full_like(a, 18.5)
    got = np.asarray(jax.jit(fma_rn)(a, s, s))
    np.testing.assert_array_equal(got, (a.astype(np.float64) * s + s).astype(f32))


@pytest.mark.slow
def test_plan_measures_and_reference_scene():
    """The auto plan (plan=None) on a crowded scene: 150 tiny triangles in one tile."""
    W, H = 32, 32
    rng = np.random.default_rng(5)
    cen = rng.uniform(9, 15, (150, 1, 2))
    pts = cen + rng.uniform(-1.5, 1.5, (150, 3, 2))
    xy = pts.reshape(-1, 2) / [W, H] * 2 - 1
    clip = np.concatenate([xy, rng.uniform(-0.9, 0.9, (450, 1)), np.ones((450, 1))], 1).astype(f32)
    tris = np.arange(450, dtype=np.int32).reshape(150, 3)
    plan = plan_rasterize(clip, tris, W, H)
    assert plan.max_faces_per_tile >= 128
    check_against_reference(clip, tris, W, H, plan)
