"""The per-vertex pipeline: transform to eye space, then light (glBegin .. glEnd without the
rasterizer). This is what ``jaxlight shade`` computes."""

from __future__ import annotations

from typing import Iterable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import transform
from .xla import top_level_jit
from .features import Features, features_of
from .lighting import Shaded, block_size_for, blocked, light_vertices, tangent_block_size_for
from .state import LightingState


@top_level_jit(static_argnums=0, static_argnames="block_size")
def _shade_vertices(features: Features, state, modelview, positions, normals, colors, block_size="auto") -> Shaded:
    if not features.needs_vertex_colors:
        colors = None
    elif colors is None:
        colors = jnp.broadcast_to(state.current_color, normals.shape[:-1] + (4,)).astype(normals.dtype)

    def block(params, positions, normals, colors):
        state, modelview = params
        positions, normals = jnp.stack(positions, -1), jnp.stack(normals, -1)
        V = transform.eye_positions(modelview, positions)
        n = transform.eye_normals(
            modelview, normals, normalize=state.normalize, rescale_normal=state.rescale_normal
        )
        colors = None if colors is None else jnp.stack(colors, axis=-1)
        return light_vertices(features, state, _vec3(V), _vec3(n), colors)

    if block_size == "auto":
        block_size = block_size_for(features)
    return Shaded(*blocked(block, positions.shape[0], (positions, normals, colors), block_size, (state, modelview),
                           tangent_block_size_for(features) if block_size is None else None))


def _vec3(x):
    return (x[..., 0], x[..., 1], x[..., 2])


def shade_vertices(
    state: LightingState,
    positions: Float[Array, "N 3"] | Float[Array, "N 4"],
    normals: Float[Array, "N 3"] | None = None,
    colors: Float[Array, "N 4"] | None = None,
    *,
    modelview: Float[Array, "4 4"] | None = None,
    keep: Iterable[str] = (),
    features: Features | None = None,
) -> Shaded:
    """Lit colours of object-space vertices drawn under ``modelview`` (identity by default).

    ``normals`` default to (0, 0, 1) and ``colors`` to ``state.current_color``, as glNormal
    and glColor do. The kernel is compiled once per static key: pass ``features`` (from
    :func:`jaxlight.features_of`) to reuse one key for a batch or a fit, or ``keep`` to keep
    the terms of free parameters live.
    """
    positions = jnp.asarray(positions, dtype=jnp.result_type(float))
    dtype = positions.dtype
    if normals is None:
        normals = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], dtype), positions.shape[:-1] + (3,))
    normals = jnp.asarray(normals, dtype)
    if colors is not None:
        colors = jnp.asarray(colors, dtype)
    modelview = jnp.eye(4, dtype=dtype) if modelview is None else jnp.asarray(modelview, dtype)
    if features is None:
        features = features_of(state, keep)
    return _shade_vertices(features, state, modelview, positions, normals, colors)
