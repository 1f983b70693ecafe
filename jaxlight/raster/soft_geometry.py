"""Per-face and per-(pixel, face) geometry of the soft rasterizer, differentiable.

Each face is first clipped against the near plane ``z >= -w`` in clip space (at most four
corners), so faces with corners behind the eye have a correct window-space outline;
barycentrics are always with respect to the original corners (2-D homogeneous formula).

* :func:`near_polygons`, :func:`soft_primitives`: the near-clipped outline of every face in
  window space and its pixel box grown by the blur radius (no gradients needed).
* :func:`outline_distance`: the signed squared distance from a pixel to an outline.
* :func:`soft_barycentrics`: the clamped perspective-correct barycentrics, depth and w.

The two per-entry functions carry custom JVPs whose backward pass forms each shared
cotangent once (:func:`~jaxlight.raster._common.materialize_cotangent`), where autodiff's
own transpose recomputes the chain inside each corner cotangent's fusion.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._common import bary_soa, bary_terms, materialize_cotangent, zw_soa


def _ndc_per_px(width, height):
    return 2.0 / min(width, height)


def near_polygons(corners: Float[Array, "M 3 4"], width: int, height: int):
    """Clip each triangle against the near plane ``z + w >= 0``: at most 4 corners.

    Returns window coordinates ``(M, 4, 3)`` (x_w, y_w, z_w) of the polygon, padded by
    repeating its first corner (a zero-length closing edge), and the corner count.
    """
    d = corners[..., 2] + corners[..., 3]  # (M,3)
    keep = d >= 0
    nxt = jnp.roll(corners, -1, axis=1)
    dn = jnp.roll(d, -1, axis=1)
    cross = keep != jnp.roll(keep, -1, axis=1)
    den = d - dn
    t = jnp.where(cross, d / jnp.where(cross & (den != 0), den, 1.0), 0.0)
    inter = corners + t[..., None] * (nxt - corners)
    cand = jnp.stack([corners, inter], axis=2).reshape(-1, 6, 4)
    emit = jnp.stack([keep, cross], axis=2).reshape(-1, 6)
    slot = jnp.cumsum(emit, axis=1) - 1
    n = jnp.sum(emit, axis=1)
    # gather: for output slot s take the candidate whose slot == s (first corner if s >= n)
    onehot = emit[:, :, None] & (slot[:, :, None] == jnp.arange(4)[None, None, :])  # (M,6,4)
    first = jnp.argmax(emit, axis=1)
    src = jnp.where(jnp.any(onehot, axis=1), jnp.argmax(onehot, axis=1), first[:, None])  # (M,4)
    poly = jnp.take_along_axis(cand, src[..., None], axis=1)  # (M,4,4)
    w = poly[..., 3]
    ok_w = w > 0
    ws = jnp.where(ok_w, w, 1.0)
    xw = (poly[..., 0] / ws + 1.0) * (width / 2)
    yw = (poly[..., 1] / ws + 1.0) * (height / 2)
    zw = (poly[..., 2] / ws + 1.0) * 0.5
    win = jnp.stack([xw, yw, zw], axis=-1)
    valid = (n >= 3) & jnp.all(ok_w, axis=1) & jnp.all(jnp.isfinite(win), axis=(1, 2))
    win = jnp.where(valid[:, None, None], win, 0.0)
    return win, n, valid


def _poly_area2(win):
    x, y = win[..., 0], win[..., 1]
    return jnp.sum(x * jnp.roll(y, -1, axis=-1) - jnp.roll(x, -1, axis=-1) * y, axis=-1)


def soft_primitives(clip, triangles, width, height, *, blur_radius, face_flags):
    corners = clip[triangles]
    win, n, valid = near_polygons(corners, width, height)
    area2 = _poly_area2(win)
    orient = jnp.sign(area2)
    valid = valid & (area2 != 0)
    ccw = area2 > 0
    front = ccw == face_flags["ccw_front"]
    valid = valid & ~(face_flags["cull_front"] & front) & ~(face_flags["cull_back"] & ~front)
    r = jnp.sqrt(blur_radius) / _ndc_per_px(width, height)  # blur radius in pixels
    x, y = win[..., 0], win[..., 1]
    imin = jnp.ceil(jnp.min(x, axis=1) - r - 0.5)
    imax = jnp.floor(jnp.max(x, axis=1) + r - 0.5)
    jmin = jnp.ceil(jnp.min(y, axis=1) - r - 0.5)
    jmax = jnp.floor(jnp.max(y, axis=1) + r - 0.5)
    big = 2.0**24
    imin = jnp.clip(imin, -1, big).astype(jnp.int32)
    imax = jnp.clip(imax, -1, big).astype(jnp.int32)
    jmin = jnp.clip(jmin, -1, big).astype(jnp.int32)
    jmax = jnp.clip(jmax, -1, big).astype(jnp.int32)
    imin, imax = jnp.maximum(imin, 0), jnp.minimum(imax, width - 1)
    jmin, jmax = jnp.maximum(jmin, 0), jnp.minimum(jmax, height - 1)
    valid = valid & (imin <= imax) & (jmin <= jmax)
    return dict(win=win, orient=orient, valid=valid, imin=imin, imax=imax, jmin=jmin, jmax=jmax)


def _outline_distance(xs, ys, orient):
    """:func:`outline_distance` and what its derivative needs: the sign (-1 inside), and
    for the nearest edge e (from corner e to corner e + 1) its index, the parameter t of
    the nearest point on it and the vector q from that point to the pixel."""
    inside = orient != 0
    for k in range(4):
        ax, ay, bx, by = xs[k], ys[k], xs[(k + 1) % 4], ys[(k + 1) % 4]
        ex, ey = bx - ax, by - ay
        ee = ex * ex + ey * ey
        pos = ee > 0
        t = jnp.where(pos, -(ax * ex + ay * ey) / jnp.where(pos, ee, 1.0), 0.0)
        t = jnp.clip(t, 0.0, 1.0)
        qx, qy = -ax - t * ex, -ay - t * ey
        d2 = qx * qx + qy * qy
        if k == 0:
            dmin, edge, t_e, qx_e, qy_e = d2, jnp.zeros(d2.shape, jnp.int32), t, qx, qy
        else:
            nearer = d2 < dmin
            dmin = jnp.where(nearer, d2, dmin)
            edge = jnp.where(nearer, k, edge)
            t_e, qx_e, qy_e = (jnp.where(nearer, new, old) for new, old in ((t, t_e), (qx, qx_e), (qy, qy_e)))
        inside = inside & (orient * (ex * -ay - ey * -ax) >= 0)
    sign = jnp.where(inside, -1.0, 1.0).astype(dmin.dtype)
    return sign * dmin, (sign, edge, t_e, qx_e, qy_e)


@jax.custom_jvp
def outline_distance(xs, ys, orient):
    """Signed squared distance (pixels²) from the pixel to a 4-corner outline whose corners
    (xs[k], ys[k]) are relative to the pixel centre; negative inside.

    d² = min_e |q_e|², q_e = -(a + t_e (b - a)) the pixel minus the nearest point of edge
    e = (a, b), t_e in [0, 1]. Its derivative is the nearest edge's alone, with t held
    (envelope theorem: t is optimal or at a bound): dd² = -2 q · ((1 - t) da + t db). As a
    custom JVP, the backward pass reads four per-entry arrays (sign·q, t, e) per corner
    cotangent instead of autodiff's residuals of all four edges."""
    return _outline_distance(xs, ys, orient)[0]


@outline_distance.defjvp
def _outline_distance_jvp(primals, tangents):
    xs, ys, orient = primals
    dxs, dys, _ = tangents
    d, (sign, edge, t, qx, qy) = _outline_distance(xs, ys, orient)
    nxt = (edge + 1) % 4
    wa, wb = -2.0 * sign * (1.0 - t), -2.0 * sign * t
    dd = 0.0
    for k in range(4):
        w = jnp.where(edge == k, wa, 0.0) + jnp.where(nxt == k, wb, 0.0)
        dd = dd + w * (qx * dxs[k] + qy * dys[k])
    return d, materialize_cotangent(dd)


def _soft_barycentrics(corners, px, py, width, height):
    b, _ = bary_soa(corners, px, py, width, height)
    bc = [jnp.maximum(bk, 0.0) for bk in b]
    ssum = jnp.maximum(bc[0] + bc[1] + bc[2], 1e-5)
    bc = [bk / ssum for bk in bc]
    zw, wc = zw_soa(corners, bc)
    return bc, zw, wc


@functools.partial(jax.custom_jvp, nondiff_argnums=(3, 4))
def soft_barycentrics(corners, px, py, width: int, height: int):
    """The clamped, renormalised perspective-correct barycentrics of the pixel centre
    (px, py) in the triangle with clip-space corners ``corners`` (3 tuples (x, y, z, w)),
    and the window depth z_w and clip w of that point (see :func:`bary_soa`, :func:`zw_soa`):

        u_j = (x_j + w_j) W/2 - px w_j,  v_j = (y_j + w_j) H/2 - py w_j
        a_k = u_{k+1} v_{k+2} - u_{k+2} v_{k+1},  b_k = a_k / Σ a
        β_k = max(b_k, 0) / max(Σ max(b, 0), 1e-5)
        w_c = Σ β_k w_k,  z_w = (Σ β_k z_k / w_c + 1) / 2

    The derivative is the same chain written out (custom JVP), with the cotangent of the
    three a_k written once in the backward pass (:func:`materialize_cotangent`): the twelve
    corner cotangents are then cheap functions of it, where autodiff's transpose recomputed
    the whole chain inside each of their fusions."""
    return _soft_barycentrics(corners, px, py, width, height)


def _max0_jvp(x, dx, floor=0.0):
    """The tangent of max(x, floor) as jnp.maximum has it (half on a tie)."""
    return dx * jnp.where(x > floor, 1.0, jnp.where(x == floor, 0.5, 0.0)).astype(dx.dtype)


@soft_barycentrics.defjvp
def _soft_barycentrics_jvp(width, height, primals, tangents):
    corners, px, py = primals
    dcorners = tangents[0]
    sx, sy = width / 2, height / 2
    u, v, a, inv, _ = bary_terms(corners, px, py, width, height)
    b = [ak * inv for ak in a]
    bc = [jnp.maximum(bk, 0.0) for bk in b]
    total = bc[0] + bc[1] + bc[2]
    ssum = jnp.maximum(total, 1e-5)
    beta = [bk / ssum for bk in bc]
    zc = sum(bk * c[2] for bk, c in zip(beta, corners))
    wc = sum(bk * c[3] for bk, c in zip(beta, corners))
    okw = wc != 0
    inv_w = jnp.where(okw, 1.0 / jnp.where(okw, wc, 1.0), 0.0)
    zw = jnp.where(okw, (zc * inv_w + 1.0) * 0.5, 1.0)

    du = [sx * dx + (sx - px) * dw for (dx, dy, dz, dw) in dcorners]
    dv = [sy * dy + (sy - py) * dw for (dx, dy, dz, dw) in dcorners]
    da = [du[(k + 1) % 3] * v[(k + 2) % 3] + u[(k + 1) % 3] * dv[(k + 2) % 3]
          - du[(k + 2) % 3] * v[(k + 1) % 3] - u[(k + 2) % 3] * dv[(k + 1) % 3] for k in range(3)]
    da = [materialize_cotangent(x) for x in da]
    ds = da[0] + da[1] + da[2]
    db = [inv * (dak - bk * ds) for dak, bk in zip(da, b)]
    dbc = [_max0_jvp(bk, dbk) for bk, dbk in zip(b, db)]
    dssum = _max0_jvp(total, dbc[0] + dbc[1] + dbc[2], 1e-5)
    dbeta = [(dbk - bk * dssum) / ssum for dbk, bk in zip(dbc, beta)]
    dzc = sum(dbk * c[2] + bk * dc[2] for dbk, bk, c, dc in zip(dbeta, beta, corners, dcorners))
    dwc = sum(dbk * c[3] + bk * dc[3] for dbk, bk, c, dc in zip(dbeta, beta, corners, dcorners))
    dzw = 0.5 * inv_w * (dzc - zc * inv_w * dwc)
    return (beta, zw, wc), (dbeta, dzw, dwc)
