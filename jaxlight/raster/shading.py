"""Attribute interpolation, two-sided selection and hard blending (nvdiffrast-style)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from ._common import norm_enum
from .fragments import Fragments, SoftFragments

PROVOKING = ("FIRST", "LAST")


# Up to this many channels, attributes are gathered one (N,) / (M,) column at a time
# (structure of arrays): a row gather of an (N, C) table with a small C, and the row
# scatter-add it becomes in the backward pass, is several times slower on XLA:CPU.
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
) -> Float[Array, "H W C"] | Float[Array, "H W K C"]:
    """Interpolate vertex attributes over the fragments.

    Smooth (GL_SMOOTH): ``a = b0 a_0 + b1 a_1 + b2 a_2`` with the fragments' perspective-
    correct barycentrics (for soft fragments the clipped ones, as PyTorch3D).  Flat
    (GL_FLAT): the provoking corner's value, the last corner (``provoking="LAST"``, GL's
    default) or the first (``"FIRST"``, ARB_provoking_vertex); clipping never changes it.
    ``background`` fills pixels (or soft entries) with no face.  Output ``(H, W, C)`` for
    hard fragments, ``(H, W, K, C)`` for soft ones.
    """
    provoking = norm_enum(provoking, PROVOKING, "provoking")
    attr = jnp.asarray(attr)
    _check_attr(attr, fragments.triangles)
    if attr.shape[-1] <= _SOA_MAX_CHANNELS:
        out = _interpolate_soa(attr, fragments, flat, provoking)
    else:
        out = _interpolate_rows(attr, fragments, flat, provoking)
    bg = jnp.broadcast_to(jnp.asarray(background, out.dtype), out.shape[-1:])
    return jnp.where((fragments.face_id >= 0)[..., None], out, bg)


def _interpolate_soa(attr, fragments, flat, provoking):
    f = jnp.maximum(fragments.face_id, 0)
    if flat:
        (vals,) = _corner_columns(attr, fragments.triangles, f, (2 if provoking == "LAST" else 0,))
        return jnp.stack(vals, axis=-1)
    cols = _corner_columns(attr, fragments.triangles, f)
    b = jnp.where((fragments.face_id >= 0)[..., None], fragments.bary, 0.0).astype(attr.dtype)
    bk = [b[..., k] for k in range(3)]
    C = attr.shape[-1]
    return jnp.stack([bk[0] * cols[0][c] + bk[1] * cols[1][c] + bk[2] * cols[2][c] for c in range(C)], axis=-1)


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


def front_facing_of(fragments: Fragments) -> Bool[Array, "H W"]:
    return fragments.front_facing


def blend(
    colors: Float[Array, "H W C"],
    fragments: Fragments,
    background=0.0,
) -> Float[Array, "H W C"]:
    """Hard blend: the nearest fragment's colour where a face covers the pixel, the clear
    colour ``background`` (scalar or (C,)) elsewhere."""
    bg = jnp.broadcast_to(jnp.asarray(background, colors.dtype), colors.shape[-1:])
    return jnp.where(fragments.mask[..., None], colors, bg)
