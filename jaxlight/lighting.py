"""The OpenGL lighting equation (SPEC.md; OpenGL 2.1 §2.14.1), per vertex, per channel:

    c = e_cm + a_cm a_cs
        + Σ_i att_i spot_i ( a_cm a_cli + (n ⊙ VP_i) d_cm d_cli + f_i (n ⊙ ĥ_i)^s_rm s_cm s_cli )

with a ⊙ b = max(a · b, 0), everything in eye space. The code below follows that line term by
term. What it computes is chosen by the static :class:`~jaxlight.features.Features` key: a
light the key leaves out, or a term of a light (spot, attenuation, specular, the per-vertex eye
vector, the back colour), is not in the traced program at all.

Layout, for speed on XLA:CPU (PERF_NOTES.md and ``benchmarks/``): vectors are
structure-of-arrays, tuples (x, y, z) of (M,) arrays, so the geometry vectorises; colours are
(M, 4) arrays built by broadcasting (weight[:, None] * rgba[None, :]), never by concatenating
channels; :func:`shade` evaluates the equation over blocks of vertices (:func:`blocked`),
so the per-light intermediates stay in cache instead of streaming through memory; and lights
of one key are evaluated as one ``vmap`` batch (:func:`light_groups`).
"""

from __future__ import annotations

import contextlib
import dataclasses
from functools import partial
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import safe
from .features import Features, LightKey
from .safe import Vec3, dot, neg
from .state import Light, LightingState, Material

TANGENT_BLOCK_SIZE = 262144  # one light: the derivative's blocks (measured: 10.7 ms at 10^6 vertices; 65536: 13.5; 32768: 37)
LIGHTS_PER_GROUP = 3  # lights of one key batched per product (measured: 2 and 3 fastest, 4 slower than none)
BLOCK_SIZE = 16384  # vertices per block of the scan: ~1 MB of intermediates per light


def block_size_for(features: Features) -> int | None:
    """Blocks pay off when each vertex is visited by several lights (the intermediates of
    one light then stay in cache for the next); one light is a single streaming pass, which
    XLA runs fastest unblocked and on both cores."""
    return BLOCK_SIZE if len(features.lights) > 1 else None


def tangent_block_size_for(features: Features) -> int | None:
    """Rows per block of the derivative where the value is one pass (:func:`blocked`)."""
    return TANGENT_BLOCK_SIZE if len(features.lights) <= 1 else None


def sums_by_matmul(features: Features) -> bool:
    """Form the colour sums as one matrix product (:class:`FaceSum`) when several lights
    add per-vertex weights; one light streams best as a broadcast."""
    return len(features.lights) > 1


class Shaded(NamedTuple):
    """Per-vertex colours, each (N, 4). ``back`` is the colour a back-facing polygon uses
    (equal to ``front`` without two-sided lighting). The secondary colours hold the specular
    sum under SEPARATE_SPECULAR_COLOR (alpha 0, as the spec says) and are None otherwise."""

    front: Float[Array, "N 4"]
    back: Float[Array, "N 4"]
    front_secondary: Optional[Float[Array, "N 4"]] = None
    back_secondary: Optional[Float[Array, "N 4"]] = None


class FaceMaterial(NamedTuple):
    """One face's material, each RGBA (4,) or per-vertex (M, 4) where COLOR_MATERIAL puts
    the vertex colour: e_cm, a_cm, d_cm, s_cm, and the shininess s_rm."""

    emission: Array
    ambient: Array
    diffuse: Array
    specular: Array
    shininess: Array


def face_material(material: Material, replaced: frozenset[str], color: Array | None) -> FaceMaterial:
    def prop(name):
        return color if name in replaced else getattr(material, name)

    return FaceMaterial(prop("emission"), prop("ambient"), prop("diffuse"), prop("specular"), material.shininess)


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
    """spot = (v ⊙ ŝ)^spot_exponent inside the cone (v · ŝ >= cos cutoff), 0 outside; 1 for
    a cutoff of 180.

    v is the unit vector from the light to the vertex. A vertex exactly on the cone edge is
    inside (the spec; Mesa tests strictly). cos 90° is taken as exactly 0, so that the 90°
    cone is exactly a half-space.
    """
    s_hat = safe.normalize(_vec3(light.spot_direction))
    v_dot_s = dot(v, s_hat)
    cutoff = light.spot_cutoff
    cos_cutoff = jnp.where(cutoff == 90, 0.0, jnp.cos(jnp.deg2rad(cutoff)))
    inside = v_dot_s >= cos_cutoff
    falloff = safe.pow0(jnp.maximum(v_dot_s, 0), light.spot_exponent) if key.spot_exponent else 1.0
    # 180 is no spot at all (spot = 1), also where the term is kept live for a fit.
    return jnp.where(cutoff == 180, 1.0, jnp.where(inside, falloff, 0.0))


def light_geometry(key: LightKey, light: Light, V: Vec3, VP_e: Vec3) -> LightGeometry:
    """VP_i, att_i spot_i and ĥ_i = normalize(VP_i + VP_e) for one light.

    Each optional term runs under its own ``jax.named_scope`` ("attenuation", "spot",
    "specular"), so the compiled program shows which terms a key kept (the tests read it).
    A positional light is at xyz / w; a directional one (w = 0) gives the same VP everywhere.
    """
    p = light.position
    if key.positional:
        to_light = safe.sub(tuple(p[..., c] / p[..., 3] for c in range(3)), V)
        VP, d = safe.normalize_with_length(to_light)  # d: the distance from V to the light
    else:
        VP = safe.normalize(_vec3(p))
    att_spot = 1.0
    if key.attenuated:
        with jax.named_scope("attenuation"):
            att_spot = attenuation(light, d)
    if key.spot:
        with jax.named_scope("spot"):
            att_spot = att_spot * spot_factor(key, light, neg(VP))
    h = None
    if key.specular:
        with jax.named_scope("specular"):
            h = safe.normalize(safe.add(VP, VP_e))
    return LightGeometry(VP, att_spot, h)


def face_terms(key: LightKey, light: Light, geo: LightGeometry, n: Vec3, shininess):
    """(n ⊙ VP) and f (n ⊙ ĥ)^s_rm for one face's normal n, with f = [n · VP > 0]."""
    n_dot_VP = dot(n, geo.VP)
    diffuse = jnp.maximum(n_dot_VP, 0)
    specular = None
    if key.specular:
        with jax.named_scope("specular"):
            f = n_dot_VP > 0
            specular = jnp.where(f, safe.pow0(jnp.maximum(dot(n, geo.h), 0), shininess), 0.0)
    return diffuse, specular


_RGB = jnp.asarray([1.0, 1.0, 1.0, 0.0])  # sums of products carry no alpha


@jax.custom_jvp
def stack_rows(rows: list[Float[Array, "M"]]) -> Float[Array, "k M"]:
    """jnp.stack(rows), written row by row into a zero (k, M) array.

    The same array, but XLA:CPU cannot fuse the rows' computations into it: it fuses them
    into a ``concatenate``, one loop that picks its operand per element and does not
    vectorise (measured at 10^6 vertices: 3 point lights one at a time, forward 91 ms with
    jnp.stack, 36 with this; 4 spots + 3 other lights, two-sided, batched as
    :func:`light_groups` does: 95 against 45 ms). The derivative is jnp.stack's (its
    transpose is slicing; the row-by-row form's ran slower). One light keeps jnp.stack, whose
    rows XLA reads straight from their producers (1.8 against 3.1 ms)."""
    W = jnp.zeros((len(rows),) + rows[0].shape, jnp.result_type(*rows))
    for j, w in enumerate(rows):
        W = jax.lax.dynamic_update_index_in_dim(W, w.astype(W.dtype), j, 0)
    return W


@stack_rows.defjvp
def _stack_rows_jvp(primals, tangents):
    return stack_rows(*primals), jnp.stack(tangents[0])


@partial(jax.custom_jvp, nondiff_argnums=(2,))
def weighted_sums(W: Float[Array, "k M"], K: Float[Array, "k c"], matmul: bool) -> Float[Array, "M c"]:
    """S = Wᵀ K: S[m, c] = Σ_j W[j, m] K[j, c], the per-vertex weights W of the lights' terms
    against their constant RGBA products K.

    ``matmul`` picks how the value is formed (the same numbers up to rounding): as a matrix
    product, or broadcast term by term (one light: a single streaming pass on XLA:CPU). The
    derivative is always the product form, dS = dWᵀ K + Wᵀ dK, so that in the backward pass
    the cotangents are two matrix products, dW = K dSᵀ and dK = W dS, instead of one reduction
    per colour parameter (measured several times faster than the broadcast's own transpose).
    """
    if matmul:
        return jnp.einsum("km,kc->mc", W, K)
    return sum(W[j][:, None] * K[j] for j in range(W.shape[0]))


@weighted_sums.defjvp
def _weighted_sums_jvp(matmul, primals, tangents):
    W, K = primals
    dW, dK = tangents
    return weighted_sums(W, K, matmul), jnp.einsum("km,kc->mc", dW, K) + jnp.einsum("km,kc->mc", W, dK)



class FaceSum:
    """The running sum over lights for one face, an (M, 4) array (alpha stays 0).

    Where the material property is a constant, its product with the light's colour is
    folded in as it goes (Mesa's "light products"): ``lit`` is
    Σ att spot (a_cm a_cli + (n ⊙ VP) d_cm d_cli [+ f (n ⊙ ĥ)^s_rm s_cm s_cli]), and
    ``secondary`` the specular part under SEPARATE_SPECULAR_COLOR. Where COLOR_MATERIAL makes
    the property per-vertex, the light sum for it is kept apart (``per_vertex[prop]``) and
    multiplied by the vertex colour at the end.

    The per-vertex weights are kept as the rows of W (k, M) and their constant RGBA products
    as the rows of K (k, 4 b), one block of 4 columns per sum; :func:`weighted_sums` forms
    every sum at once as Wᵀ K (``matmul=True``: as a matrix product, which XLA:CPU runs
    fastest with many lights, since fused into the (M, 4) sums the weights' cheap parts would
    be recomputed per channel; ``matmul=False``: broadcast, best for one light). Weights that
    are scalars (no attenuation, no spot) never become rows: they go straight into the
    constant part.
    """

    def __init__(self, material: FaceMaterial, replaced: frozenset[str], separate: bool, zero: Array,
                 matmul: bool = False):
        self.material = material
        self.matmul = matmul
        self.zero = zero
        names = ["lit"] + (["secondary"] if separate else []) + sorted(p for p in replaced if p != "emission")
        self.sums = {name: zero for name in names}  # the (M, 4) sums, or their constant parts
        self.columns: list[tuple[str, Array, Array]] = []  # (sum, weight (M,), RGBA (4,)): W and K
        self.separate = separate

    def _target(self, prop: str) -> tuple[str, Array]:
        if prop in self.sums:  # COLOR_MATERIAL: the vertex colour multiplies the sum later
            return prop, 1.0
        name = "secondary" if prop == "specular" and self.separate else "lit"
        return name, getattr(self.material, prop)

    def add(self, prop: str, weight, light_color: Array) -> None:
        """Add weight * m_prop * l_prop (prop = "ambient", "diffuse" or "specular"). A batch
        of g lights (:func:`light_groups`) adds (g, M) weights with (g, 4) colours."""
        name, m = self._target(prop)
        product = m * light_color * _RGB
        if jnp.ndim(weight) == jnp.ndim(product) - 1:  # one number per light: a constant
            self.sums[name] = self.sums[name] + (jnp.sum(weight[:, None] * product, axis=0) if jnp.ndim(weight)
                                                 else weight * product)
        else:
            self.columns.append((name, weight, product))

    def totals(self, sums: dict, columns: list) -> dict[str, Array]:
        """Every sum, (M, 4) (or (4,) where nothing per-vertex went into it)."""
        if not columns:
            return sums
        names = list(sums)

        def rows(x):
            return x if jnp.ndim(x) == 2 else x[None]

        def K_rows(name, p):  # (rows, 4 b): the product in its sum's block of 4 columns
            p = rows(p)
            return jnp.concatenate([p if n == name else jnp.zeros_like(p) for n in names], axis=1)

        # One product per batch of lights: rows from one vmap are one array already, and
        # stacking them all into one thin (k, M) product ran slower (8 spot lights, 10^6
        # vertices: 58 against 51 ms forward in batches of 3; batches of 4, 71 ms).
        S = 0
        singles = [c for c in columns if jnp.ndim(c[1]) == 1]
        if singles:
            # (k, M): each weight a contiguous row
            W = (stack_rows if self.matmul else jnp.stack)([w for _, w, _ in singles])
            K = jnp.concatenate([K_rows(name, p) for name, _, p in singles])  # (k, 4 b)
            S = weighted_sums(W, K, self.matmul)  # (M, 4 b) = Wᵀ K
        for name, w, p in columns:
            if jnp.ndim(w) == 2:
                S = S + weighted_sums(w, K_rows(name, p), self.matmul)
        return {n: sums[n] + S[..., 4 * i:4 * i + 4] for i, n in enumerate(names)}

    def colors(self, a_cs: Array, clamp: bool):
        """c = e_cm + a_cm a_cs + (the sum), with alpha = d_cm's; and the secondary colour.

        One light (``matmul=False``) has a custom JVP: the same colours evaluated one channel
        at a time (:meth:`colors_by_channel`), whose backward pass reduces (M,) arrays where
        the (M, 4) layout would reduce strided columns (measured 1.5x faster backward on
        XLA:CPU); the value keeps the (M, 4) form, which runs 2x faster forward than
        stacking the channels."""
        names = [n for n, _, _ in self.columns]
        inputs = (self.material, a_cs, self.sums, [w for _, w, _ in self.columns], [p for _, _, p in self.columns])

        def unpack(material, a_cs, sums, ws, ps):
            return material, a_cs, sums, list(zip(names, ws, ps))

        def stacked(inputs):
            return self._colors(*unpack(*inputs), clamp)

        if self.matmul:
            return stacked(inputs)

        @jax.custom_jvp
        def by_channel(inputs):
            return stacked(inputs)

        @by_channel.defjvp
        def _jvp(primals, tangents):
            _, out_dot = jax.jvp(lambda x: self.colors_by_channel(*unpack(*x), clamp), primals, tangents)
            return stacked(primals[0]), out_dot

        return by_channel(inputs)

    def _colors(self, m: FaceMaterial, a_cs, sums: dict, columns: list, clamp: bool):
        sums = self.totals(sums, columns)
        c = m.emission + m.ambient * a_cs + sums["lit"]
        secondary = sums.get("secondary")
        for prop in ("ambient", "diffuse", "specular"):
            if prop not in sums:
                continue
            term = getattr(m, prop) * sums[prop]
            if prop == "specular" and secondary is not None:
                secondary = secondary + term  # separate specular, from the vertex colour
            else:
                c = c + term
        c = jnp.broadcast_to(c, jnp.broadcast_shapes(jnp.shape(c), jnp.shape(self.zero)))
        channel = jnp.arange(4)
        c = jnp.where(channel == 3, m.diffuse[..., 3:4], c)  # alpha: no concatenation
        if clamp:
            c = safe.clamp01(c)
            if secondary is not None:
                secondary = safe.clamp01(secondary)
        if secondary is not None:
            secondary = jnp.broadcast_to(secondary, jnp.shape(c))
        # The secondary colour's alpha is 0 (the spec; Mesa gives 1, which the sum ignores).
        return c, secondary

    def colors_by_channel(self, m: FaceMaterial, a_cs, sums: dict, columns: list, clamp: bool):
        """:meth:`_colors` one colour channel at a time, as (M,) arrays stacked into (M, 4)
        at the end, with the sums broadcast, Σ_j W_j K_jc: in the backward pass each
        product's gradient is a reduction of an (M,) array."""
        m_rows = self.zero.shape[0]
        dtype = self.zero.dtype
        sums = {n: [v[..., ch] for ch in range(3)] for n, v in sums.items()}
        for name, w, product in columns:
            for ch in range(3):
                sums[name][ch] = sums[name][ch] + w * product[ch]
        c, secondary = [], None if "secondary" not in sums else []
        for ch in range(3):
            c_ch = m.emission[..., ch] + m.ambient[..., ch] * a_cs[ch] + sums["lit"][ch]
            s_ch = None if secondary is None else sums["secondary"][ch]
            for prop in ("ambient", "diffuse", "specular"):
                if prop not in sums:
                    continue
                term = getattr(m, prop)[..., ch] * sums[prop][ch]
                if prop == "specular" and s_ch is not None:
                    s_ch = s_ch + term  # separate specular, from the vertex colour
                else:
                    c_ch = c_ch + term
            c.append(c_ch)
            if secondary is not None:
                secondary.append(s_ch)
        c.append(m.diffuse[..., 3])  # alpha
        c = [jnp.broadcast_to(x, (m_rows,)).astype(dtype) for x in c]
        if clamp:
            c = [safe.clamp01(x) for x in c]
        c = jnp.stack(c, axis=-1)
        if secondary is not None:
            secondary = [jnp.broadcast_to(x, (m_rows,)).astype(dtype) for x in secondary]
            if clamp:
                secondary = [safe.clamp01(x) for x in secondary]
            secondary = jnp.stack(secondary + [jnp.zeros((m_rows,), dtype)], axis=-1)
        return c, secondary


def light_groups(features: Features) -> list[tuple[LightKey, ...]]:
    """The enabled lights in groups that :func:`light_vertices` evaluates together: with
    several lights, those of one key (but their index) in groups of up to
    ``LIGHTS_PER_GROUP``; one light alone."""
    if sums_by_matmul(features):
        by_key: dict[LightKey, list[LightKey]] = {}
        for key in features.lights:
            by_key.setdefault(dataclasses.replace(key, index=0), []).append(key)
        return [tuple(keys[i:i + LIGHTS_PER_GROUP]) for keys in by_key.values()
                for i in range(0, len(keys), LIGHTS_PER_GROUP)]
    return [(key,) for key in features.lights]


def light_weights(key: LightKey, light: Light, V: Vec3, VP_e: Vec3, faces, barrier: bool = False) -> list[dict]:
    """Light i's per-vertex weights, per face: att spot (ambient), att spot (n ⊙ VP)
    (diffuse) and att spot f (n ⊙ ĥ)^s_rm (specular), the terms its key keeps."""
    geo = light_geometry(key, light, V, VP_e)
    out = []
    for name, n_face, face in faces:
        with jax.named_scope(name):
            diffuse, specular = face_terms(key, light, geo, n_face, face.material.shininess)
            terms = {}
            if key.ambient:
                terms["ambient"] = jnp.asarray(geo.att_spot, n_face[0].dtype)
            if key.diffuse:
                terms["diffuse"] = geo.att_spot * diffuse
            if key.specular:
                terms["specular"] = geo.att_spot * specular
            if barrier:
                # The per-vertex weights are computed once, as (M,) vectors, before they
                # are broadcast into the (M, 4) colour sums; fused into the colour loop,
                # XLA:CPU would evaluate them once per channel.
                terms = jax.lax.optimization_barrier(terms)
            out.append(terms)
    return out


def light_vertices(
    features: Features, state: LightingState, V: Vec3, n: Vec3, color: Array | None
) -> tuple[Array, Array, Array | None, Array | None]:
    """The equation for one block of M vertices: V and n are (x, y, z) tuples of (M,)
    arrays, ``color`` the (M, 4) vertex colours (or None when nothing reads them). Returns the
    front, back, front secondary and back secondary colours, (M, 4) each (None where absent)."""
    if not features.lighting:
        c = safe.clamp01(color) if features.clamp else color
        return c, c, None, None

    zero = jnp.zeros(n[0].shape + (4,), n[0].dtype)
    if features.local_viewer:
        with jax.named_scope("eye_vector"):
            VP_e = safe.normalize(neg(V))
    else:
        VP_e = (0.0, 0.0, 1.0)  # the viewer at infinity along +z
    sep = features.separate_specular
    matmul = sums_by_matmul(features)
    front = FaceSum(face_material(state.front, features.color_material_front, color),
                    features.color_material_front, sep, zero, matmul)
    faces = [("front", n, front)]
    if features.two_side:
        # The back colour: the same equation with the back material and the normal negated.
        back = FaceSum(face_material(state.back, features.color_material_back, color),
                       features.color_material_back, sep, zero, matmul)
        faces.append(("back_color", neg(n), back))

    for keys in light_groups(features):
        with contextlib.ExitStack() as scopes:
            for key in keys:  # nested, so that each light's name is in the compiled program
                scopes.enter_context(jax.named_scope(f"light{key.index}"))
            if len(keys) == 1:
                light = state.lights[keys[0].index]
                weights = light_weights(keys[0], light, V, VP_e, faces, barrier=not matmul)
            else:
                # Lights of one key, batched: each weight is a (g, M) array of g rows.
                light = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *(state.lights[k.index] for k in keys))
                weights = jax.vmap(lambda L: light_weights(keys[0], L, V, VP_e, faces))(light)
            for (_, _, face), terms in zip(faces, weights):
                for prop, weight in terms.items():
                    face.add(prop, weight, getattr(light, prop))

    a_cs = state.light_model.ambient
    front_c, front_s = front.colors(a_cs, features.clamp)
    if not features.two_side:
        return front_c, front_c, front_s, front_s
    with jax.named_scope("back_color"):
        back_c, back_s = back.colors(a_cs, features.clamp)
    return front_c, back_c, front_s, back_s


def _vec3(x: Array) -> Vec3:
    return (x[..., 0], x[..., 1], x[..., 2])


def blocked(fn, n: int, arrays: tuple, block_size: int | None = BLOCK_SIZE, params=None,
            tangent_block_size: int | None = None):
    """Apply ``fn(params, *blocks)`` to consecutive blocks of ``block_size`` rows of each
    (N, k) array in ``arrays`` (None entries pass through), and join the (rows, ...) outputs
    back to N rows. Each block arrives as a tuple of its k columns, (rows,) each: the kernel
    gets structure-of-arrays. ``block_size=None`` applies ``fn`` to all rows at once.

    The value is a loop over the blocks that reads each straight from the arrays and writes
    its outputs in place (:func:`_loop_blocks`; the last block overlaps the one before it);
    the derivative is a ``lax.scan`` over the arrays' columns padded with zeros to a whole
    number of blocks (:func:`_scan_blocks`; the safe functions keep the padding finite and
    it is cut off again). Measured, 10^6 vertices: 8 spot lights forward 52 -> 43 ms, 3 point
    lights 26 -> 17 ms, against the scan (which pads six columns, zero-fills and cuts its
    output: a third of the forward's profile); the backward pass the same.

    ``tangent_block_size``: with ``block_size=None``, the value is still formed in one pass,
    but its derivative (JVP, and so the backward pass) blocks by this many rows: the
    backward pass has many more intermediates per vertex than the forward, and in blocks
    they stay in cache (one directional light at 10^6 vertices, 512-bit vectors, measured:
    backward 23 ms in one pass, 10.7 ms in blocks of 250000 rows, 13.5 in blocks of 65536,
    37 in blocks of 32768; the blocked forward would be 2x slower than one pass). The rows
    are split evenly: ``ceil(N / blocks)`` per block rounded up to a multiple of 16, so fewer
    than ``16 blocks`` rows of padding."""
    if block_size is None or n <= block_size:
        def whole(params, arrays):
            return fn(params, *(None if x is None else tuple(x[:, c] for c in range(x.shape[1])) for x in arrays))

        if tangent_block_size is None or n <= tangent_block_size:
            return whole(params, arrays)
        return _value_and_derivative(whole, lambda p, a: _scan_blocks(fn, n, a, tangent_block_size, p), params, arrays)
    # The value without padding, in place (_loop_blocks); the derivative by the padded scan,
    # whose transpose JAX forms well (differentiated, the overlapping loop ran slower).
    return _value_and_derivative(lambda p, a: _loop_blocks(fn, n, a, block_size, p),
                                 lambda p, a: _scan_blocks(fn, n, a, block_size, p), params, arrays)


def _value_and_derivative(value, derivative, params, arrays):
    """``value(params, arrays)``, differentiated as ``derivative(params, arrays)`` (the same
    function computed another way), by a custom JVP."""
    # Only the leaves of params that the kernel reads go through the custom_jvp: jit
    # cannot prune arguments across it, and each unused one costs a buffer per call.
    leaves, treedef = jax.tree_util.tree_flatten(params)
    used = _used_leaves(value, params, arrays)
    kept = [x for x, u in zip(leaves, used) if u]
    shapes = [jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)) for x in leaves]

    def rebuild(kept):
        it = iter(kept)
        return jax.tree_util.tree_unflatten(
            treedef, [next(it) if u else jnp.zeros(sd.shape, sd.dtype) for u, sd in zip(used, shapes)])

    @jax.custom_jvp
    def f(kept, arrays):
        return value(rebuild(kept), arrays)

    @f.defjvp
    def _f_jvp(primals, tangents):
        _, out_dot = jax.jvp(lambda k, a: derivative(rebuild(k), a), primals, tangents)
        return f(*primals), out_dot

    return f(kept, arrays)


def _loop_blocks(fn, n: int, arrays: tuple, block_size: int, params):
    """:func:`_scan_blocks`' value without padding: block i reads rows [s, s + rows) with
    s = min(i rows, N - rows) straight from the (N, k) arrays (the last block overlaps the one
    before, and writes the same colours there again) and writes its colours in place."""
    blocks = -(-n // block_size)
    align = min(16, block_size)
    size = min(-(-(-(-n // blocks)) // align) * align, block_size)

    def block_at(start):
        return tuple(None if x is None else stack_columns(jax.lax.dynamic_slice_in_dim(x, start, size, 0))
                     for x in arrays)

    shapes = jax.eval_shape(lambda: fn(params, *block_at(0)))
    out = jax.tree_util.tree_map(lambda sd: jnp.zeros((n,) + sd.shape[1:], sd.dtype), shapes)

    def body(i, out):
        start = jnp.minimum(i * size, n - size)
        ys = fn(params, *block_at(start))
        return jax.tree_util.tree_map(lambda o, y: jax.lax.dynamic_update_slice_in_dim(o, y, start, 0), out, ys)

    return jax.lax.fori_loop(0, blocks, body, out)


def stack_columns(x: Float[Array, "M k"]) -> tuple:
    """The k columns of x, (M,) each, written into a (k, M) array first (see :func:`stack_rows`:
    fused into their consumers, the strided column reads would not vectorise)."""
    C = jnp.zeros(x.shape[::-1], x.dtype)
    for c in range(x.shape[1]):
        C = jax.lax.dynamic_update_index_in_dim(C, x[:, c], c, 0)
    return tuple(C[c] for c in range(x.shape[1]))


def _used_leaves(f, *args) -> list[bool]:
    """Which leaves of ``args[0]`` the traced ``f(*args)`` reads (at the top level of its
    jaxpr; a leaf passed into a sub-computation counts as read)."""
    jaxpr = jax.make_jaxpr(f)(*args).jaxpr
    n = len(jax.tree_util.tree_leaves(args[0]))
    read = {id(v) for eqn in jaxpr.eqns for v in eqn.invars} | {id(v) for v in jaxpr.outvars}
    return [id(v) in read for v in jaxpr.invars[:n]]


def _scan_blocks(fn, n: int, arrays: tuple, block_size: int, params):
    blocks = -(-n // block_size)
    # rows per block: N split evenly, rounded up to a multiple of 16 (one 512-bit vector of
    # float32; unaligned sizes hit XLA:CPU cliffs, measured 24391 rows 4.5x slower than 24400)
    align = min(16, block_size)
    size = min(-(-(-(-n // blocks)) // align) * align, block_size)
    pad = blocks * size - n

    def split(x):
        if x is None:
            return None
        return tuple((jnp.pad(x[:, c], (0, pad)) if pad else x[:, c]).reshape(blocks, size)
                     for c in range(x.shape[1]))

    # Rematerialise each block in the backward pass instead of storing every intermediate of
    # every block: the residuals would stream through memory (measured 2x slower backward).
    block_fn = jax.checkpoint(fn)

    def step(carry, xs):
        return carry, block_fn(params, *xs)

    _, out = jax.lax.scan(step, None, tuple(split(x) for x in arrays))
    return jax.tree_util.tree_map(lambda y: y.reshape((blocks * size,) + y.shape[2:])[:n], out)


def shade(
    features: Features,
    state: LightingState,
    V: Float[Array, "N 3"],
    n: Float[Array, "N 3"],
    colors: Float[Array, "N 4"] | None = None,
    *,
    block_size: int | None | str = "auto",
) -> Shaded:
    """Light eye-space vertices V with eye-space normals n (used as given: GL_NORMALIZE and
    GL_RESCALE_NORMAL belong to :mod:`jaxlight.transform`). ``colors`` are the per-vertex
    glColor values; None means ``state.current_color`` for every vertex. Pure and
    traceable: jit it with ``features`` static (as :func:`jaxlight.shade_vertices` does).
    ``block_size`` is the number of vertices per block of the scan ("auto":
    :func:`block_size_for`; None: no blocks)."""
    if not features.needs_vertex_colors:
        colors = None
    elif colors is None:
        colors = jnp.broadcast_to(state.current_color, n.shape[:-1] + (4,)).astype(n.dtype)

    def block(state, V, n, colors):
        return light_vertices(features, state, V, n, None if colors is None else jnp.stack(colors, axis=-1))

    if block_size == "auto":
        block_size = block_size_for(features)
    front, back, front_s, back_s = blocked(block, n.shape[0], (V, n, colors), block_size, state,
                                           tangent_block_size_for(features) if block_size is None else None)
    return Shaded(front, back, front_s, back_s)
