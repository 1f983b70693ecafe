"""jaxlight: OpenGL's fixed-function lighting model as a differentiable JAX kernel.

The pieces, each usable alone: :mod:`~jaxlight.state` (the GL state as pytrees),
:mod:`~jaxlight.features` (its static key), :mod:`~jaxlight.transform`,
:mod:`~jaxlight.lighting` (the equation), :mod:`~jaxlight.gl` (a GL-style facade),
:mod:`~jaxlight.raster` (rasterize / interpolate / blend), :mod:`~jaxlight.render` (their
composition), :mod:`~jaxlight.scene` (scene files).
"""

from ._version import __version__
from .features import Features, LightKey, features_of
from .lighting import Shaded, shade
from .state import (
    MAX_LIGHTS,
    ColorMaterial,
    Light,
    LightingState,
    LightModel,
    Material,
    StateError,
    validate,
)
from .vertex import shade_vertices
from .scene import Camera, RenderSettings, Scene, SceneError, load_scene, save_scene, scene_from_dict
from .render import SoftSettings, plan_scene, rasterize_scene, render
from .xla import compiler_options

__all__ = [
    "MAX_LIGHTS",
    "ColorMaterial",
    "Features",
    "Light",
    "LightKey",
    "LightModel",
    "LightingState",
    "Material",
    "Shaded",
    "StateError",
    "features_of",
    "shade",
    "shade_vertices",
    "validate",
    "Camera",
    "RenderSettings",
    "Scene",
    "SceneError",
    "load_scene",
    "save_scene",
    "scene_from_dict",
    "SoftSettings",
    "plan_scene",
    "rasterize_scene",
    "render",
    "compiler_options",
]
