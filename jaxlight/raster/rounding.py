"""Bit-exact float32 arithmetic for the parts of the rasterizer that must agree with Mesa.

XLA on the CPU contracts ``a * b + c`` into a fused multiply-add; Mesa's C code (the
clipper) rounds the product first, while its LLVM vertex path (the viewport transform of
unclipped vertices) *does* fuse.  Coverage is decided on a 1/256-pixel grid after
rounding, so one ulp in a window coordinate can move an edge across a pixel centre.  These
helpers pin the rounding down independently of what XLA's backend decides to fuse:

* :func:`mul_rn` -- the correctly rounded product, never fused into a following add.
* :func:`fma_rn` -- the correctly rounded ``a * b + c`` (one rounding), emulated with
  error-free transformations and rounding to odd (Boldo & Melquiond, "Emulation of FMA
  and correctly rounded sums: proved algorithms using rounding to odd", IEEE TC 2008), so
  it is exact whether or not XLA fuses anything.

They are used only in per-vertex / per-primitive set-up, never per pixel.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax


def mul_rn(a, b):
    """``a * b`` rounded once, guaranteed not to be contracted into a following add.

    The select on ``p == p`` (false only for NaN, which it keeps a NaN) is an identity that
    LLVM cannot see through, so the product is materialised as a rounded float.
    """
    p = a * b
    return jnp.where(p == p, p, jnp.nan)


def _two_sum(a, b):
    """Knuth's TwoSum: ``s + e == a + b`` exactly, ``s = fl(a + b)``."""
    s = a + b
    bb = s - a
    e = (a - (s - bb)) + (b - bb)
    return s, e


def _split(a):
    """Veltkamp-free split by bit masking: ``a == hi + lo``, each with <= 12 significant bits."""
    bits = lax.bitcast_convert_type(a, jnp.int32)
    hi = lax.bitcast_convert_type(bits & jnp.int32(~0xFFF), jnp.float32)
    return hi, a - hi


def _two_prod(a, b):
    """Dekker's TwoProduct: ``p + e == a * b`` exactly.

    Every partial product of the 12-bit halves is exact, so fusing any of the adds below
    into an FMA (which XLA may do) does not change a single bit.
    """
    p = mul_rn(a, b)
    ah, al = _split(a)
    bh, bl = _split(b)
    e = ((ah * bh - p) + ah * bl + al * bh) + al * bl
    return p, e


def _add_round_odd(a, b):
    """``a + b`` rounded to odd: truncated, with the last bit forced to 1 when inexact."""
    s, e = _two_sum(a, b)
    bits = lax.bitcast_convert_type(s, jnp.int32)
    fix = (e != 0) & ((bits & 1) == 0)
    toward = jnp.where((e > 0) == (s > 0), jnp.int32(1), jnp.int32(-1))
    bits = jnp.where(fix, bits + toward, bits)
    return lax.bitcast_convert_type(bits, jnp.float32)


def fma_rn(a, b, c):
    """``a * b + c`` with a single rounding (an exact FMA), for float32 without overflow.

    Boldo-Melquiond: ``(uh, ul) = a*b`` exactly, ``(th, tl) = c + uh`` exactly,
    ``v = RO(tl + ul)``, result ``RN(th + v)``.
    """
    a = jnp.asarray(a, jnp.float32)
    b = jnp.asarray(b, jnp.float32)
    c = jnp.asarray(c, jnp.float32)
    uh, ul = _two_prod(a, b)
    th, tl = _two_sum(c, uh)
    v = _add_round_odd(tl, ul)
    return th + v
