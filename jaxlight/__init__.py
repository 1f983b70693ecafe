"""jaxlight: OpenGL's fixed-function lighting model as a differentiable JAX kernel.

The pieces, each usable alone: :mod:`~jaxlight.state` (the GL state as pytrees),
:mod:`~jaxlight.features` (its static key), :mod:`~jaxlight.transform`,
:mod:`~jaxlight.lighting` (the equation), :mod:`~jaxlight.gl` (a GL-style facade).
"""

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
]
