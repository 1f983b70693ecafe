"""Where OpenGL is silent: scenes that render exactly as OpenGL renders them, but probably
not as meant. :func:`diagnose` lists them, one line each that says what to change:

* lights enabled while ``lighting`` is off (they have no effect); lighting on with no light
  enabled (only the ambient and emission terms light the mesh);
* an enabled light that adds nothing: its diffuse and specular are 0 (OpenGL's default for
  lights 1 to 7); its spot cone contains no vertex; every normal faces away from it (no vertex
  gets any diffuse or specular light);
* a camera that sees nothing: every triangle outside the view volume (behind the camera,
  nearer than the near plane, beyond the far plane or beside the field of view), or every
  triangle in view culled (the winding against ``front_face``). :func:`coverage_message`
  tells the rest from the rasterized fragments (triangles in view that cover no pixel
  centre).

The checks are host-side NumPy in float64 over the mesh's vertices (no JAX compilation,
milliseconds for 100k vertices) and never run inside traced code: call them on a concrete
scene. :func:`warn_scene` issues each line as a :class:`SceneWarning`; the ``jaxlight``
command line prints them as ``jaxlight: warning: ...`` on stderr. Rendering itself never
warns (it runs inside ``jit`` and ``grad``).
"""

from __future__ import annotations

import warnings

__all__ = ["JaxlightWarning", "SceneWarning", "coverage_message", "diagnose", "warn_scene"]


class JaxlightWarning(UserWarning):
    """The base of jaxlight's warnings (filter them with ``warnings.simplefilter``)."""


class SceneWarning(JaxlightWarning):
    """A scene that renders as OpenGL does, but probably not as meant."""


def _np(x):
    import numpy as np

    return np.asarray(x, dtype=np.float64)


def _names(indices) -> str:
    return ", ".join(f"lights[{i}]" for i in indices)


def _lighting_messages(state) -> list[str]:
    enabled = [i for i, light in enumerate(state.lights) if light.enabled]
    if not state.lighting:
        if not enabled:
            return []
        verb = "is" if len(enabled) == 1 else "are"
        return [f"{_names(enabled)} {verb} enabled but lighting is off, so the mesh is drawn in its colours "
                "unlit (OpenGL's default); set \"lighting\": true in the scene to light it"]
    if not enabled:
        return ["lighting is on but no light is enabled: only the ambient and emission terms light the mesh; "
                "set \"enabled\": true on a light (lights[0] is white by default)"]
    return []


def _eye_geometry(scene):
    """Eye-space vertices and normals (float64) of the vertices the triangles use."""
    import numpy as np

    mesh = scene.mesh
    used = np.unique(np.asarray(mesh.triangles).reshape(-1))
    p = _np(mesh.positions)[used]
    if p.shape[1] == 3:
        p = np.concatenate([p, np.ones((len(p), 1))], axis=1)
    mv = _np(scene.camera.modelview)
    eye = p @ mv.T
    with np.errstate(divide="ignore", invalid="ignore"):
        V = eye[:, :3] / eye[:, 3:]
    n = _np(mesh.normals)[used] @ np.linalg.inv(mv[:3, :3])  # (M^-T n) for row vectors
    return V, n


def _light_messages(scene) -> list[str]:
    import numpy as np

    state = scene.state
    if not state.lighting:
        return []
    out = []
    geometry = None
    two_side = bool(state.light_model.two_side)
    for i, light in enumerate(state.lights):
        if not light.enabled:
            continue
        diffuse, specular = _np(light.diffuse)[:3], _np(light.specular)[:3]
        if not diffuse.any() and not specular.any():
            default = " (OpenGL's default for lights 1 to 7)" if i > 0 else ""
            out.append(f"lights[{i}] is enabled but its diffuse and specular are 0{default}, so it adds at most "
                       f"its ambient; set lights[{i}].diffuse (and specular), e.g. [1, 1, 1, 1]")
            continue
        if geometry is None:
            geometry = _eye_geometry(scene)
        V, n = geometry
        pos = _np(light.position)
        if pos[3] == 0:
            VP = np.broadcast_to(pos[:3], V.shape)
        else:
            VP = pos[:3] / pos[3] - V
        with np.errstate(invalid="ignore", divide="ignore"):
            VP = VP / np.linalg.norm(VP, axis=1, keepdims=True)
        lit = np.ones(len(V), bool)
        cutoff = float(_np(light.spot_cutoff))
        if cutoff != 180:
            s = _np(light.spot_direction)
            s = s / np.linalg.norm(s) if np.linalg.norm(s) > 0 else s
            cos_cutoff = 0.0 if cutoff == 90 else np.cos(np.deg2rad(cutoff))
            lit = (-VP) @ s >= cos_cutoff
            if not lit.any():
                out.append(f"lights[{i}]'s spot cone (spot_cutoff {cutoff:g} degrees around spot_direction) contains "
                           f"no vertex of the mesh, so the light adds nothing; aim lights[{i}].spot_direction at the "
                           "mesh or widen spot_cutoff")
                continue
        ndotl = np.einsum("ij,ij->i", n, VP)
        faces = (ndotl > 0) | (two_side & (ndotl < 0))
        if not (faces & lit).any():
            where = "inside its spot cone " if cutoff != 180 else ""
            side = "" if two_side else " (and two-sided lighting is off)"
            out.append(f"lights[{i}] lights no vertex: every normal {where}faces away from it{side}, so it adds no "
                       f"diffuse or specular light; move lights[{i}].position to the side the normals face, or flip "
                       "the normals")
    return out


def _camera_messages(scene) -> list[str]:
    import numpy as np

    mesh, cam, settings = scene.mesh, scene.camera, scene.settings
    tri = np.asarray(mesh.triangles).reshape(-1, 3)
    if len(tri) == 0:
        return ["the mesh has no triangles: nothing is drawn"]
    p = _np(mesh.positions)
    if p.shape[1] == 3:
        p = np.concatenate([p, np.ones((len(p), 1))], axis=1)
    clip = p @ (_np(cam.projection) @ _np(cam.modelview)).T
    x, y, z, w = clip.T
    planes = np.stack([x < -w, x > w, y < -w, y > w, z < -w, z > w], axis=1)  # (N, 6)
    outside = planes[tri].all(axis=1)  # (M, 6): all three corners beyond one plane
    rejected = outside.any(axis=1)
    centre = (p[:, :3].min(axis=0) + p[:, :3].max(axis=0)) / 2
    aim = f"aim the camera at the mesh (its centre is [{', '.join(f'{c:.3g}' for c in centre)}])"
    if rejected.all():
        m = len(tri)
        if (w[np.unique(tri)] <= 0).all():
            why = "behind the camera"
        elif outside[:, 4].all():
            why = "nearer than the near plane (lower camera.near or move the eye back)"
        elif outside[:, 5].all():
            why = "beyond the far plane (raise camera.far or move the eye closer)"
        else:
            why = "outside the field of view"
        return [f"the camera sees nothing: all {m} triangles are {why}; {aim}"]
    # facing of the triangles in view: the sign of det[(x, y, w)_k] (pipeline.facing), any w
    c = clip[tri[~rejected]]
    det = np.linalg.det(np.stack([c[..., 0], c[..., 1], c[..., 3]], axis=-1))
    ccw = det > 0
    front = ccw if settings.front_face == "CCW" else ~ccw
    drawn = det != 0
    if settings.cull_face:
        mode = settings.cull_face_mode
        drawn &= ~{"BACK": ~front, "FRONT": front, "FRONT_AND_BACK": np.ones_like(front)}[mode]
        if not drawn.any() and (det != 0).any():
            fix = ("disable cull_face" if mode == "FRONT_AND_BACK" else
                   f"set front_face to {'CW' if settings.front_face == 'CCW' else 'CCW'} (the mesh's winding is the "
                   "other way round) or disable cull_face")
            return [f"the camera sees nothing: every triangle in view is culled (cull_face {mode}, front_face "
                    f"{settings.front_face}); {fix}"]
    if not drawn.any():
        return ["the camera sees nothing: every triangle in view is degenerate (zero area on the screen); " + aim]
    return []


def diagnose(scene) -> list[str]:
    """The lines that say where ``scene`` renders as OpenGL does but probably not as meant
    (see the module docstring); empty when none applies. Host-side only: call it on a
    concrete scene, outside ``jit``."""
    return _lighting_messages(scene.state) + _light_messages(scene) + _camera_messages(scene)


def coverage_message(fragments) -> str | None:
    """The camera line for rasterized ``fragments`` (hard or soft) that cover no pixel,
    else None."""
    import numpy as np

    if (np.asarray(fragments.face_id) >= 0).any():
        return None
    return ("the camera sees nothing: no triangle covers a pixel centre (the mesh is in view but too small or "
            "too thin for the viewport); move the eye closer or raise the viewport's size")


def warn_scene(scene, stacklevel: int = 2) -> list[str]:
    """:func:`diagnose` and a :class:`SceneWarning` for each line; returns the lines."""
    lines = diagnose(scene)
    for line in lines:
        warnings.warn(line, SceneWarning, stacklevel=stacklevel)
    return lines
