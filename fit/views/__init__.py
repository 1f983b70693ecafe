"""Cameras of a capture: ``transforms.json`` (NeRF, instant-ngp, nerfstudio) or a COLMAP model.

    views, notes = fit.views.read_views("capture/transforms.json")      # or "capture/sparse/0"
    views = [v.resolved(w, h) for v in views]                           # when the file gives no w/h
    cams = fit.views.gl_cameras(views, mesh.positions)                  # jaxlight.Camera per view

Each view is a :class:`ViewSpec`: its photograph's path, the OpenGL view matrix (world ->
eye; the model matrix is the identity, so it is the modelview) and pinhole
:class:`Intrinsics`; :func:`gl_cameras` turns them into :class:`jaxlight.Camera` objects
whose projection reproduces the intrinsics exactly (an off-centre principal point
included) and whose near/far planes hold the mesh (:func:`~fit.views.camera.clip_planes`)
unless given. Conventions and formulas: :mod:`fit.views.camera`; the two formats:
:mod:`fit.views.nerf`, :mod:`fit.views.colmap`. Errors are :class:`ViewsError` (a
``fit.FitError``) naming the file, the field, the value and what is allowed.
"""

from __future__ import annotations

import os

from .camera import Intrinsics, ViewSpec, ViewsError, clip_planes, projection_matrix
from .colmap import read_colmap
from .nerf import read_transforms_json

__all__ = ["Intrinsics", "ViewSpec", "ViewsError", "read_views", "gl_cameras", "clip_planes", "projection_matrix",
           "read_transforms_json", "read_colmap"]


def read_views(path, images=None) -> tuple[list[ViewSpec], list[str]]:
    """(views, notes) of a views file: a ``.json`` file is a transforms.json, a folder a COLMAP
    model. ``images``: the folder of the photographs (default: the JSON's folder, or the
    COLMAP workspace's ``images``)."""
    path = os.fspath(path)
    if os.path.isdir(path):
        return read_colmap(path, images)
    if not os.path.exists(path):
        raise ViewsError(f"--views {path}: does not exist; allowed: a transforms.json file or a COLMAP model "
                         "folder (sparse/0)")
    if os.path.splitext(path)[1].lower() != ".json":
        raise ViewsError(f"--views {path}: not a .json file nor a folder; allowed: a transforms.json file or a "
                         "COLMAP model folder (sparse/0)")
    return read_transforms_json(path, images), []


def gl_cameras(views, positions, near: float | None = None, far: float | None = None) -> list:
    """One :class:`jaxlight.Camera` per (resolved) view; ``near``/``far`` None: from the
    mesh ``positions`` per view (:func:`clip_planes`)."""
    out = []
    for v in views:
        try:
            n, f = clip_planes(v.view_matrix, positions)
        except ValueError as e:
            raise ViewsError(f"{v.source}: {e}; allowed: a camera that sees the mesh") from None
        n = n if near is None else float(near)
        f = f if far is None else float(far)
        if not 0 < n < f:
            raise ViewsError(f"{v.source}: near = {n:g}, far = {f:g}; allowed: 0 < near < far")
        out.append(v.gl_camera(n, f))
    return out
