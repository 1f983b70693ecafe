"""The pytrees of a loaded scene: :class:`Scene` (one draw call), :class:`Camera` and
:class:`RenderSettings`, with the converters that check their fields."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..mesh import Mesh
from ..state import FACES, LightingState, StateError, _bool, as_float_array, enum
from .source import MeshSource

CULL_MODES = FACES
FRONT_FACES = ("CCW", "CW")
PROVOKING_VERTICES = ("LAST", "FIRST")
SHADINGS = ("PER_VERTEX", "PER_FRAGMENT")
MAX_VIEWPORT = 32768


def _float_dtype():
    return jnp.result_type(float)


def _matrix(x):
    a = as_float_array(x)
    if a.shape != (4, 4):
        raise StateError(f"expected a 4x4 matrix, got an array of shape {a.shape}")
    return a


def _size(what: str):
    def convert(value):
        if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
            if 1 <= int(value) <= MAX_VIEWPORT:
                return int(value)
        raise StateError(f"{what} = {value!r} is not allowed; allowed: an integer in [1, {MAX_VIEWPORT}]")

    return convert


def _rgba_tuple(value):
    t = tuple(float(v) for v in np.asarray(value, dtype=np.float64).reshape(-1))
    if len(t) != 4 or not all(math.isfinite(v) for v in t):
        raise StateError(f"clear_color = {value!r} is not allowed; allowed: 4 finite numbers")
    return t


class Camera(eqx.Module):
    """The matrices in effect when the mesh is drawn (row-major, column vectors:
    ``p_eye = modelview @ p``, ``p_clip = projection @ p_eye``) and the viewport size."""

    modelview: Float[Array, "4 4"] = eqx.field(converter=_matrix, default_factory=lambda: np.eye(4))
    projection: Float[Array, "4 4"] = eqx.field(converter=_matrix, default_factory=lambda: np.eye(4))
    width: int = eqx.field(static=True, converter=_size("viewport.width"), default=64)
    height: int = eqx.field(static=True, converter=_size("viewport.height"), default=64)


class RenderSettings(eqx.Module):
    """The rasterizer's switches, all static (hashable, usable as a jit static argument)."""

    clear_color: tuple[float, float, float, float] = eqx.field(
        static=True, converter=_rgba_tuple, default=(0.0, 0.0, 0.0, 0.0)
    )
    cull_face: bool = eqx.field(static=True, converter=_bool("cull_face.enabled"), default=False)
    cull_face_mode: str = eqx.field(
        static=True, converter=enum(CULL_MODES, "cull_face.mode"), default="BACK"
    )
    front_face: str = eqx.field(static=True, converter=enum(FRONT_FACES, "front_face"), default="CCW")
    depth_test: bool = eqx.field(static=True, converter=_bool("depth_test"), default=True)
    provoking_vertex: str = eqx.field(
        static=True, converter=enum(PROVOKING_VERTICES, "provoking_vertex"), default="LAST"
    )
    clamp_fragment_color: bool = eqx.field(
        static=True, converter=_bool("clamp_fragment_color"), default=True
    )
    shading: str = eqx.field(static=True, converter=enum(SHADINGS, "shading"), default="PER_VERTEX")


class Scene(eqx.Module):
    """One draw call: lighting state (eye space), mesh, camera and render settings.

    ``light_modelview`` (float64 numpy 4x4) is the matrix the file's lights were given under;
    the state already holds them in eye space, and it is kept only so that
    :func:`save_scene` can write the lights back in the file's frame. ``mesh_source``
    (static; :class:`~jaxlight.scene.source.MeshSource`) is where the mesh came from when a
    scene file gave ``mesh.file`` or ``mesh.primitive``, so that :func:`save_scene` writes the
    reference back instead of the arrays (while the mesh is unchanged); None otherwise.
    """

    state: LightingState
    mesh: Mesh
    camera: Camera = eqx.field(default_factory=Camera)
    settings: RenderSettings = eqx.field(default_factory=RenderSettings)
    light_modelview: np.ndarray = eqx.field(
        converter=lambda m: np.asarray(m, dtype=np.float64), default_factory=lambda: np.eye(4)
    )
    # free text, not static: a new name must not make a new program (jaxlight's jitted
    # functions take the scene's parts; jit a whole Scene with eqx.filter_jit)
    name: str = ""
    description: str = ""
    mesh_source: MeshSource | None = eqx.field(static=True, default=None)
