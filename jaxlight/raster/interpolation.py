"""Attribute interpolation over fragments and two-sided selection (nvdiffrast-style)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._common import materialize, norm_enum, pixel_centres, split_points
from .fragments import Fragments, SoftFragments

PROVOKING = ("FIRST", "LAST")


# Up to this many channels, attributes are gathered one (N,) / (M,) column at a time
# (structure of arrays), because XLA:CPU handles a row gather of an (N, C) table with a
# small C, and the row scatter-add it becomes in the backward pass, poorly.
_SOA_MAX_CHANNELS = 16


def _check_attr(attr, triangles):
    if attr.ndim == 3:
        if attr.shape[:2] != triangles.shape:
            raise ValueError(f"per-corner attributes must be (M, 3, C) = {triangles.shape + (attr.shape[-1],)}, got {attr.shape}")
    elif attr.ndim != 2:
        raise ValueError(f"attributes must be (N, C) per vertex or (M, 3, C) per corner, got shape {attr.shape}")


def _corner_columns(attr, triangles, f, corners=(0, 1, 2)):
    """``[[attr of corner k, channel c] for c] for k in corners]``, each shaped like ``f``."""
    C = attr.shape[-1]
    if attr.ndim == 3:
        return [[attr[:, k, c][f] for c in range(C)] for k in corners]
    if 2 * triangles.shape[0] <= f.size:
        # the corners' values per face first (written once: see materialize), then one gather
        # by face per value, saving the gather of the vertex index per fragment; only where the
        # faces are fewer than the fragments, since the table costs a gather per face corner
        table = materialize([[attr[:, c][triangles[:, k]] for c in range(C)] for k in corners])
        return [[col[f] for col in corner] for corner in table]
    out = []
    for k in corners:
        v = triangles[:, k][f]
        out.append([attr[:, c][v] for c in range(C)])
    return out


def corner_values(attr, triangles, face_id):
    """Per-pixel corner values ``(..., 3, C)`` of ``attr`` for the faces in ``face_id``.

    ``attr`` is per vertex ``(N, C)`` (looked up through ``triangles``) or per face corner
    ``(M, 3, C)``.  Empty pixels (``face_id == -1``) read face 0; mask them afterwards.
    """
    attr = jnp.asarray(attr)
    f = jnp.maximum(face_id, 0)
    _check_attr(attr, triangles)
    if attr.shape[-1] <= _SOA_MAX_CHANNELS:
        cols = _corner_columns(attr, triangles, f)
        return jnp.stack([jnp.stack(ck, axis=-1) for ck in cols], axis=-2)
    if attr.ndim == 3:
        return attr[f]
    return attr[triangles[f]]


def interpolate(
    attr: Float[Array, "N C"] | Float[Array, "M 3 C"],
    fragments: Fragments | SoftFragments,
    *,
    flat: bool = False,
    provoking: str = "LAST",
    background=0.0,
    clip: Float[Array, "N 4"] | None = None,
) -> Float[Array, "H W C"] | Float[Array, "H W K C"]:
    """Interpolate vertex attributes over the fragments.

    Smooth (GL_SMOOTH): ``a = b0 a_0 + b1 a_1 + b2 a_2`` with the fragments' perspective-
    correct barycentrics (for soft fragments the clipped ones, as PyTorch3D).  Flat
    (GL_FLAT): the provoking corner's value, the last corner (``provoking="LAST"``, GL's
    default) or the first (``"FIRST"``, ARB_provoking_vertex); clipping never changes it.
    ``background`` fills pixels (or soft entries) with no face.  Output ``(H, W, C)`` for
    hard fragments, ``(H, W, K, C)`` for soft ones.

    ``clip``: the clip-space positions the hard fragments were rasterized from. Where the
    faces are at most half as many as the pixels, the smooth value is then computed from
    them instead of from ``fragments.bary`` (:func:`_interpolate_planes`; the same function,
    equal up to rounding): XLA:CPU evaluates every output channel of a per-pixel gather on
    its own, so the work the channels share is repeated for each, and the planes leave the
    least of it. The derivative stays the barycentric one, whose backward pass is the
    cheaper one, and so does the value wherever a derivative is taken.
    """
    provoking = norm_enum(provoking, PROVOKING, "provoking")
    attr = jnp.asarray(attr)
    _check_attr(attr, fragments.triangles)
    if clip is not None and not isinstance(fragments, Fragments):
        raise ValueError("interpolate(clip=...) is for hard fragments; soft fragments carry their own barycentrics")
    if clip is not None and not flat and 2 * fragments.triangles.shape[0] <= fragments.face_id.size:
        out = _interpolate_from_clip(attr, fragments.bary, jnp.asarray(clip), fragments)
    elif attr.shape[-1] <= _SOA_MAX_CHANNELS:
        return jnp.stack(interpolate_channels(attr, fragments, flat=flat, provoking=provoking,
                                              background=background), axis=-1)
    else:
        out = _interpolate_rows(attr, fragments, flat, provoking)
    bg = jnp.broadcast_to(jnp.asarray(background, out.dtype), out.shape[-1:])
    return jnp.where((fragments.face_id >= 0)[..., None], out, bg)


def barycentric_components(fragments) -> list:
    """The three barycentrics of every fragment, (H, W[, K]) each, 0 where there is no face.

    Split with ``jnp.split`` rather than indexed: its transpose is one concatenation, where
    three slices transpose to three zero-padded full-size arrays that are then summed."""
    hit = fragments.face_id >= 0
    return [jnp.where(hit, x[..., 0], 0.0) for x in jnp.split(fragments.bary, 3, axis=-1)]


def interpolate_channels(attr, fragments, *, flat: bool = False, provoking: str = "LAST", background=0.0) -> list:
    """:func:`interpolate` (without ``clip``) as a list of its C channels, (H, W[, K]) each:
    what it stacks. Consumers that work channel by channel (the soft blend) take these and
    skip the (..., C) array, whose stacking and (in the backward pass) unstacking XLA:CPU
    runs as passes of their own."""
    provoking = norm_enum(provoking, PROVOKING, "provoking")
    attr = jnp.asarray(attr)
    _check_attr(attr, fragments.triangles)
    f = jnp.maximum(fragments.face_id, 0)
    if flat:
        (out,) = _corner_columns(attr, fragments.triangles, f, (2 if provoking == "LAST" else 0,))
    else:
        cols = _corner_columns(attr, fragments.triangles, f)
        bk = [x.astype(attr.dtype) for x in barycentric_components(fragments)]
        out = [bk[0] * cols[0][c] + bk[1] * cols[1][c] + bk[2] * cols[2][c] for c in range(attr.shape[-1])]
    bg = jnp.broadcast_to(jnp.asarray(background, attr.dtype), attr.shape[-1:])
    hit = fragments.face_id >= 0
    return [jnp.where(hit, x, bg[c]) for c, x in enumerate(out)]


@jax.custom_jvp
def _interpolate_from_clip(attr, bary, clip, fragments):
    """Smooth interpolation: the value from the planes, the derivative from the
    barycentrics (which carry the positions' derivative from the rasterizer)."""
    return _interpolate_planes(attr, clip, fragments)


@_interpolate_from_clip.defjvp
def _interpolate_from_clip_jvp(primals, tangents):
    attr, bary, clip, fragments = primals
    d_attr, d_bary = tangents[0], tangents[1]

    def by_bary(a, b):
        fr = eqx.tree_at(lambda f: f.bary, fragments, b)
        if a.shape[-1] <= _SOA_MAX_CHANNELS:
            return jnp.stack(interpolate_channels(a, fr), axis=-1)
        return _interpolate_rows(a, fr, False, "LAST")

    return jax.jvp(by_bary, (attr, bary), (d_attr, d_bary))


def _interpolate_planes(attr, clip, fragments):
    """Smooth interpolation from per-face planes in window space.

    With the corners' homogeneous window coordinates ``X_k = (x_k + w_k) W/2``,
    ``Y_k = (y_k + w_k) H/2`` taken relative to an origin ``(o_x, o_y)`` (corner 0's window
    position, or 0 where corner 0 is not in front of the eye): ``U_k = X_k - o_x w_k``,
    ``V_k = Y_k - o_y w_k``, the barycentric numerators of pixel ``(p_x, p_y)`` are
    ``a_k = u_i v_j - u_j v_i`` ((k, i, j) cyclic) with ``u = U - d_x w``, ``v = V - d_y w``,
    ``d = p - o`` (:func:`~jaxlight.raster._common.homogeneous_bary`), and that is affine
    in ``d``: ``a_k = α_k + β_k d_x + γ_k d_y`` with ``α_k = U_i V_j - U_j V_i``,
    ``β_k = w_j V_i - w_i V_j``, ``γ_k = U_j w_i - U_i w_j``. So per face the interpolated
    numerator ``Σ_k a_k attr_k`` and the denominator ``Σ_k a_k`` are planes, three numbers
    each, and per pixel ``attr = (A + B d_x + C d_y) / (S_0 + S_1 d_x + S_2 d_y)``: two
    coordinates and six plane coefficients gathered per channel, instead of the corners'
    positions and values and the barycentrics computed again for every channel. The origin
    near the face keeps the coefficients as small as the face (no cancellation)."""
    tri = fragments.triangles
    H, W = fragments.face_id.shape
    dtype = jnp.result_type(clip.dtype, attr.dtype)
    clip = clip.astype(dtype)
    C = attr.shape[-1]
    corner = [[clip[:, c][tri[:, k]] for c in range(4)] for k in range(3)]  # (M,) each
    X = [(x + w) * (W / 2) for x, _, _, w in corner]
    Y = [(y + w) * (H / 2) for _, y, _, w in corner]
    w = [c[3] for c in corner]
    w0 = jnp.where(w[0] > 0, w[0], 1)
    ox, oy = X[0] / w0, Y[0] / w0
    front = (w[0] > 0) & jnp.isfinite(ox) & jnp.isfinite(oy)
    ox, oy = jnp.where(front, ox, 0), jnp.where(front, oy, 0)
    U = [X[k] - ox * w[k] for k in range(3)]
    V = [Y[k] - oy * w[k] for k in range(3)]
    alpha, beta, gamma = [], [], []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        alpha.append(U[i] * V[j] - U[j] * V[i])
        beta.append(w[j] * V[i] - w[i] * V[j])
        gamma.append(U[j] * w[i] - U[i] * w[j])
    values = [[(attr[:, k, c] if attr.ndim == 3 else attr[:, c][tri[:, k]]).astype(dtype) for c in range(C)]
              for k in range(3)]
    planes = []
    for c in range(C):
        planes += [sum(p[k] * values[k][c] for k in range(3)) for p in (alpha, beta, gamma)]
    # Per face, computed once (fused into the per-pixel gathers it would be per pixel); the
    # geometry apart from the attribute planes, so that a derivative with respect to the
    # attributes alone (the lighting) does not flow through the geometry.
    geometry = materialize(jnp.stack([ox, oy, sum(alpha), sum(beta), sum(gamma)], axis=1))  # (M, 5)
    planes = materialize(jnp.stack(planes, axis=1))  # (M, 3 C)
    px, py = pixel_centres(W, H)

    def rows(face_id, px, py):  # the pixels of some image rows
        f = jnp.maximum(face_id, 0)
        o_x, o_y, s0, s1, s2 = (geometry[:, i][f] for i in range(5))
        dx, dy = px.astype(dtype) - o_x, py.astype(dtype) - o_y
        s = s0 + s1 * dx + s2 * dy
        ok = (s != 0) & jnp.isfinite(s)  # edge-on: 0, as the barycentrics are
        inv = jnp.where(ok, 1 / jnp.where(ok, s, 1), 0)
        return jnp.stack([(planes[:, 3 * c][f] + planes[:, 3 * c + 1][f] * dx + planes[:, 3 * c + 2][f] * dy) * inv
                          for c in range(C)], axis=-1)

    cuts = split_points(H)  # independent parts, one per core
    if len(cuts) == 2:
        return rows(fragments.face_id, px, py)
    return jnp.concatenate([rows(fragments.face_id[a:b], px[a:b], py[a:b]) for a, b in zip(cuts, cuts[1:])], axis=0)



def _interpolate_rows(attr, fragments, flat, provoking):
    vals = corner_values(attr, fragments.triangles, fragments.face_id)
    if flat:
        out = vals[..., 2 if provoking == "LAST" else 0, :]
    else:
        b = jnp.where((fragments.face_id >= 0)[..., None], fragments.bary, 0.0)
        out = jnp.einsum("...k,...kc->...c", b.astype(vals.dtype), vals)
    return out


def select_facing(
    front: Float[Array, "H W C"],
    back: Float[Array, "H W C"],
    fragments: Fragments,
) -> Float[Array, "H W C"]:
    """Two-sided colour selection: ``front`` where the pixel's face is front-facing (by the
    window-space winding and ``front_face``), ``back`` elsewhere."""
    return jnp.where(fragments.front_facing[..., None], front, back)


