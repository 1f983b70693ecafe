"""Numerics with finite values and finite gradients everywhere.

The lighting equation has three singular points: ``pow(0, s)`` (a surface facing away from the
half vector, shininess or spot exponent 0), normalising a zero vector (a light exactly at a
vertex, a zero-length normal) and ``1 / 0`` (attenuation with every coefficient 0 at d = 0).
Each function here gives OpenGL's value where OpenGL defines one and a documented finite
value where it does not, and derivatives that are finite in forward mode (JVP, which
optimistix uses to build Jacobians) and reverse mode alike.

Vectors are *structure of arrays*: a tuple ``(x, y, z)`` of same-shaped arrays (or scalars).
XLA:CPU vectorises elementwise code over flat component arrays far better than over
``(N, 3)`` arrays (see PERF_NOTES.md), and the equation reads the same either way.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Vec3 = tuple  # (x, y, z): three arrays of one shape, or three scalars


def dot(a: Vec3, b: Vec3):
    """a · b = a_x b_x + a_y b_y + a_z b_z."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def neg(a: Vec3) -> Vec3:
    return (-a[0], -a[1], -a[2])


def scale(a: Vec3, s) -> Vec3:
    return (a[0] * s, a[1] * s, a[2] * s)


def length(v: Vec3):
    """|v|, with |0| = 0 and gradient 0 there (instead of sqrt's infinite slope)."""
    n2 = dot(v, v)
    ok = n2 > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1)), 0)


def normalize(v: Vec3) -> Vec3:
    """v / |v|; the zero vector stays zero, with gradient 0 (not NaN).

    Used for VP (vertex to light), the half vector and the eye vector. For vectors whose
    squared length over- or underflows use :func:`normalize_robust`.
    """
    return normalize_with_length(v)[0]


def normalize_with_length(v: Vec3) -> tuple[Vec3, object]:
    """(v / |v|, |v|) from one square root; both 0 (with gradient 0) for v = 0."""
    n2 = dot(v, v)
    ok = n2 > 0
    d = jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1)), 0)
    inv = jnp.where(ok, 1 / jnp.where(ok, d, 1), 0)  # 1/sqrt: XLA:CPU's rsqrt is slower
    return scale(v, inv), d


@jax.custom_jvp
def normalize_robust(v: Vec3) -> Vec3:
    """v / |v| that also works for tiny and huge v (GL_NORMALIZE on any normal).

    Divides by the largest component first, so |v|² can neither underflow to 0 nor overflow
    to inf; the zero vector stays zero. The derivative (I - n̂ n̂ᵀ) / |v| is computed the same
    scaled way, so it is finite wherever 1/|v| is. (XLA:CPU flushes denormals to zero: a
    denormal normal is a zero normal there.)
    """
    n, _ = _normalize_robust(v)
    return n


def _normalize_robust(v: Vec3):
    m = jnp.maximum(jnp.maximum(jnp.abs(v[0]), jnp.abs(v[1])), jnp.abs(v[2]))
    ok = m > 0
    inv_m = jnp.where(ok, 1 / jnp.where(ok, m, 1), 0)
    u = scale(v, inv_m)
    u2 = dot(u, u)
    inv_u = jnp.where(ok, 1 / jnp.sqrt(jnp.where(ok, u2, 1)), 0)
    return scale(u, inv_u), inv_m * inv_u  # n̂, 1/|v|


@normalize_robust.defjvp
def _normalize_robust_jvp(primals, tangents):
    (v,), (dv,) = primals, tangents
    n, inv_len = _normalize_robust(v)
    along = dot(n, dv)
    return n, tuple((dv[c] - n[c] * along) * inv_len for c in range(3))


def clamp01(x):
    """x clamped to [0, 1] (GL's colour clamp). The derivative is 1 on the closed interval
    [0, 1] and 0 outside: a colour exactly at 0 or 1 still passes its gradient (jnp.clip
    would halve it there, and its derivative costs a divide per element on XLA:CPU)."""
    return jnp.where(x < 0, 0, jnp.where(x > 1, 1, x)).astype(jnp.result_type(x))


@jax.custom_jvp
def pow0(x, s):
    """x ** s for x >= 0 and s >= 0, with 0 ** 0 = 1 (as Mesa's shortcut and IEEE pow do).

    Derivatives, at the points where pow has none or an infinite one:
      d/dx at x = 0: 1 if s == 1, else 0 (for 0 < s < 1 the one-sided slope is +inf; the
        ``max(·, 0)`` that feeds this function has a kink there anyway);
      d/ds at x = 0: 0 (x^s log x -> 0 as x -> 0+ for s > 0).
    Elsewhere they are the exact s x^(s-1) and x^s log x, kept finite for denormal x; value
    and derivatives are capped at the float maximum where x > 1 would overflow.
    """
    # exp(s log x) rather than jnp.power: XLA:CPU vectorises exp and log, not pow.
    # Capped at the float maximum: x > 1 (a non-unit normal without NORMALIZE, legal GL) can
    # overflow, and an inf would make the derivatives NaN downstream of the colour clamp.
    pos = x > 0
    big = jnp.finfo(jnp.result_type(x, s, float)).max
    y = jnp.minimum(jnp.exp(s * jnp.log(jnp.where(pos, x, 1))), big)
    return jnp.where(pos, y, jnp.where(s == 0, 1.0, 0.0))


@pow0.defjvp
def _pow0_jvp(primals, tangents):
    x, s = primals
    dx, ds = tangents
    y = pow0(x, s)
    pos = x > 0
    x_safe = jnp.where(pos, x, 1)
    big = jnp.finfo(jnp.result_type(y)).max
    dydx = jnp.where(pos, jnp.minimum(s * (y / x_safe), big), jnp.where(s == 1, 1, 0))
    dyds = jnp.where(pos, jnp.clip(y * jnp.log(x_safe), -big, big), 0)
    return y, dydx * dx + dyds * ds


@jax.custom_jvp
def reciprocal_attenuation(denominator):
    """1 / denominator for a denominator >= 0, finite at 0.

    The attenuation denominator k_c + k_l d + k_q d² is 0 only when every coefficient that
    matters is 0 (allowed by GL, where it gives inf). It is replaced by the smallest normal
    float there, so the factor itself is huge but finite and the clamped colour saturates as
    in GL (a product of it with a colour can still overflow float32: scene files whose
    colours could are refused when read, :mod:`jaxlight.scene.overflow`). The derivative -1/den² is exact for den above
    float_max^(-1/4) (2.3e-10 in float32, 8.6e-78 in float64) and capped at sqrt(float_max)
    below that, so that the products and sums it enters downstream stay finite (a clamp's
    zero slope times inf would be NaN).
    """
    tiny = jnp.finfo(jnp.result_type(denominator, jnp.float32)).tiny
    return 1 / jnp.maximum(denominator, tiny)


@reciprocal_attenuation.defjvp
def _reciprocal_attenuation_jvp(primals, tangents):
    (den,), (dden,) = primals, tangents
    r = reciprocal_attenuation(den)
    finfo = jnp.finfo(jnp.result_type(r))
    r_capped = jnp.minimum(r, jnp.sqrt(jnp.sqrt(finfo.max)))
    slope = jnp.where(den > finfo.tiny, -(r_capped * r_capped), 0.0)
    return r, slope * dden
