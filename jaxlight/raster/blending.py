"""Blending fragments into an image: hard (the nearest fragment) and soft (PyTorch3D's
``softmax_rgb_blend``), and the soft coverage (alpha)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .fragments import Fragments, SoftFragments


def blend(
    colors: Float[Array, "H W C"],
    fragments: Fragments,
    background=0.0,
) -> Float[Array, "H W C"]:
    """Hard blend: the nearest fragment's colour where a face covers the pixel, the clear
    colour ``background`` (scalar or (C,)) elsewhere."""
    bg = jnp.broadcast_to(jnp.asarray(background, colors.dtype), colors.shape[-1:])
    return jnp.where(fragments.mask[..., None], colors, bg)


def blend_soft(
    colors: Float[Array, "H W K C"],
    fragments: SoftFragments,
    sigma: float = 1e-4,
    gamma: float = 1e-4,
    background=0.0,
    *,
    znear: float = 1.0,
    zfar: float = 100.0,
    eps: float = 1e-10,
) -> Float[Array, "H W C"]:
    """PyTorch3D's ``softmax_rgb_blend`` for all C channels (numerically stable form).

    With ``p_k = sigmoid(-d_k / sigma)`` (0 for empty entries),
    ``z_k = (zfar - zbuf_k) / (zfar - znear)`` (0 for empty), ``m = max(max_k z_k, eps)``::

        w_k   = p_k exp((z_k - m) / gamma)
        delta = max(exp((eps - m) / gamma), eps)
        out   = (sum_k w_k c_k + delta * background) / (sum_k w_k + delta)

    Every exponent is <= 0, so gamma down to 1e-8 neither overflows nor yields NaN
    gradients.  The coverage ``1 - prod_k (1 - p_k)`` (PyTorch3D's alpha) is
    :func:`soft_coverage`.  As sigma, gamma -> 0 this tends to the hard image: the
    nearest covering face's colour, background elsewhere.
    """
    colors = jnp.asarray(colors)
    return blend_soft_channels([colors[..., c] for c in range(colors.shape[-1])], fragments, sigma, gamma,
                               background, znear=znear, zfar=zfar, eps=eps)


def blend_soft_channels(
    colors: list,
    fragments: SoftFragments,
    sigma: float = 1e-4,
    gamma: float = 1e-4,
    background=0.0,
    *,
    znear: float = 1.0,
    zfar: float = 100.0,
    eps: float = 1e-10,
) -> Float[Array, "H W C"]:
    """:func:`blend_soft` with the colours given channel by channel, (H, W, K) each (as
    :func:`~jaxlight.raster.interpolate_channels` gives them): each channel's sum over the K
    candidates is then a contiguous reduction, and no (H, W, K, C) array is formed."""
    mask = fragments.face_id >= 0
    prob = jnp.where(mask, jax.nn.sigmoid(-fragments.dist / sigma), 0.0)
    zinv = jnp.where(mask, (zfar - fragments.zbuf) / (zfar - znear), 0.0)
    m = jnp.maximum(jnp.max(zinv, axis=-1), eps)
    wts = prob * jnp.exp((zinv - m[..., None]) / gamma)
    delta = jnp.maximum(jnp.exp((eps - m) / gamma), eps)
    dtype = jnp.result_type(*colors)
    bg = jnp.broadcast_to(jnp.asarray(background, dtype), (len(colors),))
    den = jnp.sum(wts, axis=-1) + delta
    return jnp.stack([(jnp.sum(wts * jnp.where(mask, c, 0.0), axis=-1) + delta * bg[i]) / den
                      for i, c in enumerate(colors)], axis=-1)


def soft_coverage(fragments: SoftFragments, sigma: float = 1e-4) -> Float[Array, "H W"]:
    """``1 - prod_k (1 - sigmoid(-d_k / sigma))``: PyTorch3D's soft silhouette / alpha.

    ``1 - sigmoid(-x) = sigmoid(x)`` is evaluated directly, so it stays accurate (and its
    gradient finite) for tiny sigma.
    """
    mask = fragments.face_id >= 0
    keep = jnp.where(mask, jax.nn.sigmoid(fragments.dist / sigma), 1.0)
    return 1.0 - jnp.prod(keep, axis=-1)
