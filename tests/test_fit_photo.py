"""fit.photo: targets from EXR, 8/16-bit PNG and JPEG files, transfer curves, masks, saturation.

Every file is written here (``jaxlight.io.write_image``, Pillow for JPEG and the odd PNG mode)
and the expected linear values are computed in float64 from the IEC 61966-2-1 formula written
out below, not with the module under test."""

import numpy as np
import pytest
from PIL import Image

from fit.photo import Target, TargetError, load_target, read_mask
from jaxlight import io as jio

W, H = 12, 8


def _decode64(v):
    """IEC 61966-2-1 sRGB -> linear, float64."""
    v = np.asarray(v, np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((np.maximum(v, 0.04045) + 0.055) / 1.055) ** 2.4)


def _codes(seed=0, top=255, shape=(H, W, 4)):
    rng = np.random.default_rng(seed)
    c = rng.integers(0, top, size=shape)  # never the top code: nothing saturated
    c[..., 3] = top
    return c


def _png8(path, codes):
    Image.fromarray(np.asarray(codes, np.uint8)).save(path)


def test_8bit_png_is_srgb_decoded_by_default(tmp_path):
    codes = _codes()
    _png8(tmp_path / "t.png", codes)
    t = load_target(tmp_path / "t.png", W, H)
    assert isinstance(t, Target) and t.srgb and not t.alpha_mask
    assert t.image.dtype == np.float32 and t.image.shape == (H, W, 4)
    np.testing.assert_allclose(t.image[..., :3], _decode64(codes[..., :3] / 255.0), rtol=2e-7, atol=1e-9)
    np.testing.assert_array_equal(t.image[..., 3], 1.0)  # alpha is never decoded
    assert t.mask.all() and not t.saturated.any()
    # --linear: the codes scaled to [0, 1], no curve
    lin = load_target(tmp_path / "t.png", W, H, srgb=False)
    assert not lin.srgb
    np.testing.assert_allclose(lin.image[..., :3], codes[..., :3] / 255.0, rtol=1e-7)


def test_8bit_png_round_trip_of_a_linear_image(tmp_path):
    rng = np.random.default_rng(1)
    linear = rng.random((H, W, 4)).astype(np.float32) * 0.95
    linear[..., 3] = 1
    jio.write_image(tmp_path / "t.png", linear, srgb=True)
    got = load_target(tmp_path / "t.png", W, H).image
    codes = np.rint(srgb64(linear[..., :3]) * 255)
    np.testing.assert_allclose(got[..., :3], _decode64(codes / 255), rtol=2e-7, atol=1e-9)
    assert np.abs(got[..., :3] - linear[..., :3]).max() < 0.5 / 255 * 2.3  # the curve's slope <= 2.28


def srgb64(x):
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.maximum(x, 0.0031308) ** (1 / 2.4) - 0.055)


def test_16bit_png_is_decoded_and_65535_is_saturated(tmp_path):
    rng = np.random.default_rng(2)
    linear = rng.random((H, W, 4)).astype(np.float32) * 0.9
    linear[..., 3] = 1
    linear[3, 4, 2] = 1.0  # saturates in 16 bits
    jio.write_image(tmp_path / "t.png", linear, srgb=True, bit_depth=16)
    t = load_target(tmp_path / "t.png", W, H)
    codes = np.rint(srgb64(linear[..., :3]) * 65535)
    np.testing.assert_allclose(t.image[..., :3], _decode64(codes / 65535), rtol=3e-7, atol=1e-9)
    np.testing.assert_allclose(t.image[..., :3], linear[..., :3], atol=3e-5)
    assert t.saturated[3, 4] and t.saturated.sum() == 1


def test_exr_is_linear_and_exact_and_never_saturated(tmp_path):
    rng = np.random.default_rng(3)
    img = (rng.random((H, W, 4)) * 3 - 0.5).astype(np.float32)  # HDR and negative values
    img[..., 3] = 1
    jio.write_image(tmp_path / "t.exr", img)
    t = load_target(tmp_path / "t.exr", W, H)
    assert not t.srgb and not t.saturated.any() and t.mask.all()
    np.testing.assert_array_equal(t.image, img)
    # asked for, the curve is decoded on EXR too
    d = load_target(tmp_path / "t.exr", W, H, srgb=True)
    np.testing.assert_allclose(d.image[..., :3], _decode64(img[..., :3]), rtol=1e-6, atol=1e-9)


def test_jpeg_through_pillow(tmp_path):
    codes = np.zeros((H, W, 3), np.uint8)
    codes[:, : W // 2] = (200, 120, 40)
    codes[:, W // 2 :] = (30, 90, 250)
    Image.fromarray(codes).save(tmp_path / "t.jpg", quality=100, subsampling=0)
    t = load_target(tmp_path / "t.jpg", W, H)
    assert t.srgb and t.mask.all() and not t.saturated.any()
    # JPEG is lossy: a few codes off at most at quality 100 without chroma subsampling
    got_codes = srgb64(t.image[..., :3]) * 255
    assert np.abs(got_codes - codes).max() <= 3
    # a JPEG holding 255 is flagged
    Image.fromarray(np.full((H, W, 3), 255, np.uint8)).save(tmp_path / "white.jpeg", quality=100)
    assert load_target(tmp_path / "white.jpeg", W, H).saturated.all()


def test_saturation_flags_any_colour_channel_at_255_but_not_alpha(tmp_path):
    codes = _codes(4)
    codes[1, 2, 0] = 255
    codes[5, 7, 1] = 255
    codes[6, 0, 2] = 254  # one code below: not saturated
    _png8(tmp_path / "t.png", codes)
    t = load_target(tmp_path / "t.png", W, H)
    expected = np.zeros((H, W), bool)
    expected[1, 2] = expected[5, 7] = True
    np.testing.assert_array_equal(t.saturated, expected)
    assert t.mask.all()  # saturation is separate from the mask ...
    np.testing.assert_array_equal(t.fit_mask(), ~expected)  # ... and fit_mask leaves it out
    np.testing.assert_array_equal(t.fit_mask(exclude_saturated=False), t.mask)
    # --linear does not change what is saturated: it is a property of the codes
    np.testing.assert_array_equal(load_target(tmp_path / "t.png", W, H, srgb=False).saturated, expected)


def test_mask_from_alpha_channel(tmp_path):
    codes = _codes(5)
    codes[..., 3] = 255
    codes[:3, :, 3] = 0  # transparent top rows
    codes[4, 5, 3] = 1  # any nonzero alpha is inside
    _png8(tmp_path / "t.png", codes)
    t = load_target(tmp_path / "t.png", W, H)
    assert t.alpha_mask
    expected = np.ones((H, W), bool)
    expected[:3] = False
    np.testing.assert_array_equal(t.mask, expected)
    np.testing.assert_allclose(t.image[4, 5, 3], 1 / 255, rtol=1e-6)  # alpha kept as in the file


def test_mask_from_grey_image_and_anded_with_alpha(tmp_path):
    codes = _codes(6)
    codes[:, :2, 3] = 0  # alpha: left columns out
    _png8(tmp_path / "t.png", codes)
    m = np.zeros((H, W), np.uint8)
    m[2:, :] = 7  # any nonzero is inside
    Image.fromarray(m, mode="L").save(tmp_path / "m.png")
    np.testing.assert_array_equal(read_mask(tmp_path / "m.png", W, H), m != 0)
    t = load_target(tmp_path / "t.png", W, H, mask=tmp_path / "m.png")
    expected = (m != 0)
    expected[:, :2] = False
    np.testing.assert_array_equal(t.mask, expected)
    # an array mask works the same way
    t2 = load_target(tmp_path / "t.png", W, H, mask=m > 0)
    np.testing.assert_array_equal(t2.mask, expected)


def test_mask_image_with_alpha_and_colour(tmp_path):
    m = np.zeros((H, W, 4), np.uint8)
    m[..., 3] = 255
    m[0, 0] = (0, 0, 9, 255)  # blue only: inside
    m[0, 1] = (255, 255, 255, 0)  # white but transparent: outside
    m[0, 2] = (255, 0, 0, 255)
    Image.fromarray(m).save(tmp_path / "m.png")
    got = read_mask(tmp_path / "m.png", W, H)
    assert got[0, 0] and not got[0, 1] and got[0, 2] and got.sum() == 2


def test_nonfinite_exr_pixels_leave_the_mask_and_become_zero(tmp_path):
    img = np.full((H, W, 4), 0.25, np.float32)
    img[2, 3, 1] = np.nan
    img[4, 4, 0] = np.inf
    import OpenEXR  # write_image refuses NaN: write the files directly

    np.save(tmp_path / "t.npy", img)

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"RGBA": img}).write(str(tmp_path / "t.exr"))
    for name in ("t.exr", "t.npy"):
        t = load_target(tmp_path / name, W, H)
        assert t.nonfinite == 2 and np.isfinite(t.image).all()
        assert not t.mask[2, 3] and not t.mask[4, 4] and t.mask.sum() == H * W - 2
        assert np.all(t.image[2, 3] == 0) and np.all(t.image[4, 4] == 0)


def test_size_mismatch_names_the_file_and_both_sizes(tmp_path):
    _png8(tmp_path / "t.png", _codes())
    with pytest.raises(TargetError) as e:
        load_target(tmp_path / "t.png", 64, 32)
    msg = str(e.value)
    assert "t.png" in msg and f"{W}x{H}" in msg and "64x32" in msg and "viewport" in msg
    Image.fromarray(np.zeros((H + 1, W), np.uint8), mode="L").save(tmp_path / "m.png")
    with pytest.raises(TargetError, match=rf"mask file .*m\.png.* is {W}x{H + 1} pixels .* viewport is {W}x{H}"):
        load_target(tmp_path / "t.png", W, H, mask=tmp_path / "m.png")
    with pytest.raises(TargetError, match=r"mask: shape \(3, 3\)"):
        load_target(tmp_path / "t.png", W, H, mask=np.ones((3, 3), bool))


def test_missing_unreadable_and_unsupported_files(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"target file .*nope\.png.* does not exist"):
        load_target(tmp_path / "nope.png", W, H)
    (tmp_path / "bad.png").write_bytes(b"this is not a PNG")
    with pytest.raises(TargetError, match=r"target file .*bad\.png.*cannot be read"):
        load_target(tmp_path / "bad.png", W, H)
    (tmp_path / "t.tiff").write_bytes(b"")
    with pytest.raises(TargetError, match=r"target file .*t\.tiff.*unsupported extension '\.tiff'; allowed"):
        load_target(tmp_path / "t.tiff", W, H)
    _png8(tmp_path / "t.png", _codes())
    with pytest.raises(FileNotFoundError, match=r"mask file .*none\.png"):
        load_target(tmp_path / "t.png", W, H, mask=tmp_path / "none.png")
    with pytest.raises(TargetError, match=r"width = 0 is not allowed"):
        load_target(tmp_path / "t.png", 0, H)
    with pytest.raises(TargetError, match=r"srgb = 'yes' is not allowed"):
        load_target(tmp_path / "t.png", W, H, srgb="yes")


def test_grey_and_grey_alpha_pngs(tmp_path):
    g = np.arange(H * W, dtype=np.uint8).reshape(H, W)
    Image.fromarray(g, mode="L").save(tmp_path / "g.png")
    t = load_target(tmp_path / "g.png", W, H)
    for c in range(3):
        np.testing.assert_allclose(t.image[..., c], _decode64(g / 255.0), rtol=2e-7, atol=1e-9)
    la = np.stack([g, np.where(g > 50, 255, 0).astype(np.uint8)], axis=-1)
    Image.fromarray(la, mode="LA").save(tmp_path / "la.png")
    np.testing.assert_array_equal(load_target(tmp_path / "la.png", W, H).mask, g > 50)


def test_side_by_side_panels():
    from fit.photo import side_by_side

    rng = np.random.default_rng(7)
    t = rng.random((H, W, 4)).astype(np.float32)
    f = t.copy()
    f[2, 3, 1] += 0.2  # the largest difference
    f[5, 5, 0] -= 0.05
    f[0, 0, 2] += 0.5  # outside the mask: not shown, not scaled for
    mask = np.ones((H, W), bool)
    mask[0, 0] = False
    img, scale = side_by_side(t, f, mask)
    assert img.shape == (H, 3 * W + 4, 4) and img.dtype == np.float32
    assert scale == pytest.approx(1 / 0.2, rel=1e-5)
    # linear panels, like every image: the PNG writer encodes them (jaxlight.io's rule)
    np.testing.assert_allclose(img[..., :W, :3], t[..., :3], atol=1e-7)
    np.testing.assert_allclose(img[..., W + 2 : 2 * W + 2, :3], np.clip(f[..., :3], 0, 1), atol=1e-7)
    # the difference panel reads as scale x |error| once encoded
    diff = srgb64(img[..., 2 * W + 4 :, :3])
    assert diff[2, 3, 1] == pytest.approx(1.0) and diff[5, 5, 0] == pytest.approx(0.25, rel=1e-4)
    assert diff[0, 0].max() == 0 and np.count_nonzero(diff) == 2
    assert np.all(img[:, W : W + 2] == 1) and np.all(img[..., 3] == 1)
    # a perfect fit: scale 1, a black difference panel
    same, k = side_by_side(t, t)
    assert k == 1.0 and same[..., 2 * W + 4 :, :3].max() == 0
