"""Small shared helpers: enum parsing, overflow checks, tile <-> image layout."""

from __future__ import annotations

import functools
import os
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


def norm_enum(value, allowed, name, allow_none=False):
    """Accept ``GL_``-prefixed, any-case enum strings (SCENE_FORMAT.md); None if allowed."""
    if value is None or value is False:
        if allow_none:
            return None
        raise ValueError(f"{name} must be one of {allowed}, got None")
    if not isinstance(value, str):
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    v = value.upper()
    if v.startswith("GL_"):
        v = v[3:]
    if v not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    return v


@functools.cache
def parallel_parts() -> int:
    """How many independent parts a per-tile or per-pixel pass is cut into: one per CPU core
    this process may use (at most 8), since XLA:CPU runs one fusion on one thread."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, 8))


def split_points(n: int) -> list[int]:
    """Cut points of ``n`` rows into :func:`parallel_parts` parts (one part when n is small)."""
    parts = parallel_parts() if n >= 2 * parallel_parts() else 1
    return [n * i // parts for i in range(parts + 1)]


def is_traced(*xs) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in xs)


class CapacityError(ValueError):
    """A :class:`~jaxlight.raster.RasterPlan` capacity is too small for the geometry."""


class Capacity(NamedTuple):
    """One static capacity of a plan, and how to tell the user to raise it."""

    capacity: int
    field: str
    planner: str
    what: str | None = None

    def message(self) -> str:
        what = self.what or f"capacity {self.capacity}"
        return (
            f"jaxlight.raster: RasterPlan.{self.field} is too small for this geometry "
            f"({what}); measure a new plan with jaxlight.raster.{self.planner}(...) "
            f"(pass margin > 1 for geometry that moves) or raise {self.field}"
        )


def check_capacities(x, needed, capacities: tuple[Capacity, ...], on_device: bool):
    """Never drop silently: returns ``(x, overflow)`` with ``overflow[i] = needed[i] >
    capacities[i].capacity``. ``on_device=True`` also fails at run time through
    ``eqx.error_if`` (needed under an outer ``jit``/``grad``; it is a host callback, so the
    compiled program cannot go to JAX's persistent cache); otherwise the caller checks the
    flags on the host with :func:`raise_on_overflow` after the call."""
    overflow = jnp.stack([jnp.asarray(n) > c.capacity for n, c in zip(needed, capacities)])
    if on_device:
        for n, c in zip(needed, capacities):
            x = eqx.error_if(x, jnp.asarray(n) > c.capacity, c.message())
    return x, overflow


def raise_on_overflow(overflow, capacities: tuple[Capacity, ...]) -> None:
    """Raise :class:`CapacityError` for the first capacity the flags say was exceeded."""
    for flag, c in zip(np.asarray(overflow), capacities):
        if flag:
            raise CapacityError(c.message())


def materialize(tree):
    """The same arrays, written to memory once before they are read.

    XLA:CPU fuses cheap elementwise producers into every gather that reads them, so a
    per-primitive table that a gather reads per pixel or per tile candidate is recomputed
    for each read (the face orientation from the snapped corners, once per pixel). A
    scatter is a fusion boundary XLA:CPU does not see through; this one writes each leaf's
    rows in order (indices sorted and unique).
    """
    def write(x):
        x = jnp.asarray(x)
        if x.ndim == 0:
            return x
        rows = jnp.arange(x.shape[0], dtype=jnp.int32)
        return jnp.zeros_like(x).at[rows].set(x, indices_are_sorted=True, unique_indices=True)

    return jax.tree_util.tree_map(write, tree)


def materialize_cotangent(x):
    """x, unchanged; in the backward pass, its cotangent is written to memory once.

    The identity as a gather of x's rows in order, so its transpose is a scatter of the
    cotangent's rows (see :func:`materialize`: XLA:CPU does not fuse through it). Put it
    on a tangent that several cheap tangents are computed from: transposed, the shared
    cotangent is then formed once instead of recomputed inside each of their fusions.
    """
    rows = jnp.arange(x.shape[0], dtype=jnp.int32)
    return x.at[rows].get(indices_are_sorted=True, unique_indices=True)


def chunked_rows(fn, rows: tuple, chunk: int | None):
    """``fn(*rows)`` evaluated ``chunk`` rows at a time: the same values, in cache.

    A ``lax.map`` over consecutive chunks of the leading axis of every array in ``rows``
    (padded at the end: integers with -1, the empty face; floats with 0), each chunk
    rematerialised in the backward pass (``jax.checkpoint``), and the chunks' outputs joined
    and cut back to the rows. What ``fn`` closes over (the per-face tables it gathers
    from) is read by every chunk, and its cotangent accumulated across them. For per-entry
    work over many (pixel, k) entries: evaluated all at once, its backward pass streams
    some twenty (Q, K) arrays through memory in each of its fusions (20k faces at 512²,
    K = 8: 5 MB each); a chunk's stay in the cores' caches."""
    n = rows[0].shape[0]
    if chunk is None or n <= chunk:
        return fn(*rows)
    blocks = -(-n // chunk)
    pad = blocks * chunk - n

    def split(x):
        fill = -1 if jnp.issubdtype(x.dtype, jnp.integer) else 0
        x = jnp.pad(x, [(0, pad)] + [(0, 0)] * (x.ndim - 1), constant_values=fill)
        return x.reshape((blocks, chunk) + x.shape[1:])

    out = jax.lax.map(jax.checkpoint(lambda xs: fn(*xs)), tuple(split(x) for x in rows))
    return jax.tree_util.tree_map(lambda y: y.reshape((blocks * chunk,) + y.shape[2:])[:n], out)


def tiles_to_image(per_tile, ntx, nty, ts, width, height):
    """(ntiles, ts*ts, ...) in window orientation -> (H, W, ...) image, row 0 = top."""
    rest = per_tile.shape[2:]
    a = per_tile.reshape((nty, ntx, ts, ts) + rest)
    a = jnp.moveaxis(a, 2, 1).reshape((nty * ts, ntx * ts) + rest)
    return a[:height, :width][::-1]


def pixel_centres(width, height):
    """Window coordinates (x_w, y_w) of the pixel centres of the (H, W) output image."""
    px = jnp.arange(width, dtype=jnp.float32) + 0.5
    py = (height - 1 - jnp.arange(height, dtype=jnp.float32)) + 0.5
    return jnp.broadcast_to(px[None, :], (height, width)), jnp.broadcast_to(py[:, None], (height, width))


def homogeneous_bary(corners, px, py, width, height):
    """Perspective-correct barycentrics of window point (px, py) w.r.t. clip-space corners.

    With ``u_k = (x_k + w_k) W/2 - px w_k`` and ``v_k = (y_k + w_k) H/2 - py w_k`` (the
    homogeneous window coordinates of corner k relative to the pixel),
    ``a_0 = u_1 v_2 - u_2 v_1`` (and cyclically) are proportional to ``b_k / w_pixel`` for the
    point of the triangle's plane seen through the pixel (Olano & Greer's 2-D homogeneous
    rasterization), so ``b_k = a_k / (a_0 + a_1 + a_2)``.  Valid for corners behind the eye.

    corners (..., 3, 4); px, py broadcastable to (...).  Returns (b (..., 3), ok (...)) with
    ``ok`` false where the denominator vanishes (edge-on triangle); b is 0 there and its
    gradient finite.
    """
    x, y, w = corners[..., 0], corners[..., 1], corners[..., 3]
    u = (x + w) * (width / 2) - px[..., None] * w
    v = (y + w) * (height / 2) - py[..., None] * w
    u1, u2 = jnp.roll(u, -1, axis=-1), jnp.roll(u, -2, axis=-1)
    v1, v2 = jnp.roll(v, -1, axis=-1), jnp.roll(v, -2, axis=-1)
    a = u1 * v2 - u2 * v1
    s = jnp.sum(a, axis=-1)
    ok = (s != 0) & jnp.isfinite(s)
    s_safe = jnp.where(ok, s, 1.0)
    b = jnp.where(ok[..., None], a / s_safe[..., None], 0.0)
    return b, ok


# --------------------------------------------------------------- structure-of-arrays forms
# Per-pixel math on trailing axes of size 3 or 4 is an XLA:CPU cliff (PERF_NOTES.md), so
# the per-pixel passes gather each scalar of a face separately and unroll the corners.

def gather_corners(clip, triangles, face):
    """``[(x_k, y_k, z_k, w_k) for k in 0..2]`` of ``face`` (any shape), each shaped like it."""
    f = jnp.maximum(face, 0)
    out = []
    for k in range(3):
        v = triangles[:, k][f]
        out.append(tuple(clip[:, c][v] for c in range(4)))
    return out


def bary_terms(corners, px, py, width, height):
    """The pieces of :func:`homogeneous_bary` on gathered corners: ``u_k = (x_k + w_k) W/2 -
    p_x w_k``, ``v_k`` alike in y, the sub-areas ``a_k = u_{k+1} v_{k+2} - u_{k+2} v_{k+1}``,
    ``1 / Σ a_k`` (0 where the sum is 0 or not finite) and that test; ``b_k = a_k / Σ a_k``."""
    sx, sy = width / 2, height / 2
    u = [(x + w) * sx - px * w for (x, y, z, w) in corners]
    v = [(y + w) * sy - py * w for (x, y, z, w) in corners]
    a = [u[(k + 1) % 3] * v[(k + 2) % 3] - u[(k + 2) % 3] * v[(k + 1) % 3] for k in range(3)]
    s = a[0] + a[1] + a[2]
    ok = (s != 0) & jnp.isfinite(s)
    inv = jnp.where(ok, 1.0 / jnp.where(ok, s, 1.0), 0.0)
    return u, v, a, inv, ok


def bary_soa(corners, px, py, width, height):
    """:func:`homogeneous_bary` on gathered corners: returns ``([b0, b1, b2], ok)``."""
    _, _, a, inv, ok = bary_terms(corners, px, py, width, height)
    return [ak * inv for ak in a], ok


def zw_soa(corners, b):
    """Window depth ``(z/w + 1)/2`` and clip ``w`` of the point ``sum_k b_k V_k``."""
    zc = sum(bk * c[2] for bk, c in zip(b, corners))
    wc = sum(bk * c[3] for bk, c in zip(b, corners))
    ok = wc != 0
    return jnp.where(ok, (zc / jnp.where(ok, wc, 1.0) + 1.0) * 0.5, 1.0), wc


def face_flags(cull, front_face):
    """Culling / winding as traced booleans, so toggling them never recompiles.

    ``cull`` and ``front_face`` are normalised enum strings (or None for no culling).
    """
    return dict(
        cull_front=np.asarray(cull in ("FRONT", "FRONT_AND_BACK")),
        cull_back=np.asarray(cull in ("BACK", "FRONT_AND_BACK")),
        ccw_front=np.asarray(front_face == "CCW"),
    )
