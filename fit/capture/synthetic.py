"""Synthetic captures: photographs made WITHOUT jaxlight's renderer, with their cameras.

For the walkthrough (``examples/make_capture.py``), the benchmark (``jaxlight bench --only
capture``) and the tests. The photographs come from the float64 NumPy supersampling
rasterizer :func:`jaxlight.reference.supersample.supersample` (the lighting equation of
:mod:`jaxlight.reference`, per subsample on interpolated attributes by default; antialiased
edges, alpha = coverage), then Gaussian noise on the sRGB-encoded values and 8-bit
quantisation, written as RGBA PNG files. The cameras are written both as a nerfstudio
``transforms.json`` and as a binary COLMAP model (by pycolmap itself, when installed), in
the same world frame; ``scene.json`` holds the mesh (start colours grey) and the lights in
world coordinates.
"""

from __future__ import annotations

import json
import os

import numpy as np

from jaxlight import io as jio
from jaxlight.reference.supersample import supersample

__all__ = ["icosphere", "torus", "albedo_pattern", "orbit_views", "write_capture", "write_colmap", "lit_scene"]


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


def write_capture(folder: str, scene: dict, positions, normals, triangles, albedo, views, width: int, height: int,
                  *, noise: float = 0.006, seed: int = 0, samples: int = 4, start_colour: float = 0.5,
                  colmap: bool = True, per_pixel: bool = True, scene_extra: dict | None = None) -> dict:
    """Write a capture folder: ``images/view_K.png`` (RGBA, 8-bit sRGB, noise ``noise`` on the
    encoded values), ``transforms.json``, ``sparse/0`` (COLMAP binary, when ``colmap``) and
    ``scene.json`` (the mesh with every colour ``start_colour``, the scene's lights, and
    ``scene_extra`` such as ``{"shading": "PER_FRAGMENT"}``). Returns the clean linear
    images and the paths."""
    rng = np.random.default_rng(seed)
    os.makedirs(os.path.join(folder, "images"), exist_ok=True)
    frames, clean = [], []
    for k, (view, fx, fy, cx, cy) in enumerate(views):
        img = supersample(scene, positions, normals, triangles, albedo, view, fx, fy, cx, cy, width, height, samples,
                          per_pixel)
        clean.append(img)
        enc = jio.srgb_encode(np.clip(img[..., :3], 0, 1))
        enc = np.where(img[..., 3:] > 0, enc + noise * rng.standard_normal(enc.shape), 0.0)
        # the noise is a camera's, on the encoded values: the file takes them as they are
        jio.write_image(os.path.join(folder, "images", f"view_{k}.png"), np.concatenate([enc, img[..., 3:]], -1),
                        srgb=False)
        frames.append({"file_path": f"images/view_{k}", "transform_matrix": np.linalg.inv(view).tolist(),
                       "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy})
    with open(os.path.join(folder, "transforms.json"), "w") as f:
        json.dump({"camera_model": "PINHOLE", "w": width, "h": height, "frames": frames}, f, indent=1)
    if colmap:
        write_colmap(os.path.join(folder, "sparse", "0"), views, width, height)
    n = len(positions)
    start = {**scene, **(scene_extra or {}), "mesh": {"positions": np.asarray(positions).tolist(), "normals": np.asarray(normals).tolist(),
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
