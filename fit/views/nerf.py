"""``transforms.json``: the NeRF / instant-ngp / nerfstudio camera file.

Read fields (each at the top level or in a frame, the frame's value winning):

* focal length: ``fl_x`` (pixels), else ``camera_angle_x`` (radians, the full horizontal
  field of view: ``fl_x = w / (2 tan(camera_angle_x / 2))``); ``fl_y``, else
  ``camera_angle_y`` (``fl_y = h / (2 tan(camera_angle_y / 2))``), else ``fl_x``;
* ``cx``, ``cy`` (pixels, centre of pixel (0, 0) at (0.5, 0.5); default ``w / 2``, ``h / 2``);
* ``w``, ``h``: integers (a float with an integral value, as instant-ngp writes, is taken);
  when absent, the image's own size (the NeRF-synthetic files give none);
* ``camera_model``: absent, ``"PINHOLE"``, ``"SIMPLE_PINHOLE"`` or ``"OPENCV"``; distortion
  (``k1 k2 k3 k4 p1 p2``) must be 0 and ``is_fisheye`` false: distorted images are refused
  (undistort them first);
* ``frames[i].file_path``: the photograph, relative to the JSON file's folder (or to
  ``images`` when given), with or without its extension (``.png``, ``.jpg``, ``.jpeg``,
  ``.exr`` are tried, in that order); ``frames[i].mask_path`` (nerfstudio) the same for an
  optional mask image;
* ``frames[i].transform_matrix``: camera-to-world, OpenGL axes (x right, y up, looking down
  -z), 4x4 (or its top 3 rows), rigid.

Other fields (``aabb_scale``, ``scale``, ``offset``, ``applied_transform``, ``sharpness``,
...) are not used: poses are taken as written, in the mesh's world frame. Parsing is strict
JSON (no NaN, no duplicate keys); every error names the file, the field (``frames[3].fl_x``),
the value and what is allowed.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from .camera import Intrinsics, ViewSpec, ViewsError, check_rotation

__all__ = ["read_transforms_json", "intrinsics_from_fields", "IMAGE_EXTENSIONS"]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".exr")
INTRINSIC_FIELDS = ("fl_x", "fl_y", "camera_angle_x", "camera_angle_y", "cx", "cy", "w", "h")
DISTORTION_FIELDS = ("k1", "k2", "k3", "k4", "p1", "p2")
CAMERA_MODELS = ("PINHOLE", "SIMPLE_PINHOLE", "OPENCV")
UNDISTORT = ("undistort the images first (COLMAP's image_undistorter, or nerfstudio's ns-process-data with "
             "undistortion) and give the pinhole file it writes")


def _show(value) -> str:
    text = json.dumps(value, default=repr)
    return text if len(text) <= 80 else text[:72] + " ...]"


def _fail(where: str, value, problem: str, allowed: str):
    raise ViewsError(f"{where} = {_show(value)} {problem}; allowed: {allowed}")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _positive(value, where: str, allowed: str = "a finite number > 0") -> float:
    if not _is_number(value) or not math.isfinite(value) or not value > 0:
        _fail(where, value, "is not allowed", allowed)
    return float(value)


def _size(value, where: str) -> int:
    if _is_number(value) and math.isfinite(value) and value == int(value) and 1 <= value <= 32768:
        return int(value)
    _fail(where, value, "is not allowed", "an integer number of pixels in [1, 32768]")


def load_json(path: str) -> object:
    """Strict JSON from ``path``: no NaN/Infinity literals, no duplicate keys."""
    from jaxlight.files import InputFileError, read_regular_file
    from jaxlight.limits import SCENE_FILE_BYTES
    from jaxlight.scene.json_text import strict_loads

    try:  # a regular file within the scene files' cap: never a FIFO or a device that blocks
        text = read_regular_file(path, SCENE_FILE_BYTES).decode("utf-8")
    except InputFileError as e:
        raise ViewsError(str(e)) from None
    except UnicodeDecodeError as e:
        raise ViewsError(f"{path}: not UTF-8 text ({e}); allowed: a JSON file") from None
    return strict_loads(text, path, ViewsError, "a views file")


def intrinsics_from_fields(fields: dict, width: int, height: int, where: str) -> Intrinsics:
    """Pinhole intrinsics from a frame's merged fields (``where`` names it in errors);
    ``width``/``height`` are used where ``w``/``h`` are absent."""
    w = _size(fields["w"], f"{where}.w") if "w" in fields else int(width)
    h = _size(fields["h"], f"{where}.h") if "h" in fields else int(height)
    if "fl_x" in fields:
        fx = _positive(fields["fl_x"], f"{where}.fl_x")
    elif "camera_angle_x" in fields:
        a = fields["camera_angle_x"]
        if not _is_number(a) or not 0 < a < math.pi:
            _fail(f"{where}.camera_angle_x", a, "is not allowed", "radians in (0, pi)")
        fx = 0.5 * w / math.tan(0.5 * a)
    else:
        raise ViewsError(f"{where}: no focal length; allowed: fl_x (pixels) or camera_angle_x (radians), at the "
                         "top level or in the frame")
    if "fl_y" in fields:
        fy = _positive(fields["fl_y"], f"{where}.fl_y")
    elif "camera_angle_y" in fields:
        a = fields["camera_angle_y"]
        if not _is_number(a) or not 0 < a < math.pi:
            _fail(f"{where}.camera_angle_y", a, "is not allowed", "radians in (0, pi)")
        fy = 0.5 * h / math.tan(0.5 * a)
    else:
        fy = fx
    c = []
    for key, default in (("cx", 0.5 * w), ("cy", 0.5 * h)):
        v = fields.get(key, default)
        if not _is_number(v) or not math.isfinite(v):
            _fail(f"{where}.{key}", v, "is not allowed", "a finite number of pixels")
        c.append(float(v))
    return Intrinsics(fx=fx, fy=fy, cx=c[0], cy=c[1], width=w, height=h)


def _matrix(value, where: str) -> np.ndarray:
    allowed = "a 4x4 camera-to-world matrix (or its top 3 rows) of finite numbers, row-major"
    if not isinstance(value, list) or len(value) not in (3, 4):
        _fail(where, value, "is not a list of 3 or 4 rows", allowed)
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != 4:
            _fail(f"{where}[{i}]", row, "is not a row of 4 numbers", allowed)
        for j, x in enumerate(row):
            if not _is_number(x) or not math.isfinite(x):
                _fail(f"{where}[{i}][{j}]", x, "is not a finite number", allowed)
    m = np.array(value, np.float64)
    if len(m) == 3:
        m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    elif not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
        _fail(f"{where}[3]", value[3], "is not [0, 0, 0, 1]", "a rigid pose, last row [0, 0, 0, 1]")
    check_rotation(m[:3, :3], where, "its upper-left 3x3")
    return m


def _find_image(folder: str, file_path: str, where: str, kind: str = "image") -> str:
    path = os.path.normpath(os.path.join(folder, file_path))
    ext = os.path.splitext(path)[1].lower()
    tried = [path] if ext in IMAGE_EXTENSIONS else []
    if ext in IMAGE_EXTENSIONS and os.path.isfile(path):
        return path
    if ext not in IMAGE_EXTENSIONS or not os.path.isfile(path):
        for e in IMAGE_EXTENSIONS:
            cand = path + e
            tried.append(cand)
            if os.path.isfile(cand):
                return cand
    raise ViewsError(f"{where} = {_show(file_path)}: no {kind} file found (tried {', '.join(tried)}); allowed: a "
                     f"path relative to {folder!r}, with or without its extension ({', '.join(IMAGE_EXTENSIONS)})")


def _check_model(fields: dict, where: str) -> None:
    model = fields.get("camera_model")
    if model is not None and model not in CAMERA_MODELS:
        _fail(f"{where}.camera_model", model, "is a distorted or non-pinhole model",
              f"{', '.join(CAMERA_MODELS)} without distortion: {UNDISTORT}")
    if fields.get("is_fisheye", False) not in (False, 0):
        _fail(f"{where}.is_fisheye", fields["is_fisheye"], "is a fisheye camera", f"false: {UNDISTORT}")
    for k in DISTORTION_FIELDS:
        if k in fields:
            v = fields[k]
            if not _is_number(v) or not math.isfinite(v):
                _fail(f"{where}.{k}", v, "is not a number", "0 (no distortion)")
            if v != 0:
                _fail(f"{where}.{k}", v, "is a lens distortion coefficient", f"0: {UNDISTORT}")


def read_transforms_json(path: str, images: str | None = None) -> list[ViewSpec]:
    """The views of a ``transforms.json`` (module docstring), in the order of ``frames``."""
    path = os.fspath(path)
    name = os.path.basename(path)
    data = load_json(path)
    if not isinstance(data, dict):
        raise ViewsError(f"{path}: the file holds {type(data).__name__}; allowed: a JSON object with 'frames'")
    frames = data.get("frames")
    if not isinstance(frames, list) or not frames:
        raise ViewsError(f"{path}: frames = {_show(frames)}; allowed: a non-empty list of frame objects")
    folder = os.fspath(images) if images is not None else os.path.dirname(os.path.abspath(path))
    top = {k: v for k, v in data.items() if k != "frames"}
    _check_model(top, name)
    out, seen = [], {}
    for i, frame in enumerate(frames):
        where = f"{name}: frames[{i}]"
        if not isinstance(frame, dict):
            _fail(where, frame, "is not an object", "an object with file_path and transform_matrix")
        for key in ("file_path", "transform_matrix"):
            if key not in frame:
                raise ViewsError(f"{where}.{key}: missing; allowed: every frame has file_path and transform_matrix")
        fp = frame["file_path"]
        if not isinstance(fp, str) or not fp:
            _fail(f"{where}.file_path", fp, "is not allowed", "a non-empty string (a path)")
        if fp in seen:
            raise ViewsError(f"{where}.file_path = {_show(fp)} repeats frames[{seen[fp]}]; allowed: one frame per image")
        seen[fp] = i
        fields = {**top, **{k: v for k, v in frame.items() if k not in ("file_path", "transform_matrix")}}
        _check_model(fields, where)
        c2w = _matrix(frame["transform_matrix"], f"{where}.transform_matrix")
        image = _find_image(folder, fp, f"{where}.file_path")
        mask = None
        if "mask_path" in frame:
            mp = frame["mask_path"]
            if not isinstance(mp, str) or not mp:
                _fail(f"{where}.mask_path", mp, "is not allowed", "a non-empty string (a path)")
            mask = _find_image(os.path.dirname(os.path.abspath(path)), mp, f"{where}.mask_path", "mask")
        pending = {k: fields[k] for k in INTRINSIC_FIELDS if k in fields}
        intr = None
        if "w" in pending and "h" in pending:
            intr = intrinsics_from_fields(pending, 0, 0, where)
            pending = None
        else:  # the size comes from the image: check the other fields now all the same
            intrinsics_from_fields(pending, 1, 1, where)
        out.append(ViewSpec(name=fp, image=image, view_matrix=np.linalg.inv(c2w), intrinsics=intr, source=where,
                            mask=mask, pending=pending))
    return out
