"""The OpenGL lighting equation (SPEC.md; OpenGL 2.1 §2.14.1), evaluated term by term.

For a vertex V (eye space) with normal n, per colour channel:

    c = e_cm + a_cm a_cs
        + Σ_i att_i spot_i ( a_cm a_cli + (n ⊙ VP_i) d_cm d_cli + f_i (n ⊙ ĥ_i)^s_rm s_cm s_cli )

with a ⊙ b = max(a · b, 0). ``e_cm, a_cm, d_cm, s_cm, s_rm`` are the material's emission,
ambient, diffuse, specular and shininess, ``a_cs`` the light model's ambient, ``a_cli, d_cli,
s_cli`` light i's colours. Each function below is one line of that formula; its docstring
gives the line. Colours are RGBA, and the result's alpha is the diffuse alpha d_cm.

What is evaluated is chosen by the static key :class:`~jaxlight.features.Features`: a
disabled light, a spot term of a light that is no spot, the attenuation of an unattenuated
light, a specular term that cannot be non-zero, the eye vector without a local viewer and the
back colour without two-sided lighting are not in the traced program at all. Each optional
part runs under a ``jax.named_scope`` (``light<i>``, ``attenuation``, ``spot``, ``specular``,
``eye_vector``, ``back_color``), so a compiled program shows what it kept.

Vectors are tuples (x, y, z) of same-shaped arrays (:mod:`jaxlight.safe`): the equation reads
the same as with (N, 3) arrays, and XLA vectorises flat component arrays far better. The
numerics at the singular points (pow(0, 0), a light at the vertex, a zero denominator) are
those of :mod:`jaxlight.safe`: finite values and finite derivatives everywhere.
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

__all__ = ["Shaded", "shade", "attenuation", "cone_margin", "spot_factor", "light_vector", "half_vector"]


class Shaded(NamedTuple):
    """Per-vertex colours, (N, 4) each. ``back`` is the colour a back-facing polygon uses
    (``back is front`` without two-sided lighting). The secondary colours hold the specular
    sum under SEPARATE_SPECULAR_COLOR (alpha 0, as the spec says) and are None otherwise."""

    front: Float[Array, "N 4"]
    back: Float[Array, "N 4"]
    front_secondary: Optional[Float[Array, "N 4"]] = None
    back_secondary: Optional[Float[Array, "N 4"]] = None


class FaceMaterial(NamedTuple):
    """One face's e_cm, a_cm, d_cm, s_cm (RGBA: (4,), or (N, 4) where COLOR_MATERIAL puts the
    per-vertex colour in their place) and s_rm."""

    emission: Array
    ambient: Array
    diffuse: Array
    specular: Array
    shininess: Array


def face_material(material: Material, replaced: frozenset[str], color: Array | None) -> FaceMaterial:
    """glColorMaterial: the vertex colour replaces the properties named in ``replaced``."""

    def prop(name):
        return color if name in replaced else getattr(material, name)

    return FaceMaterial(prop("emission"), prop("ambient"), prop("diffuse"), prop("specular"), material.shininess)


def light_vector(key: LightKey, light: Light, V: Vec3) -> tuple[Vec3, Array | None, Array | None]:
    """VP_i, the unit vector from V to the light, and d, the distance to it.

    Positional (w != 0): VP = normalize(xyz / w - V). Directional (w = 0): VP =
    normalize(xyz), the same for every vertex, and no distance. Returns (VP, d, directional):
    ``directional`` is None when the key knows w statically, else the traced test w == 0
    (both cases are evaluated and one is selected per value).
    """
    p = light.position
    xyz = (p[0], p[1], p[2])
    if key.positional is False:
        return safe.normalize(xyz), None, None
    w = p[3]
    directional = None if key.positional else w == 0
    w_safe = w if key.positional else jnp.where(directional, 1.0, w)
    VP, d = safe.normalize_with_length(safe.sub(tuple(x / w_safe for x in xyz), V))
    if directional is not None:
        VP = tuple(jnp.where(directional, u, v) for u, v in zip(safe.normalize(xyz), VP))
    return VP, d, directional


def attenuation(light: Light, d, directional=None):
    """att_i = 1 / (k_c + k_l d + k_q d²), d the distance from the vertex to the light; 1 for
    a directional light."""
    k_c, k_l, k_q = light.constant_attenuation, light.linear_attenuation, light.quadratic_attenuation
    att = safe.reciprocal_attenuation(k_c + k_l * d + k_q * d * d)
    return att if directional is None else jnp.where(directional, 1.0, att)


def cone_margin(v: Vec3, s_hat: Vec3, cutoff):
    """g = v · ŝ - cos(cutoff) for unit v and ŝ: >= 0 inside the spot cone, < 0 outside
    (cutoff in degrees).

    Near a small cutoff v · ŝ and cos(cutoff) both round to 1 in float32 (cos 1e-4 rad does)
    and their difference cancels, so in front of the light (v · ŝ > 0) the same quantity is
    evaluated as (1 - cos c) - (1 - cos θ) = 2 sin²(c/2) - |v × ŝ|² / (1 + v · ŝ), θ the
    angle between v and ŝ: both terms are small and exact to float precision there, and
    |v × ŝ| = 0 for parallel vectors whatever their rounded lengths, so a vertex on the axis
    of a cutoff-0 cone is on the edge (g = 0), inside. (This is the test
    |v - ŝ|² <= 4 sin²(c/2) of unit vectors, without |v - ŝ|'s sensitivity to the length
    of v.) For a cutoff of exactly 90 the plain v · ŝ (cos 90° = 0) is used, so the 90°
    cone is exactly the half-space v · ŝ >= 0; behind the light (v · ŝ <= 0, and v = 0 for a
    light at the vertex) so it is too. The derivative with respect to the cutoff is sin(c)
    per radian in both forms, at 90 too.
    """
    v_dot_s = dot(v, s_hat)
    c = jnp.deg2rad(cutoff)
    cos_c = jnp.cos(c)
    plain = v_dot_s - jnp.where(cutoff == 90, cos_c - jax.lax.stop_gradient(cos_c), cos_c)  # 0 at 90, slope kept
    front = v_dot_s > 0
    x = (v[1] * s_hat[2] - v[2] * s_hat[1], v[2] * s_hat[0] - v[0] * s_hat[2], v[0] * s_hat[1] - v[1] * s_hat[0])
    half = jnp.sin(0.5 * c)
    sine = 2 * half * half - dot(x, x) / (1 + jnp.where(front, v_dot_s, 0.0))
    return jnp.where(front & (cutoff != 90), sine, plain)


def spot_factor(key: LightKey, light: Light, v: Vec3):
    """spot_i = (v ⊙ ŝ)^spot_exponent inside the cone (v · ŝ >= cos cutoff), 0 outside, 1 for a
    cutoff of 180 (no spot). v is the unit vector from the light to the vertex, ŝ the
    normalised spot direction.

    A vertex exactly on the cone's edge is inside (the spec; Mesa tests strictly). The test
    is :func:`cone_margin` >= 0, which does not cancel near small cutoffs and keeps the 90°
    cone exactly the half-space v · ŝ >= 0.
    """
    s_hat = safe.normalize((light.spot_direction[0], light.spot_direction[1], light.spot_direction[2]))
    cutoff = light.spot_cutoff
    inside = cone_margin(v, s_hat, cutoff) >= 0
    falloff = safe.pow0(jnp.maximum(dot(v, s_hat), 0), light.spot_exponent) if key.spot_exponent else 1.0
    return jnp.where(cutoff == 180, 1.0, jnp.where(inside, falloff, 0.0))


def half_vector(VP: Vec3, VP_e: Vec3) -> Vec3:
    """ĥ_i = normalize(VP_i + VP_e), the Blinn half vector."""
    return safe.normalize(safe.add(VP, VP_e))


class LightGeometry(NamedTuple):
    """What light i contributes before a face's normal enters: VP_i, att_i spot_i and ĥ_i
    (None when the light has no specular term)."""

    VP: Vec3
    att_spot: Array | float
    h: Vec3 | None


def light_geometry(key: LightKey, light: Light, V: Vec3, VP_e: Vec3) -> LightGeometry:
    """VP_i, att_i spot_i and ĥ_i for one light, the terms its key keeps."""
    VP, d, directional = light_vector(key, light, V)
    att_spot = 1.0
    if key.attenuated:
        with jax.named_scope("attenuation"):
            att_spot = attenuation(light, d, directional)
    if key.spot:
        with jax.named_scope("spot"):
            att_spot = att_spot * spot_factor(key, light, neg(VP))
    h = None
    if key.specular:
        with jax.named_scope("specular"):
            h = half_vector(VP, VP_e)
    return LightGeometry(VP, att_spot, h)


def diffuse_factor(n: Vec3, VP: Vec3):
    """n ⊙ VP_i = max(n · VP_i, 0)."""
    return jnp.maximum(dot(n, VP), 0)


def specular_factor(n: Vec3, VP: Vec3, h: Vec3, shininess):
    """f_i (n ⊙ ĥ_i)^s_rm, with f_i = 1 where n · VP_i > 0 and 0 elsewhere (no highlight on a
    surface that faces away from the light)."""
    f = dot(n, VP) > 0
    return jnp.where(f, safe.pow0(jnp.maximum(dot(n, h), 0), shininess), 0.0)


def _times(weight, rgba):
    """A per-vertex weight (N,) (or a scalar) times an RGBA colour: (N, 4) (or (4,))."""
    return jnp.asarray(weight)[..., None] * rgba


def face_colors(features: Features, state: LightingState, m: FaceMaterial, n: Vec3,
                geometry: list[tuple[LightKey, Light, LightGeometry]]) -> tuple[Array, Array | None]:
    """The primary colour e_cm + a_cm a_cs + Σ_i att_i spot_i (ambient + diffuse [+ specular])
    of one face, and the secondary (specular) colour under SEPARATE_SPECULAR_COLOR (else None),
    both unclamped, with alpha = d_cm's (the secondary's alpha is 0)."""
    primary = m.emission + m.ambient * state.light_model.ambient
    secondary = 0.0 if features.separate_specular else None
    for key, light, geo in geometry:
        with jax.named_scope(f"light{key.index}"):
            if key.ambient:
                primary = primary + _times(geo.att_spot, m.ambient * light.ambient)
            if key.diffuse:
                primary = primary + _times(geo.att_spot * diffuse_factor(n, geo.VP), m.diffuse * light.diffuse)
            if key.specular:
                with jax.named_scope("specular"):
                    weight = geo.att_spot * specular_factor(n, geo.VP, geo.h, m.shininess)
                    term = _times(weight, m.specular * light.specular)
                if secondary is None:
                    primary = primary + term
                else:
                    secondary = secondary + term
    shape = jnp.broadcast_shapes(n[0].shape + (4,), jnp.shape(primary))
    is_alpha = jnp.arange(4) == 3
    primary = jnp.where(is_alpha, jnp.broadcast_to(m.diffuse[..., 3:4], shape), jnp.broadcast_to(primary, shape))
    if secondary is not None:
        secondary = jnp.where(is_alpha, 0.0, jnp.broadcast_to(secondary, shape))
    return primary, secondary


def shade(
    features: Features,
    state: LightingState,
    V: Float[Array, "N 3"],
    n: Float[Array, "N 3"],
    colors: Float[Array, "N 4"] | None = None,
) -> Shaded:
    """Light eye-space vertices V with eye-space normals n (used as given: GL_NORMALIZE and
    GL_RESCALE_NORMAL belong to :mod:`jaxlight.transform`). ``colors`` are the per-vertex
    glColor values; None means ``state.current_color`` for every vertex.

    Without lighting the colour is the vertex colour. With it, the front colour is the
    equation with the front material; under two-sided lighting the back colour is the same
    equation with the back material and the normal negated. Each channel is clamped to [0, 1]
    when ``clamp_vertex_color`` is on (the secondary colour on its own).

    Pure and traceable: jit it with ``features`` static (as :func:`jaxlight.shade_vertices`
    does).
    """
    dtype = n.dtype
    if not features.needs_vertex_colors:
        colors = None
    elif colors is None:
        colors = jnp.broadcast_to(state.current_color, n.shape[:-1] + (4,)).astype(dtype)
    else:
        colors = jnp.asarray(colors, dtype)
    clamp = safe.clamp01 if features.clamp else (lambda x: x)
    if not features.lighting:
        c = clamp(colors)
        return Shaded(c, c)

    V3 = (V[..., 0], V[..., 1], V[..., 2])
    n3 = (n[..., 0], n[..., 1], n[..., 2])
    if features.local_viewer:
        with jax.named_scope("eye_vector"):
            VP_e = safe.normalize(neg(V3))  # the unit vector from V to the eye at the origin
    else:
        VP_e = (0.0, 0.0, 1.0)  # the viewer at infinity along +z
    geometry = []
    for key in features.lights:
        light = state.lights[key.index]
        with jax.named_scope(f"light{key.index}"):
            geometry.append((key, light, light_geometry(key, light, V3, VP_e)))

    def colours(material, replaced, normal):
        m = face_material(material, replaced, colors)
        primary, secondary = face_colors(features, state, m, normal, geometry)
        return clamp(primary), (None if secondary is None else clamp(secondary))

    front, front_secondary = colours(state.front, features.color_material_front, n3)
    if not features.two_side:
        return Shaded(front, front, front_secondary, front_secondary)
    with jax.named_scope("back_color"):
        back, back_secondary = colours(state.back, features.color_material_back, neg(n3))
    return Shaded(front, back, front_secondary, back_secondary)
