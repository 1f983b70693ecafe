"""Attribute interpolation, two-sided selection and hard blending (nvdiffrast-style)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from ._common import norm_enum
from .fragments import Fragments, SoftFragments

PROVOKING = ("FIRST", "LAST")


def corner_values(attr, triangles, face_id):
    """Per-pixel corner values ``(..., 3, C)`` of ``attr`` for the faces in ``face_id``.

    ``attr`` is per vertex ``(N, C)`` (looked up through ``triangles``) or per face corner
    ``(M, 3, C)``.  Empty pixels (``face_id == -1``) read face 0; mask them afterwards.
    """
    attr = jnp.asarray(attr)
    f = jnp.maximum(face_id, 0)
    if attr.ndim == 3:
        if attr.shape[:2] != triangles.shape:
            raise ValueError(f"per-corner attributes must be (M, 3, C) = {triangles.shape + (attr.shape[-1],)}, got {attr.shape}")
        return attr[f]
    if attr.ndim != 2:
        raise ValueError(f"attributes must be (N, C) per vertex or (M, 3, C) per corner, got shape {attr.shape}")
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
    vals = corner_values(attr, fragments.triangles, fragments.face_id)
    if flat:
        out = vals[..., 2 if provoking == "LAST" else 0, :]
    else:
        b = jnp.where((fragments.face_id >= 0)[..., None], fragments.bary, 0.0)
        out = jnp.einsum("...k,...kc->...c", b.astype(vals.dtype), vals)
    bg = jnp.broadcast_to(jnp.asarray(background, out.dtype), out.shape[-1:])
    return jnp.where((fragments.face_id >= 0)[..., None], out, bg)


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
