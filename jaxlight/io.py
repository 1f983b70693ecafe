"""Images: framebuffers to and from files, and the sRGB transfer curves.

Arrays are ``(H, W, 4)`` RGBA, row 0 the image's top (the order of every image file; an
OpenGL framebuffer read with ``glReadPixels`` has row 0 at the bottom, so a renderer that
produces GL order flips before writing).

The one rule for colour in files
--------------------------------
Every image array in jaxlight holds **linear** values (what the lighting equation computes
and what a fit compares). Files hold what their format conventionally holds:

* **PNG and JPEG are sRGB-encoded**: written with :func:`srgb_encode` applied to R, G, B
  (then quantised), read with :func:`srgb_decode` applied (after scaling the codes to
  [0, 1]). This is how every image viewer, browser and camera treats them.
* **EXR and npy are linear**: floats written and read as they are.
* Alpha is never encoded or decoded.

``srgb=None`` (the default of :func:`write_image` and :func:`read_image`, and of
:func:`fit.load_target`) follows that rule by the file's extension; ``srgb=True`` applies the
curve whatever the format, ``srgb=False`` never (``write_image("x.png", img, srgb=False)``
stores ``round(clamp(x) * 255)``, the framebuffer as ``glReadPixels`` into an 8-bit buffer
gives it; ``read_image(..., srgb=False)`` returns the file's codes scaled to [0, 1]). The
command line follows the same rule: ``jaxlight render``, ``demo`` and ``fit`` write PNG
sRGB-encoded and EXR/npy linear, read PNG/JPEG targets as sRGB and EXR/npy as linear, with
``--linear`` (no curve) and ``--srgb`` (the curve on any format) to override. For display in
a notebook (matplotlib's ``imshow`` shows values as they are, i.e. as sRGB), use
:func:`for_display`.

==============  ======================================  ==========================================
extension       write_image                             read_image
==============  ======================================  ==========================================
``.npy``        float32 as given                        float arrays (H,W), (H,W,1|2|3|4)
``.exr``        float32 RGBA, linear (OpenEXR, ZIP)     R,G,B[,A] or Y[,A]; half/float/uint;
                                                        A missing -> 1
``.png``        sRGB-encoded, then 8-bit RGBA           grey, grey+alpha, RGB, RGBA, palette;
                ``round(clamp(x)*255)``;                8 and 16 bit; sRGB-decoded
                ``bit_depth=16`` for 16-bit RGBA
``.jpg .jpeg``  sRGB-encoded, 8-bit RGB, quality 95     grey, RGB, CMYK (Pillow); sRGB-decoded;
                (JPEG has no alpha: it is not written)  alpha 1
==============  ======================================  ==========================================

Writes are atomic: the file is written to a temporary file in the same directory and moved
into place with ``os.replace``, so a reader sees the old file or the complete new one, and a
failed write leaves nothing behind.
"""

from __future__ import annotations

import io
import os
import struct
import zlib

import numpy as np

from . import limits
from .files import atomic_write, read_regular_file

__all__ = [
    "write_image",
    "read_image",
    "srgb_encode",
    "srgb_decode",
    "quantize",
    "for_display",
    "srgb_by_format",
    "WRITE_EXTENSIONS",
    "READ_EXTENSIONS",
    "SRGB_EXTENSIONS",
]

WRITE_EXTENSIONS = (".npy", ".exr", ".png", ".jpg", ".jpeg")
READ_EXTENSIONS = (".npy", ".exr", ".png", ".jpg", ".jpeg")
# the formats that hold sRGB-encoded values (the others hold linear ones)
SRGB_EXTENSIONS = (".png", ".jpg", ".jpeg")


def srgb_by_format(path, srgb: bool | None = None) -> bool:
    """Whether the sRGB curve applies to the file ``path``: ``srgb`` when it is True or
    False, else by the extension (PNG and JPEG yes, EXR and npy no)."""
    if srgb is not None:
        if not isinstance(srgb, (bool, np.bool_)):
            raise ValueError(f"srgb = {srgb!r} is not allowed; allowed: None (by format), True or False")
        return bool(srgb)
    return os.path.splitext(os.fspath(path))[1].lower() in SRGB_EXTENSIONS


# --------------------------------------------------------------------------------------
# sRGB (IEC 61966-2-1)


def _xp(x):
    """numpy, or jax.numpy for a jax array (without importing jax when it is not in use)."""
    if type(x).__module__.startswith(("jax", "jaxlib")):
        import jax.numpy as jnp

        return jnp
    return np


def _as_float(x, xp):
    """(array to compute in, dtype to return): numpy computes in float64 and casts back."""
    x = xp.asarray(x)
    if xp is not np:
        return x, x.dtype
    dtype = x.dtype if x.dtype.kind == "f" else np.dtype(np.float64)
    return x.astype(np.float64), dtype


def srgb_encode(x):
    """Linear -> sRGB: ``12.92 x`` for ``x <= 0.0031308``, else ``1.055 x^(1/2.4) - 0.055``.

    Elementwise, for numpy arrays (float dtype kept; integers become float64), scalars and jax
    arrays (jax.numpy is used for those, with gradients finite everywhere). Values above 1 follow
    the power branch, negative ones the linear branch; nothing is clamped.
    """
    xp = _xp(x)
    x, dtype = _as_float(x, xp)
    power = 1.055 * xp.power(xp.maximum(x, 0.0031308), 1.0 / 2.4) - 0.055
    out = xp.where(x <= 0.0031308, 12.92 * x, power)
    return out.astype(dtype)[()] if xp is np else out


def srgb_decode(x):
    """sRGB -> linear: ``x / 12.92`` for ``x <= 0.04045``, else ``((x + 0.055) / 1.055)^2.4``.

    The inverse of :func:`srgb_encode` (same dtype rules)."""
    xp = _xp(x)
    x, dtype = _as_float(x, xp)
    power = xp.power((xp.maximum(x, 0.04045) + 0.055) / 1.055, 2.4)
    out = xp.where(x <= 0.04045, x / 12.92, power)
    return out.astype(dtype)[()] if xp is np else out


def _encode_rgb(img):
    out = img.copy()
    out[..., :3] = srgb_encode(img[..., :3])
    return out


def _decode_rgb(img):
    out = img.copy()
    out[..., :3] = srgb_decode(img[..., :3])
    return out


def quantize(image, bits: int = 8) -> np.ndarray:
    """Float -> unsigned normalised integers as a GL implementation stores them.

    ``round_half_even(clamp(x, 0, 1) * (2^bits - 1))`` computed in float32, which is Mesa's
    ``_mesa_float_to_unorm``; uint8 for 8 bits, uint16 for 16. NaN is rejected.
    """
    if bits not in (8, 16):
        raise ValueError(f"bits: got {bits!r}; allowed: 8 or 16")
    x = np.asarray(image, dtype=np.float32)
    if np.isnan(x).any():
        raise ValueError("cannot quantise an image that contains NaN")
    top = np.float32(2**bits - 1)
    q = np.rint(np.clip(x, np.float32(0), np.float32(1)) * top)
    return q.astype(np.uint8 if bits == 8 else np.uint16)


# --------------------------------------------------------------------------------------
# writing


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _png16_bytes(q: np.ndarray) -> bytes:
    """A 16-bit RGBA PNG (filter None on every row) from a (H, W, 4) uint16 array."""
    h, w, c = q.shape
    rows = np.ascontiguousarray(q.astype(">u2")).view(np.uint8).reshape(h, w * c * 2)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()
    header = struct.pack(">IIBBBBB", w, h, 16, 6, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", header)
        + _png_chunk(b"IDAT", zlib.compress(raw, 6))
        + _png_chunk(b"IEND", b"")
    )


def write_image(path, image, srgb: bool | None = None, *, bit_depth: int = 8) -> None:
    """Write a linear ``(H, W, 4)`` float image, row 0 at the top, chosen by the extension.

    * ``.npy``: float32; ``.exr``: float32 RGBA through OpenEXR (ZIP compression), linear.
    * ``.png``: sRGB-encoded, then RGBA quantised by :func:`quantize` (``round(clamp(x, 0, 1)
      * 255)``), or to 16 bits with ``bit_depth=16``.
    * ``.jpg`` / ``.jpeg``: sRGB-encoded, quantised to 8 bits, RGB (JPEG has no alpha),
      quality 95.
    * ``srgb``: None follows the rule of the module docstring (PNG/JPEG encoded, EXR/npy
      linear); True encodes R, G, B with :func:`srgb_encode` whatever the format, False never
      (alpha is never encoded).

    Raises ``ValueError`` (before anything touches the disk) for an unknown extension, a wrong
    shape or an image with NaN; an OSError for an unwritable place. The file appears atomically:
    a failure at any point removes the temporary file and leaves no partial output (an existing
    file at ``path`` stays as it was).
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in WRITE_EXTENSIONS:
        raise ValueError(
            f"image file {path!r}: unsupported extension {ext or '(none)'!r}; "
            f"allowed: {', '.join(WRITE_EXTENSIONS)}"
        )
    if bit_depth not in (8, 16) or (bit_depth == 16 and ext != ".png"):
        raise ValueError(f"bit_depth: got {bit_depth!r}; allowed: 8, or 16 for .png")
    img = np.asarray(image)
    if img.dtype.kind not in "biuf":
        raise ValueError(f"image for {path!r}: dtype {img.dtype} is not real-valued")
    img = img.astype(np.float32)
    if img.ndim != 3 or img.shape[2] != 4 or img.shape[0] == 0 or img.shape[1] == 0:
        raise ValueError(f"image for {path!r}: shape {img.shape}; allowed: (H, W, 4) with H, W > 0")
    nan = np.isnan(img)
    if nan.any():
        where = tuple(int(i) for i in np.argwhere(nan)[0])
        raise ValueError(
            f"image for {path!r}: {int(nan.sum())} NaN value(s), the first at [row, col, channel] "
            f"= {list(where)}; nothing written"
        )
    if srgb_by_format(path, srgb):
        img = _encode_rgb(img)

    if ext in (".jpg", ".jpeg"):
        q = quantize(img, 8)[..., :3]

        def dump(f):
            from PIL import Image

            Image.fromarray(np.ascontiguousarray(q)).save(f, format="JPEG", quality=95)

    elif ext == ".png":
        q = quantize(img, bit_depth)

        def dump(f):
            if bit_depth == 16:
                f.write(_png16_bytes(q))
            else:
                from PIL import Image

                Image.fromarray(q).save(f, format="PNG")

    elif ext == ".exr":

        def dump(f):
            import OpenEXR

            header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
            OpenEXR.File(header, {"RGBA": np.ascontiguousarray(img)}).write(f)

    else:

        def dump(f):
            np.save(f, img, allow_pickle=False)

    atomic_write({path: dump})


# --------------------------------------------------------------------------------------
# reading


def _to_rgba(a: np.ndarray, path: str) -> np.ndarray:
    """(H,W), (H,W,1) grey, (H,W,2) grey+alpha, (H,W,3) RGB, (H,W,4) -> (H,W,4) float32."""
    a = np.asarray(a, dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4):
        raise ValueError(f"image file {path!r}: array shape {a.shape} is not (H, W[, 1|2|3|4])")
    h, w, c = a.shape
    if c == 4:
        return np.ascontiguousarray(a)
    out = np.ones((h, w, 4), np.float32)
    if c in (1, 2):
        out[..., :3] = a[..., :1]
        if c == 2:
            out[..., 3] = a[..., 1]
    else:
        out[..., :3] = a
    return out


def _paeth(a, b, c):
    p = a + b - c
    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
    return np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))


def _unfilter(data: np.ndarray, h: int, stride: int, bpp: int) -> np.ndarray:
    """Undo PNG row filters: (h, 1 + stride) filtered bytes -> (h, stride) uint8.

    Rows depend on the row above and the pixel to the left, so pixels are reconstructed one
    anti-diagonal (x + y = const) at a time, vectorised along it: about h + w numpy steps.
    """
    data = data.reshape(h, 1 + stride)
    ftype = data[:, 0].astype(np.int32)
    if ftype.max() > 4:
        raise ValueError(f"invalid PNG filter type {int(ftype.max())}")
    raw = data[:, 1:].astype(np.int32)
    if not ftype.any():
        return raw.astype(np.uint8)
    w = stride // bpp
    raw = raw.reshape(h, w, bpp)
    out = np.zeros((h + 1, w + 1, bpp), np.int32)  # zero row above and column to the left
    for d in range(h + w - 1):
        y = np.arange(max(0, d - w + 1), min(h - 1, d) + 1)
        x = d - y
        a, b, c = out[y + 1, x], out[y, x + 1], out[y, x]
        f = ftype[y][:, None]
        pred = np.select(
            [f == 1, f == 2, f == 3, f == 4],
            [a, b, (a + b) >> 1, _paeth(a, b, c)],
            default=0,
        )
        out[y + 1, x + 1] = (raw[y, x] + pred) & 0xFF
    return out[1:, 1:].reshape(h, stride).astype(np.uint8)


def _read_png16(path: str, blob: bytes) -> np.ndarray:
    """16-bit PNGs (Pillow reduces 16-bit RGB(A) and grey+alpha to 8 bits) -> (H,W,c) in [0,1]."""
    pos, idat, ihdr, trns = 8, [], None, None
    while pos + 8 <= len(blob):
        (length,) = struct.unpack(">I", blob[pos : pos + 4])
        kind = blob[pos + 4 : pos + 8]
        body = blob[pos + 8 : pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"tRNS":
            trns = body
        elif kind == b"IEND":
            break
    if ihdr is None or not idat:
        raise ValueError("truncated PNG")
    w, h, depth, ctype, _, _, interlace = ihdr
    channels = {0: 1, 2: 3, 4: 2, 6: 4}.get(ctype)
    if depth != 16 or channels is None:
        raise ValueError(f"unexpected 16-bit PNG colour type {ctype}")
    if interlace:
        raise ValueError("interlaced (Adam7) 16-bit PNGs are not supported")
    bpp = 2 * channels
    _check_pixels(w, h)
    size = h * (1 + w * bpp)
    data = np.frombuffer(zlib.decompressobj().decompress(b"".join(idat), size), np.uint8)  # at most size bytes
    if data.size < size:
        raise ValueError("truncated PNG image data")
    rows = _unfilter(data[: h * (1 + w * bpp)], h, w * bpp, bpp)
    px = rows.view(">u2").reshape(h, w, channels).astype(np.float32)
    if trns is not None and ctype in (0, 2) and len(trns) == 2 * channels:
        key = np.frombuffer(trns, ">u2").astype(np.float32)
        alpha = np.where(np.all(px == key, axis=-1), 0.0, 65535.0).astype(np.float32)
        px = np.concatenate([px, alpha[..., None]], axis=-1)
    return px / np.float32(65535)


def _check_pixels(width: int, height: int) -> None:
    """ValueError when a ``width`` x ``height`` image is over the pixel budget (before decoding)."""
    if width * height > limits.VIEWPORT_PIXELS:
        raise ValueError(f"{width}x{height} pixels; allowed: at most {limits.VIEWPORT_PIXELS} "
                         "(jaxlight.limits.VIEWPORT_PIXELS)")


def _read_pillow(blob: bytes) -> np.ndarray:
    from PIL import Image

    with Image.open(io.BytesIO(blob)) as im:
        _check_pixels(*im.size)  # the header's size, before the pixels are decoded
        im.load()
        mode = im.mode
        if mode in ("P", "PA") or ("transparency" in im.info and mode in ("L", "RGB", "I;16", "I")):
            im = im.convert("RGBA")  # palette and tRNS colour keys become alpha
            mode = "RGBA"
        elif mode == "1":
            im = im.convert("L")
            mode = "L"
        elif mode in ("CMYK", "YCbCr", "LAB", "HSV"):
            im = im.convert("RGB")
            mode = "RGB"
        a = np.asarray(im)
    if mode in ("L", "LA", "RGB", "RGBA"):
        return a.astype(np.float32) / np.float32(255)
    if mode.startswith("I;16"):
        return a.astype(np.float32) / np.float32(65535)
    if mode == "I":  # 32-bit integer grey: older Pillow's 16-bit PNG mode
        return a.astype(np.float32) / np.float32(65535 if a.max(initial=0) <= 65535 else 2**31 - 1)
    if mode == "F":
        return a.astype(np.float32)
    raise ValueError(f"Pillow mode {mode!r} is not supported")


def _read_exr(blob: bytes) -> np.ndarray:
    import OpenEXR

    header = OpenEXR.File(io.BytesIO(blob), header_only=True).header()
    lo, hi = (np.asarray(c, np.int64) for c in header["dataWindow"])
    _check_pixels(int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1))
    f = OpenEXR.File(io.BytesIO(blob), separate_channels=True)
    channels = f.channels(0)
    names = sorted(channels)

    def plane(name):
        ch = channels[name]
        if (ch.xSampling, ch.ySampling) != (1, 1):
            raise ValueError(f"channel {name!r} is subsampled ({ch.xSampling}x{ch.ySampling})")
        return np.asarray(ch.pixels, dtype=np.float32)

    if {"R", "G", "B"} <= set(names):
        planes = [plane("R"), plane("G"), plane("B")]
    elif "Y" in names:
        planes = [plane("Y")] * 3
    elif len(names) == 1 or (len(names) == 2 and "A" in names):
        only = next(n for n in names if n != "A")
        planes = [plane(only)] * 3
    else:
        raise ValueError(f"no R, G, B or Y channels; the file has {names}")
    alpha = plane("A") if "A" in names else np.ones_like(planes[0])
    return np.stack(planes + [alpha], axis=-1)


def _read_npy(blob: bytes) -> np.ndarray:
    f = io.BytesIO(blob)
    version = np.lib.format.read_magic(f)
    if version in ((1, 0), (2, 0)):  # the header's shape, before the data is read
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read(f)
        if dtype.kind == "f" and len(shape) >= 2:
            _check_pixels(int(shape[1]), int(shape[0]))
    f.seek(0)
    a = np.load(f, allow_pickle=False)
    if a.dtype.kind not in "f":
        raise ValueError(f"npy dtype {a.dtype}; allowed: a float array")
    return a


def existing_file(path, kind: str, extensions) -> tuple[str, str]:
    """(path, lower-case extension) of an existing ``kind`` file with an allowed extension;
    ValueError / FileNotFoundError naming the file otherwise."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in extensions:
        raise ValueError(
            f"{kind} file {path!r}: unsupported extension {ext or '(none)'!r}; allowed: {', '.join(extensions)}"
        )
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{kind} file {path!r} does not exist or is not a file")
    return path, ext


def read_image(path, srgb: bool | None = None) -> np.ndarray:
    """Read an image as linear ``(H, W, 4)`` float32, row 0 at the top.

    PNG and JPEG values are scaled to [0, 1] (8-bit by 255, 16-bit by 65535) and, by the rule
    of the module docstring (``srgb=None``), decoded with :func:`srgb_decode` (R, G, B, not
    alpha); grey is copied to R, G and B, and a missing alpha is 1. EXR channels R, G, B[, A]
    (or Y[, A]) of any pixel type and npy float arrays of shape (H, W) or (H, W, 1|2|3|4) are
    linear and returned as they are. ``srgb=True`` decodes any format, ``srgb=False`` none
    (a PNG's codes / 255). Raises ``FileNotFoundError`` for a missing file and ``ValueError``
    naming the file for an unsupported extension or content.
    """
    decode = srgb_by_format(path, srgb)
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in READ_EXTENSIONS:
        raise ValueError(
            f"image file {path!r}: unsupported extension {ext or '(none)'!r}; allowed: {', '.join(READ_EXTENSIONS)}"
        )
    try:
        blob = read_regular_file(path, limits.IMAGE_FILE_BYTES, what=f"image file {path!r}")
    except FileNotFoundError:
        raise FileNotFoundError(f"image file {path!r} does not exist") from None
    try:
        if ext == ".npy":
            a = _read_npy(blob)
        elif ext == ".exr":
            a = _read_exr(blob)
        elif ext == ".png" and blob[:8] == b"\x89PNG\r\n\x1a\n" and len(blob) > 33 and blob[24] == 16:
            a = _read_png16(path, blob)  # IHDR's bit depth is byte 24 of the file
        else:
            a = _read_pillow(blob)
    except Exception as e:  # OpenEXR raises RuntimeError, Pillow UnidentifiedImageError, ...
        raise ValueError(f"image file {path!r}: cannot be read: {e}") from e
    img = _to_rgba(a, path)
    return _decode_rgb(img) if decode else img


def for_display(image) -> np.ndarray:
    """A linear image ready to be shown as it is (matplotlib's ``imshow``, a notebook):
    R, G, B clamped to [0, 1] and sRGB-encoded, alpha clamped; float32, same shape
    ``(H, W, 3|4)``."""
    img = np.clip(np.asarray(image, dtype=np.float32), 0.0, 1.0)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"for_display: image shape {img.shape}; allowed: (H, W, 3) or (H, W, 4)")
    out = img.copy()
    out[..., :3] = srgb_encode(img[..., :3])
    return out
