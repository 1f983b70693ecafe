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

The problem keeps its data as arrays (views stacked per image size, padded to whole chunks
with weight-0 views, sharded over a ``"views"`` mesh axis when several devices exist) apart
from its static configuration (:class:`fit.capture.model.ViewModel`: features, shapes,
settings); the model itself is :mod:`fit.capture.model`, whose
:func:`~fit.capture.model.linearization` returns the residuals, the colour Jacobian's
non-zeros (:mod:`fit.capture.colouring`) and the Jacobian with respect to u, all from one
``jax.linearize`` at the current point (so the [0, 1] clamps of vertex and fragment colours
are linearised where they are, never crossed by a search direction). The set-up (cameras,
eye-space lights, stacking) runs in NumPy on the host: no small eager programs.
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
from jaxlight import program_cache

from ..errors import FitError
from ..params import FreeSet, free
from .colouring import corner_vertices, vertex_colouring
from .model import MeshArrays, ViewModel, chunk_residuals, image_program, to_eye, to_eye_host, world_state

__all__ = ["CaptureProblem", "COLOURS", "to_eye"]

COLOURS = "mesh.colors"
PIXEL_BUDGET = 1 << 21  # pixels per compiled chunk of views (memory of the K + p JVPs)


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
        dtype = np.dtype(jnp.result_type(float))
        self.positions = np.asarray(m.positions, dtype)
        self.normals = np.asarray(m.normals, dtype)
        self.triangles = np.asarray(m.triangles, np.int32)
        start = np.asarray(m.colors, np.float64) if m.colors is not None else np.broadcast_to(
            np.asarray(state.current_color, np.float64), (self.num_vertices, 4))
        self.colours0 = np.array(start[:, :3])
        self.alpha = np.asarray(start[:, 3], dtype)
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
        eye0 = [to_eye_host(self.world, np.asarray(c.modelview, dtype)) for c in cameras]
        feats = {jaxlight.features_of(s, keep) for s in eye0}
        if len(feats) != 1:  # pragma: no cover - view matrices do not change what a light is
            raise FitError("CaptureProblem: the views give different lighting keys")
        self.features = feats.pop()
        self.colouring = vertex_colouring(np.asarray(m.triangles), self.num_vertices)
        self.num_classes = int(self.colouring.max()) + 1 if self.free_colours else 0
        # the classes' indicators (K, N), an argument of the linearisation
        self.onehot = np.eye(max(self.num_classes, 1), dtype=dtype)[self.colouring][:, :self.num_classes].T.copy()
        self.mesh_arrays = MeshArrays(*jax.device_put((self.positions, self.normals, self.triangles, self.alpha)))
        self._world_arrays = None
        self._rasterize(eye0)

    # ------------------------------------------------------------------ set-up

    def _rasterize(self, eye_states) -> None:
        """Fragments once per view (one rasterizer plan per image size), the weights, the
        corner vertex ids, and the stacked, chunked, possibly sharded data."""
        mesh = Mesh(self.positions, self.normals, self.triangles,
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
            plan = plan.single_class()  # visibility is computed once: one tile kernel to compile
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
                self.corners[k] = corner_vertices(face, self.triangles)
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
        dtype = np.dtype(jnp.result_type(float))
        host = {k: jax.tree.map(np.asarray, self.fragments[k]) for k in set(ks)}
        chunks = []
        for s in range(0, len(padded), chunk):
            idx = padded[s:s + chunk]
            real = [k if k >= 0 else ks[-1] for k in idx]
            mv = np.stack([np.asarray(self.cameras[k].modelview, dtype) for k in real])
            pj = np.stack([np.asarray(self.cameras[k].projection, dtype) for k in real])
            frags = jax.tree.map(lambda *xs: np.stack(xs), *[host[k] for k in real])
            photo = np.stack([self.photos[k].image[..., :3] for k in real])
            sw = np.stack([np.sqrt(self.weights[k]) if k >= 0 else np.zeros_like(self.weights[ks[-1]])
                           for k in idx])
            photo = np.where(sw[..., None] > 0, photo, 0.0)
            data = (mv, pj, frags, photo.astype(dtype), sw.astype(dtype))
            if n_dev > 1:
                mesh = jax.sharding.Mesh(np.array(self.devices), ("views",))
                data = jax.device_put(data, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("views")))
            else:
                data = jax.device_put(data)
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
        return world_state(self.params, self.world, u)

    @property
    def params(self) -> tuple:
        """The free globals (:class:`fit.params.Param`), in the raw vector's order."""
        return self.spec.params if self.spec else ()

    @property
    def world_arrays(self) -> jaxlight.LightingState:
        """The world-frame state with its leaves on the device (the programs' argument)."""
        if self._world_arrays is None:
            self._world_arrays = jax.device_put(self.world)
        return self._world_arrays

    def model(self, width: int, height: int) -> ViewModel:
        """The static configuration of a view of ``width x height``."""
        return ViewModel(self.features, self.settings, self.spot_antialias, self.params, self.num_classes, width,
                         height)

    def chunk_residuals(self, colours, u, data, width: int, height: int) -> Float[Array, "B H W 3"]:
        """Weighted residuals of one chunk of views (traceable): :func:`fit.capture.model.chunk_residuals`."""
        return chunk_residuals(self.model(width, height), self.mesh_arrays, self.world_arrays, colours, u, data)

    def chunk_corners(self, group: Group, s: int) -> np.ndarray:
        """Corner vertex ids (B, H, W, 3) of chunk ``s`` of ``group`` (0 for padding views)."""
        idx = group.views[s * group.chunk:(s + 1) * group.chunk]
        return np.stack([self.corners[k] if k >= 0 else np.zeros_like(self.corners[group.views[0]]) for k in idx])

    def colours_image(self, colours, u, k: int) -> np.ndarray:
        """View k's rendered image (H, W, 4) at the solution (concrete)."""
        c = self.cameras[k]
        dtype = self.alpha.dtype
        image, = program_cache.call(
            "capture.image", image_program, self.model(c.width, c.height), self.mesh_arrays, self.world_arrays,
            np.asarray(colours, dtype), np.asarray(u, dtype), np.asarray(c.modelview, dtype),
            np.asarray(c.projection, dtype), self.fragments[k])
        return np.asarray(image)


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
