"""A capture as a least-squares problem: per-vertex colours C and a few global parameters u.

For view v (view matrix ``M_v``, projection ``P_v``, fragments ``F_v`` rasterized once),
pixel p and channel c the residual is

    r_vpc(C, u) = sqrt(w_vp) * ( render(state_v(u), C; M_v, P_v, F_v)[p, c] - photo_vpc )

with ``w_vp`` the photo's weight (its alpha where it has one, 0 outside a mask, at a
saturated code and where the mesh does not cover the pixel). ``state_v(u)`` is the scene's
state with the free global parameters (``lights[0].position``, ``material.specular``, ...,
through :func:`fit.free`'s bounds transforms) applied *in world coordinates*, then every
light's position and spot direction carried to view v's eye space:
``position_eye = M_v position``, ``spot_direction_eye = M_v[:3, :3] spot_direction`` (what
OpenGL does with lights set right after the view matrix). ``C`` (N, 3) feeds the mesh's
vertex colours (RGB; the alpha keeps its start value), i.e. whatever colour material makes
of them. Visibility depends on neither C nor u, so each view is rasterized once.

The problem keeps its data as traced arrays (views stacked per image size, padded to whole
chunks with weight-0 views, sharded over a ``"views"`` mesh axis when several devices
exist) apart from its static configuration (features, shapes, settings), and compiles one
program per image size: :meth:`CaptureProblem.linearized`, which returns the residuals,
the colour Jacobian's non-zeros (:mod:`fit.capture.colouring`) and the Jacobian with
respect to u, all from one ``jax.linearize`` at the current point (so the [0, 1] clamps of
vertex and fragment colours are linearised where they are, never crossed by a search
direction).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

import jaxlight
from jaxlight.mesh import Mesh
from jaxlight.raster import RasterPlan

from ..errors import FitError
from ..params import FreeSet, free
from .colouring import corner_vertices, vertex_colouring

__all__ = ["CaptureProblem", "COLOURS", "to_eye"]

COLOURS = "mesh.colors"
PIXEL_BUDGET = 1 << 21  # pixels per compiled chunk of views (memory of the K + p JVPs)


def to_eye(state: jaxlight.LightingState, view: Float[Array, "4 4"]) -> jaxlight.LightingState:
    """``state`` (lights in world coordinates) with every light carried to eye space by the
    view matrix: position ``M p``, spot direction ``M[:3, :3] d`` (traceable)."""
    for i, light in enumerate(state.lights):
        pos = view @ jnp.asarray(light.position, view.dtype)
        sd = view[:3, :3] @ jnp.asarray(light.spot_direction, view.dtype)
        state = state.with_light(i, position=pos, spot_direction=sd)
    return state


@dataclasses.dataclass(frozen=True, eq=False)
class Group:
    """Views of one image size: ``views`` (indices, padded with -1 to whole chunks of
    ``chunk``) and their stacked data ``chunks[k] = (modelview, projection, fragments,
    photo, sqrt_weight)``, each with a leading axis of ``chunk`` views."""

    width: int
    height: int
    views: tuple[int, ...]
    chunk: int
    chunks: tuple


class CaptureProblem:
    """Residuals of a capture (module docstring) for the colours and the free globals.

    Args:
        scene: the scene (mesh, lights *in world coordinates*, material, light model,
            colour material, settings); its camera is not used.
        cameras: one :class:`jaxlight.Camera` per view (:func:`fit.views.gl_cameras`).
        photos: one :class:`fit.capture.targets.Photo` per view (linear RGB and weight).
        free: parameter names: ``"mesh.colors"`` and/or the names of :func:`fit.free`
            (world-frame values).
        bounds, init: as for :func:`fit.free`, for the global parameters.
        names: view names (for messages and reports).
        devices: devices to shard views over (default ``jax.devices()``).
    """

    def __init__(self, scene: jaxlight.Scene, cameras: Sequence[jaxlight.Camera], photos: Sequence, free_names,
                 *, bounds=None, init=None, names: Sequence[str] | None = None, devices=None):
        names = list(names) if names is not None else [f"view{i}" for i in range(len(cameras))]
        if not cameras or len(cameras) != len(photos) or len(names) != len(cameras):
            raise FitError(f"CaptureProblem: {len(cameras)} cameras, {len(photos)} photos, {len(names)} names; "
                           "allowed: one photo and one name per camera, at least one")
        free_names = list(dict.fromkeys(free_names))
        self.free_colours = COLOURS in free_names
        others = [n for n in free_names if n != COLOURS]
        if not free_names:
            raise FitError(f"--free: nothing named; allowed: {COLOURS} and/or state paths such as lights[0].position")
        state = scene.state
        if self.free_colours:
            _check_colours_reach_image(state)
        self.scene, self.names, self.cameras, self.photos = scene, names, list(cameras), list(photos)
        m = scene.mesh
        self.num_vertices = len(m.positions)
        dtype = jnp.result_type(float)
        self.positions = jnp.asarray(m.positions, dtype)
        self.normals = jnp.asarray(m.normals, dtype)
        self.triangles = jnp.asarray(m.triangles, jnp.int32)
        start = np.asarray(m.colors, np.float64) if m.colors is not None else np.broadcast_to(
            np.asarray(state.current_color, np.float64), (self.num_vertices, 4))
        self.colours0 = np.array(start[:, :3])
        self.alpha = jnp.asarray(start[:, 3], dtype)
        if self.free_colours:
            bad = np.argwhere(~((self.colours0 >= 0) & (self.colours0 <= 1)))
            if len(bad):
                i, c = bad[0]
                raise FitError(f"mesh.colors[{i}][{c}] = {self.colours0[i, c]:g} is the start of a free colour "
                               "outside [0, 1]; allowed: start colours in [0, 1]")
        try:
            self.spec: FreeSet | None = free(state, others, bounds=bounds, init=init) if others else None
        except FitError as e:
            raise FitError(f"{e}; and {COLOURS} (the per-vertex colours)" if "allowed:" in str(e) else str(e)) from None
        self.notes: list[str] = list(self.spec.notes) if self.spec else []
        self.u0 = self.spec.raw_init() if self.spec else np.zeros(0)
        self.world = self.spec.state if self.spec else state
        self.settings = scene.settings
        # a free cutoff per fragment: the cone's edge box-filtered over a pixel, so that it has a gradient
        self.spot_antialias = self.settings.shading == "PER_FRAGMENT" and any(n.endswith("spot_cutoff") for n in others)
        if self.spot_antialias:
            self.notes.append("a free spot cutoff with per-fragment shading: rendered with spot_antialias=True (the "
                              "cone's edge box-filtered over one pixel) so that the cutoff has a gradient")
        self.devices = list(jax.devices()) if devices is None else list(devices)
        keep = self.spec.keep if self.spec else ()
        eye0 = [to_eye(self.world, jnp.asarray(c.modelview, dtype)) for c in cameras]
        feats = {jaxlight.features_of(s, keep) for s in eye0}
        if len(feats) != 1:  # pragma: no cover - view matrices do not change what a light is
            raise FitError("CaptureProblem: the views give different lighting keys")
        self.features = feats.pop()
        self.colouring = vertex_colouring(np.asarray(m.triangles), self.num_vertices)
        self.num_classes = int(self.colouring.max()) + 1 if self.free_colours else 0
        self._rasterize(eye0)

    # ------------------------------------------------------------------ set-up

    def _rasterize(self, eye_states) -> None:
        """Fragments once per view (one rasterizer plan per image size), the weights, the
        corner vertex ids, and the stacked, chunked, possibly sharded data."""
        mesh = Mesh(np.asarray(self.positions), np.asarray(self.normals), np.asarray(self.triangles),
                    None if self.scene.mesh.colors is None else np.asarray(self.scene.mesh.colors))
        scenes = [jaxlight.Scene(state=s, mesh=mesh, camera=c, settings=self.settings)
                  for s, c in zip(eye_states, self.cameras)]
        sizes: dict = {}
        for k, c in enumerate(self.cameras):
            sizes.setdefault((c.width, c.height), []).append(k)
        self.fragments, self.weights, self.corners = [None] * len(scenes), [None] * len(scenes), [None] * len(scenes)
        uncovered = 0
        for (w, h), ks in sizes.items():
            plan = None
            for k in ks:
                p = jaxlight.plan_scene(scenes[k])
                plan = p if plan is None else plan.union(p)
            # visibility is computed once: one class of tiles (the fullest tile's capacity for
            # all) compiles about twice faster than the plan's few classes, and runs once
            plan = RasterPlan(tile_size=plan.tile_size, pair_capacity=plan.pair_capacity,
                              clip_capacity=plan.clip_capacity,
                              classes=((plan.max_faces_per_tile, plan.tiles_capacity),) if plan.classes else ())
            for k in ks:
                photo = self.photos[k]
                if photo.image.shape[:2] != (h, w):
                    raise FitError(f"view {self.names[k]!r}: the photo is {photo.image.shape[1]}x"
                                   f"{photo.image.shape[0]} but the camera is {w}x{h}; allowed: the views file's size")
                fr = jaxlight.rasterize_scene(scenes[k], plan=plan)
                face = np.asarray(fr.face_id)
                covered = face >= 0
                wt = np.where(covered, photo.weight, 0.0).astype(np.float32)
                uncovered += int(((photo.weight > 0) & ~covered).sum())
                self.fragments[k], self.weights[k] = fr, wt
                self.corners[k] = corner_vertices(face, np.asarray(self.triangles))
        if uncovered:
            self.notes.append(f"{uncovered} photo pixels inside the masks are not covered by the mesh in the fit's "
                              "rasterization (silhouette misregistration): left out")
        self.groups = [self._group(w, h, ks) for (w, h), ks in sizes.items()]
        self.num_residuals = 3 * int(sum((w > 0).sum() for w in self.weights))

    def _chunk(self, width: int, height: int, n: int) -> int:
        n_dev = len(self.devices)
        chunk = max(1, min(n, PIXEL_BUDGET // (width * height)))
        return -(-chunk // n_dev) * n_dev

    def _group(self, width: int, height: int, ks: list[int]) -> Group:
        n_dev = len(self.devices)
        chunk = self._chunk(width, height, len(ks))
        padded = ks + [-1] * ((-len(ks)) % chunk)
        dtype = jnp.result_type(float)
        chunks = []
        for s in range(0, len(padded), chunk):
            idx = padded[s:s + chunk]
            real = [k if k >= 0 else ks[-1] for k in idx]
            mv = np.stack([np.asarray(self.cameras[k].modelview) for k in real])
            pj = np.stack([np.asarray(self.cameras[k].projection) for k in real])
            frags = jax.tree.map(lambda *xs: jnp.stack(xs), *[self.fragments[k] for k in real])
            photo = np.stack([self.photos[k].image[..., :3] for k in real])
            sw = np.stack([np.sqrt(self.weights[k]) if k >= 0 else np.zeros_like(self.weights[ks[-1]])
                           for k in idx])
            photo = np.where(sw[..., None] > 0, photo, 0.0)
            data = (jnp.asarray(mv, dtype), jnp.asarray(pj, dtype), frags, jnp.asarray(photo, dtype),
                    jnp.asarray(sw, dtype))
            if n_dev > 1:
                mesh = jax.sharding.Mesh(np.array(self.devices), ("views",))
                data = jax.device_put(data, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("views")))
            chunks.append(data)
        return Group(width, height, tuple(padded), chunk, tuple(chunks))

    # ------------------------------------------------------------------ the model

    @property
    def num_globals(self) -> int:
        return len(self.u0)

    def global_values(self, u) -> dict[str, np.ndarray]:
        """Natural values of the free globals at raw ``u`` (float64)."""
        if self.spec is None:
            return {}
        return {k: np.asarray(v, np.float64) for k, v in self.spec.unpack(jnp.asarray(u)).items()}

    def world_state(self, u) -> jaxlight.LightingState:
        """The world-frame state at raw ``u`` (traceable)."""
        return self.world if self.spec is None else self.spec.apply(self.world, self.spec.unpack(u))

    def view_image(self, colours: Float[Array, "N 3"], u, modelview, projection, fragments, width: int,
                   height: int) -> Float[Array, "H W 4"]:
        """The rendered (H, W, 4) image of one view (traceable)."""
        state = to_eye(self.world_state(u), modelview)
        cols = jnp.concatenate([colours.astype(self.alpha.dtype), self.alpha[:, None]], axis=1)
        scene = jaxlight.Scene(state=state, mesh=Mesh(self.positions, self.normals, self.triangles, cols),
                               camera=jaxlight.Camera(modelview=modelview, projection=projection, width=width,
                                                      height=height), settings=self.settings)
        return jaxlight.render(scene, "hard", features=self.features, fragments=fragments,
                               spot_antialias=self.spot_antialias)

    def chunk_residuals(self, colours, u, data, width: int, height: int) -> Float[Array, "B H W 3"]:
        """Weighted residuals of one chunk of views (traceable)."""
        mv, pj, frags, photo, sw = data

        def one(mv, pj, fr, ph, w):
            img = self.view_image(colours, u, mv, pj, fr, width, height)[..., :3]
            return w[..., None] * (img - ph)

        return jax.vmap(one)(mv, pj, frags, photo, sw)

    def linearized_fn(self, width: int, height: int):
        """``f(colours, u, data) -> (r, colour_jvps, global_jvps)`` for a chunk of views of
        ``width x height``:
        the residuals (B, H, W, 3), their JVPs along the K colour classes' indicators
        (K, B, H, W, 3) and along the p raw globals (p, B, H, W, 3), from one
        ``jax.linearize`` at ``(colours, u)``."""
        onehot = jnp.asarray(np.eye(max(self.num_classes, 1))[self.colouring][:, :self.num_classes].T,
                             self.alpha.dtype)  # (K, N)
        p = self.num_globals

        def f(colours, u, data):
            r, jvp = jax.linearize(lambda c, q: self.chunk_residuals(c, q, data, width, height), colours, u)
            zc, zu = jnp.zeros_like(colours), jnp.zeros_like(u)
            jc = (jax.vmap(lambda e: jvp(jnp.broadcast_to(e[:, None], colours.shape), zu))(onehot)
                  if self.num_classes else jnp.zeros((0,) + r.shape, r.dtype))
            ju = jax.vmap(lambda t: jvp(zc, t))(jnp.eye(p, dtype=u.dtype)) if p else jnp.zeros((0,) + r.shape, r.dtype)
            return r, jc, ju

        return f

    def linearization_program(self, width: int, height: int):
        """``prog(colours, u, data, corners, classes) -> (r (R, 3), W (R, 3, 3), ju (R, 3, p))``
        for a chunk of views of this size: :meth:`linearized_fn` with the class JVPs turned
        into the colour Jacobian's non-zeros (:meth:`corner_weights`)."""
        f = self.linearized_fn(width, height)

        def prog(c, q, data, corners, classes):
            r, jc, ju = f(c, q, data)
            w = self.corner_weights(jc, corners, classes) if self.num_classes else jnp.zeros(r.shape[:-1] + (3, 3),
                                                                                             r.dtype)
            return r.reshape(-1, 3), w.reshape(-1, 3, 3), jnp.moveaxis(ju, 0, -1).reshape(r.size // 3, 3, ju.shape[0])

        return prog

    def corner_weights(self, jc: Float[Array, "K B H W 3"], corners: Array, classes: Array) -> Array:
        """The colour Jacobian's non-zeros ``(B, H, W, 3 corners, 3 channels)`` from the class
        JVPs: corner k of pixel p takes the JVP of its vertex's class (traceable)."""
        cls = classes[corners]  # (B, H, W, 3)
        jt = jnp.moveaxis(jc, 0, -2)  # (B, H, W, K, 3)
        return jnp.take_along_axis(jt, cls[..., None], axis=-2)  # (B, H, W, 3, 3)

    def chunk_corners(self, group: Group, s: int) -> np.ndarray:
        """Corner vertex ids (B, H, W, 3) of chunk ``s`` of ``group`` (0 for padding views)."""
        idx = group.views[s * group.chunk:(s + 1) * group.chunk]
        return np.stack([self.corners[k] if k >= 0 else np.zeros_like(self.corners[group.views[0]]) for k in idx])

    def colours_image(self, colours, u, k: int) -> np.ndarray:
        """View k's rendered image (H, W, 4) at the solution (concrete)."""
        c = self.cameras[k]
        if not hasattr(self, "_image_fn"):
            self._image_fn = jax.jit(self.view_image, static_argnums=(5, 6))
        return np.asarray(self._image_fn(
            jnp.asarray(colours, self.alpha.dtype), jnp.asarray(u, self.alpha.dtype), jnp.asarray(c.modelview),
            jnp.asarray(c.projection), self.fragments[k], c.width, c.height))


def _check_colours_reach_image(state: jaxlight.LightingState) -> None:
    """A FitError unless the vertex colours reach the image (lighting off, or colour material on)."""
    if not state.lighting:
        return
    cm = state.color_material
    if not cm.enabled:
        raise FitError(f"--free {COLOURS}: with lighting enabled the vertex colours reach the image only through "
                       "colour material, and color_material.enabled is false; allowed: a scene with "
                       'color_material {"enabled": true, "mode": "AMBIENT_AND_DIFFUSE"} (or lighting false)')
    if not (cm.replaces("FRONT") or cm.replaces("BACK")):  # pragma: no cover - every enabled mode replaces one
        raise FitError(f"--free {COLOURS}: color_material replaces nothing")
