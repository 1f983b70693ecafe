"""Cameras of a capture: transforms.json and COLMAP (through pycolmap) to jaxlight.Camera.

Oracles: pycolmap's own projection (``Camera.img_from_cam`` of ``Image.cam_from_world``
applied to world points), against which jaxlight's clip -> window transform of the
projection built from the intrinsics must land on the same pixel (an off-centre principal
point and fx != fy included); the same cameras written in both formats must give the same
matrices; strict validation names the file, the field, the value and what is allowed.
"""

from __future__ import annotations

import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from fit.capture.synthetic import orbit_views, write_colmap
from fit.views import ViewsError, gl_cameras, read_views
from jaxlight import io as jio
from jaxlight import transform

W, H = 96, 64
FX, FY, CX, CY = 80.0, 84.0, 51.3, 29.6  # off-centre principal point, non-square pixels


def _views():
    return [(v, FX, FY, CX, CY) for v, *_ in orbit_views(3, W, H, seed=3)]


def _write(folder, views, frames_extra=None, top_extra=None, ext=".png"):
    os.makedirs(os.path.join(folder, "images"), exist_ok=True)
    frames = []
    for k, (view, fx, fy, cx, cy) in enumerate(views):
        jio.write_image(os.path.join(folder, "images", f"view_{k}{ext}"), np.full((H, W, 4), 0.5, np.float32))
        frames.append({"file_path": f"images/view_{k}", "transform_matrix": np.linalg.inv(view).tolist(),
                       **(frames_extra or {})})
    d = {"fl_x": FX, "fl_y": FY, "cx": CX, "cy": CY, "w": W, "h": H, "frames": frames, **(top_extra or {})}
    with open(os.path.join(folder, "transforms.json"), "w") as f:
        json.dump(d, f)
    return d


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("views"))
    views = _views()
    _write(folder, views)
    write_colmap(os.path.join(folder, "sparse", "0"), views, W, H)
    text = os.path.join(folder, "sparse", "txt")
    os.makedirs(text)
    pycolmap.Reconstruction(os.path.join(folder, "sparse", "0")).write_text(text)
    return folder, views


POINTS = np.random.default_rng(0).normal(size=(40, 3)) * 0.6


def test_both_formats_give_identical_cameras(capture):
    folder, _ = capture
    nerf, _ = read_views(os.path.join(folder, "transforms.json"))
    colmap, _ = read_views(os.path.join(folder, "sparse", "0"), os.path.join(folder, "images"))
    colmap_txt, _ = read_views(os.path.join(folder, "sparse", "txt"), os.path.join(folder, "images"))
    cams = [gl_cameras(v, POINTS) for v in (nerf, colmap, colmap_txt)]
    assert [v.image for v in nerf] == [v.image for v in colmap] == [v.image for v in colmap_txt]
    for a, b, c in zip(*cams):
        for m in ("modelview", "projection"):
            x, y, z = (np.asarray(getattr(k, m), np.float64) for k in (a, b, c))
            assert np.abs(x - y).max() < 1e-6 and np.abs(x - z).max() < 1e-6, m
        assert (a.width, a.height) == (b.width, b.height) == (W, H)


def test_projection_lands_where_colmap_projects(capture):
    folder, _ = capture
    rec = pycolmap.Reconstruction(os.path.join(folder, "sparse", "0"))
    views, _ = read_views(os.path.join(folder, "sparse", "0"), os.path.join(folder, "images"))
    cams = gl_cameras(views, POINTS)
    by_name = {im.name: im for im in rec.images.values()}
    for v, c in zip(views, cams):
        im = by_name[v.name]
        cfw = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
        x_cam = (np.asarray(cfw.matrix()) @ np.c_[POINTS, np.ones(len(POINTS))].T).T
        uv = np.asarray(rec.cameras[im.camera_id].img_from_cam(x_cam))
        clip = transform.clip_positions(jnp.asarray(np.asarray(c.projection)), jnp.asarray(np.asarray(c.modelview)),
                                        jnp.asarray(POINTS, jnp.float32))
        win = np.asarray(transform.window_coordinates(clip, W, H), np.float64)
        # window x = u; window y counts up from the bottom, the image's v down from the top
        np.testing.assert_allclose(win[:, 0], uv[:, 0], atol=2e-4)
        np.testing.assert_allclose(H - win[:, 1], uv[:, 1], atol=2e-4)
        assert np.all((win[:, 2] > 0) & (win[:, 2] < 1))  # the mesh-derived near/far hold the points


def test_nerf_synthetic_style_angle_and_image_size(tmp_path):
    """camera_angle_x only, no w/h, file_path without extension: the size from the image,
    fl_x = w / (2 tan(angle / 2)), fl_y = fl_x, the principal point centred."""
    views = _views()
    angle = 2 * np.arctan(0.5 * W / FX)
    d = _write(str(tmp_path), views)
    for k in ("fl_x", "fl_y", "cx", "cy", "w", "h"):
        d.pop(k)
    d["camera_angle_x"] = angle
    (tmp_path / "transforms.json").write_text(json.dumps(d))
    (tmp_path / "sub").mkdir()
    specs, _ = read_views(str(tmp_path / "transforms.json"))
    assert all(s.intrinsics is None for s in specs)
    r = specs[0].resolved(W, H)
    k = r.intrinsics
    assert (k.width, k.height) == (W, H)
    np.testing.assert_allclose([k.fx, k.fy, k.cx, k.cy], [FX, FX, W / 2, H / 2], rtol=1e-12)


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.update(k1=0.01), r"transforms.json.k1 = 0.01 is a lens distortion.*image_undistorter"),
    (lambda d: d.update(camera_model="OPENCV_FISHEYE"), r"camera_model = \"OPENCV_FISHEYE\".*undistort"),
    (lambda d: d["frames"][1]["transform_matrix"][0].__setitem__(0, 2.0),
     r"frames\[1\]\.transform_matrix = .* is not a rotation.*allowed: a rigid pose"),
    (lambda d: d["frames"][2].pop("file_path"), r"frames\[2\]\.file_path: missing"),
    (lambda d: d["frames"][0].update(file_path="images/nope"), r"frames\[0\]\.file_path = \"images/nope\": no image"),
    (lambda d: d.update(w=0), r"frames\[0\]\.w = 0 is not allowed; allowed: an integer number of pixels"),
    (lambda d: d.update(fl_x=-3.0), r"frames\[0\]\.fl_x = -3.0 is not allowed; allowed: a finite number > 0"),
    (lambda d: d.update(frames=[]), r"frames = \[\]; allowed: a non-empty list"),
])
def test_transforms_json_errors_name_the_field(tmp_path, edit, match):
    d = _write(str(tmp_path), _views())
    edit(d)
    (tmp_path / "transforms.json").write_text(json.dumps(d))
    with pytest.raises(ViewsError, match=match):
        read_views(str(tmp_path / "transforms.json"))


def test_strict_json(tmp_path):
    d = _write(str(tmp_path), _views())
    text = json.dumps(d).replace(f'"fl_y": {FY}', '"fl_y": NaN')
    (tmp_path / "transforms.json").write_text(text)
    with pytest.raises(ViewsError, match="NaN is not allowed"):
        read_views(str(tmp_path / "transforms.json"))
    (tmp_path / "transforms.json").write_text(json.dumps(d)[:-1] + ', "w": 3}')
    with pytest.raises(ViewsError, match="w: the field is given twice"):
        read_views(str(tmp_path / "transforms.json"))


def test_colmap_distorted_camera_is_refused(tmp_path):
    model = tmp_path / "sparse" / "0"
    write_colmap(str(model), _views(), W, H)
    rec = pycolmap.Reconstruction(str(model))
    cam = pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", FX, W, H)
    rec.cameras[1] = cam
    rec.write_binary(str(model))
    _write(str(tmp_path), _views())
    with pytest.raises(ViewsError, match=r"camera 1: model SIMPLE_RADIAL has lens distortion.*image_undistorter"):
        read_views(str(model))


def test_colmap_missing_pycolmap_names_the_extra(tmp_path, monkeypatch):
    import builtins

    model = tmp_path / "sparse" / "0"
    write_colmap(str(model), _views(), W, H)
    real = builtins.__import__

    def no_pycolmap(name, *a, **k):
        if name == "pycolmap":
            raise ImportError("No module named 'pycolmap'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_pycolmap)
    with pytest.raises(ViewsError, match=r"pip install 'jaxlight\[capture\]'"):
        read_views(str(model))


def test_colmap_images_folder_found_or_named(tmp_path):
    model = tmp_path / "ws" / "sparse" / "0"
    write_colmap(str(model), _views(), W, H)
    with pytest.raises(ViewsError, match="no images folder found.*--images DIR"):
        read_views(str(model))
    _write(str(tmp_path / "ws"), _views())  # ws/images/view_K.png: the COLMAP workspace layout
    views, _ = read_views(str(model))
    assert [os.path.basename(v.image) for v in views] == ["view_0.png", "view_1.png", "view_2.png"]


def test_photo_of_the_wrong_size_is_an_error(tmp_path):
    from fit.capture import load_photos
    from fit.photo import TargetError

    _write(str(tmp_path), _views())
    jio.write_image(str(tmp_path / "images" / "view_1.png"), np.full((H, W + 2, 4), 0.5, np.float32))
    views, _ = read_views(str(tmp_path / "transforms.json"))
    with pytest.raises(TargetError, match=r"frames\[1\].*view_1.png' is 98x64 pixels .* viewport is 96x64"):
        load_photos(views)


def test_masks_folder_and_alpha_weights(tmp_path):
    """--masks DIR (COLMAP's IMAGE.png naming or the same stem), ANDed with the alpha; the
    alpha is the weight; a missing mask is an error naming the photo."""
    from fit.capture import load_photos

    _write(str(tmp_path), _views())
    rgba = np.full((H, W, 4), 0.5, np.float32)
    rgba[:, :10, 3] = 0.0  # outside the object
    rgba[:, 10:20, 3] = 0.25  # its antialiased edge
    jio.write_image(str(tmp_path / "images" / "view_0.png"), rgba)
    masks = tmp_path / "masks"
    masks.mkdir()
    m = np.ones((H, W, 4), np.float32)
    m[:5] = 0.0
    m[..., 3] = 1.0
    jio.write_image(str(masks / "view_0.png.png"), m)  # COLMAP's naming
    jio.write_image(str(masks / "view_1.png"), np.ones((H, W, 4), np.float32))
    views, _ = read_views(str(tmp_path / "transforms.json"))
    with pytest.raises(ViewsError, match=r"--masks .*: no mask for view_2.png \(tried"):
        load_photos(views, str(masks))
    jio.write_image(str(masks / "view_2.png"), np.ones((H, W, 4), np.float32))
    _, photos = load_photos(views, str(masks))
    w = photos[0].weight
    assert np.all(w[:5] == 0) and np.all(w[:, :10] == 0)
    np.testing.assert_allclose(w[5:, 10:20], 64 / 255, atol=1e-6)  # 0.25 in 8 bits
    np.testing.assert_allclose(w[5:, 20:], 128 / 255, atol=1e-6)  # alpha 0.5 in 8 bits
