"""One photograph's camera: pinhole intrinsics and pose, as OpenGL's two matrices.

Conventions (those of COLMAP, nerfstudio and instant-ngp): the image's x axis points right
and y down, pixel (row i, column j) has its centre at ``(u, v) = (j + 1/2, i + 1/2)``, and
the principal point ``(cx, cy)`` is in those coordinates (``cx = w / 2`` is centred). A
point at OpenCV camera coordinates ``(x, y, z)`` (x right, y down, z forward) lands at

    u = fx x / z + cx,        v = fy y / z + cy.

OpenGL's eye space has y up and looks down -z, so ``eye = diag(1, -1, -1) x_opencv``; the
view matrix (world -> eye) of a COLMAP pose ``x_cv = R X + t`` is ``diag(1, -1, -1, 1) [R
t; 0 1]``, and that of a NeRF ``transform_matrix`` (camera-to-world in OpenGL axes) is its
inverse. The projection that maps eye space to clip space so that the viewport transform
(``x_w = (x_ndc + 1) w / 2``, window y up, row 0 of the image at ``y_w = h - 1/2``) gives
exactly ``x_w = u`` and ``y_w = h - v`` is

    [[2 fx / w,  0,         1 - 2 cx / w,       0              ],
     [0,         2 fy / h,  2 cy / h - 1,       0              ],
     [0,         0,         (f + n) / (n - f),  2 f n / (n - f)],
     [0,         0,         -1,                 0              ]]

(an off-centre principal point is exact: it is the third column, as in ``glFrustum`` with
``l != -r``). ``near``/``far`` (n, f) are derived from the mesh (:func:`clip_planes`) unless
given.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from jaxtyping import Float

from ..errors import FitError

__all__ = ["Intrinsics", "ViewSpec", "ViewsError", "projection_matrix", "clip_planes", "OPENCV_TO_OPENGL",
           "check_rotation"]

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])  # x_eye = OPENCV_TO_OPENGL @ x_opencv (and back)
NEAR_FRACTION = 0.5  # near = this x the nearest vertex depth ...
FAR_FRACTION = 2.0  # ... far = this x the farthest; depth resolution is float32 z_w either way
MIN_NEAR = 1e-4  # near >= this x far where the mesh reaches behind the camera


class ViewsError(FitError):
    """A views file (transforms.json, a COLMAP model) that cannot be used: names the file, the
    field, the value and what is allowed."""


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (see the module docstring for the conventions)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


@dataclasses.dataclass(frozen=True, eq=False)
class ViewSpec:
    """One view of a capture as a views file describes it.

    ``view_matrix``: world -> OpenGL eye space (4x4, float64, rigid). ``image``: the path of
    its photograph; ``mask``: a mask image's path or None. ``intrinsics`` is None until the
    image size is known for a transforms.json without ``w``/``h`` (then ``pending`` holds its
    raw fields and :meth:`resolved` completes it). ``source`` names where it was read
    (``"transforms.json: frames[3]"``), for error messages.
    """

    name: str
    image: str
    view_matrix: Float[np.ndarray, "4 4"]
    intrinsics: Intrinsics | None
    source: str
    mask: str | None = None
    pending: dict | None = None

    def resolved(self, width: int, height: int) -> "ViewSpec":
        """This view with its intrinsics completed from the image size (a no-op when known)."""
        if self.intrinsics is not None:
            return self
        from .nerf import intrinsics_from_fields

        return dataclasses.replace(self, intrinsics=intrinsics_from_fields(self.pending, width, height, self.source),
                                   pending=None)

    @property
    def camera_to_world(self) -> Float[np.ndarray, "4 4"]:
        """The inverse of the view matrix (OpenGL axes)."""
        return np.linalg.inv(self.view_matrix)

    def gl_camera(self, near: float, far: float):
        """The :class:`jaxlight.Camera` (modelview = the view matrix, projection from the
        intrinsics, viewport ``width x height``)."""
        import jaxlight

        k = self.intrinsics
        if k is None:
            raise ValueError(f"{self.source}: the image size is not known yet (call resolved(w, h) first)")
        return jaxlight.Camera(modelview=self.view_matrix, projection=projection_matrix(k, near, far),
                               width=k.width, height=k.height)


def projection_matrix(k: Intrinsics, near: float, far: float) -> Float[np.ndarray, "4 4"]:
    """OpenGL projection (float64) of pinhole intrinsics ``k`` (module docstring)."""
    if not (np.isfinite(near) and np.isfinite(far) and 0 < near < far):
        raise ValueError(f"near = {near!r}, far = {far!r}: allowed: 0 < near < far, finite")
    w, h, n, f = float(k.width), float(k.height), float(near), float(far)
    return np.array([
        [2 * k.fx / w, 0.0, 1 - 2 * k.cx / w, 0.0],
        [0.0, 2 * k.fy / h, 2 * k.cy / h - 1, 0.0],
        [0.0, 0.0, (f + n) / (n - f), 2 * f * n / (n - f)],
        [0.0, 0.0, -1.0, 0.0],
    ])


def clip_planes(view_matrix: Float[np.ndarray, "4 4"], positions: Float[np.ndarray, "N 3"]) -> tuple[float, float]:
    """(near, far) that hold the whole mesh for one view: ``NEAR_FRACTION`` x the nearest
    vertex depth ``-z_eye`` and ``FAR_FRACTION`` x the farthest; where vertices lie behind
    the camera, near = ``MIN_NEAR`` x far (the rasterizer clips the rest, as OpenGL does).
    A mesh entirely behind the camera is an error (the view cannot see it)."""
    p = np.asarray(positions, np.float64)[:, :3]
    depth = -(p @ view_matrix[:3, :3].T + view_matrix[:3, 3])[:, 2]
    top = float(depth.max())
    if not top > 0:
        raise ValueError("the whole mesh lies behind the camera")
    far = FAR_FRACTION * top
    low = float(depth.min())
    near = NEAR_FRACTION * low if low > 0 else MIN_NEAR * far
    return max(near, MIN_NEAR * far), far


def check_rotation(r: np.ndarray, where: str, what: str) -> None:
    """A :class:`ViewsError` naming ``where`` unless ``r`` (3x3) is a rotation (orthonormal to 1e-4,
    determinant +1): poses with scale, shear or a mirror are not cameras."""
    err = np.abs(r @ r.T - np.eye(3)).max()
    det = float(np.linalg.det(r))
    if not (err <= 1e-4 and abs(det - 1) <= 1e-4):
        raise ViewsError(f"{where} = {np.round(r, 6).tolist()}: {what} is not a rotation (|R R^T - I| = {err:.3g}, "
                         f"det = {det:.6g}); allowed: a rigid pose (orthonormal rotation, det +1, no scale)")
