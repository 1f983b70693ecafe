"""Per-fragment (Phong-interpolated) lighting: the same equation, evaluated at every pixel.

OpenGL 1.x lights the vertices and interpolates the colours (Gouraud, ``PER_VERTEX``). Per
fragment, the inputs of the equation are interpolated instead and
the per-vertex equation (:func:`jaxlight.lighting.shade`, or its CPU evaluation, chosen by
``evaluation`` as for :func:`jaxlight.shade_vertices`) runs on the flattened fragment arrays:

    V_f = Σ_k b_k V_k            eye-space position (perspective-correct barycentrics b)
    n_f = Σ_k b_k n_k / |Σ_k b_k n_k|   eye-space normal, renormalised (``renormalize``)
    c_f = Σ_k b_k c_k            the per-vertex glColor (read only by COLOR_MATERIAL / no lighting)

``V_k`` and ``n_k`` are what the per-vertex path lights: ``V = (M p).xyz / (M p).w`` and
``n = N n_object`` then NORMALIZE / RESCALE_NORMAL (:mod:`jaxlight.transform`). The
barycentrics are the rasterizer's (hard: perspective-correct with respect to the original
corners, so ``V_f`` is the eye-space point of the triangle under the pixel centre; soft:
PyTorch3D's clipped ones). FLAT shading becomes facet lighting: ``n`` and ``c`` are the
provoking vertex's, ``V`` still varies per fragment. Two-sided lighting computes the front
and the back colour of every fragment and picks one by the face's window-space winding;
SEPARATE_SPECULAR_COLOR adds the clamped secondary colour to the clamped primary one
(``clamp_vertex_color`` clamps the fragment's lit colour as it clamps a vertex's), and
``clamp_fragment_color`` clamps the sum. The static feature key is the same as per vertex,
so a term the key leaves out (a spot, attenuation, specular, the back colour) is not
computed per fragment either.

The spot cone edge. With the exact cutoff (GL's), a fragment is inside or outside the cone:
the image is a step function of ``spot_cutoff`` in every pixel and its derivative with
respect to the cutoff is 0 almost everywhere — honestly so, in hard and in soft mode (soft
rasterization softens silhouettes, not the cone). ``spot_antialias=True`` (hard mode) box-
filters that step at the pixel scale instead, so that a fit can free the cutoff: with
``g = v · ŝ - cos(cutoff)`` at each fragment and ``w`` its change from one pixel to the next
(``|∇g|`` by central differences over covered neighbours), a pixel the edge crosses
(``|g| < w / 2``) takes

    c = α c_inside + (1 - α) c_outside,     α = 1/2 + g / w

(the linear-ramp estimate of the fraction of the pixel inside the cone; ``c_inside``: the
same equation with the light's cone test passing, falloff kept; ``c_outside``: the light
contributing nothing). Every other pixel keeps the exact colour. The edge is then at most
one pixel wide, ``∂c/∂cutoff`` is non-zero exactly where the cone edge crosses a covered
pixel, and the image tends to the exact one as the resolution grows. It costs two more
evaluations of the equation per spot light.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from . import raster, safe, transform
from .features import Features
from .lighting import Shaded, cone_margin
from .lighting_cpu import shade_with
from .state import LightingState


def fragment_inputs(
    state: LightingState,
    modelview: Float[Array, "4 4"],
    positions: Float[Array, "N 3"] | Float[Array, "N 4"],
    normals: Float[Array, "N 3"],
    colors: Float[Array, "N 4"] | None,
    fragments,
    *,
    flat: bool = False,
    provoking: str = "LAST",
    renormalize: bool = True,
):
    """Eye-space position ``V`` (..., 3), normal ``n`` (..., 3) and colour ``c`` (..., 4)
    (None when ``colors`` is None) of every fragment, shaped like ``fragments.face_id``
    plus the channel axis. Empty fragments get 0 (the lighting's safe functions keep them
    finite; the blend discards them)."""
    V = transform.eye_positions(modelview, positions)
    n = transform.eye_normals(modelview, normals, normalize=state.normalize, rescale_normal=state.rescale_normal)
    Vf = raster.interpolate(V, fragments)
    if flat:  # facet lighting: the provoking vertex's normal and colour, the fragment's V
        kw = dict(flat=True, provoking=provoking)
        nf = raster.interpolate(n, fragments, **kw)
        cf = None if colors is None else raster.interpolate(colors, fragments, **kw)
    else:  # one gather of the 3 (+ 4) channels
        attr = n if colors is None else jnp.concatenate([n, colors.astype(n.dtype)], axis=-1)
        a = raster.interpolate(attr, fragments)
        nf, cf = a[..., :3], (None if colors is None else a[..., 3:])
    if renormalize:
        nf = jnp.stack(safe.normalize((nf[..., 0], nf[..., 1], nf[..., 2])), axis=-1)
    return Vf, nf, cf


def colour_sum(shaded: Shaded, front_facing: Bool[Array, "F"] | None, clamp_fragment_color: bool):
    """Primary + secondary (separate specular), front or back by facing, then the fragment
    clamp: the per-fragment counterpart of :func:`jaxlight.pipeline.fragment_colors`."""

    def total(primary, secondary):
        return primary if secondary is None else primary + secondary

    front = total(shaded.front, shaded.front_secondary)
    if shaded.back is shaded.front and shaded.back_secondary is shaded.front_secondary:
        c = front
    else:
        c = jnp.where(front_facing[..., None], front, total(shaded.back, shaded.back_secondary))
    return safe.clamp01(c) if clamp_fragment_color else c


def _flat(x, channels):
    return None if x is None else x.reshape(-1, channels)


def light_fragments(
    features: Features,
    state: LightingState,
    modelview: Float[Array, "4 4"],
    positions: Float[Array, "N 3"] | Float[Array, "N 4"],
    normals: Float[Array, "N 3"],
    colors: Float[Array, "N 4"] | None,
    fragments,
    *,
    front_facing: Bool[Array, "H W"] | Bool[Array, "H W K"],
    flat: bool = False,
    provoking: str = "LAST",
    clamp_fragment_color: bool = True,
    renormalize: bool = True,
    spot_antialias: bool = False,
    evaluation: str = "auto",
):
    """The fragment colours (..., 4) (before blending) of SPEC.md's equation evaluated per
    fragment; see the module docstring. ``front_facing`` is per fragment, like
    ``fragments.face_id``. Pure and traceable; ``features`` must be static."""
    if not features.needs_vertex_colors:
        colors = None  # nothing reads them: no need to interpolate them
    Vf, nf, cf = fragment_inputs(state, modelview, positions, normals, colors, fragments,
                                 flat=flat, provoking=provoking, renormalize=renormalize)
    lead = fragments.face_id.shape
    V, n, c = _flat(Vf, 3), _flat(nf, 3), _flat(cf, 4)
    ff = front_facing.reshape(-1)

    def evaluate(s: LightingState):
        return colour_sum(shade_with(evaluation, features, s, V, n, c), ff, clamp_fragment_color).reshape(lead + (4,))

    out = evaluate(state)
    if not spot_antialias:
        return out
    if len(lead) != 2:
        raise ValueError("spot_antialias=True needs hard fragments (H, W): the cone edge is "
                         "box-filtered over neighbouring pixels")
    for key in features.lights:
        if not key.spot:
            continue
        i = key.index
        alpha, edge = _cone_coverage(state, i, key.positional, Vf, fragments.face_id >= 0)
        # The cone test passing with the falloff kept: the 90° cone (v · ŝ >= 0) holds every
        # edge pixel of a cutoff below 90 (a cutoff of 180 would drop the falloff: no spot).
        inside = evaluate(eqx.tree_at(lambda s: s.lights[i].spot_cutoff, state, jnp.asarray(90.0, Vf.dtype)))
        zero = jnp.zeros(4, Vf.dtype)
        outside = evaluate(eqx.tree_at(lambda s: (s.lights[i].ambient, s.lights[i].diffuse, s.lights[i].specular),
                                       state, (zero, zero, zero)))
        a = alpha[..., None]
        out = jnp.where(edge[..., None], a * inside + (1 - a) * outside, out)
    return out


def _cone_coverage(state: LightingState, i: int, positional: bool, Vf, covered):
    """(α, edge) per pixel for light i's cone: α = 1/2 + g / w on the pixels the edge
    crosses (``edge``), with g = v · ŝ - cos(cutoff) evaluated as :func:`jaxlight.lighting.spot_factor`
    tests it (:func:`~jaxlight.lighting.cone_margin`) and w = |∇g| per pixel (central
    differences over covered neighbours)."""
    light = state.lights[i]
    p = light.position
    if positional:
        v = safe.normalize(tuple(Vf[..., k] - p[k] / p[3] for k in range(3)))  # light -> fragment
    else:
        v = safe.neg(safe.normalize((p[0], p[1], p[2])))
        v = tuple(jnp.broadcast_to(x, covered.shape) for x in v)
    s_hat = safe.normalize((light.spot_direction[0], light.spot_direction[1], light.spot_direction[2]))
    g = cone_margin(v, s_hat, light.spot_cutoff)
    gx, gy = _central_difference(g, covered, 1), _central_difference(g, covered, 0)
    w = safe.length((gx, gy, jnp.zeros_like(gx)))
    edge = covered & (2 * jnp.abs(g) < w)
    alpha = 0.5 + g / jnp.where(edge, w, 1.0)
    return jnp.clip(alpha, 0.0, 1.0), edge


def _central_difference(g, covered, axis: int):
    """dg per pixel along ``axis``: (g[+1] - g[-1]) / 2 where both neighbours are covered,
    the one-sided difference where one is, 0 where none is."""
    def shift(x, k, fill):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (1, 0) if k > 0 else (0, 1)
        sl = [slice(None), slice(None)]
        sl[axis] = slice(0, -1) if k > 0 else slice(1, None)
        return jnp.pad(x[tuple(sl)], pad, constant_values=fill)

    g0 = jnp.where(covered, g, 0.0)
    prev_ok, next_ok = shift(covered, +1, False) & covered, shift(covered, -1, False) & covered
    prev, nxt = shift(g0, +1, 0.0), shift(g0, -1, 0.0)
    both = prev_ok & next_ok
    return jnp.where(both, (nxt - prev) / 2,
                     jnp.where(next_ok, nxt - g0, jnp.where(prev_ok, g0 - prev, 0.0)))
