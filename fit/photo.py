"""Targets from image files: photographs (PNG, JPEG), linear renders (EXR, npy) and masks.

    target = load_target("photo.png", width=64, height=64)            # sRGB PNG -> linear
    target = load_target("render.exr", 64, 64, mask="matte.png")      # linear EXR, separate mask
    view = fit.View(scene, target.image, mask=target.fit_mask())      # saturated pixels left out

A :class:`Target` holds the image as linear float32 RGBA ``(H, W, 4)``, row 0 at the top (the
order of :func:`jaxlight.render`'s framebuffer), and three ``(H, W)`` boolean planes:

* ``mask``: the pixels to fit. From the file's alpha channel when it has one that is not
  all-opaque (inside where alpha > 0), from a separate mask image (inside where any of R, G,
  B is nonzero and its alpha, if any, is nonzero), both ANDed when both are given; all True
  otherwise. Pixels whose colour is not finite (NaN or infinite in an EXR or npy) are removed
  from the mask and their colour is set to 0, so that ``mask * (render - target)`` stays
  finite.
* ``saturated``: a pixel with any of R, G, B at the file's largest code (255 in 8 bits,
  65535 in 16) — clipped by the camera, so its true value is unknown (>= 1). Always False
  for EXR and npy (linear floats have no ceiling). :meth:`Target.fit_mask` is ``mask &
  ~saturated``.
* The transfer curve: ``srgb=None`` decides by format, the rule of :mod:`jaxlight.io` (PNG
  and JPEG hold sRGB-encoded values and are decoded with :func:`jaxlight.io.srgb_decode`;
  EXR and npy are linear); ``srgb=True`` / ``False`` overrides that for any format. Alpha is
  never decoded.

Every error (missing or unreadable file, a size that is not the viewport's, a bad mask)
raises :class:`TargetError` (a ``ValueError``) or ``FileNotFoundError`` naming the file.
"""

from __future__ import annotations

import os

import equinox as eqx
import numpy as np
from jaxtyping import Bool, Float

from jaxlight import io as jio

__all__ = ["Target", "TargetError", "load_target", "read_mask", "side_by_side", "TARGET_EXTENSIONS", "SRGB_EXTENSIONS"]

TARGET_EXTENSIONS = jio.READ_EXTENSIONS
# integer formats: sRGB-encoded by convention, and clipped at their largest code
SRGB_EXTENSIONS = jio.SRGB_EXTENSIONS


class TargetError(ValueError):
    """A target or mask file that cannot be used: names the file, the problem and what is allowed."""


class Target(eqx.Module):
    """A target image, ready for :class:`fit.View`.

    ``image``: linear RGBA, float32, row 0 at the top (alpha as in the file, 1 where it has
    none). ``mask``: pixels to fit. ``saturated``: pixels clipped by an integer format.
    ``path``, ``srgb`` (whether the sRGB curve was decoded) and ``alpha_mask`` (whether the
    file's alpha channel contributed to the mask) describe where it came from; ``nonfinite``
    counts the pixels removed from the mask because their colour was NaN or infinite.
    """

    image: Float[np.ndarray, "H W 4"]
    mask: Bool[np.ndarray, "H W"]
    saturated: Bool[np.ndarray, "H W"]
    path: str = eqx.field(static=True, default="")
    srgb: bool = eqx.field(static=True, default=False)
    alpha_mask: bool = eqx.field(static=True, default=False)
    nonfinite: int = eqx.field(static=True, default=0)

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    def fit_mask(self, exclude_saturated: bool = True) -> Bool[np.ndarray, "H W"]:
        """The pixels a fit should use: ``mask``, less the saturated ones unless asked to keep them."""
        return self.mask & ~self.saturated if exclude_saturated else self.mask


def _check_size(value, what: str) -> int:
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)) and value >= 1:
        return int(value)
    raise TargetError(f"{what} = {value!r} is not allowed; allowed: an integer >= 1")


def _read(path, kind: str, srgb: bool) -> np.ndarray:
    """``jaxlight.io.read_image`` with the error messages naming the file as a ``kind`` file."""
    try:
        return jio.read_image(path, srgb=srgb)
    except FileNotFoundError:
        raise FileNotFoundError(f"{kind} file {os.fspath(path)!r} does not exist or is not a file") from None
    except ValueError as e:
        message = str(e).replace("image file", f"{kind} file", 1)
        raise TargetError(message) from None
    except OSError as e:  # a folder without permission and the like
        raise TargetError(f"{kind} file {os.fspath(path)!r}: cannot be read: {e.strerror or e}") from None


def _check_shape(image: np.ndarray, path, kind: str, width: int, height: int) -> None:
    h, w = image.shape[:2]
    if (w, h) != (width, height):
        raise TargetError(
            f"{kind} file {os.fspath(path)!r} is {w}x{h} pixels (width x height) but the viewport is "
            f"{width}x{height}; allowed: an image of exactly the viewport's size (resize the image, or "
            f"set the scene's viewport to [{w}, {h}])"
        )


def read_mask(path, width: int, height: int) -> Bool[np.ndarray, "H W"]:
    """A mask image (any format :func:`jaxlight.io.read_image` reads) as ``(H, W)`` bool, row 0
    at the top: inside where any of R, G, B is nonzero and alpha (1 when the file has none) is
    nonzero. No transfer curve is applied (it maps 0 to 0)."""
    width, height = _check_size(width, "width"), _check_size(height, "height")
    m = _read(path, "mask", srgb=False)
    _check_shape(m, path, "mask", width, height)
    if not np.isfinite(m).all():
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(m))[0][:2])
        raise TargetError(
            f"mask file {os.fspath(path)!r}: {int((~np.isfinite(m)).any(-1).sum())} pixel(s) are NaN or "
            f"infinite, the first at [row, col] = {list(bad)}; allowed: finite values (0 = outside)"
        )
    return (m[..., :3] != 0).any(axis=-1) & (m[..., 3] != 0)


def load_target(path, width: int, height: int, srgb: bool | None = None, mask=None) -> Target:
    """Read a target image for a ``width`` x ``height`` viewport (see the module docstring).

    ``srgb``: None (by format: PNG/JPEG decoded, EXR/npy linear), True (decode) or False
    (the file already holds linear values). ``mask``: None, a mask image's path, or an
    ``(H, W)`` boolean-like array; it is ANDed with the mask from the file's alpha channel.
    """
    width, height = _check_size(width, "width"), _check_size(height, "height")
    path_s = os.fspath(path)
    ext = os.path.splitext(path_s)[1].lower()
    if srgb is not None and not isinstance(srgb, (bool, np.bool_)):
        raise TargetError(f"srgb = {srgb!r} is not allowed; allowed: None (by format), True or False")
    decode = jio.srgb_by_format(path_s, srgb)

    raw = _read(path_s, "target", srgb=False)
    _check_shape(raw, path_s, "target", width, height)
    rgb_raw = raw[..., :3]
    # the largest code of an integer format reads back as exactly 1.0 (255/255, 65535/65535)
    saturated = (rgb_raw >= 1.0).any(axis=-1) if ext in SRGB_EXTENSIONS else np.zeros((height, width), bool)

    image = raw.copy()
    if decode:
        image[..., :3] = jio.srgb_decode(rgb_raw)
    finite = np.isfinite(image).all(axis=-1)
    nonfinite = int((~finite).sum())
    if nonfinite:
        image[~finite] = 0.0

    alpha = raw[..., 3]
    alpha_mask = bool(np.isfinite(alpha).all() and (alpha != 1.0).any())
    inside = alpha > 0 if alpha_mask else np.ones((height, width), bool)
    if mask is not None:
        if isinstance(mask, (str, os.PathLike)):
            inside = inside & read_mask(mask, width, height)
        else:
            m = np.asarray(mask)
            if m.shape != (height, width):
                raise TargetError(
                    f"mask: shape {m.shape}; allowed: (height, width) = ({height}, {width}), the viewport's"
                )
            if m.dtype.kind not in "biuf" or (m.dtype.kind == "f" and not np.isfinite(m).all()):
                raise TargetError(f"mask: dtype {m.dtype} with non-finite or non-numeric values; allowed: booleans")
            inside = inside & (m != 0)
    inside = inside & finite
    return Target(
        image=np.ascontiguousarray(image, np.float32),
        mask=np.ascontiguousarray(inside, bool),
        saturated=np.ascontiguousarray(saturated & finite, bool),
        path=path_s,
        srgb=decode,
        alpha_mask=alpha_mask,
        nonfinite=nonfinite,
    )


def side_by_side(
    target: Float[np.ndarray, "H W C"],
    fitted: Float[np.ndarray, "H W C"],
    mask: Bool[np.ndarray, "H W"] | None = None,
    *,
    gap: int = 2,
    scale: float | None = None,
) -> tuple[Float[np.ndarray, "H W3 4"], float]:
    """One row of three panels: target | fit | scale x |target - fit|, a linear image like
    every image in jaxlight (:func:`jaxlight.io.write_image` sRGB-encodes it into a PNG).

    The target and the fit panels are the linear values clamped to [0, 1] (so the PNG shows
    them as a viewer shows the photographs); the difference panel is made so that the
    *encoded* file's grey levels read as the error times ``scale``: ``srgb_decode(scale *
    |target - fit|)`` on R, G, B, zero outside ``mask``. ``scale`` None makes the largest
    masked difference white (1 when there is none). Panels are separated by ``gap`` white
    columns; alpha is 1. Returns the image ``(H, 3 W + 2 gap, 4)`` and the scale used.
    """
    t = np.asarray(target, np.float64)[..., :3]
    f = np.asarray(fitted, np.float64)[..., :3]
    if t.shape != f.shape or t.ndim != 3:
        raise ValueError(f"side_by_side: target {t.shape} and fit {f.shape} must be the same (H, W, 3|4)")
    h, w = t.shape[:2]
    inside = np.ones((h, w), bool) if mask is None else np.asarray(mask, bool)
    diff = np.where(inside[..., None], np.abs(t - f), 0.0)
    diff = np.where(np.isfinite(diff), diff, 0.0)
    if scale is None:
        top = float(diff.max(initial=0.0))
        scale = 1.0 / top if top > 0 else 1.0
    panels = [np.clip(np.nan_to_num(t), 0, 1), np.clip(np.nan_to_num(f), 0, 1),
              jio.srgb_decode(np.clip(diff * scale, 0, 1))]
    sep = np.ones((h, gap, 3))
    row = np.concatenate([panels[0], sep, panels[1], sep, panels[2]], axis=1)
    out = np.ones(row.shape[:2] + (4,), np.float32)
    out[..., :3] = row
    return out, float(scale)
