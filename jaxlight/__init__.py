"""jaxlight: OpenGL's fixed-function lighting model as a differentiable JAX kernel.

The pieces, each usable alone: :mod:`~jaxlight.state` (the GL state as pytrees),
:mod:`~jaxlight.features` (its static key), :mod:`~jaxlight.transform`,
:mod:`~jaxlight.lighting` (the equation), :mod:`~jaxlight.gl` (a GL-style facade),
:mod:`~jaxlight.raster` (rasterize / interpolate / blend), :mod:`~jaxlight.pipeline` (their
composition), :mod:`~jaxlight.scene` (scene files). See ``docs/design.md``.

``jaxlight.enable_compilation_cache()`` keeps compiled kernels on disk between sessions
(:mod:`~jaxlight.cache`; the command line does it by default); ``jaxlight.diagnose(scene)``
lists what OpenGL renders without a word but probably not as meant (:mod:`~jaxlight.diagnostics`).

The names below are imported on first use, so that ``import jaxlight`` (and the command
line's ``--help``) does not load JAX until something needs it.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ._version import __version__

# name -> the module that defines it
_EXPORTS = {
    "Features": "features", "LightKey": "features", "features_of": "features",
    "Shaded": "lighting", "shade": "lighting",
    "MAX_LIGHTS": "state", "ColorMaterial": "state", "Light": "state", "LightingState": "state",
    "LightModel": "state", "Material": "state", "StateError": "state", "validate": "state",
    "shade_vertices": "vertex",
    "Camera": "scene", "RenderSettings": "scene", "Scene": "scene", "SceneError": "scene",
    "load_scene": "scene", "save_scene": "scene", "scene_from_dict": "scene",
    "SoftSettings": "pipeline", "plan_scene": "pipeline", "rasterize_scene": "pipeline", "render": "pipeline",
    "compiler_options": "xla",
    "enable_compilation_cache": "cache",
    "JaxlightWarning": "diagnostics", "SceneWarning": "diagnostics", "diagnose": "diagnostics",
}

__all__ = ["__version__", *_EXPORTS]


# submodules reachable as attributes (``jl.mesh.sphere()``, ``jl.io.write_image``)
_SUBMODULES = {"bench", "blocks", "cache", "cli", "demo", "diagnostics", "features", "files", "gl", "io", "lighting", "lighting_cpu", "mesa",
               "mesh", "per_fragment", "pipeline", "raster", "reference", "safe", "scene", "state", "transform",
               "vertex", "xla"}


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'jaxlight' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | _SUBMODULES)


if TYPE_CHECKING:  # what type checkers and IDEs see
    from .features import Features, LightKey, features_of
    from .lighting import Shaded, shade
    from .pipeline import SoftSettings, plan_scene, rasterize_scene, render
    from .scene import Camera, RenderSettings, Scene, SceneError, load_scene, save_scene, scene_from_dict
    from .state import MAX_LIGHTS, ColorMaterial, Light, LightingState, LightModel, Material, StateError, validate
    from .vertex import shade_vertices
    from .xla import compiler_options
    from .cache import enable_compilation_cache
    from .diagnostics import JaxlightWarning, SceneWarning, diagnose
