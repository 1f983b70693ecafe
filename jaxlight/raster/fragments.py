"""The rasterizer's outputs (Equinox pytrees) and its static capacity plan."""

from __future__ import annotations

import dataclasses

from typing import Optional

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int


class Fragments(eqx.Module):
    """Hard (OpenGL) rasterization of one draw call: the front-most fragment of each pixel.

    Images are ``(H, W)``, row 0 = top (window y = H - 1), as ``glReadPixels`` then flipped.

    Attributes:
        face_id: index of the triangle that owns the pixel, -1 where none.
        bary: perspective-correct barycentrics ``(b0, b1, b2)`` of the pixel centre with
            respect to the *original* corners of ``face_id`` (clipping never changes them);
            0 where ``face_id == -1``.  Differentiable w.r.t. the clip-space positions.
        depth: window depth ``z_w = (z_ndc + 1) / 2`` in [0, 1]; 1 (the cleared depth)
            where no face.
        front_facing: the face's window-space winding agrees with ``front_face``.
        triangles: the ``(M, 3)`` vertex indices that were rasterized (carried so that
            :func:`~jaxlight.raster.interpolate` can look up per-vertex attributes).
    """

    face_id: Int[Array, "H W"]
    bary: Float[Array, "H W 3"]
    depth: Float[Array, "H W"]
    front_facing: Bool[Array, "H W"]
    triangles: Int[Array, "M 3"]

    @property
    def mask(self) -> Bool[Array, "H W"]:
        """Pixels covered by some face."""
        return self.face_id >= 0


class SoftFragments(eqx.Module):
    """Soft (SoftRas / PyTorch3D) rasterization: the K nearest candidate faces of each pixel.

    Entries are ordered nearest first (by window depth); unused entries have
    ``face_id == -1``.  Distances are in PyTorch3D's units: squared, in NDC where the
    shorter image side spans [-1, 1] (one pixel = ``2 / min(H, W)``).

    Two layouts. The image layout (the default of :func:`~jaxlight.raster.rasterize_soft`):
    every array is ``(H, W, K[, 3])``, and ``pixels`` is None. The compact layout
    (``compact=True``): the rows of the screen tiles that can hold a candidate only,
    ``(Q, K[, 3])``, with ``pixels`` (Q,) their flat pixel index ``row * W + column`` (``H *
    W`` for the rows of a tile that lie outside the image): the K entries of a pixel
    where no face can reach are not computed at all. Everything that works per entry
    (interpolate, blend, coverage) takes either layout; :meth:`to_image` puts a per-row
    result where it belongs in the image and :meth:`dense` gives the image layout.

    Attributes:
        face_id: ``(H, W, K)`` (or ``(Q, K)``) candidate faces, -1 for none.
        bary: perspective-correct barycentrics clipped to the triangle
            (``max(b, 0) / sum``), for attribute lookup as PyTorch3D does.
        dist: signed squared distance from the pixel centre to the face's (near-clipped)
            window-space outline: negative inside, positive outside.
        zbuf: view depth of the (clipped-barycentric) surface point: clip ``w``, which is
            ``-z_eye`` for a perspective projection (PyTorch3D's ``zbuf``).
        depth: window depth ``z_w`` of the same point.
        triangles: the ``(M, 3)`` vertex indices.
        pixels: the compact layout's pixel of each row, None in the image layout.
        image_shape: ``(H, W)`` (static).
    """

    face_id: Int[Array, "*P K"]
    bary: Float[Array, "*P K 3"]
    dist: Float[Array, "*P K"]
    zbuf: Float[Array, "*P K"]
    depth: Float[Array, "*P K"]
    triangles: Int[Array, "M 3"]
    pixels: Optional[Int[Array, " Q"]] = None
    image_shape: Optional[tuple[int, int]] = eqx.field(static=True, default=None)

    @property
    def mask(self) -> Bool[Array, "*P K"]:
        return self.face_id >= 0

    @property
    def compact(self) -> bool:
        return self.pixels is not None

    def to_image(self, x: Array, fill=0.0) -> Array:
        """A per-pixel result, ``(Q, ...)`` in the compact layout, as the ``(H, W, ...)``
        image, ``fill`` where no row was computed; in the image layout x as it is."""
        if self.pixels is None:
            return x
        H, W = self.image_shape
        x = jnp.asarray(x)
        out = jnp.broadcast_to(jnp.asarray(fill, x.dtype), (H * W,) + x.shape[1:])
        return out.at[self.pixels].set(x, mode="drop", unique_indices=True).reshape((H, W) + x.shape[1:])

    def dense(self) -> "SoftFragments":
        """The same fragments in the image layout (unused entries as
        :func:`~jaxlight.raster.rasterize_soft` gives them: face -1, the rest -1)."""
        if self.pixels is None:
            return self
        return SoftFragments(face_id=self.to_image(self.face_id, -1), bary=self.to_image(self.bary, -1.0),
                             dist=self.to_image(self.dist, -1.0), zbuf=self.to_image(self.zbuf, -1.0),
                             depth=self.to_image(self.depth, -1.0), triangles=self.triangles,
                             image_shape=self.image_shape)


@dataclasses.dataclass(frozen=True)
class RasterPlan:
    """Static capacities of the binned rasterizer (hashable: a static jit argument).

    The screen is cut into ``tile_size`` x ``tile_size`` pixel tiles; every primitive
    generates one (tile, primitive) pair per tile its bounding box touches.

    Attributes:
        tile_size: tile edge in pixels.
        pair_capacity: room for (tile, primitive) pairs.
        clip_capacity: room for triangles that Mesa's clipper must cut (they cross a
            frustum plane); each becomes up to 7 sub-triangles.  Hard mode only.
        classes: ``((faces_per_tile, n_tiles), ...)`` with decreasing ``faces_per_tile``:
            the tiles, sorted by their number of candidate primitives, are handed out in
            that order; a class evaluates ``n_tiles`` tiles against ``faces_per_tile``
            candidates each.  Tiles with no candidate need no class.

    A kernel given a plan that is too small for its input never drops a face: it raises
    :class:`~jaxlight.raster.CapacityError` (called eagerly; checked on the host) or fails
    through ``eqx.error_if`` (under an outer ``jit``/``grad``), naming the field to raise.  :func:`plan_rasterize` and
    :func:`plan_rasterize_soft` measure an input and return a sufficient plan.
    """

    tile_size: int
    pair_capacity: int
    clip_capacity: int
    classes: tuple[tuple[int, int], ...]

    def __post_init__(self):
        ts = self.tile_size
        if ts < 1 or ts > 64:
            raise ValueError(f"tile_size must be in [1, 64], got {ts}")
        if self.pair_capacity < 1:
            raise ValueError(f"pair_capacity must be >= 1, got {self.pair_capacity}")
        if self.clip_capacity < 0:
            raise ValueError(f"clip_capacity must be >= 0, got {self.clip_capacity}")
        prev = None
        for f, t in self.classes:
            if f < 1 or t < 1:
                raise ValueError(f"classes entries must be positive, got {self.classes}")
            if prev is not None and f > prev:
                raise ValueError(f"classes must have decreasing faces_per_tile, got {self.classes}")
            prev = f

    @property
    def max_faces_per_tile(self) -> int:
        return self.classes[0][0] if self.classes else 0

    @property
    def tiles_capacity(self) -> int:
        return sum(t for _, t in self.classes)

    def single_class(self) -> "RasterPlan":
        """The same capacities with every tile in one class of the fullest tile's size: one
        tile kernel for XLA to compile instead of one per class (about half the compile time
        at 256x256), each tile then evaluating the most candidates. For a draw call that is
        rasterized once."""
        if len(self.classes) <= 1:
            return self
        return dataclasses.replace(self, classes=((self.max_faces_per_tile, self.tiles_capacity),))

    def union(self, other: "RasterPlan") -> "RasterPlan":
        """A plan at least as large as both (same tile size): grow, never shrink."""
        if other.tile_size != self.tile_size:
            raise ValueError("cannot merge plans with different tile sizes")
        return _merge_classes(self, other)


def _merge_classes(a: RasterPlan, b: RasterPlan) -> RasterPlan:
    # capacity of a plan for "the r-th fullest tile" is a step function; take the max.
    def steps(p):
        out, r = [], 0
        for f, t in p.classes:
            out.append((r + t, f))
            r += t
        return out

    bounds = sorted({r for r, _ in steps(a)} | {r for r, _ in steps(b)})

    def cap(p, rank):
        r0 = 0
        for f, t in p.classes:
            if rank < r0 + t:
                return f
            r0 += t
        return 0

    classes, start = [], 0
    for end in bounds:
        f = max(cap(a, start), cap(b, start))
        if f == 0:
            break
        if classes and classes[-1][0] == f:
            classes[-1] = (f, classes[-1][1] + end - start)
        else:
            classes.append((f, end - start))
        start = end
    return RasterPlan(
        tile_size=a.tile_size,
        pair_capacity=max(a.pair_capacity, b.pair_capacity),
        clip_capacity=max(a.clip_capacity, b.clip_capacity),
        classes=tuple(classes),
    )
