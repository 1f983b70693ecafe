"""Images: round trips, quantisation, atomic writes, sRGB curves."""

import os
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from jaxlight import io as jio


def _image(h=6, w=9, seed=0, lo=-0.2, hi=1.3):
    rng = np.random.default_rng(seed)
    return (lo + (hi - lo) * rng.random((h, w, 4))).astype(np.float32)


# ---------------------------------------------------------------------------- sRGB


def test_srgb_known_values():
    assert jio.srgb_encode(0.0) == 0.0
    assert jio.srgb_encode(1.0) == pytest.approx(1.0, abs=1e-15)
    assert jio.srgb_decode(1.0) == pytest.approx(1.0, abs=1e-15)
    # the breakpoints: 12.92 * 0.0031308 = 0.04044993600
    assert jio.srgb_encode(0.0031308) == pytest.approx(0.040449936, abs=1e-12)
    assert jio.srgb_decode(0.04045) == pytest.approx(0.04045 / 12.92, abs=1e-15)
    assert jio.srgb_encode(0.5) == pytest.approx(0.7353569830524495, abs=1e-12)
    assert jio.srgb_decode(0.5) == pytest.approx(0.21404114048223255, abs=1e-12)
    # linear segment below the breakpoint, power segment above
    assert jio.srgb_encode(0.001) == pytest.approx(0.01292, abs=1e-15)
    assert jio.srgb_decode(0.02) == pytest.approx(0.02 / 12.92, abs=1e-15)
    assert jio.srgb_decode(0.2) == pytest.approx(((0.2 + 0.055) / 1.055) ** 2.4, abs=1e-15)


def test_srgb_curves_invert_each_other_and_are_continuous():
    x = np.linspace(0.0, 1.0, 10001)
    np.testing.assert_allclose(jio.srgb_decode(jio.srgb_encode(x)), x, atol=1e-12)
    np.testing.assert_allclose(jio.srgb_encode(jio.srgb_decode(x)), x, atol=1e-12)
    assert np.all(np.diff(jio.srgb_encode(x)) > 0)
    # the IEC pieces meet to within the standard's rounding of its constants
    for f, t in ((jio.srgb_encode, 0.0031308), (jio.srgb_decode, 0.04045)):
        assert abs(f(np.nextafter(t, 1.0)) - f(t)) < 1e-7


def test_srgb_dtypes_and_lists():
    assert jio.srgb_encode(np.ones(3, np.float32)).dtype == np.float32
    assert jio.srgb_encode(np.float32(1.0)) == np.float32(1.0)  # computed in float64
    assert jio.srgb_decode(np.array([0, 255]) / 255).dtype == np.float64
    np.testing.assert_allclose(jio.srgb_encode([0.0, 1.0]), [0.0, 1.0])


# ---------------------------------------------------------------------------- round trips


def test_npy_round_trip_exact(tmp_path):
    img = _image()
    jio.write_image(tmp_path / "a.npy", img)
    back = jio.read_image(tmp_path / "a.npy")
    assert back.dtype == np.float32 and back.shape == img.shape
    np.testing.assert_array_equal(back, img)


def test_exr_round_trip_exact_float32(tmp_path):
    img = _image(lo=-3.0, hi=1000.0)
    img[0, 0] = [np.inf, -np.inf, 1e-30, 65504.0 * 10]
    path = tmp_path / "hdr.exr"
    jio.write_image(path, img.astype(np.float64))
    back = jio.read_image(path)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, img)


def test_exr_written_as_float32_rgba_top_row_first(tmp_path):
    import OpenEXR

    img = np.zeros((3, 2, 4), np.float32)
    img[0, :, 0] = 1.0  # top row red
    path = tmp_path / "rows.exr"
    jio.write_image(path, img)
    f = OpenEXR.File(str(path), separate_channels=True)
    ch = f.channels()
    assert sorted(ch) == ["A", "B", "G", "R"]
    assert ch["R"].pixels.dtype == np.float32
    np.testing.assert_array_equal(ch["R"].pixels, img[..., 0])


def test_exr_read_rgb_without_alpha_half_and_grey(tmp_path):
    import OpenEXR

    rgb = _image(h=4, w=5)[..., :3]
    OpenEXR.File({}, {"R": rgb[..., 0].copy(), "G": rgb[..., 1].copy(), "B": rgb[..., 2].copy()}).write(
        str(tmp_path / "rgb.exr")
    )
    back = jio.read_image(tmp_path / "rgb.exr")
    np.testing.assert_array_equal(back[..., :3], rgb)
    np.testing.assert_array_equal(back[..., 3], 1.0)

    half = rgb.astype(np.float16)
    OpenEXR.File({}, {"RGB": half}).write(str(tmp_path / "half.exr"))
    np.testing.assert_array_equal(jio.read_image(tmp_path / "half.exr")[..., :3], half.astype(np.float32))

    OpenEXR.File({}, {"Y": rgb[..., 0].copy()}).write(str(tmp_path / "y.exr"))
    grey = jio.read_image(tmp_path / "y.exr")
    for c in range(3):
        np.testing.assert_array_equal(grey[..., c], rgb[..., 0])


def test_png_8bit_is_glreadpixels_quantisation(tmp_path):
    k = np.arange(256, dtype=np.float32)
    img = np.zeros((1, 256 + 6, 4), np.float32)
    img[0, :256, 0] = k / 255  # exact levels
    img[0, 256:, 0] = [-0.5, 1.5, np.inf, -np.inf, 0.5, 1.5 / 255]  # clamp; ties to even
    img[..., 1] = 0.25
    img[..., 3] = 1.0
    path = tmp_path / "q.png"
    jio.write_image(path, img, srgb=False)  # the codes as glReadPixels gives them
    raw = np.asarray(Image.open(path))
    assert raw.dtype == np.uint8 and raw.shape == (1, 262, 4)
    np.testing.assert_array_equal(raw[0, :256, 0], np.arange(256))
    np.testing.assert_array_equal(raw[0, 256:, 0], [0, 255, 255, 0, 128, 2])
    assert np.all(raw[..., 1] == 64)  # 63.75 -> 64
    back = jio.read_image(path, srgb=False)
    np.testing.assert_array_equal(back, raw.astype(np.float32) / 255)


def test_png_round_trip_and_row_order(tmp_path):
    img = np.clip(_image(h=5, w=4), 0, 1)
    img[0] = [1.0, 0.0, 0.0, 1.0]  # top row red
    path = tmp_path / "rt.png"
    jio.write_image(path, img, srgb=False)
    assert Image.open(path).getpixel((0, 0)) == (255, 0, 0, 255)  # PIL (x=0, y=0) is top-left
    np.testing.assert_allclose(jio.read_image(path, srgb=False), img, atol=0.5 / 255 + 1e-7)


def test_png_srgb_encodes_colour_not_alpha(tmp_path):
    img = np.full((2, 2, 4), 0.5, np.float32)
    jio.write_image(tmp_path / "s.png", img, srgb=True)
    raw = np.asarray(Image.open(tmp_path / "s.png"))
    assert np.all(raw[..., :3] == round(0.7353569830524495 * 255))  # 188
    assert np.all(raw[..., 3] == 128)
    back = jio.read_image(tmp_path / "s.png", srgb=True)
    np.testing.assert_allclose(back[..., :3], 0.5, atol=3e-3)
    np.testing.assert_allclose(back[..., 3], 128 / 255)


def test_png_16bit_round_trip(tmp_path):
    img = np.clip(_image(h=7, w=5, seed=3), 0, 1)
    path = tmp_path / "deep.png"
    jio.write_image(path, img, srgb=False, bit_depth=16)
    q = np.rint(np.clip(img, 0, 1) * np.float32(65535)).astype(np.uint16)
    np.testing.assert_array_equal(jio.read_image(path, srgb=False), q.astype(np.float32) / 65535)
    with Image.open(path) as im:  # a valid PNG for other readers too
        assert im.size == (5, 7)


def _png16(a: np.ndarray, ctype: int, filters) -> bytes:
    """Encode a (H, W, C) uint16 array as a PNG with the given row filter per row."""
    h, w, c = a.shape
    bpp = 2 * c
    rows = np.ascontiguousarray(a.astype(">u2")).view(np.uint8).reshape(h, w * bpp).astype(np.int32)
    out = []
    for y in range(h):
        x = rows[y]
        up = rows[y - 1] if y else np.zeros_like(x)
        left = np.concatenate([np.zeros(bpp, np.int32), x[:-bpp]])
        ul = np.concatenate([np.zeros(bpp, np.int32), up[:-bpp]])
        f = filters[y % len(filters)]
        if f == 0:
            pred = 0
        elif f == 1:
            pred = left
        elif f == 2:
            pred = up
        elif f == 3:
            pred = (left + up) >> 1
        else:
            p = left + up - ul
            pa, pb, pc = abs(p - left), abs(p - up), abs(p - ul)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, ul))
        out.append(bytes([f]) + ((x - pred) & 0xFF).astype(np.uint8).tobytes())

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 16, ctype, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"".join(out))) + chunk(b"IEND", b"")


@pytest.mark.parametrize("ctype,channels", [(6, 4), (2, 3), (4, 2), (0, 1)])
def test_png_16bit_every_filter_and_colour_type(tmp_path, ctype, channels):
    rng = np.random.default_rng(ctype)
    a = rng.integers(0, 65536, (11, 13, channels)).astype(np.uint16)
    a[3] = a[2]  # smooth rows so that Up / Paeth see equal neighbours
    path = tmp_path / "f.png"
    path.write_bytes(_png16(a, ctype, filters=[0, 1, 2, 3, 4, 4, 3]))
    back = jio.read_image(path, srgb=False)
    expect = jio._to_rgba(a.astype(np.float32) / 65535, "")
    np.testing.assert_array_equal(back, expect)


def test_png_16bit_grey_from_pillow_and_8bit_modes(tmp_path):
    g16 = (np.arange(20, dtype=np.uint16).reshape(4, 5) * 3000).astype(np.uint16)
    Image.fromarray(g16).save(tmp_path / "g16.png")
    back = jio.read_image(tmp_path / "g16.png", srgb=False)
    np.testing.assert_array_equal(back[..., 0], g16 / np.float32(65535))
    np.testing.assert_array_equal(back[..., 3], 1.0)

    rgb = np.random.default_rng(1).integers(0, 256, (4, 5, 3)).astype(np.uint8)
    Image.fromarray(rgb).save(tmp_path / "rgb.png")
    back = jio.read_image(tmp_path / "rgb.png", srgb=False)
    np.testing.assert_array_equal(back[..., :3], rgb / np.float32(255))
    np.testing.assert_array_equal(back[..., 3], 1.0)

    la = np.random.default_rng(2).integers(0, 256, (4, 5, 2)).astype(np.uint8)
    Image.fromarray(la, "LA").save(tmp_path / "la.png")
    back = jio.read_image(tmp_path / "la.png", srgb=False)
    for c in range(3):
        np.testing.assert_array_equal(back[..., c], la[..., 0] / np.float32(255))
    np.testing.assert_array_equal(back[..., 3], la[..., 1] / np.float32(255))

    pal = Image.fromarray(rgb).convert("P")
    pal.save(tmp_path / "pal.png")
    np.testing.assert_array_equal(jio.read_image(tmp_path / "pal.png", srgb=False), np.asarray(pal.convert("RGBA")) / np.float32(255))


def test_jpeg_read_approximately(tmp_path):
    y, x = np.mgrid[0:32, 0:48]
    rgb = np.stack([x / 47, y / 31, np.full_like(x, 0.5, dtype=float)], -1)
    Image.fromarray((rgb * 255).round().astype(np.uint8)).save(tmp_path / "p.jpg", quality=95)
    back = jio.read_image(tmp_path / "p.jpg", srgb=False)
    assert back.shape == (32, 48, 4) and back.dtype == np.float32
    assert np.abs(back[..., :3] - rgb).max() < 0.04
    np.testing.assert_array_equal(back[..., 3], 1.0)
    Image.fromarray((rgb[..., 0] * 255).astype(np.uint8)).save(tmp_path / "g.jpeg")
    grey = jio.read_image(tmp_path / "g.jpeg", srgb=False)
    np.testing.assert_array_equal(grey[..., 0], grey[..., 2])
    np.testing.assert_array_equal(grey[..., 1], grey[..., 0])
    # the grey codes themselves (floor of x * 255), to JPEG's loss as above; alpha opaque
    assert np.abs(grey[..., 0] - np.floor(rgb[..., 0] * 255) / 255).max() < 0.04
    np.testing.assert_array_equal(grey[..., 3], 1.0)


def test_read_npy_shapes(tmp_path):
    np.save(tmp_path / "g.npy", np.full((2, 3), 0.25))
    np.testing.assert_array_equal(jio.read_image(tmp_path / "g.npy"), np.tile([0.25, 0.25, 0.25, 1.0], (2, 3, 1)))
    np.save(tmp_path / "i.npy", np.zeros((2, 3, 4), np.uint8))
    with pytest.raises(ValueError, match="i.npy"):
        jio.read_image(tmp_path / "i.npy")


# ---------------------------------------------------------------------------- errors and atomicity


def test_unknown_extension(tmp_path):
    with pytest.raises(ValueError, match=r"x\.tiff.*\.npy, \.exr, \.png"):
        jio.write_image(tmp_path / "x.tiff", np.zeros((1, 1, 4)))
    with pytest.raises(ValueError, match=r"y\.bmp.*allowed"):
        jio.read_image(tmp_path / "y.bmp")
    assert os.listdir(tmp_path) == []


def test_wrong_shape(tmp_path):
    with pytest.raises(ValueError, match=r"\(H, W, 4\)"):
        jio.write_image(tmp_path / "x.png", np.zeros((2, 2, 3)))
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("ext", [".png", ".exr", ".npy"])
def test_nan_is_refused_and_nothing_written(tmp_path, ext):
    img = np.zeros((3, 3, 4), np.float32)
    img[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match=r"NaN.*\[1, 2, 0\]"):
        jio.write_image(tmp_path / ("out" + ext), img)
    assert os.listdir(tmp_path) == []


def test_nan_keeps_existing_file(tmp_path):
    path = tmp_path / "keep.png"
    jio.write_image(path, np.ones((2, 2, 4)))
    before = path.read_bytes()
    with pytest.raises(ValueError, match=r"keep\.png.*NaN.*nothing written"):
        jio.write_image(path, np.full((2, 2, 4), np.nan))
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["keep.png"]


def test_unwritable_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing"):
        jio.write_image(tmp_path / "missing" / "x.png", np.zeros((1, 1, 4)))
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("ext", [".png", ".exr", ".npy"])
def test_failure_mid_write_removes_temporary(tmp_path, monkeypatch, ext):
    path = tmp_path / ("old" + ext)
    jio.write_image(path, np.zeros((2, 2, 4)))
    before = path.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(jio.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        jio.write_image(path, np.ones((2, 2, 4)))
    assert os.listdir(tmp_path) == [path.name]
    assert path.read_bytes() == before


def test_read_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.png"):
        jio.read_image(tmp_path / "nope.png")
    (tmp_path / "bad.exr").write_bytes(b"not an exr")
    with pytest.raises(ValueError, match="bad.exr"):
        jio.read_image(tmp_path / "bad.exr")
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="bad.png"):
        jio.read_image(tmp_path / "bad.png")


# ---------------------------------------------------------------------------------------------
# the one rule: PNG / JPEG sRGB-encoded, EXR / npy linear, by the extension unless srgb= says


def test_png_is_srgb_encoded_and_decoded_by_default(tmp_path):
    levels = np.array([0.0, 0.001, 0.0031308, 0.05, 0.2, 0.5, 0.8, 1.0])
    img = np.ones((1, len(levels), 4), np.float32)
    img[0, :, :3] = levels[:, None]
    img[0, :, 3] = 0.5
    jio.write_image(tmp_path / "d.png", img)  # srgb=None: by format
    raw = np.asarray(Image.open(tmp_path / "d.png"))
    # the codes of the IEC 61966-2-1 curve, computed here in float64
    encoded = np.where(levels <= 0.0031308, 12.92 * levels, 1.055 * levels ** (1 / 2.4) - 0.055)
    np.testing.assert_array_equal(raw[0, :, 0], np.rint(encoded * 255))
    assert np.all(raw[..., 3] == 128)  # alpha is never encoded
    back = jio.read_image(tmp_path / "d.png")  # decoded by default
    codes = raw[0, :, 0] / 255.0
    decoded = np.where(codes <= 0.04045, codes / 12.92, ((codes + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(back[0, :, 0], decoded, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(back[0, :, 3], 128 / 255)
    np.testing.assert_allclose(back[0, :, 0], levels, atol=0.005)  # linear again, to 8-bit precision


def test_exr_and_npy_stay_linear_by_default_and_srgb_true_forces_the_curve(tmp_path):
    img = np.full((2, 3, 4), 0.5, np.float32)
    for ext in ("exr", "npy"):
        jio.write_image(tmp_path / f"a.{ext}", img)
        np.testing.assert_array_equal(jio.read_image(tmp_path / f"a.{ext}"), img)
        jio.write_image(tmp_path / f"e.{ext}", img, srgb=True)
        np.testing.assert_allclose(jio.read_image(tmp_path / f"e.{ext}", srgb=False)[..., :3], 0.7353569830524495,
                                   rtol=1e-6)
        np.testing.assert_allclose(jio.read_image(tmp_path / f"e.{ext}", srgb=True), img, rtol=1e-6)
    assert jio.srgb_by_format("x.PNG") and jio.srgb_by_format("x.jpeg") and not jio.srgb_by_format("x.exr")
    assert jio.srgb_by_format("x.exr", True) and not jio.srgb_by_format("x.png", False)
    with pytest.raises(ValueError, match="srgb = 'yes' is not allowed"):
        jio.write_image(tmp_path / "y.png", img, srgb="yes")


def test_jpeg_is_written_srgb_encoded_without_alpha(tmp_path):
    img = np.zeros((8, 8, 4), np.float32)
    img[..., :3] = 0.2
    img[..., 3] = 0.3
    jio.write_image(tmp_path / "j.jpg", img)
    with Image.open(tmp_path / "j.jpg") as im:
        assert im.format == "JPEG" and im.mode == "RGB"
        raw = np.asarray(im)
    code = 1.055 * 0.2 ** (1 / 2.4) - 0.055  # 0.4845: the flat colour's sRGB code
    assert np.abs(raw.astype(float) / 255 - code).max() <= 2 / 255
    back = jio.read_image(tmp_path / "j.jpg")
    np.testing.assert_allclose(back[..., :3], 0.2, atol=0.01)
    np.testing.assert_array_equal(back[..., 3], 1.0)


def test_for_display_encodes_and_clamps():
    img = np.array([[[0.5, -1.0, 2.0, 0.5]]], np.float32)
    shown = jio.for_display(img)
    np.testing.assert_allclose(shown, [[[0.7353569830524495, 0.0, 1.0, 0.5]]], rtol=1e-6)
    with pytest.raises(ValueError, match="for_display"):
        jio.for_display(np.zeros((2, 2)))
