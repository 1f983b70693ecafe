"""The traced model of a capture: pure functions of a static configuration and arrays.

:class:`ViewModel` is everything static about a view's image (the lighting key, the render
settings, the free globals' description, the image size); the arrays are arguments, never
closed over, so that the compiled programs (:mod:`fit.capture.engine`) depend on shapes only
and are kept between processes by :mod:`jaxlight.program_cache`:

* ``mesh``: :class:`MeshArrays` (positions, normals, triangles, the colours' alpha);
* ``world``: the lighting state with the lights in world coordinates;
* ``u``: the raw free globals (:func:`fit.free`), applied in world coordinates, then every
  light carried to each view's eye space (:func:`to_eye`).

:func:`linearization` is the program of one chunk of views: the residuals, their JVPs along
the colour classes' indicators and the globals from one ``jax.linearize`` at the current
point, with the class JVPs turned into the colour Jacobian's non-zeros
(:mod:`fit.capture.colouring`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

import jaxlight
from jaxlight.features import Features
from jaxlight.mesh import Mesh
from jaxlight.scene import RenderSettings

__all__ = ["ViewModel", "MeshArrays", "to_eye", "world_state", "view_image", "chunk_residuals", "linearization",
           "image_program"]


class MeshArrays(NamedTuple):
    """The mesh's arrays: ``positions`` (N, 3), ``normals`` (N, 3), ``triangles`` (M, 3)
    int32 and ``alpha`` (N,), the vertex colours' alpha (kept at its start value)."""

    positions: Float[Array, "N 3"]
    normals: Float[Array, "N 3"]
    triangles: Int[Array, "M 3"]
    alpha: Float[Array, " N"]


@dataclasses.dataclass(frozen=True)
class ViewModel:
    """The static configuration of a view's image: ``features`` (the lighting key),
    ``settings``, ``spot_antialias``, ``params`` (the free globals, :class:`fit.params.Param`,
    in the raw vector's order), ``num_classes`` (colour classes of the vertices; 0 when the
    colours are not free), ``width`` x ``height``."""

    features: Features
    settings: RenderSettings
    spot_antialias: bool
    params: tuple
    num_classes: int
    width: int
    height: int


def to_eye(state: jaxlight.LightingState, view: Float[Array, "4 4"]) -> jaxlight.LightingState:
    """``state`` (lights in world coordinates) with every light carried to eye space by the
    view matrix: position ``M p``, spot direction ``M[:3, :3] d`` (traceable)."""
    for i, light in enumerate(state.lights):
        pos = view @ jnp.asarray(light.position, view.dtype)
        sd = view[:3, :3] @ jnp.asarray(light.spot_direction, view.dtype)
        state = state.with_light(i, position=pos, spot_direction=sd)
    return state


def to_eye_host(state: jaxlight.LightingState, view: np.ndarray) -> jaxlight.LightingState:
    """:func:`to_eye` on the host (NumPy, the view's dtype) for the enabled lights of a
    concrete state (a disabled light reaches neither the lighting key nor the rasterizer)."""
    view = np.asarray(view)
    for i, light in enumerate(state.lights):
        if not light.enabled:
            continue
        pos = view @ np.asarray(light.position, view.dtype)
        sd = view[:3, :3] @ np.asarray(light.spot_direction, view.dtype)
        state = state.with_light(i, position=pos, spot_direction=sd)
    return state


def world_state(params: tuple, world: jaxlight.LightingState, u) -> jaxlight.LightingState:
    """The world-frame state at raw ``u`` (traceable): each free global's natural value
    (its bounds transform of its raw slice) written into ``world``."""
    k = 0
    for p in params:
        world = p.set(world, p.natural(u[k:k + p.raw_size]))
        k += p.raw_size
    return world


def view_image(model: ViewModel, mesh: MeshArrays, world, colours: Float[Array, "N 3"], u, modelview, projection,
               fragments) -> Float[Array, "H W 4"]:
    """The rendered (H, W, 4) image of one view (traceable)."""
    state = to_eye(world_state(model.params, world, u), modelview)
    cols = jnp.concatenate([colours.astype(mesh.alpha.dtype), mesh.alpha[:, None]], axis=1)
    scene = jaxlight.Scene(state=state, mesh=Mesh(mesh.positions, mesh.normals, mesh.triangles, cols),
                           camera=jaxlight.Camera(modelview=modelview, projection=projection, width=model.width,
                                                  height=model.height), settings=model.settings)
    return jaxlight.render(scene, "hard", features=model.features, fragments=fragments,
                           spot_antialias=model.spot_antialias)


def chunk_residuals(model: ViewModel, mesh: MeshArrays, world, colours, u, data) -> Float[Array, "B H W 3"]:
    """Weighted residuals of one chunk of views (traceable); ``data = (modelview,
    projection, fragments, photo, sqrt_weight)``, each with a leading axis of views."""
    mv, pj, frags, photo, sw = data

    def one(mv, pj, fr, ph, w):
        img = view_image(model, mesh, world, colours, u, mv, pj, fr)[..., :3]
        return w[..., None] * (img - ph)

    return jax.vmap(one)(mv, pj, frags, photo, sw)


def linearization(model: ViewModel, mesh: MeshArrays, world, onehot, colours, u, data, corners, classes):
    """``(r (R, 3), W (R, 3, 3), ju (R, 3, p))`` of a chunk of views: the residuals, the
    colour Jacobian's non-zeros and the Jacobian with respect to the raw globals, from one
    ``jax.linearize`` at ``(colours, u)`` (so the [0, 1] clamps of vertex and fragment colours
    are linearised where they are). ``onehot`` (K, N): the colour classes' indicators;
    ``corners`` (B, H, W, 3) the pixels' corner vertex ids; ``classes`` (N,) each vertex's
    class."""
    p = sum(q.raw_size for q in model.params)
    r, jvp = jax.linearize(lambda c, q: chunk_residuals(model, mesh, world, c, q, data), colours, u)
    zc, zu = jnp.zeros_like(colours), jnp.zeros_like(u)
    if model.num_classes:
        jc = jax.vmap(lambda e: jvp(jnp.broadcast_to(e[:, None], colours.shape), zu))(onehot)
        w = corner_weights(jc, corners, classes)
    else:
        w = jnp.zeros(r.shape[:-1] + (3, 3), r.dtype)
    ju = jax.vmap(lambda t: jvp(zc, t))(jnp.eye(p, dtype=u.dtype)) if p else jnp.zeros((0,) + r.shape, r.dtype)
    return r.reshape(-1, 3), w.reshape(-1, 3, 3), jnp.moveaxis(ju, 0, -1).reshape(r.size // 3, 3, ju.shape[0])


def corner_weights(jc: Float[Array, "K B H W 3"], corners: Array, classes: Array) -> Array:
    """The colour Jacobian's non-zeros ``(B, H, W, 3 corners, 3 channels)`` from the class
    JVPs: corner k of pixel p takes the JVP of its vertex's class (traceable)."""
    cls = classes[corners]  # (B, H, W, 3)
    jt = jnp.moveaxis(jc, 0, -2)  # (B, H, W, K, 3)
    return jnp.take_along_axis(jt, cls[..., None], axis=-2)  # (B, H, W, 3, 3)


def image_program(model: ViewModel, mesh: MeshArrays, world, colours, u, modelview, projection, fragments):
    """:func:`view_image` as a program (a tuple of one image)."""
    return (view_image(model, mesh, world, colours, u, modelview, projection, fragments),)
