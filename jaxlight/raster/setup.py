"""Triangle set-up: from clip space to fixed-point window-space primitives, as Mesa does it.

Coverage in hard mode is OpenGL's as Mesa's llvmpipe computes it (measured against
Mesa 22.3 through OSMesa, bit for bit):

1. Every vertex gets a clip mask against the six frustum planes
   ``w - x, x + w, w - y, y + w, z + w, w - z >= 0`` (plane i is bit i).
2. A triangle with an empty mask is drawn as it is; its window coordinates come from
   Mesa's vertex pipeline: ``x_w = fma(x * (1/w), W/2, W/2)`` (one rounding in the
   multiply-add), likewise y, and ``z_w = (z/w) / 2 + 1/2``.
3. A triangle with a vertex outside some plane (and not all outside one plane) is clipped
   in homogeneous clip space, plane by plane in bit order, by Sutherland-Hodgman exactly as
   ``draw_pipe_clip.c`` does (same interpolation direction, same float32 roundings, no
   fused multiply-adds), and the convex polygon is emitted as a fan of triangles
   ``(v[i-1], v[i], v[0])``.  There is no guard band: triangles crossing the viewport
   edges are clipped too.  Barycentrics are still reported w.r.t. the original corners.
4. Window coordinates are snapped to a 1/256-pixel grid after removing the half-pixel
   offset: ``X = rint((x_w - 0.5) * 256)`` (int32), so pixel ``(i, j)`` samples at
   ``(256 i, 256 j)``.  A primitive whose fixed-point area is 0 is not drawn; its sign
   gives the facing (CCW = positive in window coordinates, y up) used for culling.
5. For the CCW-ordered triangle, edge ``a -> b`` has ``E(p) = dx (p_y - Y_a) - dy (p_x - X_a)``
   with ``(dx, dy) = b - a``; a sample is covered when ``E > 0`` on all edges, or
   ``E == 0`` on an edge it owns: an edge with ``dy < 0`` (a left edge) or with ``dy == 0,
   dx > 0`` (a horizontal edge with the interior above it in window y, i.e. *below* it in
   the flipped output image).  That is Mesa's rule for GL ("top-left" in gallium's
   y-down numbering).

The per-pixel test stays in int32 without overflow: ``E > -own`` is rewritten as
``A*di + B*dj > T`` with ``A = -dy, B = dx`` and ``(di, dj)`` the pixel's offset inside
its tile; the threshold ``T`` (computed exactly per tile in :func:`edge_thresholds`) absorbs
the large terms.
"""

from __future__ import annotations

import jax
import numpy as np
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ._common import materialize
from .rounding import fma_rn, mul_rn

N_SLOTS = 9  # a triangle clipped by 6 planes has at most 9 vertices
N_SUB = N_SLOTS - 2  # fan triangles per clipped triangle
SUBPIXEL = 256
CLAMP = 1 << 30


def plane_distances(p: Float[Array, "... 4"]) -> Float[Array, "... 6"]:
    """Mesa's ``dot4(pos, plane)`` for the six frustum planes (each is exactly one add)."""
    x, y, z, w = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    return jnp.stack([w - x, x + w, w - y, y + w, z + w, w - z], axis=-1)


def clip_masks(p: Float[Array, "... 4"]) -> Int[Array, "..."]:
    """Bit i set when the vertex is outside frustum plane i."""
    dp = plane_distances(p)
    bits = (dp < 0).astype(jnp.int32) << jnp.arange(6, dtype=jnp.int32)
    return jnp.sum(bits, axis=-1)


def window_unclipped(p: Float[Array, "... 4"], width: int, height: int) -> Float[Array, "... 3"]:
    """Window coordinates of a vertex drawn unclipped (Mesa's LLVM vertex path)."""
    inv_w = 1.0 / p[..., 3]
    sx, sy = jnp.float32(width / 2), jnp.float32(height / 2)
    xw = fma_rn(mul_rn(p[..., 0], inv_w), sx, sx)
    yw = fma_rn(mul_rn(p[..., 1], inv_w), sy, sy)
    zw = fma_rn(mul_rn(p[..., 2], inv_w), jnp.float32(0.5), jnp.float32(0.5))
    return jnp.stack([xw, yw, zw], axis=-1)


def window_clipped(p: Float[Array, "... 4"], width: int, height: int) -> Float[Array, "... 3"]:
    """Window coordinates of a vertex made by the clipper (C code: no fused ops)."""
    oow = 1.0 / p[..., 3]
    sx, sy = jnp.float32(width / 2), jnp.float32(height / 2)
    xw = mul_rn(mul_rn(p[..., 0], oow), sx) + sx
    yw = mul_rn(mul_rn(p[..., 1], oow), sy) + sy
    zw = mul_rn(mul_rn(p[..., 2], oow), jnp.float32(0.5)) + jnp.float32(0.5)
    return jnp.stack([xw, yw, zw], axis=-1)


_PLANES = np.array(
    [[-1, 0, 0, 1], [1, 0, 0, 1], [0, -1, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1], [0, 0, -1, 1]], np.float32
)


def _dot_plane(p, plane):
    # Mesa's dot4 in its order; with coefficients in {-1, 0, 1} every product and all but
    # one add are exact, so this equals the single rounded add of plane_distances.
    return ((p[..., 0] * plane[0] + p[..., 1] * plane[1]) + p[..., 2] * plane[2]) + p[..., 3] * plane[3]


def _clip_one_plane(pos, win, n, plane, active, width, height):
    """One Sutherland-Hodgman pass of ``do_clip_tri`` over a batch of polygons.

    pos (C,S,4), win (C,S,3), n (C,) vertex counts; ``active`` (C,) selects the polygons
    whose clip mask has this plane (the others pass through).
    """
    C, S = n.shape[0], N_SLOTS
    k = jnp.arange(S)
    nn = jnp.maximum(n, 1)[:, None]
    nxt = (k[None, :] + 1) % nn  # (C,S)
    dp = _dot_plane(pos, plane)  # (C,S)
    vp, wp = pos, win
    v = jnp.take_along_axis(pos, nxt[..., None], axis=1)
    dpn = jnp.take_along_axis(dp, nxt, axis=1)
    live = k[None, :] < n[:, None]
    emit_prev = live & (dp >= 0)
    different = jnp.where(dp >= 0, dpn < 0, ~(dpn < 0))
    emit_new = live & different
    denom = dpn - dp
    safe = jnp.where(denom == 0, 1.0, denom)
    going_out = dpn < 0
    # case A: base = v (the current vertex), t = dp_cur / denom; case B: base = prev, t = -dp_prev/denom
    use_a = jnp.where(going_out, -dpn < dp, ~(-dp < dpn))
    t = jnp.where(use_a, dpn / safe, -dp / safe)
    base = jnp.where(use_a[..., None], v, vp)
    other = jnp.where(use_a[..., None], vp, v)
    newp = base + mul_rn(t[..., None], other - base)
    neww = window_clipped(newp, width, height)
    cand_p = jnp.stack([vp, newp], axis=2).reshape(C, 2 * S, 4)
    cand_w = jnp.stack([wp, neww], axis=2).reshape(C, 2 * S, 3)
    emit = jnp.stack([emit_prev, emit_new], axis=2).reshape(C, 2 * S)
    slot = jnp.cumsum(emit, axis=1) - 1
    slot = jnp.where(emit & (slot < S), slot, S)  # S = dropped
    rows = jnp.broadcast_to(jnp.arange(C)[:, None], slot.shape)
    out_p = jnp.zeros_like(pos).at[rows, slot].set(cand_p, mode="drop")
    out_w = jnp.zeros_like(win).at[rows, slot].set(cand_w, mode="drop")
    out_n = jnp.minimum(jnp.sum(emit, axis=1), S).astype(n.dtype)
    bad = jnp.any(live & ~jnp.isfinite(dp), axis=1)  # Mesa discards NaN/inf distances
    out_n = jnp.where(bad, 0, out_n)
    go = active & (n >= 3)
    return (
        jnp.where(go[:, None, None], out_p, pos),
        jnp.where(go[:, None, None], out_w, win),
        jnp.where(go, out_n, n),
    )


def clip_polygons(corners, corner_win, mask, width, height):
    """Clip triangles (C,3,4) against the frustum planes in ``mask`` (C,), Mesa's way.

    Planes are taken in bit order (a ``lax.scan``, to keep compile times short).  Returns
    window coordinates of the polygon vertices (C, N_SLOTS, 3) and their count.
    """
    C = corners.shape[0]
    pad = N_SLOTS - 3
    pos = jnp.concatenate([corners, jnp.zeros((C, pad, 4), corners.dtype)], axis=1)
    win = jnp.concatenate([corner_win, jnp.zeros((C, pad, 3), corner_win.dtype)], axis=1)
    n = jnp.full((C,), 3, jnp.int32)

    def step(carry, xs):
        pos, win, n = carry
        plane, i = xs
        active = ((mask >> i) & 1) == 1
        return _clip_one_plane(pos, win, n, plane, active, width, height), None

    (pos, win, n), _ = jax.lax.scan(step, (pos, win, n), (_PLANES, jnp.arange(6, dtype=jnp.int32)))
    return win, n


def snap(v: Float[Array, "..."]) -> Int[Array, "..."]:
    """llvmpipe's ``subpixel_snap(v - 0.5)``: round half to even on the 1/256 grid."""
    return jnp.round((v - jnp.float32(0.5)) * jnp.float32(SUBPIXEL)).astype(jnp.int32)


def _sign_det2(a, b, c, d):
    """Exact sign of ``a*b - c*d`` for int32 inputs with ``|.| < 2**23``: -1, 0 or 1.

    Each factor is split into 12-bit limbs; the partial sums fit in int32.
    """
    def lim(x):
        return x >> 12, x & 0xFFF

    a1, a0 = lim(a)
    b1, b0 = lim(b)
    c1, c0 = lim(c)
    d1, d0 = lim(d)
    hi = a1 * b1 - c1 * d1
    mid = a1 * b0 + a0 * b1 - c1 * d0 - c0 * d1
    lo = a0 * b0 - c0 * d0
    mid = mid + (lo >> 12)
    lo = lo & 0xFFF
    hi = hi + (mid >> 12)
    mid = mid & 0xFFF
    rest = (mid | lo) != 0
    return jnp.where(hi > 0, 1, jnp.where(hi < 0, -1, jnp.where(rest, 1, 0))).astype(jnp.int32)


class HardPrims(dict):
    """Plain dict of per-primitive arrays (a pytree): see :func:`hard_primitives`."""


def hard_primitives(
    clip: Float[Array, "N 4"],
    triangles: Int[Array, "M 3"],
    width: int,
    height: int,
    *,
    clip_capacity: int,
    face_flags: dict,
):
    """Build the drawable primitives of a draw call.

    Primitive ``p < M`` is face ``p`` drawn unclipped (valid only if it needs no clipping);
    primitives ``M + c * N_SUB + s`` are the fan triangles of the ``c``-th clipped face.

    Returns a dict with, per primitive: ``face`` (int32), ``valid``, ``front``, ``X, Y``
    (P,3) int32 fixed-point CCW-ordered corners, ``win`` (P,3,3) float window coordinates
    of the same corners, the pixel bounding box ``imin, imax, jmin, jmax`` (inclusive,
    clamped to the viewport), and the number ``n_clipped`` of faces that needed clipping
    (compare with ``clip_capacity``).
    """
    clip = jnp.asarray(clip, jnp.float32)
    triangles = jnp.asarray(triangles, jnp.int32)
    M = triangles.shape[0]
    vmask = clip_masks(clip)
    vwin = window_unclipped(clip, width, height)
    vmask, vwin = materialize((vmask, vwin))  # read by a gather per face corner
    fm = vmask[triangles]  # (M,3)
    union = fm[:, 0] | fm[:, 1] | fm[:, 2]
    inter = fm[:, 0] & fm[:, 1] & fm[:, 2]
    needs_clip = (union != 0) & (inter == 0)
    simple = union == 0

    face = jnp.arange(M, dtype=jnp.int32)
    win = vwin[triangles]  # (M,3,3)
    valid = simple

    if clip_capacity > 0:
        (idx,) = jnp.nonzero(needs_clip, size=clip_capacity, fill_value=M)
        ok = idx < M
        idx_c = jnp.minimum(idx, M - 1)
        corners = clip[triangles[idx_c]]
        cwin = win[idx_c]
        pwin, n = clip_polygons(corners, cwin, union[idx_c], width, height)
        n = jnp.where(ok, n, 0)
        s = jnp.arange(2, N_SLOTS)
        tri_w = jnp.stack(
            [pwin[:, s - 1], pwin[:, s], jnp.broadcast_to(pwin[:, :1], pwin[:, s].shape)], axis=2
        )  # (C, N_SUB, 3, 3)
        sub_valid = s[None, :] < n[:, None]
        face = jnp.concatenate([face, jnp.repeat(idx_c.astype(jnp.int32), N_SUB)])
        win = jnp.concatenate([win, tri_w.reshape(-1, 3, 3)], axis=0)
        valid = jnp.concatenate([valid, sub_valid.reshape(-1)])
    n_clipped = jnp.sum(needs_clip.astype(jnp.int32))

    finite = jnp.all(jnp.isfinite(win[..., :2]), axis=(1, 2))
    win = jnp.where(finite[:, None, None], win, 0.0)
    valid = valid & finite
    X = snap(win[..., 0])
    Y = snap(win[..., 1])
    # every per-primitive array below is read by several consumers: computed once (see
    # materialize; fused into each, the snapping and the corner gathers ran once per use)
    X, Y, win, valid = materialize((X, Y, win, valid))
    sgn = _sign_det2(X[:, 1] - X[:, 0], Y[:, 2] - Y[:, 0], X[:, 2] - X[:, 0], Y[:, 1] - Y[:, 0])
    ccw = sgn > 0
    front = ccw == face_flags["ccw_front"]
    valid = valid & (sgn != 0)
    valid = valid & ~(face_flags["cull_front"] & front) & ~(face_flags["cull_back"] & ~front)
    # CCW order: swap corners 1 and 2 of clockwise primitives
    def ccw_order(a):  # elementwise selects: a gather here re-ran the snapping per corner
        c = ccw.reshape(ccw.shape + (1,) * (a.ndim - 2))
        return jnp.stack([a[:, 0], jnp.where(c, a[:, 1], a[:, 2]), jnp.where(c, a[:, 2], a[:, 1])], axis=1)

    X, Y, win, valid, front = materialize((ccw_order(X), ccw_order(Y), ccw_order(win), valid, front))

    def lo(a):
        return jnp.minimum(jnp.minimum(a[:, 0], a[:, 1]), a[:, 2])

    def hi(a):
        return jnp.maximum(jnp.maximum(a[:, 0], a[:, 1]), a[:, 2])

    # inclusive pixel bbox of the samples (256 i, 256 j) inside the fixed-point bbox
    imin = -((-lo(X)) >> 8)
    imax = hi(X) >> 8
    jmin = -((-lo(Y)) >> 8)
    jmax = hi(Y) >> 8
    imin, imax = jnp.maximum(imin, 0), jnp.minimum(imax, width - 1)
    jmin, jmax = jnp.maximum(jmin, 0), jnp.minimum(jmax, height - 1)
    valid = valid & (imin <= imax) & (jmin <= jmax)
    return HardPrims(
        face=face, valid=valid, front=front, X=X, Y=Y, win=win,
        imin=imin, imax=imax, jmin=jmin, jmax=jmax, n_clipped=n_clipped,
    )


def edge_setup(X: Int[Array, "P 3"], Y: Int[Array, "P 3"]):
    """Per-primitive, per-edge integer data for the tile-local coverage test.

    For edge ``a -> b`` (CCW corners): ``dx, dy``, the pixel ``(qx, qy) = (X_a >> 8, Y_a >> 8)``
    and ``G = floor((-(dy*rx - dx*ry) - own) / 256)`` with ``(rx, ry)`` the sub-pixel
    remainders of ``a``.  Then sample ``(i, j)`` is covered by the edge iff
    ``-dy*i + dx*j > G - dy*qx + dx*qy`` (exact integer algebra of ``E + own > 0``).
    """
    Xa, Ya = X, Y
    Xb, Yb = jnp.roll(X, -1, axis=1), jnp.roll(Y, -1, axis=1)
    dx, dy = Xb - Xa, Yb - Ya
    own = ((dy < 0) | ((dy == 0) & (dx > 0))).astype(jnp.int32)
    qx, rx = Xa >> 8, Xa & 255
    qy, ry = Ya >> 8, Ya & 255
    dxh, dxl = dx >> 8, dx & 255
    dyh, dyl = dy >> 8, dy & 255
    G = (-dyh * rx + dxh * ry) + ((-dyl * rx + dxl * ry - own) >> 8)
    return dict(dx=dx, dy=dy, qx=qx, qy=qy, G=G)


def edge_thresholds(e, i0, j0):
    """Tile-local thresholds ``T = G - dy*(qx - i0) + dx*(qy - j0)`` clamped to ±2**30.

    ``e`` holds arrays broadcastable to ``(..., 3)``; ``i0, j0`` (...,) the tile origin in
    pixels.  int32 arithmetic wraps, which is exact whenever the true value fits; a
    float32 estimate decides the clamp when it does not (the per-pixel side
    ``|A di + B dj|`` stays far below 2**30, so a clamped threshold decides the same way).
    """
    ox = e["qx"] - i0[..., None]
    oy = e["qy"] - j0[..., None]
    t_int = e["G"] - e["dy"] * ox + e["dx"] * oy
    f = jnp.float32
    t_f = e["G"].astype(f) - e["dy"].astype(f) * ox.astype(f) + e["dx"].astype(f) * oy.astype(f)
    return jnp.where(t_f > CLAMP, CLAMP, jnp.where(t_f < -CLAMP, -CLAMP, t_int))


def depth_plane(win: Float[Array, "P 3 3"]):
    """``z_w(x, y) = z0 + zx (x - x0) + zy (y - y0)`` over each primitive (window coords)."""
    x, y, z = win[..., 0], win[..., 1], win[..., 2]
    x10, x20 = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
    y10, y20 = y[:, 1] - y[:, 0], y[:, 2] - y[:, 0]
    z10, z20 = z[:, 1] - z[:, 0], z[:, 2] - z[:, 0]
    d = x10 * y20 - x20 * y10
    d = jnp.where(d == 0, 1.0, d)
    zx = (z10 * y20 - z20 * y10) / d
    zy = (x10 * z20 - x20 * z10) / d
    return dict(x0=x[:, 0], y0=y[:, 0], z0=z[:, 0], zx=zx, zy=zy)
