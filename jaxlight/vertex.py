"""The per-vertex pipeline: transform to eye space, then light (glBegin .. glEnd without the
rasterizer). This is what ``jaxlight shade`` computes."""

from __future__ import annotations

from typing import Iterable

import jax.numpy as jnp
from jaxtyping import Array, Float

from . import lighting_cpu, transform
from .xla import top_level_jit
from .features import Features, features_of
from .lighting import Shaded, shade
from .state import LightingState


@top_level_jit(static_argnums=0, static_argnames="evaluation")
def _shade_vertices(features: Features, state, modelview, positions, normals, colors,
                    evaluation: str = "auto") -> Shaded:
    """transform (eye-space V and n, GL_NORMALIZE / GL_RESCALE_NORMAL), then the equation."""
    if lighting_cpu.resolve(evaluation) == "cpu":
        return lighting_cpu.shade_transformed(features, state, modelview, positions, normals, colors)
    V = transform.eye_positions(modelview, positions)
    n = transform.eye_normals(modelview, normals, normalize=state.normalize, rescale_normal=state.rescale_normal)
    return shade(features, state, V, n, colors)


def shade_vertices(
    state: LightingState,
    positions: Float[Array, "N 3"] | Float[Array, "N 4"],
    normals: Float[Array, "N 3"] | None = None,
    colors: Float[Array, "N 4"] | None = None,
    *,
    modelview: Float[Array, "4 4"] | None = None,
    keep: Iterable[str] = (),
    features: Features | None = None,
    evaluation: str = "auto",
) -> Shaded:
    """Lit colours of object-space vertices drawn under ``modelview`` (identity by default).

    ``normals`` default to (0, 0, 1) and ``colors`` to ``state.current_color``, as glNormal
    and glColor do. The kernel is compiled once per static key: pass ``features`` (from
    :func:`jaxlight.features_of`) to reuse one key for a batch or a fit, or ``keep`` to keep
    the terms of free parameters live.

    ``evaluation``: ``"reference"`` evaluates :func:`jaxlight.lighting.shade` (the equation
    as SPEC.md writes it), ``"cpu"`` the same equation in :mod:`jaxlight.lighting_cpu`'s
    layout, ``"auto"`` the latter on the CPU backend and the reference elsewhere.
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
    return _shade_vertices(features, state, modelview, positions, normals, colors, evaluation=lighting_cpu.resolve(evaluation))
