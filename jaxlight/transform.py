"""The transform stage: object space to eye, clip and window coordinates (OpenGL 2.1 §2.11).

Matrices are 4x4, row-major as written in math, acting on column vectors:
``p_eye = modelview @ p_object``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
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


@jax.jit  # one small program instead of a compile per eager operation
def look_at(eye, center, up) -> Float[Array, "4 4"]:
    """gluLookAt's view matrix."""
    eye, center, up = (jnp.asarray(v, dtype=jnp.result_type(float)) for v in (eye, center, up))
    f = center - eye
    f = f / jnp.linalg.norm(f)
    s = jnp.cross(f, up)
    s = s / jnp.linalg.norm(s)
    u = jnp.cross(s, f)
    rot = jnp.stack([s, u, -f])
    m = jnp.eye(4, dtype=rot.dtype)
    m = m.at[:3, :3].set(rot)
    return m.at[:3, 3].set(-rot @ eye)


def perspective(fovy_degrees, aspect, near, far) -> Float[Array, "4 4"]:
    """gluPerspective's projection matrix."""
    f = 1 / jnp.tan(jnp.deg2rad(jnp.asarray(fovy_degrees, dtype=jnp.result_type(float))) / 2)
    m = jnp.zeros((4, 4), dtype=f.dtype)
    m = m.at[0, 0].set(f / aspect).at[1, 1].set(f)
    m = m.at[2, 2].set((far + near) / (near - far)).at[2, 3].set(2 * far * near / (near - far))
    return m.at[3, 2].set(-1.0)


def ortho(left, right, bottom, top, near, far) -> Float[Array, "4 4"]:
    """glOrtho's projection matrix."""
    m = jnp.zeros((4, 4), dtype=jnp.result_type(float))
    m = m.at[0, 0].set(2 / (right - left)).at[1, 1].set(2 / (top - bottom)).at[2, 2].set(-2 / (far - near))
    m = m.at[0, 3].set(-(right + left) / (right - left)).at[1, 3].set(-(top + bottom) / (top - bottom))
    return m.at[2, 3].set(-(far + near) / (far - near)).at[3, 3].set(1.0)
