"""An independent float64 NumPy reference of the lighting model in ``SPEC.md``.

It imports nothing of jaxlight's own (NumPy only), so that the kernel is never tested against
itself. It is a plain transcription of
``/work/shared/SPEC.md`` (OpenGL 2.1 section 2.14) with the edge cases decided as in the
"jaxlight" column of ``MESA_NOTES.md``, written for readability rather than speed: a
Python loop over lights, NumPy arrays over vertices, float64 throughout. The JAX kernel is
tested against it.

Public surface
--------------
``reference_shade(scene) -> {"front", "back", "front_secondary", "back_secondary"}``
    Lit per-vertex colours (float64, N x 4) of a scene given as a plain dict in the JSON
    scene format of ``SCENE_FORMAT.md``.
``reference_eye_space(scene) -> (V, n)``
    Eye-space vertex positions and normals (float64, N x 3) after NORMALIZE /
    RESCALE_NORMAL.
``reference_attenuation_spot(light, V, index=0, light_modelview=None) -> (att, spot)``
    The attenuation and spot factors (float64, N) of one light (a scene-format light dict)
    at eye-space points V (N x 3).
``spot_cos_cutoff(cutoff_degrees) -> float``
    cos(cutoff) as the reference uses it (cos 90 is exactly 0).

Decisions where SPEC.md leaves room (all documented again in the functions below):

* Light exactly at the vertex (d = 0): VP = 0, so the diffuse and specular terms vanish
  (n . VP = 0, f = 0); the ambient term times the attenuation 1/k_c remains. For a spot
  light in that case v = 0, so v . s = 0: the vertex is inside the cone only when
  cos(cutoff) <= 0, i.e. only for a cutoff of exactly 90 degrees, and there the spot factor
  is max(0, 0)^exponent = 1 for exponent 0 and 0 otherwise. For any cutoff < 90 the spot
  factor, and with it the whole contribution of that light (ambient too), is 0.
* Cone edge: inside when v . s >= cos(cutoff) (the edge is inside). For a unit v this is
  tested as |v - s|^2 <= 4 sin^2(cutoff / 2), which does not cancel near small cutoffs (v . s
  and cos(cutoff) both round to 1 there); a cutoff of 0 keeps only the axis itself (v = s).
  cos(90 deg) is exactly 0: the 90-degree cone is the half-space v . s >= 0, tested as such
  (v . s == 0 is on the edge and inside), and so is a zero v (the light at the vertex).
* pow(0, 0) = 1 for both the specular and the spot exponent. Shininess 0 gives a specular
  factor of 1 wherever n . VP > 0, for every kind of light (no Mesa (n.L)^(n.L) bug).
* Normalising a zero vector gives zero (h when VP = -VP_e, VP_e for a vertex at the eye
  with a local viewer, a zero normal under NORMALIZE).
* Alpha of a lit colour is the diffuse alpha of that face's material (after colour
  material); it is clamped to [0, 1] together with R, G, B when clamp_vertex_color.
  Secondary colours have alpha 0.
* Without TWO_SIDE, ``back`` and ``back_secondary`` equal ``front`` and
  ``front_secondary``; the back material is then unused.
* Lighting disabled: front = back = the current colour per vertex (mesh.colors, else
  current_color), clamped to [0, 1] when clamp_vertex_color; secondaries are zero.
* A vertex whose eye-space w is 0, a singular modelview 3x3, a directional light with
  position xyz = 0, a zero spot direction on a spot light, and an attenuation denominator
  <= 0 (k_c = k_l = k_q = 0 at d = 0, say) raise ValueError: the equation is undefined.
* ``camera`` (gluLookAt) is supported as an alternative to ``modelview``; only the
  modelview matters for lighting, so the projection part is ignored.
"""

from __future__ import annotations

import math

import numpy as np

from .scene_input import (
    COLOR_CONTROLS,
    COLOR_MATERIAL_MODES,
    FACES,
    LIGHT_MODEL_DEFAULTS,
    _array,
    _bool,
    _current_colors,
    _dict,
    _enum,
    _light,
    _material_face,
    _modelview,
    _positions,
)

__all__ = [
    "reference_shade",
    "reference_eye_space",
    "reference_attenuation_spot",
    "spot_cos_cutoff",
]


def _normalize(x: np.ndarray) -> np.ndarray:
    """Normalise along the last axis; a zero vector stays zero."""
    length = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.divide(x, length, out=np.zeros_like(x), where=length > 0)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product along the last axis (broadcasting)."""
    return np.sum(a * b, axis=-1)


def spot_cos_cutoff(cutoff: float) -> float:
    """cos(cutoff degrees) as the cone test uses it; cos(90) is exactly 0, cos(0) is 1."""
    if cutoff == 90.0:
        return 0.0
    return math.cos(math.radians(cutoff))


def _inside_cone(v: np.ndarray, s: np.ndarray, v_dot_s: np.ndarray, cutoff: float) -> np.ndarray:
    """v . s >= cos(cutoff) for v (N x 3, unit or zero) and unit s: |v - s|^2 <= 4 sin^2(c/2)
    for a unit v below 90 degrees (the same inequality for unit vectors, without the
    cancellation of v . s - cos c near c = 0); v . s >= 0 for 90 degrees and for v = 0."""
    if cutoff == 90.0:
        return v_dot_s >= 0.0
    chord2 = _dot(v - s, v - s)
    limit = 4.0 * math.sin(math.radians(cutoff) / 2.0) ** 2
    unit = _dot(v, v) > 0.0
    return np.where(unit, chord2 <= limit, v_dot_s >= spot_cos_cutoff(cutoff))


# ---------------------------------------------------------------------------------------
# The reference
# ---------------------------------------------------------------------------------------


def reference_eye_space(scene: dict) -> tuple[np.ndarray, np.ndarray]:
    """Eye-space positions V and normals n (float64, N x 3) of the scene's mesh.

    ``eye = modelview @ p`` with p homogeneous (w = 1 for N x 3 positions), V = eye.xyz /
    eye.w. ``n_eye = inverse(M3).T @ n`` with M3 the modelview's upper-left 3x3; then
    with NORMALIZE n_eye is normalised (zero stays zero); else with RESCALE_NORMAL it is
    multiplied by f = 1 / sqrt(m31^2 + m32^2 + m33^2), m the third row of inverse(M3)
    (OpenGL 2.1 eq. 2.1: for M3 = s R this is f = |s|, which undoes the uniform scale);
    else it is used as it is.
    """
    scene = _dict(scene, "scene")
    mesh = _dict(scene.get("mesh"), "mesh")
    m = _modelview(scene)
    p = _positions(mesh)
    n_vertices = p.shape[0]

    eye = p @ m.T
    if np.any(eye[:, 3] == 0):
        raise ValueError("mesh.positions: a vertex has eye-space w = 0")
    V = eye[:, :3] / eye[:, 3:4]

    if mesh.get("normals") is not None:
        n = _array(mesh["normals"], (n_vertices, 3), "mesh.normals")
    else:
        n = np.tile([0.0, 0.0, 1.0], (n_vertices, 1))
    m3 = m[:3, :3]
    if np.linalg.det(m3) == 0:
        raise ValueError("modelview: the upper-left 3x3 is singular")
    m3_inv = np.linalg.inv(m3)
    n_eye = n @ m3_inv  # (inverse(M3).T @ n^T)^T = n @ inverse(M3)

    normalize = _bool(scene.get("normalize", False), "normalize")
    rescale = _bool(scene.get("rescale_normal", False), "rescale_normal")
    if normalize:
        n_eye = _normalize(n_eye)
    elif rescale:
        n_eye = n_eye / np.sqrt(np.sum(m3_inv[2] ** 2))
    return V, n_eye


def _light_eye(light: dict, light_modelview: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eye-space position (4,) and spot direction (3,) of a resolved light."""
    position = light_modelview @ light["position"]
    spot_direction = light_modelview[:3, :3] @ light["spot_direction"]
    return position, spot_direction


def _vp_distance(position: np.ndarray, V: np.ndarray, path: str):
    """VP (N x 3, unit or zero), d (N, or None for a directional light)."""
    if position[3] != 0.0:
        to_light = position[:3] / position[3] - V
        d = np.linalg.norm(to_light, axis=-1)
        return _normalize(to_light), d
    if np.linalg.norm(position[:3]) == 0:
        raise ValueError(f"{path}.position: a directional light needs a nonzero xyz")
    vp = position[:3] / np.linalg.norm(position[:3])
    return np.broadcast_to(vp, V.shape), None


def _att_spot(light: dict, spot_direction: np.ndarray, VP: np.ndarray,
              d: np.ndarray | None, path: str):
    """att (N,) and spot (N,) of one light, VP and d as from ``_vp_distance``."""
    n_vertices = VP.shape[0]
    if d is None:  # directional
        att = np.ones(n_vertices)
    else:
        denom = (light["constant_attenuation"] + light["linear_attenuation"] * d
                 + light["quadratic_attenuation"] * d * d)
        if np.any(denom <= 0):
            raise ValueError(f"{path}: attenuation denominator k_c + k_l d + k_q d^2 is 0")
        att = 1.0 / denom

    if light["spot_cutoff"] == 180.0:
        spot = np.ones(n_vertices)
    else:
        if np.linalg.norm(spot_direction) == 0:
            raise ValueError(f"{path}.spot_direction: zero direction on a spot light")
        s = spot_direction / np.linalg.norm(spot_direction)
        # v: unit vector from the light to the vertex. Positional: -VP (zero when the
        # light is at the vertex). Directional: -normalize(position.xyz) for all vertices.
        v = -VP
        v_dot_s = _dot(v, s)
        inside = _inside_cone(v, s, v_dot_s, light["spot_cutoff"])
        spot = np.where(inside, np.maximum(v_dot_s, 0.0) ** light["spot_exponent"], 0.0)
    return att, spot


def reference_attenuation_spot(light: dict, V: np.ndarray, index: int = 0,
                               light_modelview: np.ndarray | None = None):
    """Attenuation and spot factors of one light at eye-space points.

    ``light`` is a scene-format light dict (missing keys take the defaults of light
    ``index``; ``enabled`` is ignored), V is N x 3 in eye space, ``light_modelview`` the
    4x4 in effect when the light was set (identity by default). Returns (att, spot), both
    float64 arrays of shape (N,).
    """
    lm = np.eye(4) if light_modelview is None else _array(light_modelview, (4, 4),
                                                          "light_modelview")
    V = _array(V, (None, 3), "V")
    resolved = _light(_dict(light, f"lights[{index}]"), index)
    position, spot_direction = _light_eye(resolved, lm)
    VP, d = _vp_distance(position, V, f"lights[{index}]")
    return _att_spot(resolved, spot_direction, VP, d, f"lights[{index}]")


def _apply_color_material(material: dict, face: str, color_material: dict | None,
                          current: np.ndarray) -> dict[str, np.ndarray]:
    """Per-vertex material of one face (N x 4 colours, scalar shininess)."""
    n_vertices = current.shape[0]
    out = {k: np.tile(material[k], (n_vertices, 1))
           for k in ("ambient", "diffuse", "specular", "emission")}
    out["shininess"] = material["shininess"]
    if color_material is not None and color_material["face"] in (face, "FRONT_AND_BACK"):
        mode = color_material["mode"]
        targets = ("ambient", "diffuse") if mode == "AMBIENT_AND_DIFFUSE" else (mode.lower(),)
        for key in targets:
            out[key] = current.copy()
    return out


def _shade_face(material: dict[str, np.ndarray], n: np.ndarray, V: np.ndarray,
                lights: list[tuple[dict, np.ndarray, np.ndarray, str]],
                global_ambient: np.ndarray, local_viewer: bool, separate: bool,
                clamp: bool) -> tuple[np.ndarray, np.ndarray]:
    """The equation of SPEC.md for one face: (primary, secondary), N x 4 each."""
    e_cm, a_cm = material["emission"][:, :3], material["ambient"][:, :3]
    d_cm, s_cm = material["diffuse"][:, :3], material["specular"][:, :3]
    shininess = material["shininess"]

    if local_viewer:
        VP_e = _normalize(-V)
    else:
        VP_e = np.broadcast_to([0.0, 0.0, 1.0], V.shape)

    primary = e_cm + a_cm * global_ambient[:3]
    secondary = np.zeros_like(primary)
    for light, position, spot_direction, path in lights:
        VP, d = _vp_distance(position, V, path)
        att, spot = _att_spot(light, spot_direction, VP, d, path)
        n_dot_vp = _dot(n, VP)
        h = _normalize(VP + VP_e)
        f = (n_dot_vp > 0).astype(np.float64)
        spec_factor = f * np.maximum(_dot(n, h), 0.0) ** shininess  # 0^0 = 1

        ambient = a_cm * light["ambient"][:3]
        diffuse = np.maximum(n_dot_vp, 0.0)[:, None] * d_cm * light["diffuse"][:3]
        specular = spec_factor[:, None] * s_cm * light["specular"][:3]
        weight = (att * spot)[:, None]
        if separate:
            primary = primary + weight * (ambient + diffuse)
            secondary = secondary + weight * specular
        else:
            primary = primary + weight * (ambient + diffuse + specular)

    primary = np.concatenate([primary, material["diffuse"][:, 3:4]], axis=1)
    secondary = np.concatenate([secondary, np.zeros((V.shape[0], 1))], axis=1)
    if clamp:
        primary = np.clip(primary, 0.0, 1.0)
        secondary = np.clip(secondary, 0.0, 1.0)
    return primary, secondary


def reference_shade(scene: dict) -> dict[str, np.ndarray]:
    """Lit per-vertex colours of a scene dict (JSON scene format), float64 N x 4 each.

    Returns ``{"front", "back", "front_secondary", "back_secondary"}``:

    * ``front``: the primary colour with the front material and the eye-space normal.
    * ``back``: with LIGHT_MODEL_TWO_SIDE, the same equation with the back material and
      the normal negated; without it, equal to ``front``.
    * ``*_secondary``: with SEPARATE_SPECULAR_COLOR the specular sum (clamped on its own
      when clamp_vertex_color, alpha 0), and the primary then holds no specular; with
      SINGLE_COLOR all zeros.

    Lighting disabled: front = back = the current colour per vertex (clamped to [0, 1] when
    clamp_vertex_color), secondaries zero. See the module docstring for edge cases.
    """
    scene = _dict(scene, "scene")
    V, n = reference_eye_space(scene)
    n_vertices = V.shape[0]
    current = _current_colors(scene, n_vertices)
    clamp = _bool(scene.get("clamp_vertex_color", True), "clamp_vertex_color")
    lighting = _bool(scene.get("lighting", False), "lighting")

    # Resolve everything (also when lighting is off, so bad input is reported).
    material_in = _dict(scene.get("material"), "material")
    materials = {face: _material_face(material_in, face) for face in ("FRONT", "BACK")}

    light_model = dict(LIGHT_MODEL_DEFAULTS)
    lm_in = _dict(scene.get("light_model"), "light_model")
    unknown = set(lm_in) - set(LIGHT_MODEL_DEFAULTS)
    if unknown:
        raise ValueError(f"light_model: unknown keys {sorted(unknown)}")
    light_model.update(lm_in)
    global_ambient = _array(light_model["ambient"], (4,), "light_model.ambient")
    local_viewer = _bool(light_model["local_viewer"], "light_model.local_viewer")
    two_side = _bool(light_model["two_side"], "light_model.two_side")
    separate = _enum(light_model["color_control"], COLOR_CONTROLS,
                     "light_model.color_control") == "SEPARATE_SPECULAR_COLOR"

    cm_in = _dict(scene.get("color_material"), "color_material")
    color_material = None
    if _bool(cm_in.get("enabled", False), "color_material.enabled"):
        color_material = {
            "face": _enum(cm_in.get("face", "FRONT_AND_BACK"), FACES, "color_material.face"),
            "mode": _enum(cm_in.get("mode", "AMBIENT_AND_DIFFUSE"), COLOR_MATERIAL_MODES,
                          "color_material.mode"),
        }

    light_modelview = _array(scene.get("light_modelview", np.eye(4)), (4, 4),
                             "light_modelview")
    lights_in = scene.get("lights", [])
    if not isinstance(lights_in, (list, tuple)):
        raise ValueError("lights: expected a list")
    lights = []
    for i, light_in in enumerate(lights_in):
        light = _light(_dict(light_in, f"lights[{i}]"), i)
        if light["enabled"]:
            position, spot_direction = _light_eye(light, light_modelview)
            lights.append((light, position, spot_direction, f"lights[{i}]"))

    zeros = np.zeros((n_vertices, 4))
    if not lighting:
        color = np.clip(current, 0.0, 1.0) if clamp else current.copy()
        return {"front": color, "back": color.copy(),
                "front_secondary": zeros, "back_secondary": zeros.copy()}

    front_material = _apply_color_material(materials["FRONT"], "FRONT", color_material,
                                           current)
    front, front_secondary = _shade_face(front_material, n, V, lights, global_ambient,
                                         local_viewer, separate, clamp)
    if two_side:
        back_material = _apply_color_material(materials["BACK"], "BACK", color_material,
                                              current)
        back, back_secondary = _shade_face(back_material, -n, V, lights, global_ambient,
                                           local_viewer, separate, clamp)
    else:
        back, back_secondary = front.copy(), front_secondary.copy()
    if not separate:
        front_secondary, back_secondary = zeros, zeros.copy()
    return {"front": front, "back": back,
            "front_secondary": front_secondary, "back_secondary": back_secondary}
