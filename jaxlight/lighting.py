"""The OpenGL lighting equation (SPEC.md; OpenGL 2.1 §2.14.1), per vertex, per channel:

    c = e_cm + a_cm a_cs
        + Σ_i att_i spot_i ( a_cm a_cli + (n ⊙ VP_i) d_cm d_cli + f_i (n ⊙ ĥ_i)^s_rm s_cm s_cli )

with a ⊙ b = max(a · b, 0), everything in eye space. The code below follows that line term by
term. What it computes is chosen by the static :class:`~jaxlight.features.Features` key: a
light the key leaves out, or a term of a light (spot, attenuation, specular, the per-vertex eye
vector, the back colour), is not in the traced program at all.

Inputs are structure-of-arrays: V and n are tuples (x, y, z) of (N,) arrays. This layout is
what XLA:CPU vectorises well (PERF_NOTES.md); :func:`shade` converts from and to (N, k).
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import safe
from .features import Features, LightKey
from .safe import Vec3, dot, neg
from .state import Light, LightingState, Material

RGBA = tuple  # (r, g, b, a): four arrays or scalars


class Shaded(NamedTuple):
    """Per-vertex colours, each (N, 4). ``back`` is the colour a back-facing polygon uses
    (equal to ``front`` without two-sided lighting). The secondary colours hold the specular
    sum under SEPARATE_SPECULAR_COLOR (alpha 0, as the spec says) and are None otherwise."""

    front: Float[Array, "N 4"]
    back: Float[Array, "N 4"]
    front_secondary: Optional[Float[Array, "N 4"]] = None
    back_secondary: Optional[Float[Array, "N 4"]] = None


class FaceMaterial(NamedTuple):
    """One face's material with the vertex colour substituted where COLOR_MATERIAL says:
    e_cm, a_cm, d_cm, s_cm (RGBA each) and the shininess s_rm."""

    emission: RGBA
    ambient: RGBA
    diffuse: RGBA
    specular: RGBA
    shininess: Array


def face_material(material: Material, replaced: frozenset[str], color: RGBA | None) -> FaceMaterial:
    def prop(name):
        if name in replaced:
            return color
        value = getattr(material, name)
        return tuple(value[..., c] for c in range(4))

    return FaceMaterial(
        prop("emission"), prop("ambient"), prop("diffuse"), prop("specular"), material.shininess
    )


class LightGeometry(NamedTuple):
    """What light i contributes before the face's normal enters: VP_i, att_i spot_i, ĥ_i."""

    VP: Vec3  # unit vector from the vertex to the light
    att_spot: Array | float  # att_i * spot_i
    h: Vec3 | None  # Blinn half vector, None when the light has no specular term


def attenuation(light: Light, d):
    """att = 1 / (k_c + k_l d + k_q d²), d the distance from the vertex to the light."""
    k_c, k_l, k_q = light.constant_attenuation, light.linear_attenuation, light.quadratic_attenuation
    return safe.reciprocal_attenuation(k_c + k_l * d + k_q * d * d)


def spot_factor(key: LightKey, light: Light, v: Vec3):
    """spot = (v ⊙ ŝ)^spot_exponent inside the cone (v · ŝ >= cos cutoff), 0 outside.

    v is the unit vector from the light to the vertex. A vertex exactly on the cone edge is
    inside (the spec; Mesa tests strictly). cos 90° is taken as exactly 0 so that the
    90° cone is exactly a half-space.
    """
    s_hat = safe.normalize(tuple(light.spot_direction[..., c] for c in range(3)))
    v_dot_s = dot(v, s_hat)
    cutoff = light.spot_cutoff
    cos_cutoff = jnp.where(cutoff == 90, 0.0, jnp.cos(jnp.deg2rad(cutoff)))
    inside = v_dot_s >= cos_cutoff
    if key.spot_exponent:
        falloff = safe.pow0(jnp.maximum(v_dot_s, 0), light.spot_exponent)
    else:
        falloff = 1.0  # x^0 = 1
    return jnp.where(inside, falloff, 0.0)


def light_geometry(key: LightKey, light: Light, V: Vec3, VP_e: Vec3) -> LightGeometry:
    """VP_i, att_i spot_i and ĥ_i = normalize(VP_i + VP_e) for one light.

    Each optional term runs under its own ``jax.named_scope`` ("attenuation", "spot",
    "specular"), so the compiled program shows which terms a key kept (the tests read it).
    """
    p = light.position
    if key.positional:
        to_light = safe.sub(tuple(p[..., c] / p[..., 3] for c in range(3)), V)
        VP = safe.normalize(to_light)
    else:
        to_light = None
        VP = safe.normalize(tuple(p[..., c] for c in range(3)))
    att_spot = 1.0
    if key.attenuated:
        with jax.named_scope("attenuation"):
            att_spot = attenuation(light, safe.length(to_light))
    if key.spot:
        with jax.named_scope("spot"):
            att_spot = att_spot * spot_factor(key, light, neg(VP))
    h = None
    if key.specular:
        with jax.named_scope("specular"):
            h = safe.normalize(safe.add(VP, VP_e))
    return LightGeometry(VP, att_spot, h)


class Sums(NamedTuple):
    """Running sums over lights, per channel (r, g, b): the light parts of the equation
    before the face's material multiplies them.
    ambient:  Σ att spot a_cli       diffuse:  Σ att spot (n ⊙ VP) d_cli
    specular: Σ att spot f (n ⊙ ĥ)^s_rm s_cli"""

    ambient: RGBA
    diffuse: RGBA
    specular: RGBA


def _accumulate(total: RGBA, weight, color: Array) -> RGBA:
    return tuple(total[c] + weight * color[..., c] for c in range(3))


def face_terms(key: LightKey, light: Light, geo: LightGeometry, n: Vec3, shininess):
    """(n ⊙ VP) and f (n ⊙ ĥ)^s_rm for one face's normal n."""
    n_dot_VP = dot(n, geo.VP)
    diffuse = jnp.maximum(n_dot_VP, 0)
    specular = None
    if key.specular:
        with jax.named_scope("specular"):
            f = n_dot_VP > 0
            specular = jnp.where(f, safe.pow0(jnp.maximum(dot(n, geo.h), 0), shininess), 0.0)
    return diffuse, specular


def _combine(m: FaceMaterial, a_cs: Array, sums: Sums, separate: bool, clamp: bool):
    """c = e_cm + a_cm (a_cs + Σ att spot a_cli) + d_cm Σ(...) + s_cm Σ(...), alpha = d_cm's."""
    primary, secondary = [], []
    for c in range(3):
        color = m.emission[c] + m.ambient[c] * (a_cs[..., c] + sums.ambient[c]) + m.diffuse[c] * sums.diffuse[c]
        spec = m.specular[c] * sums.specular[c]
        if separate:
            secondary.append(spec)
        else:
            color = color + spec
        primary.append(color)
    alpha = m.diffuse[3]
    if clamp:
        primary = [jnp.clip(x, 0, 1) for x in primary]
        secondary = [jnp.clip(x, 0, 1) for x in secondary]
        alpha = jnp.clip(alpha, 0, 1)
    if separate:
        secondary.append(0.0)
    return primary + [alpha], secondary or None


def light_soa(
    features: Features, state: LightingState, V: Vec3, n: Vec3, color: RGBA | None
) -> tuple[RGBA, RGBA, RGBA | None, RGBA | None]:
    """The equation on structure-of-arrays input. Returns front, back, and the two secondary
    colours (None unless SEPARATE_SPECULAR_COLOR), each a tuple of 4 channels."""
    if not features.lighting:
        rgba = tuple(color)
        if features.clamp:
            rgba = tuple(jnp.clip(x, 0, 1) for x in rgba)
        return rgba, rgba, None, None

    zero = jnp.zeros_like(n[0])
    if features.local_viewer:
        with jax.named_scope("eye_vector"):
            VP_e = safe.normalize(neg(V))
    else:
        VP_e = (0.0, 0.0, 1.0)  # the viewer at infinity along +z
    front = face_material(state.front, features.color_material_front, color)
    back = face_material(state.back, features.color_material_back, color)
    ambient = (zero,) * 3
    diffuse = {"front": (zero,) * 3, "back_color": (zero,) * 3}
    specular = {"front": (zero,) * 3, "back_color": (zero,) * 3}
    # The back colour: the same equation with the back material and the normal negated.
    faces = [("front", n, front)] + ([("back_color", neg(n), back)] if features.two_side else [])

    for key in features.lights:
        light = state.lights[key.index]
        with jax.named_scope(f"light{key.index}"):
            geo = light_geometry(key, light, V, VP_e)
            if key.ambient:
                ambient = _accumulate(ambient, geo.att_spot, light.ambient)
            for name, n_face, m in faces:
                with jax.named_scope(name):
                    d, s = face_terms(key, light, geo, n_face, m.shininess)
                    if key.diffuse:
                        diffuse[name] = _accumulate(diffuse[name], geo.att_spot * d, light.diffuse)
                    if key.specular:
                        specular[name] = _accumulate(specular[name], geo.att_spot * s, light.specular)
        # XLA:CPU fuses every light into one huge expression and slows down by 16-60x
        # (PERF_NOTES.md); a barrier per light keeps each light its own loop.
        ambient, diffuse, specular = jax.lax.optimization_barrier((ambient, diffuse, specular))

    a_cs = state.light_model.ambient
    sep, clamp = features.separate_specular, features.clamp
    front_c, front_s = _combine(front, a_cs, Sums(ambient, diffuse["front"], specular["front"]), sep, clamp)
    if features.two_side:
        with jax.named_scope("back_color"):
            back_c, back_s = _combine(
                back, a_cs, Sums(ambient, diffuse["back_color"], specular["back_color"]), sep, clamp
            )
    else:
        back_c, back_s = front_c, front_s
    return front_c, back_c, front_s, back_s


def _soa(x: Array, k: int) -> tuple:
    return tuple(x[..., c] for c in range(k))


def _aos(channels, like: Array) -> Array:
    return jnp.stack([jnp.broadcast_to(c, like.shape).astype(like.dtype) for c in channels], axis=-1)


def shade(
    features: Features,
    state: LightingState,
    V: Float[Array, "N 3"],
    n: Float[Array, "N 3"],
    colors: Float[Array, "N 4"] | None = None,
) -> Shaded:
    """Light eye-space vertices V with eye-space normals n (used as given: GL_NORMALIZE and
    GL_RESCALE_NORMAL belong to :mod:`jaxlight.transform`). ``colors`` are the per-vertex
    glColor values; None means ``state.current_color`` for every vertex. Pure and
    traceable: jit it with ``features`` static (see :func:`jaxlight.shade_vertices`)."""
    like = n[..., 0]
    if colors is None:
        colors = jnp.broadcast_to(state.current_color, like.shape + (4,))
    color = _soa(colors, 4) if features.needs_vertex_colors else None
    f, b, fs, bs = light_soa(features, state, _soa(V, 3), _soa(n, 3), color)
    front = _aos(f, like)
    back = front if b is f else _aos(b, like)
    front_s = None if fs is None else _aos(fs, like)
    back_s = None if bs is None else (front_s if bs is fs else _aos(bs, like))
    return Shaded(front, back, front_s, back_s)
