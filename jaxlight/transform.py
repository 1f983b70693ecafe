"""The transform stage: object space to eye, clip and window coordinates (OpenGL 2.1 §2.11).

Matrices are 4x4, row-major as written in math, acting on column vectors:
``p_eye = modelview @ p_object``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import safe


def homogeneous(positions: Float[Array, "N 3"] | Float[Array, "N 4"]) -> Float[Array, "N 4"]:
    """Append w = 1 to N x 3 positions; N x 4 positions pass through."""
    if positions.shape[-1] == 4:
        return positions
    ones = jnp.ones(positions.shape[:-1] + (1,), positions.dtype)
    return jnp.concatenate([positions, ones], axis=-1)


def eye_positions(modelview: Float[Array, "4 4"], positions) -> Float[Array, "N 3"]:
    """V = (M p).xyz / (M p).w, the eye-space vertex the lighting equation uses."""
    p = homogeneous(positions)
    eye = p @ modelview.T
    return eye[..., :3] / eye[..., 3:]


def normal_matrix(modelview: Float[Array, "4 4"]) -> Float[Array, "3 3"]:
    """The inverse transpose of the upper-left 3x3 of M: n_eye = N n (GL 2.1 eq. 2.1)."""
    return jnp.linalg.inv(modelview[:3, :3]).T


def rescale_factor(modelview: Float[Array, "4 4"]):
    """GL_RESCALE_NORMAL's f = 1 / sqrt(m31² + m32² + m33²), m = rows of (M₃ₓ₃)⁻¹.

    For M = s R (R a rotation) this is s, which undoes the 1/s that the normal matrix
    introduces.
    """
    inv = jnp.linalg.inv(modelview[:3, :3])
    return 1 / jnp.sqrt(jnp.sum(inv[2] ** 2))


def eye_normals(
    modelview: Float[Array, "4 4"],
    normals: Float[Array, "N 3"],
    *,
    normalize: bool = False,
    rescale_normal: bool = False,
) -> Float[Array, "N 3"]:
    """n_eye = N n; then GL_NORMALIZE normalises (a zero normal stays zero), else
    GL_RESCALE_NORMAL multiplies by :func:`rescale_factor`, else n_eye is used as it is."""
    n = normals @ normal_matrix(modelview).T
    if normalize:
        x, y, z = safe.normalize_robust((n[..., 0], n[..., 1], n[..., 2]))
        return jnp.stack([x, y, z], axis=-1)
    if rescale_normal:
        return n * rescale_factor(modelview)
    return n


def clip_positions(
    projection: Float[Array, "4 4"], modelview: Float[Array, "4 4"], positions
) -> Float[Array, "N 4"]:
    """Clip coordinates P M p."""
    return homogeneous(positions) @ (projection @ modelview).T


def window_coordinates(clip: Float[Array, "N 4"], width: int, height: int) -> Float[Array, "N 3"]:
    """The viewport transform of normalised device coordinates (glViewport(0, 0, w, h),
    glDepthRange(0, 1)): x_w = (x_ndc + 1) w / 2, y_w = (y_ndc + 1) h / 2, z_w = (z_ndc + 1) / 2.
    Window y points up (row 0 of an image is y_w = h - 1/2)."""
    ndc = clip[..., :3] / clip[..., 3:]
    return jnp.stack(
        [(ndc[..., 0] + 1) * (width / 2), (ndc[..., 1] + 1) * (height / 2), (ndc[..., 2] + 1) / 2],
        axis=-1,
    )


def _host_or_traced(*xs):
    """NumPy float64 for concrete inputs (a camera is built once, on the host, exactly and
    without compiling anything); jax.numpy when an input is traced (differentiable)."""
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(xs)):
        return jnp, jnp.result_type(float)
    return np, np.float64


def look_at(eye, center, up) -> Float[Array, "4 4"]:
    """gluLookAt's view matrix: rows s, u, -f (f = normalize(center - eye), s = normalize(f x
    up), u = s x f) and translation -R eye. NumPy float64 for concrete inputs, a JAX array
    when an input is traced."""
    xp, dtype = _host_or_traced(eye, center, up)
    eye, center, up = (xp.asarray(v, dtype=dtype) for v in (eye, center, up))
    f = center - eye
    f = f / xp.linalg.norm(f)
    s = xp.cross(f, up)
    s = s / xp.linalg.norm(s)
    u = xp.cross(s, f)
    rot = xp.stack([s, u, -f])
    top = xp.concatenate([rot, (-(rot @ eye))[:, None]], axis=1)
    return xp.concatenate([top, xp.asarray([[0.0, 0.0, 0.0, 1.0]], dtype)], axis=0)


def _matrix_from_rows(xp, dtype, rows):
    return xp.stack([xp.stack([xp.asarray(x, dtype) for x in row]) for row in rows])


def perspective(fovy_degrees, aspect, near, far) -> Float[Array, "4 4"]:
    """gluPerspective's projection matrix (f = cot(fovy / 2)); NumPy float64 for concrete
    inputs, a JAX array when an input is traced."""
    xp, dtype = _host_or_traced(fovy_degrees, aspect, near, far)
    f = 1 / xp.tan(xp.deg2rad(xp.asarray(fovy_degrees, dtype)) / 2)
    z = 0 * f
    return _matrix_from_rows(xp, dtype, [[f / aspect, z, z, z], [z, f, z, z],
                                         [z, z, (far + near) / (near - far), 2 * far * near / (near - far)],
                                         [z, z, z - 1, z]])


def ortho(left, right, bottom, top, near, far) -> Float[Array, "4 4"]:
    """glOrtho's projection matrix; NumPy float64 for concrete inputs, a JAX array when an
    input is traced."""
    xp, dtype = _host_or_traced(left, right, bottom, top, near, far)
    z = xp.asarray(0.0, dtype)
    return _matrix_from_rows(xp, dtype, [
        [2 / (right - left), z, z, -(right + left) / (right - left)],
        [z, 2 / (top - bottom), z, -(top + bottom) / (top - bottom)],
        [z, z, -2 / (far - near), -(far + near) / (far - near)],
        [z, z, z, z + 1]])
