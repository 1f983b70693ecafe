"""``render``: the composition of the pipeline's stages, nothing more.

    transform -> shade (per-vertex lighting) -> rasterize -> interpolate (smooth/flat,
    front/back by facing) -> colour sum (separate specular) -> blend -> (H, W, 4) image

or, with ``shading="PER_FRAGMENT"``, rasterize -> interpolate the eye-space positions,
normals and colours -> shade the fragments (:mod:`jaxlight.per_fragment`) -> blend.

Each stage is a function of its own (:mod:`jaxlight.transform`, :mod:`jaxlight.lighting`,
:mod:`jaxlight.raster`); :func:`render` only wires them together, and
:func:`rasterize_scene` / :func:`fragment_colors` let a fit rasterize once and re-shade many
times (visibility does not depend on materials or lights).
"""

from __future__ import annotations

import dataclasses
from typing import Iterable, Literal

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import lighting_cpu, program_cache, raster, safe, transform
from .features import Features, features_of
from .per_fragment import light_fragments
from .xla import compiler_options, top_level_jit
from .lighting import Shaded
from .raster._common import norm_enum
from .scene import Camera, RenderSettings, Scene
from .state import LightingState
from .vertex import _shade_vertices


@dataclasses.dataclass(frozen=True)
class SoftSettings:
    """The soft rasterizer's settings, in SoftRas / PyTorch3D's conventions.

    ``sigma``: edge sharpness (squared NDC distance units); ``gamma``: depth-blending
    temperature; ``faces_per_pixel``: K; ``blur_radius``: None derives it from sigma
    (PyTorch3D's ``log(1/1e-4 - 1) * sigma``); ``znear``/``zfar``: the depth normalisation.
    """

    sigma: float = 1e-4
    gamma: float = 1e-4
    faces_per_pixel: int = 8
    blur_radius: float | None = None
    znear: float = 0.1
    zfar: float = 100.0


def facing(clip: Float[Array, "N 4"], triangles, front_face: str = "CCW"):
    """Per face: is it front-facing in window space? The sign of det[(x, y, w)_i] is the
    window-space winding for any w (homogeneous rasterization), so triangles that cross
    w = 0 get the facing of their visible part."""
    c = clip[triangles]  # (M, 3, 4)
    m = jnp.stack([c[..., 0], c[..., 1], c[..., 3]], axis=-1)
    ccw = jnp.linalg.det(m) > 0
    return ccw if front_face == "CCW" else ~ccw


def _clip_program(static, projection, modelview, positions):
    return (transform.clip_positions(projection, modelview, positions),)


def _clip_and_cull(scene: Scene):
    cam, settings = scene.camera, scene.settings
    positions = scene.mesh.positions
    if not isinstance(positions, jax.Array):  # host data: converted on the host
        positions = np.asarray(positions, cam.modelview.dtype)
    # eagerly: one small program (kept by the program cache), not one per operation
    clip, = program_cache.call("clip_positions", _clip_program, None, cam.projection, cam.modelview, positions)
    cull = settings.cull_face_mode if settings.cull_face else None
    return clip, np.asarray(scene.mesh.triangles, np.int32) if not isinstance(scene.mesh.triangles, jax.Array) else scene.mesh.triangles, cull


def plan_scene(scene: Scene, mode: Literal["hard", "soft"] = "hard", soft: SoftSettings = SoftSettings(),
               *, margin: float = 1.0):
    """The rasterizer's static capacities for this scene (call outside ``jit``/``grad``,
    with ``margin > 1`` when the geometry will move, e.g. while fitting positions)."""
    clip, triangles, cull = _clip_and_cull(scene)
    cam, settings = scene.camera, scene.settings
    if mode == "hard":
        return raster.plan_rasterize(clip, triangles, cam.width, cam.height, cull=cull,
                                     front_face=settings.front_face, margin=margin)
    return raster.plan_rasterize_soft(clip, triangles, cam.width, cam.height, sigma=soft.sigma,
                                      blur_radius=soft.blur_radius, cull=cull, front_face=settings.front_face,
                                      margin=margin)


def rasterize_scene(scene: Scene, mode: Literal["hard", "soft"] = "hard", soft: SoftSettings = SoftSettings(),
                    *, plan=None, compact: bool = False):
    """Fragments of the scene's mesh under its camera (hard or soft). Inside ``jit`` or
    ``grad`` pass a ``plan`` (:func:`plan_scene`). ``compact=True`` (soft): in the compact
    layout (:class:`~jaxlight.raster.SoftFragments`), the one :func:`render` uses itself:
    nothing is computed for the pixels no face can reach."""
    cam, settings = scene.camera, scene.settings
    clip, triangles, cull = _clip_and_cull(scene)
    if mode == "hard":
        return raster.rasterize(clip, triangles, cam.width, cam.height, cull=cull, front_face=settings.front_face,
                                depth_test=settings.depth_test, plan=plan)
    if mode == "soft":
        return raster.rasterize_soft(clip, triangles, cam.width, cam.height, sigma=soft.sigma,
                                     blur_radius=soft.blur_radius, faces_per_pixel=soft.faces_per_pixel,
                                     cull=cull, front_face=settings.front_face, plan=plan, compact=compact)
    raise ValueError(f"mode = {mode!r} is not allowed; allowed: 'hard', 'soft'")


def fragment_colors(shaded: Shaded, fragments, state: LightingState, settings: RenderSettings,
                    *, front_facing=None, clip=None, channels: bool = False):
    """Per-pixel (or per-candidate) colours from per-vertex colours: interpolate smooth or
    flat (provoking vertex), pick the back colour on back-facing fragments, add the secondary
    colour (separate specular; the sum is interpolated at once, which is the same by
    linearity), clamp when ``clamp_fragment_color`` (the colour sum too: Mesa and the spec
    clamp it only there). ``clip``: the clip-space positions of hard fragments, to
    interpolate from (:func:`jaxlight.raster.interpolate`). ``channels=True`` returns the
    list of the 4 channels, (H, W[, K]) each (:func:`jaxlight.raster.interpolate_channels`;
    not with ``clip``), instead of their stack."""
    flat = state.shade_model == "FLAT"
    if channels and clip is not None:
        raise ValueError("fragment_colors(channels=True) does not take clip=")

    def colour(primary, secondary):
        # The colour sum (GL 2.1 §3.9), clamped below with the fragment. Interpolation is
        # linear (the same barycentrics, or the same provoking vertex, for both colours), so
        # the sum is interpolated once: equal up to rounding, one interpolation instead of two.
        attr = primary if secondary is None else primary + secondary
        if channels:
            return raster.interpolate_channels(attr, fragments, flat=flat, provoking=settings.provoking_vertex)
        return [raster.interpolate(attr, fragments, flat=flat, provoking=settings.provoking_vertex, clip=clip)]

    c = colour(shaded.front, shaded.front_secondary)
    two_sided = state.lighting and state.light_model.two_side  # static; else back = front (GL)
    if two_sided and not (shaded.back is shaded.front and shaded.back_secondary is shaded.front_secondary):
        # (without two-sided lighting the back colour is the front one: after a jit the two
        # are distinct arrays, and interpolating both cost a second interpolation)
        back = colour(shaded.back, shaded.back_secondary)
        ff = fragments.front_facing if front_facing is None else front_facing
        c = [jnp.where(ff if channels else ff[..., None], f, b) for f, b in zip(c, back)]
    if settings.clamp_fragment_color:
        c = [safe.clamp01(x) for x in c]  # jnp.clip: a divide per element in its derivative
    return c if channels else c[0]


SHADINGS = ("PER_VERTEX", "PER_FRAGMENT")


@top_level_jit(static_argnames=("features", "settings", "mode", "soft", "shading", "renormalize", "spot_antialias",
                                "evaluation"))
def _render(features: Features, state: LightingState, mesh, camera: Camera, settings: RenderSettings, fragments,
            mode: str, soft: SoftSettings, shading: str = "PER_VERTEX", renormalize: bool = True,
            spot_antialias: bool = False, evaluation: str = "auto"):
    # The scene's parts, not the Scene: its name and description are not inputs of the program.
    dtype = camera.modelview.dtype
    P = jnp.asarray(mesh.positions, dtype)
    N = jnp.asarray(mesh.normals, dtype)
    C = None if mesh.colors is None else jnp.asarray(mesh.colors, dtype)
    background = jnp.asarray(settings.clear_color, dtype)
    clip = transform.clip_positions(camera.projection, camera.modelview, P)
    if mode == "hard":
        ff = fragments.front_facing
    else:
        triangles = jnp.asarray(mesh.triangles, jnp.int32)
        ff = facing(clip, triangles, settings.front_face)[jnp.maximum(fragments.face_id, 0)]
    if shading == "PER_FRAGMENT":
        c = light_fragments(features, state, camera.modelview, P, N, C, fragments, front_facing=ff,
                            flat=state.shade_model == "FLAT", provoking=settings.provoking_vertex,
                            clamp_fragment_color=settings.clamp_fragment_color, renormalize=renormalize,
                            spot_antialias=spot_antialias, evaluation=evaluation)
    else:
        shaded = _shade_vertices(features, state, camera.modelview, P, N, C, evaluation=evaluation)
        # soft: channel by channel into the blend (no (H, W, K, 4) array)
        c = fragment_colors(shaded, fragments, state, settings, front_facing=ff,
                            clip=clip if mode == "hard" else None, channels=mode == "soft")
    if mode == "hard":
        return raster.blend(c, fragments, background=background)
    blend = raster.blend_soft_channels if isinstance(c, list) else raster.blend_soft
    image = blend(c, fragments, sigma=soft.sigma, gamma=soft.gamma, background=background,
                  znear=soft.znear, zfar=soft.zfar)
    return fragments.to_image(image, background)  # compact fragments: the rest is background


def render(scene: Scene, mode: Literal["hard", "soft"] = "hard", soft: SoftSettings = SoftSettings(), *,
           keep: Iterable[str] = (), features: Features | None = None, fragments=None, plan=None,
           shading: str | None = None, renormalize: bool = True, spot_antialias: bool = False,
           evaluation: str = "auto"):
    """The framebuffer (H, W, 4), float32 (float64 under x64), linear, row 0 at the top.

    ``mode="hard"`` is OpenGL's rasterization; ``"soft"`` the differentiable SoftRas blend
    (``soft`` settings). Pass ``fragments`` (from :func:`rasterize_scene`) to reuse
    visibility, and ``features``/``keep``/``evaluation`` as for :func:`jaxlight.shade_vertices`.

    ``jax.grad``, ``jax.jit`` and ``jax.vmap`` of a function that builds the scene from its
    arguments work with the defaults, for every array of the state, the mesh and the camera
    (through the fragments' barycentrics and, in soft mode, the silhouettes): traced state
    values keep their terms live (:func:`jaxlight.features_of`), and traced geometry is
    rasterized with a plan sized from the shapes alone (every face in every screen tile),
    which suits small scenes; for large ones pass a ``plan`` measured outside the
    transformation (:func:`plan_scene`, with ``margin > 1`` when the geometry moves).

    ``shading``: "PER_VERTEX" (OpenGL's Gouraud shading) or "PER_FRAGMENT" (the same
    equation evaluated per pixel on interpolated positions, normals and colours,
    :mod:`jaxlight.per_fragment`); None takes the scene's ``settings.shading``. Per fragment,
    ``renormalize=False`` uses the interpolated normal as it is, and ``spot_antialias=True``
    (hard mode) box-filters the spot cone's edge at the pixel scale so that the image is
    differentiable with respect to ``spot_cutoff``.
    """
    shading = norm_enum(scene.settings.shading if shading is None else shading, SHADINGS, "shading")
    if spot_antialias and (shading != "PER_FRAGMENT" or mode != "hard"):
        raise ValueError(f"spot_antialias=True needs shading='PER_FRAGMENT' and mode='hard' "
                         f"(got shading={shading!r}, mode={mode!r})")
    if not isinstance(renormalize, bool) or not isinstance(spot_antialias, bool):
        raise ValueError(f"renormalize = {renormalize!r}, spot_antialias = {spot_antialias!r}: allowed: True or False")
    if features is None:
        features = features_of(scene.state, keep)
    if fragments is None:
        fragments = rasterize_scene(scene, mode, soft, plan=plan, compact=True)
    static = (features, scene.settings, mode, soft, shading, renormalize, spot_antialias, lighting_cpu.resolve(evaluation))
    arrays = (scene.state, scene.mesh, scene.camera, fragments)
    if program_cache.programs_dir() is not None and not any(
            isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(arrays)):
        image, = program_cache.call("render", _render_program, static, *arrays, compiler_options=compiler_options())
        return image
    return _render(features, scene.state, scene.mesh, scene.camera, scene.settings, fragments, mode, soft, shading,
                   renormalize, spot_antialias, static[-1])


def _render_program(static, state, mesh, camera, fragments):
    """:func:`_render` as a program of :mod:`jaxlight.program_cache` (a warm start without tracing)."""
    features, settings, *rest = static
    return (_render(features, state, mesh, camera, settings, fragments, *rest),)
