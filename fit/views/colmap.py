"""A COLMAP model folder (``sparse/0``: ``cameras.bin`` + ``images.bin``, or the ``.txt``
files) read through ``pycolmap``, COLMAP's own reader (``pip install 'jaxlight[capture]'``).

* Cameras: ``PINHOLE`` (fx, fy, cx, cy) and ``SIMPLE_PINHOLE`` (f, cx, cy) only; a model with
  distortion (``SIMPLE_RADIAL``, ``OPENCV``, ...) is refused with the advice to run
  ``colmap image_undistorter`` first, which writes PINHOLE cameras and undistorted images.
  COLMAP's pixel convention is the one of :mod:`fit.views.camera` (centre of pixel (0, 0) at
  (0.5, 0.5)), so its cx, cy are used as they are.
* Poses: COLMAP stores world-to-camera ``x_cv = R X + t`` (``R`` from the quaternion
  ``QW QX QY QZ``) in OpenCV axes (x right, y down, z forward); the OpenGL view matrix is
  ``diag(1, -1, -1, 1) [R t; 0 1]``.
* Images: ``images/IMAGE_NAME`` under ``images`` when given, else the first folder found of
  ``<model>/../images`` and ``<model>/../../images`` (COLMAP's ``sparse/0`` and
  ``image_undistorter``'s ``sparse`` layouts). Views are sorted by image name. An image
  without a pose is skipped and named in :data:`NOTES`.
"""

from __future__ import annotations

import os

import numpy as np

from .camera import OPENCV_TO_OPENGL, Intrinsics, ViewSpec, ViewsError, check_rotation
from .nerf import IMAGE_EXTENSIONS

__all__ = ["read_colmap", "MODELS", "require_pycolmap", "MISSING"]

MODELS = ("PINHOLE", "SIMPLE_PINHOLE")
MISSING = ("reading a COLMAP model needs pycolmap, an optional extra: pip install 'jaxlight[capture]' "
           "(or pip install pycolmap)")
MODEL_FILES = (("cameras.bin", "images.bin"), ("cameras.txt", "images.txt"))


def require_pycolmap():
    """pycolmap, or a :class:`ViewsError` naming the extra that installs it."""
    try:
        import pycolmap
    except ImportError:
        raise ViewsError(MISSING) from None
    return pycolmap


def _images_folder(model: str, images: str | None) -> str:
    if images is not None:
        if not os.path.isdir(images):
            raise ViewsError(f"--images {images}: not a folder; allowed: the folder holding the model's images")
        return os.fspath(images)
    for up in ("..", os.path.join("..", "..")):
        cand = os.path.normpath(os.path.join(model, up, "images"))
        if os.path.isdir(cand):
            return cand
    raise ViewsError(f"{model}: no images folder found at {os.path.normpath(os.path.join(model, '..', 'images'))} "
                     f"or {os.path.normpath(os.path.join(model, '..', '..', 'images'))}; allowed: give it with --images DIR")


def _pose(image) -> np.ndarray:
    """world-to-camera 3x4 (OpenCV axes) of a pycolmap Image (a method in pycolmap >= 3.12,
    an attribute before)."""
    cfw = image.cam_from_world
    cfw = cfw() if callable(cfw) else cfw
    return np.asarray(cfw.matrix(), np.float64)


def _has_pose(image) -> bool:
    has = getattr(image, "has_pose", True)
    return bool(has() if callable(has) else has)


def read_colmap(model: str, images: str | None = None) -> tuple[list[ViewSpec], list[str]]:
    """(views, notes) of a COLMAP model folder (module docstring)."""
    model = os.fspath(model)
    if not os.path.isdir(model):
        raise ViewsError(f"{model}: not a folder; allowed: a COLMAP model folder (sparse/0) or a transforms.json")
    present = [pair for pair in MODEL_FILES if all(os.path.isfile(os.path.join(model, f)) for f in pair)]
    if not present:
        raise ViewsError(f"{model}: holds neither cameras.bin + images.bin nor cameras.txt + images.txt; allowed: "
                         "a COLMAP model folder such as sparse/0")
    pycolmap = require_pycolmap()
    try:
        rec = pycolmap.Reconstruction(model)
    except Exception as e:  # pycolmap raises RuntimeError or ValueError with COLMAP's check message
        raise ViewsError(f"{model}: pycolmap cannot read the model: {' '.join(str(e).split())[:300]}") from None
    folder = _images_folder(model, images)
    cam_file = os.path.join(model, present[0][0])
    intrinsics = {}
    for cam_id, cam in rec.cameras.items():
        name = cam.model.name if hasattr(cam.model, "name") else str(cam.model)
        where = f"{cam_file}: camera {cam_id}"
        if name not in MODELS:
            raise ViewsError(f"{where}: model {name} has lens distortion or is not a pinhole; allowed: "
                             f"{', '.join(MODELS)}: run 'colmap image_undistorter --image_path IMAGES --input_path "
                             f"{model} --output_path OUT' first and give OUT/sparse and OUT/images")
        p = np.asarray(cam.params, np.float64)
        fx, fy, cx, cy = (p[0], p[0], p[1], p[2]) if name == "SIMPLE_PINHOLE" else tuple(p[:4])
        if not (np.all(np.isfinite(p)) and fx > 0 and fy > 0):
            raise ViewsError(f"{where}: params = {p.tolist()}; allowed: finite, focal lengths > 0")
        intrinsics[cam_id] = Intrinsics(float(fx), float(fy), float(cx), float(cy), int(cam.width), int(cam.height))
    img_file = os.path.join(model, present[0][1])
    views, notes = [], []
    for image in sorted(rec.images.values(), key=lambda im: im.name):
        where = f"{img_file}: image {image.image_id} ({image.name})"
        if not _has_pose(image):
            notes.append(f"{where}: has no pose (not registered): skipped")
            continue
        m = _pose(image)
        if not np.all(np.isfinite(m)):
            raise ViewsError(f"{where}: the pose {m.tolist()} is not finite; allowed: finite numbers")
        check_rotation(m[:, :3], f"{where}: cam_from_world", "its rotation")
        w2c = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
        path = os.path.join(folder, image.name)
        if not os.path.isfile(path):
            raise ViewsError(f"{where}: the image file {path} does not exist; allowed: the model's images in "
                             f"{folder} (or give the folder with --images DIR)")
        if os.path.splitext(path)[1].lower() not in IMAGE_EXTENSIONS:
            raise ViewsError(f"{where}: {path}: unsupported image type; allowed: {', '.join(IMAGE_EXTENSIONS)}")
        views.append(ViewSpec(name=image.name, image=path, view_matrix=OPENCV_TO_OPENGL @ w2c,
                              intrinsics=intrinsics[image.camera_id], source=where))
    if not views:
        raise ViewsError(f"{img_file}: no registered image; allowed: a model with at least one posed image")
    return views, notes
