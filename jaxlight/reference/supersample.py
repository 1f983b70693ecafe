"""A float64 NumPy supersampling rasterizer: images of a mesh lit by :func:`reference_shade`.

Independent of jaxlight's kernel and rasterizer (it imports nothing of jaxlight's own): per
pixel ``S x S`` subsamples at ``((j + (a + 1/2) / S), (i + (b + 1/2) / S))`` in the pinhole
conventions of COLMAP/nerfstudio (pixel (i, j)'s centre at ``(j + 1/2, i + 1/2)``), a
z-buffer per subsample over each triangle's bounding box, back faces culled (counter-clockwise
seen from outside is front), perspective-correct barycentrics ``b_k = (e_k / z_k) / sum_l
(e_l / z_l)`` from the screen-space edge functions ``e_k``, and the lighting equation
evaluated either per subsample on the interpolated position, normal (renormalised) and
colour (``per_pixel=True``, as a ray tracer shades a smooth mesh) or at the vertices and
interpolated (Gouraud). A pixel's colour is the mean over its covered subsamples (straight
alpha) and its alpha the covered fraction: edges are antialiased as a camera's are. No
clipping: every vertex must lie in front of the camera.
"""

from __future__ import annotations

import numpy as np

from .equation import reference_shade

__all__ = ["supersample"]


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
