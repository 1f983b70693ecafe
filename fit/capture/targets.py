"""The photographs of a capture: linear RGB and a per-pixel weight, one per view.

Each view's image is read with :func:`fit.photo.load_target` (PNG and JPEG sRGB-decoded,
EXR linear, unless ``srgb`` says otherwise) at exactly the views file's ``w x h`` (another
size is an error, never a resize). The weight of a pixel is

    w = alpha * [inside the mask] * [not saturated]

with ``alpha`` the file's alpha channel where it has one that is not all opaque (an RGBA
photo's alpha is its mask: 0 outside, the coverage of the object on its edge), 1 otherwise;
the mask is the views file's ``mask_path`` or the file of the same name in ``masks``
(``IMAGE.png``, ``IMAGE.<ext>`` or COLMAP's ``IMAGE.jpg.png``; nonzero = inside), ANDed with
the alpha; saturated pixels (an 8/16-bit file's largest code in some channel: the true value
is unknown) are left out.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
from jaxtyping import Float

from jaxlight import io as jio

from ..photo import TargetError, load_target
from ..views import ViewSpec, ViewsError
from ..views.nerf import IMAGE_EXTENSIONS

__all__ = ["Photo", "load_photos", "find_mask"]


@dataclasses.dataclass(frozen=True, eq=False)
class Photo:
    """One view's target: ``image`` (H, W, 3) linear float32, ``weight`` (H, W) float32 in
    [0, 1], the file it came from and a one-line description."""

    image: Float[np.ndarray, "H W 3"]
    weight: Float[np.ndarray, "H W"]
    path: str
    info: str


def find_mask(masks: str, image: str) -> str:
    """The mask file for ``image`` in the folder ``masks`` (module docstring)."""
    base = os.path.basename(image)
    stem = os.path.splitext(base)[0]
    tried = [os.path.join(masks, base + ".png")] + [os.path.join(masks, stem + e) for e in IMAGE_EXTENSIONS]
    for cand in dict.fromkeys(tried):
        if os.path.isfile(cand):
            return cand
    raise ViewsError(f"--masks {masks}: no mask for {base} (tried {', '.join(dict.fromkeys(tried))}); allowed: one "
                     "mask image per photo, named like it")


def _size(path: str) -> tuple[int, int]:
    try:
        h, w = jio.read_image(path).shape[:2]
    except FileNotFoundError:
        raise ViewsError(f"image file {path!r} does not exist") from None
    except ValueError as e:
        raise ViewsError(str(e)) from None
    return w, h


def load_photos(views: list[ViewSpec], masks: str | None = None, srgb: bool | None = None,
                exclude_saturated: bool = True) -> tuple[list[ViewSpec], list[Photo]]:
    """(views with their intrinsics resolved, photos): each view's photograph and weight
    (``exclude_saturated=False`` keeps the saturated pixels)."""
    if masks is not None and not os.path.isdir(masks):
        raise ViewsError(f"--masks {masks}: not a folder; allowed: a folder of mask images named like the photos")
    out_views, photos = [], []
    for v in views:
        if v.intrinsics is None:
            v = v.resolved(*_size(v.image))
        k = v.intrinsics
        mask = v.mask if v.mask is not None else (find_mask(masks, v.image) if masks is not None else None)
        try:
            t = load_target(v.image, k.width, k.height, srgb=srgb, mask=mask)
        except TargetError as e:
            raise TargetError(f"{v.source}: {e}") from None
        alpha = np.clip(t.image[..., 3], 0.0, 1.0) if t.alpha_mask else np.ones(t.mask.shape, np.float32)
        weight = np.where(t.fit_mask(exclude_saturated), alpha, 0.0).astype(np.float32)
        inside = int((weight > 0).sum())
        if inside == 0:
            raise ViewsError(f"{v.source}: the photo {v.image} has no pixel to fit (every pixel is masked out or "
                             "saturated); allowed: a photo that shows the object")
        info = (f"{k.width}x{k.height}, {'sRGB-decoded' if t.srgb else 'linear'}, {inside} pixels to fit"
                + (" (alpha as weight)" if t.alpha_mask else "") + (f", mask {mask}" if mask else "")
                + (f", {int((t.saturated & t.mask).sum())} saturated left out" if (t.saturated & t.mask).any() else ""))
        out_views.append(v)
        photos.append(Photo(np.ascontiguousarray(t.image[..., :3]), weight, v.image, info))
    return out_views, photos
