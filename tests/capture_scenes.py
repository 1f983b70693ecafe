"""Synthetic captures for the capture-fit tests, made WITHOUT jaxlight's renderer.

The photographs come from a small float64 NumPy supersampling rasterizer written here:
per pixel ``S x S`` subsamples, a z-buffer per subsample, perspective-correct barycentric
interpolation, back faces culled, and the float64 NumPy reference of the lighting equation
(:mod:`tests.reference`, independent of jaxlight) evaluated per subsample on the
interpolated position, normal and albedo (as a ray tracer shades a smooth mesh; or, with
``per_pixel=False``, at the vertices and interpolated, Gouraud's way). A pixel's
colour is the mean over its covered subsamples (straight alpha) and its alpha the covered
fraction, so edges are antialiased as a camera's are. Then Gaussian noise on the
sRGB-encoded values and 8-bit quantisation, written as RGBA PNG files. Cameras are written
both as a nerfstudio ``transforms.json`` and as a binary COLMAP model (written by pycolmap
itself), in the same world frame.
"""

from __future__ import annotations

import json
import os

import numpy as np

from jaxlight import io as jio

from jaxlight.reference import reference_shade

__all__ = ["icosphere", "torus", "albedo_pattern", "orbit_views", "supersample", "write_capture", "lit_scene"]


def icosphere(subdivisions: int = 3, radius: float = 1.0):
    """(positions, normals, triangles): trimesh's icosphere (642 vertices for 3)."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    p = np.asarray(m.vertices, np.float64)
    return p, p / np.linalg.norm(p, axis=1, keepdims=True), np.asarray(m.faces, np.int32)


def torus(major: float = 1.0, minor: float = 0.45, segments: int = 40, sides: int = 20):
    """(positions, normals, triangles) of a torus around z (analytic normals)."""
    u = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    v = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    U, Vv = np.meshgrid(u, v, indexing="ij")
    c = np.stack([np.cos(U), np.sin(U), np.zeros_like(U)], -1)
    n = np.cos(Vv)[..., None] * c + np.sin(Vv)[..., None] * np.array([0, 0, 1.0])
    p = major * c + minor * n
    idx = np.arange(segments * sides).reshape(segments, sides)
    a, b = idx, np.roll(idx, -1, axis=0)
    c2, d = np.roll(idx, -1, axis=1), np.roll(np.roll(idx, -1, axis=0), -1, axis=1)
    tri = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c2], -1).reshape(-1, 3)])
    return p.reshape(-1, 3), n.reshape(-1, 3), tri.astype(np.int32)


def albedo_pattern(p: np.ndarray) -> np.ndarray:
    """A smooth albedo varying over the surface, in [0.08, 0.92] (N, 3)."""
    a = 0.5 + 0.3 * np.sin(2.3 * p[:, [0, 1, 2]] + np.array([0.0, 1.7, 3.1])) * np.cos(1.7 * p[:, [1, 2, 0]])
    return np.clip(a, 0.08, 0.92)


def lit_scene(light_position, ambient=0.15, diffuse=(0.85, 0.85, 0.85)) -> dict:
    """The lighting part of a scene dict: one point light in world coordinates, a known
    global ambient, colour material feeding ambient and diffuse, no specular."""
    return {
        "lighting": True,
        "lights": [{"enabled": True, "position": [*map(float, light_position), 1.0],
                    "diffuse": [*map(float, diffuse), 1.0], "specular": [0.0, 0.0, 0.0, 1.0]}],
        "light_model": {"ambient": [ambient, ambient, ambient, 1.0]},
        "color_material": {"enabled": True, "mode": "AMBIENT_AND_DIFFUSE"},
        "material": {"specular": [0.0, 0.0, 0.0, 1.0]},
        "cull_face": {"enabled": True, "mode": "BACK"},
    }


def _look_at(eye, center, up) -> np.ndarray:
    eye, center, up = (np.asarray(x, np.float64) for x in (eye, center, up))
    f = center - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def orbit_views(n: int, width: int, height: int, distance: float = 3.6, fovy: float = 38.0, seed: int = 0,
                principal_offset=(0.0, 0.0)):
    """n cameras looking at the origin from around it (elevations alternating), with square
    pixels and the principal point ``(w/2, h/2) + principal_offset``: [(view, fx, fy, cx, cy)]."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        az = 2 * np.pi * k / n + rng.uniform(-0.2, 0.2)
        el = (0.45 if k % 2 else -0.15) + rng.uniform(-0.1, 0.1)
        eye = distance * np.array([np.cos(el) * np.cos(az), np.sin(el), np.cos(el) * np.sin(az)])
        f = 0.5 * height / np.tan(np.radians(fovy) / 2)
        out.append((_look_at(eye, (0, 0, 0), (0, 1, 0)), f, f, 0.5 * width + principal_offset[0],
                    0.5 * height + principal_offset[1]))
    return out


def _rasterize(u, v, z, triangles, width: int, height: int, S: int):
    """Per subsample: the nearest front-facing triangle (-1: none) and its perspective-correct
    barycentrics, by a z-buffer over the triangles' bounding boxes."""
    zbuf = np.full((height * S, width * S), np.inf)
    face = np.full((height * S, width * S), -1, np.int64)
    bary = np.zeros((height * S, width * S, 3))
    for f, t in enumerate(np.asarray(triangles)):
        x, y, zz = u[t], v[t], z[t]
        area = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0])
        if not area < 0:  # image y points down: counter-clockwise seen from outside is negative
            continue
        i0, i1 = max(int(np.floor(y.min() * S)), 0), min(int(np.ceil(y.max() * S)), height * S)
        j0, j1 = max(int(np.floor(x.min() * S)), 0), min(int(np.ceil(x.max() * S)), width * S)
        if i0 >= i1 or j0 >= j1:
            continue
        sy, sx = np.meshgrid((np.arange(i0, i1) + 0.5) / S, (np.arange(j0, j1) + 0.5) / S, indexing="ij")
        w0 = (x[1] - sx) * (y[2] - sy) - (x[2] - sx) * (y[1] - sy)
        w1 = (x[2] - sx) * (y[0] - sy) - (x[0] - sx) * (y[2] - sy)
        w2 = area - w0 - w1
        inside = (w0 <= 0) & (w1 <= 0) & (w2 <= 0)
        if not inside.any():
            continue
        q = np.stack([w0, w1, w2], -1) / area / zz  # screen barycentrics over view depth
        depth = 1.0 / q.sum(-1)
        zb = zbuf[i0:i1, j0:j1]
        win = inside & (depth < zb)
        zb[win] = depth[win]
        face[i0:i1, j0:j1][win] = f
        bary[i0:i1, j0:j1][win] = q[win] * depth[win][:, None]
    return face, bary


def supersample(scene: dict, positions, normals, triangles, colours, view, fx, fy, cx, cy, width: int,
                height: int, samples: int = 4, per_pixel: bool = True) -> np.ndarray:
    """The (H, W, 4) float64 straight-alpha image of the module docstring. ``scene``: the
    lighting dict (:func:`lit_scene`, lights in world coordinates); ``colours`` (N, 3).
    ``per_pixel``: the lighting equation evaluated at every subsample on the interpolated
    position, normal (renormalised) and colour, as a ray tracer shades a smooth mesh;
    False: at the vertices, the lit colours interpolated (Gouraud)."""
    p = np.asarray(positions, np.float64)
    nrm = np.asarray(normals, np.float64)
    tri = np.asarray(triangles)
    eye = p @ view[:3, :3].T + view[:3, 3]
    z = -eye[:, 2]
    assert np.all(z > 0), "the test renderer does not clip: keep the mesh in front of every camera"
    u = fx * eye[:, 0] / z + cx
    v = fy * (-eye[:, 1]) / z + cy
    S = samples
    face, bary = _rasterize(u, v, z, tri, width, height, S)
    hit = face >= 0
    corners = tri[face[hit]]  # (Q, 3)
    b = bary[hit][..., None]  # (Q, 3, 1)

    def shade(pos, nor, col):
        d = {k: val for k, val in scene.items() if k != "cull_face"}
        d["mesh"] = {"positions": pos, "normals": nor, "colors": np.c_[col, np.ones(len(pos))]}
        d["modelview"], d["light_modelview"] = view, view
        d["normalize"] = True
        return reference_shade(d)["front"][:, :3]

    if per_pixel:
        lit = shade((b * p[corners]).sum(1), (b * nrm[corners]).sum(1), (b * np.asarray(colours)[corners]).sum(1))
    else:
        lit = (b * shade(p, nrm, colours)[corners]).sum(1)
    cbuf = np.zeros(face.shape + (3,))
    cbuf[hit] = lit
    covered = hit.reshape(height, S, width, S)
    col = cbuf.reshape(height, S, width, S, 3)
    n = covered.sum(axis=(1, 3))
    rgb = col.sum(axis=(1, 3)) / np.maximum(n, 1)[..., None]
    return np.concatenate([rgb, (n / S ** 2)[..., None]], -1)


def write_capture(folder: str, scene: dict, positions, normals, triangles, albedo, views, width: int, height: int,
                  *, noise: float = 0.006, seed: int = 0, samples: int = 4, start_colour: float = 0.5,
                  colmap: bool = True, per_pixel: bool = True) -> dict:
    """Write a capture folder: ``images/view_K.png`` (RGBA, 8-bit sRGB, noise ``noise`` on the
    encoded values), ``transforms.json``, ``sparse/0`` (COLMAP binary, when ``colmap``) and
    ``scene.json`` (the mesh with every colour ``start_colour``, the scene's lights). Returns
    the clean linear images and paths."""
    rng = np.random.default_rng(seed)
    os.makedirs(os.path.join(folder, "images"), exist_ok=True)
    frames, clean = [], []
    for k, (view, fx, fy, cx, cy) in enumerate(views):
        img = supersample(scene, positions, normals, triangles, albedo, view, fx, fy, cx, cy, width, height, samples,
                          per_pixel)
        clean.append(img)
        enc = jio.srgb_encode(np.clip(img[..., :3], 0, 1))
        enc = np.where(img[..., 3:] > 0, enc + noise * rng.standard_normal(enc.shape), 0.0)
        jio.write_image(os.path.join(folder, "images", f"view_{k}.png"), np.concatenate([enc, img[..., 3:]], -1))
        frames.append({"file_path": f"images/view_{k}", "transform_matrix": np.linalg.inv(view).tolist(),
                       "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy})
    with open(os.path.join(folder, "transforms.json"), "w") as f:
        json.dump({"camera_model": "PINHOLE", "w": width, "h": height, "frames": frames}, f, indent=1)
    if colmap:
        write_colmap(os.path.join(folder, "sparse", "0"), views, width, height)
    n = len(positions)
    start = {**scene, "mesh": {"positions": np.asarray(positions).tolist(), "normals": np.asarray(normals).tolist(),
                               "triangles": np.asarray(triangles).tolist(),
                               "colors": np.c_[np.full((n, 3), start_colour), np.ones(n)].tolist()}}
    with open(os.path.join(folder, "scene.json"), "w") as f:
        json.dump(start, f)
    return {"clean": clean, "scene": os.path.join(folder, "scene.json"),
            "transforms": os.path.join(folder, "transforms.json"), "sparse": os.path.join(folder, "sparse", "0")}


def write_colmap(model: str, views, width: int, height: int) -> None:
    """A binary COLMAP model of ``views`` (one PINHOLE camera per view) written by pycolmap:
    world-to-camera ``[R t] = diag(1, -1, -1) view[:3]`` (OpenCV axes)."""
    import pycolmap

    os.makedirs(model, exist_ok=True)
    rec = pycolmap.Reconstruction()
    for k, (view, fx, fy, cx, cy) in enumerate(views):
        rec.add_camera_with_trivial_rig(pycolmap.Camera(camera_id=k + 1, model="PINHOLE", width=width, height=height,
                                                        params=[fx, fy, cx, cy]))
        w2c = np.diag([1.0, -1.0, -1.0, 1.0]) @ view
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(w2c[:3, :3]), w2c[:3, 3])
        rec.add_image_with_trivial_frame(pycolmap.Image(name=f"view_{k}.png", camera_id=k + 1, image_id=k + 1), pose)
    rec.write_binary(model)
