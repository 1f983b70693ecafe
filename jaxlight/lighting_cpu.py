"""The lighting equation of :mod:`jaxlight.lighting`, evaluated in a layout that XLA:CPU
runs fast. Same result, to float rounding (``tests/test_lighting_cpu.py`` checks values and
gradients against the reference); selected by :func:`shade_with` (``evaluation="auto"``: this
module on the CPU backend, the reference elsewhere).

What it changes, and why (``jaxlight bench`` shows both evaluations side by side):

* the colour sums are one primitive, :func:`weighted_sums`: S = Wᵀ K, the per-vertex weights
  of the lights' terms (rows of W) against their constant RGBA products (rows of K, Mesa's
  "light products"), whose derivative is two matrix products instead of one strided
  reduction per colour parameter (:class:`FaceSum`);
* with one light the colours' derivative is formed channel by channel
  (:meth:`FaceSum.colors_by_channel`) and in blocks of ``tangent_block_size`` rows;
* with several lights the equation runs over blocks of ``block_size`` vertices
  (:func:`jaxlight.blocks.blocked`), so one light's intermediates stay in cache for the next,
  and lights of one key run as one ``vmap`` batch of up to ``lights_per_group``.

The block sizes are parameters (:class:`CpuEvaluation`); their defaults were measured on a
2-core AVX-512 machine (``jaxlight bench`` reruns the comparison on yours).
"""

from __future__ import annotations

import contextlib
import dataclasses
from functools import partial
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import lighting, safe, transform
from .blocks import blocked
from .features import Features, LightKey
from .lighting import FaceMaterial, Shaded, diffuse_factor, face_material, light_geometry, specular_factor
from .safe import Vec3, neg
from .state import Light, LightingState

__all__ = ["CpuEvaluation", "EVALUATIONS", "resolve", "shade", "shade_with", "shade_transformed"]

EVALUATIONS = ("auto", "reference", "cpu")


@dataclasses.dataclass(frozen=True)
class CpuEvaluation:
    """The CPU evaluation's block sizes (static, hashable).

    ``block_size``: vertices per block with several lights (about 1 MB of intermediates per
    light); ``tangent_block_size``: rows per block of one light's derivative;
    ``lights_per_group``: lights of one key evaluated as one batch.
    """

    block_size: int = 16384
    tangent_block_size: int = 262144
    lights_per_group: int = 3

    def __post_init__(self):
        for name in ("block_size", "tangent_block_size", "lights_per_group"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"CpuEvaluation.{name} = {v!r}; allowed: an integer >= 1")

    def block_size_for(self, features: Features) -> int | None:
        """Blocks pay when each vertex is visited by several lights; one light is a single
        streaming pass."""
        return self.block_size if len(features.lights) > 1 else None

    def tangent_block_size_for(self, features: Features) -> int | None:
        return self.tangent_block_size if len(features.lights) <= 1 else None


def sums_by_matmul(features: Features) -> bool:
    """Form the colour sums as one matrix product (:class:`FaceSum`) when several lights add
    per-vertex weights; one light streams best as a broadcast."""
    return len(features.lights) > 1


def resolve(evaluation: str) -> Literal["reference", "cpu"]:
    """``"auto"`` is ``"cpu"`` on the CPU backend and ``"reference"`` elsewhere."""
    if evaluation not in EVALUATIONS:
        raise ValueError(f"evaluation = {evaluation!r}; allowed: {', '.join(map(repr, EVALUATIONS))}")
    if evaluation == "auto":
        return "cpu" if jax.default_backend() == "cpu" else "reference"
    return evaluation


_RGB = np.asarray([1.0, 1.0, 1.0, 0.0], np.float32)  # sums of products carry no alpha


@jax.custom_jvp
def stack_rows(rows: list[Float[Array, "M"]]) -> Float[Array, "k M"]:
    """jnp.stack(rows), written row by row into a zero (k, M) array.

    The same array, but XLA:CPU cannot fuse the rows' computations into it: it would fuse
    them into a ``concatenate``, one loop that picks its operand per element and does not
    vectorise. The derivative is jnp.stack's (its transpose is slicing). One light keeps
    jnp.stack, whose rows XLA reads straight from their producers."""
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
    the cotangents are two matrix products, dW = K dSᵀ and dK = W dS, instead of one strided
    reduction per colour parameter.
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

        # One product per batch of lights: rows from one vmap are one array already (one
        # thin (k, M) product of all of them is slower on XLA:CPU).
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
        the (M, 4) layout would reduce strided columns; the value keeps the (M, 4) form,
        which XLA:CPU forms faster than a stack of the channels."""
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


def light_groups(features: Features, lights_per_group: int) -> list[tuple[LightKey, ...]]:
    """The enabled lights in groups that :func:`light_vertices` evaluates together: with
    several lights, those of one key (but their index) in groups of up to
    ``lights_per_group``; one light alone."""
    if sums_by_matmul(features):
        by_key: dict[LightKey, list[LightKey]] = {}
        for key in features.lights:
            by_key.setdefault(dataclasses.replace(key, index=0), []).append(key)
        return [tuple(keys[i:i + lights_per_group]) for keys in by_key.values()
                for i in range(0, len(keys), lights_per_group)]
    return [(key,) for key in features.lights]


def light_weights(key: LightKey, light: Light, V: Vec3, VP_e: Vec3, faces, barrier: bool = False) -> list[dict]:
    """Light i's per-vertex weights, per face: att spot (ambient), att spot (n ⊙ VP)
    (diffuse) and att spot f (n ⊙ ĥ)^s_rm (specular), the terms its key keeps."""
    geo = light_geometry(key, light, V, VP_e)
    out = []
    for name, n_face, face in faces:
        with jax.named_scope(name):
            diffuse = diffuse_factor(n_face, geo.VP)
            specular = specular_factor(n_face, geo.VP, geo.h, face.material.shininess) if key.specular else None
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
    features: Features, state: LightingState, V: Vec3, n: Vec3, color: Array | None, lights_per_group: int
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

    for keys in light_groups(features, lights_per_group):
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


def shade(features: Features, state: LightingState, V: Float[Array, "N 3"], n: Float[Array, "N 3"],
          colors: Float[Array, "N 4"] | None = None, *, config: CpuEvaluation = CpuEvaluation()) -> Shaded:
    """:func:`jaxlight.lighting.shade`, evaluated for XLA:CPU (same arguments)."""
    if not features.needs_vertex_colors:
        colors = None
    elif colors is None:
        colors = jnp.broadcast_to(state.current_color, n.shape[:-1] + (4,)).astype(n.dtype)

    def block(state, V, n, colors):
        c = None if colors is None else jnp.stack(colors, axis=-1)
        return light_vertices(features, state, V, n, c, config.lights_per_group)

    block_size = config.block_size_for(features)
    out = blocked(block, n.shape[0], (V, n, colors), block_size, state,
                  config.tangent_block_size_for(features) if block_size is None else None)
    return Shaded(*out)


def shade_transformed(features: Features, state: LightingState, modelview, positions, normals, colors,
                      config: CpuEvaluation = CpuEvaluation()) -> Shaded:
    """The per-vertex pipeline (transform to eye space, then :func:`shade`) with the
    transform inside the blocks, so that eye-space arrays never stream through memory."""
    if not features.needs_vertex_colors:
        colors = None
    elif colors is None:
        colors = jnp.broadcast_to(state.current_color, normals.shape[:-1] + (4,)).astype(normals.dtype)

    def block(params, positions, normals, colors):
        state, modelview = params
        positions, normals = jnp.stack(positions, -1), jnp.stack(normals, -1)
        V = transform.eye_positions(modelview, positions)
        n = transform.eye_normals(modelview, normals, normalize=state.normalize, rescale_normal=state.rescale_normal)
        c = None if colors is None else jnp.stack(colors, axis=-1)
        return light_vertices(features, state, _vec3(V), _vec3(n), c, config.lights_per_group)

    block_size = config.block_size_for(features)
    out = blocked(block, positions.shape[0], (positions, normals, colors), block_size, (state, modelview),
                  config.tangent_block_size_for(features) if block_size is None else None)
    return Shaded(*out)


def shade_with(evaluation: str, features: Features, state: LightingState, V, n, colors=None) -> Shaded:
    """The equation by the chosen evaluation: ``"reference"`` (:func:`jaxlight.lighting.shade`),
    ``"cpu"`` (:func:`shade`) or ``"auto"`` (:func:`resolve`)."""
    if resolve(evaluation) == "cpu":
        return shade(features, state, V, n, colors)
    return lighting.shade(features, state, V, n, colors)
