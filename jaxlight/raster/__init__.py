"""Differentiable rasterization primitives (nvdiffrast-style), OpenGL-exact in hard mode.

    frags = rasterize(clip, triangles, W, H, cull="BACK")        # once per geometry
    color = interpolate(vertex_colors, frags)                     # many shading passes
    image = blend(color, frags, background=clear_color)

    soft = rasterize_soft(clip, triangles, W, H, sigma=1e-4, faces_per_pixel=8)
    image = blend_soft(interpolate(vertex_colors, soft), soft, sigma=1e-4, gamma=1e-4)

Both modes bin faces into screen tiles with static capacities (:class:`RasterPlan`);
nothing of size pixels x faces is ever built, forward or backward.
"""

from ._common import CapacityError
from .fragments import Fragments, RasterPlan, SoftFragments
from .hard import plan_rasterize, rasterize
from .blending import blend, blend_soft, blend_soft_channels, soft_coverage
from .interpolation import interpolate, interpolate_channels, select_facing
from .soft import default_blur_radius, plan_rasterize_soft, rasterize_soft

__all__ = [
    "CapacityError",
    "Fragments",
    "SoftFragments",
    "RasterPlan",
    "rasterize",
    "plan_rasterize",
    "rasterize_soft",
    "plan_rasterize_soft",
    "interpolate",
    "interpolate_channels",
    "select_facing",
    "blend",
    "blend_soft",
    "blend_soft_channels",
    "soft_coverage",
    "default_blur_radius",
]
