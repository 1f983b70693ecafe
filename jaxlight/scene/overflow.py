"""Colours whose products or sums cannot be represented in the working float dtype are
rejected when a scene is read (jaxlight's choice where GL gives inf: MESA_NOTES.md has no
row; Mesa computes in float32 and returns inf or NaN).

For each face (the back only under two-sided lighting) and each of R, G, B, with the
colour-material properties taken at the largest magnitude of the vertex colours:

* every product of the equation, ``a_cm a_cs``, ``a_cm a_cli``, ``d_cm d_cli`` and
  ``s_cm s_cli`` (enabled lights), must be at most the dtype's largest value: an infinite
  product times a zero weight (a vertex outside a spot cone) would be NaN, clamped or not;
* with ``clamp_vertex_color`` false, the bound of the unclamped colour
  ``|e_cm| + |a_cm a_cs| + Σ_i (|a_cm a_cli| + |d_cm d_cli| + |s_cm s_cli|)`` must be at most
  half the largest value, so that the colour, its interpolation across a triangle and the
  colour sum with the secondary colour stay finite.

Positional lights and vertices must lie within :data:`jaxlight.limits.EYE_DISTANCE` of the
eye (eye space, after the modelview): the squared distance between a vertex and a light then
stays finite in float32, where beyond it ``0 * inf`` in the attenuation would be NaN (use
w = 0 for a light at infinity).

The bound takes each light's weight att_i spot_i (n ⊙ VP_i) as at most 1 (unit normals, a
constant attenuation of at least 1); a stronger attenuation near a light, or normals longer
than 1, can still exceed it, as in GL.
"""

from __future__ import annotations

import jax
import numpy as np

from ..limits import EYE_DISTANCE
from .readers import SceneError

__all__ = ["check_colour_range", "check_distances"]

_RGB = "RGB"


def _rgb(x) -> np.ndarray:
    return np.abs(np.asarray(x, np.float64).reshape(-1)[:3])


def check_colour_range(state, mesh_colors, clamp: bool) -> None:
    """SceneError naming the fields when the lit colour can overflow (module docstring)."""
    if not state.lighting:
        return
    largest = float(np.finfo(np.float64 if jax.config.jax_enable_x64 else np.float32).max)
    vertex = _rgb(state.current_color) if mesh_colors is None else np.abs(np.asarray(mesh_colors, np.float64)[:, :3]).max(0)
    cm = state.color_material
    faces = ["front"] + (["back"] if state.light_model.two_side else [])
    same = all(np.array_equal(np.asarray(getattr(state.front, k)), np.asarray(getattr(state.back, k)))
               for k in ("emission", "ambient", "diffuse", "specular"))
    lights = [(i, light) for i, light in enumerate(state.lights) if bool(light.enabled)]
    for face in faces:
        material = getattr(state, face)
        replaced = set()
        if cm.enabled and cm.face in (face.upper(), "FRONT_AND_BACK"):
            replaced = {"AMBIENT_AND_DIFFUSE": {"ambient", "diffuse"}}.get(cm.mode, {cm.mode.lower()})

        def prop(name):
            if name in replaced:
                return vertex, "the vertex colour (color_material)"
            return _rgb(getattr(material, name)), f"material.{name}" if same else f"material.{face}.{name}"

        terms = [(prop("emission")[0], prop("emission")[1])]
        a, a_name = prop("ambient")
        products = [(a * _rgb(state.light_model.ambient), f"{a_name} x light_model.ambient")]
        for i, light in lights:
            for name in ("ambient", "diffuse", "specular"):
                m, m_name = prop(name)
                products.append((m * _rgb(getattr(light, name)), f"{m_name} x lights[{i}].{name}"))
        for value, what in products:
            k = int(np.argmax(value))
            if not value[k] <= largest:
                raise SceneError(
                    f"{what}: the product {value[k]:.3g} (channel {_RGB[k]}) overflows the working float type "
                    f"(largest {largest:.4g}); allowed: colours whose products of the lighting equation stay "
                    "within it")
        if clamp:
            continue
        terms += products
        total = sum(v for v, _ in terms)
        k = int(np.argmax(total))
        if total[k] > largest / 2:
            top = sorted(terms, key=lambda t: -t[0][k])[:3]
            parts = " + ".join(f"{what} {v[k]:.3g}" for v, what in top)
            raise SceneError(
                f"{top[0][1]}: with clamp_vertex_color false the {face} colour's {_RGB[k]} can reach {total[k]:.3g} "
                f"({parts}{' + ...' if len(terms) > 3 else ''}); allowed: at most {largest / 2:.4g} (half the "
                "largest value of the working float type, so that interpolating stays finite), or "
                "clamp_vertex_color true")


def _numbers(a) -> str:
    return "[" + ", ".join(f"{float(x):.7g}" for x in np.asarray(a).reshape(-1)) + "]"


def check_distances(state, positions, modelview, where: str = "mesh.positions") -> None:
    """SceneError naming the light or the vertex that lies farther than EYE_DISTANCE from
    the eye (module docstring). Lights are checked in eye space as the state holds them."""
    for i, light in enumerate(state.lights):
        p = np.asarray(light.position, np.float64)
        if p[3] != 0 and bool(light.enabled):
            r = float(np.max(np.abs(p[:3] / p[3])))
            if not r <= EYE_DISTANCE:
                raise SceneError(
                    f"lights[{i}].position = {_numbers(p)}: the light is {r:.3g} from the eye (x, y, z / w, in "
                    f"eye space); allowed: at most {EYE_DISTANCE:.3g} (jaxlight.limits.EYE_DISTANCE), or w = 0 for a "
                    "light at infinity")
    P = np.asarray(positions, np.float64)
    if P.shape[1] == 3:
        P = np.concatenate([P, np.ones((len(P), 1))], axis=1)
    eye = P @ np.asarray(modelview, np.float64).T
    w = eye[:, 3]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        r = np.max(np.abs(eye[:, :3]), axis=1) / np.abs(w)
    far = np.flatnonzero((w != 0) & ~(r <= EYE_DISTANCE))
    if len(far):
        k = int(far[0])
        raise SceneError(
            f"{where}[{k}] = {_numbers(np.asarray(positions)[k])}: the vertex is {r[k]:.3g} from the eye "
            f"after the modelview; allowed: at most {EYE_DISTANCE:.3g} (jaxlight.limits.EYE_DISTANCE)")
