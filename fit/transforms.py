"""Bounds kept by reparametrisation, since optimistix has no box constraints: every free
parameter lives on an unbounded *raw* vector ``u`` and is mapped to its *natural* (GL) value
``x`` by a smooth bijection:

=====================  ============================================  =====================
bounds                 transform x(u)                                used by default for
=====================  ============================================  =====================
``(lo, hi)``           ``lo + (hi - lo) * sigmoid(u)``               material colours [0, 1]; shininess,
                                                                     spot exponent [0, 128]; cutoff (0, 90)
``(lo, None)``         ``lo + softplus(u)``                          light colours, global ambient,
                                                                     attenuation (>= 0)
``(None, hi)``         ``hi - softplus(u)``                          (user bounds only)
``(None, None)``       ``u``                                         a positional light's xyz
direction              ``normalize(d0 + u0 t1 + u1 t2)``             spot direction, a directional
                                                                     light's position (2 raw values;
                                                                     (t1, t2) span the plane normal to
                                                                     the initial direction d0)
=====================  ============================================  =====================
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .errors import FitError

__all__ = ["Bounded", "Direction"]

NUDGE = 0.01  # an init on a bound moves this fraction of the interval inside (or this far)


def _softplus(u):
    return jnp.logaddexp(u, 0.0)


def _inv_softplus(x):
    x = np.asarray(x, np.float64)
    return np.where(x > 30, x, np.log(np.expm1(np.minimum(x, 30))))


@dataclasses.dataclass(frozen=True)
class Bounded:
    """Elementwise bounds ``lo <= x <= hi`` (None = unbounded on that side), by sigmoid,
    softplus or identity."""

    lo: float | None
    hi: float | None

    def raw_size(self, n: int) -> int:
        return n

    def forward(self, u, aux=None):
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None:
            return lo + (hi - lo) * jax.nn.sigmoid(u)
        if lo is not None:
            return lo + _softplus(u)
        if hi is not None:
            return hi - _softplus(u)
        return u

    def inverse(self, x, aux=None) -> np.ndarray:
        x = np.asarray(x, np.float64)
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None:
            t = (x - lo) / (hi - lo)
            return np.log(t) - np.log1p(-t)
        if lo is not None:
            return _inv_softplus(x - lo)
        if hi is not None:
            return _inv_softplus(hi - x)
        return x

    def inside(self, x) -> tuple[np.ndarray, bool, bool]:
        """(x moved off the bounds if it lies on one, moved?, outside?)"""
        x = np.array(x, np.float64)
        lo = -np.inf if self.lo is None else self.lo
        hi = np.inf if self.hi is None else self.hi
        if np.any(~np.isfinite(x)) or np.any(x < lo) or np.any(x > hi):
            return x, False, True
        step = NUDGE * (hi - lo) if np.isfinite(hi - lo) else NUDGE
        moved = np.any(x == lo) or np.any(x == hi)
        x = np.where(x == lo, lo + step, x)
        x = np.where(x == hi, hi - step, x)
        return x, bool(moved), False

    def describe(self) -> str:
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        return f"[{lo}, {hi}]"


@dataclasses.dataclass(frozen=True)
class Direction:
    """A direction (unit 3-vector) in the chart ``normalize(d0 + u0 t1 + u1 t2)`` around the
    initial direction ``d0`` (stored in ``aux``): 2 raw values, the open hemisphere around d0."""

    def raw_size(self, n: int) -> int:
        return 2

    def forward(self, u, aux):
        d0, t1, t2 = (jnp.asarray(a, u.dtype) for a in aux)
        v = d0 + u[0] * t1 + u[1] * t2
        return v / jnp.sqrt(jnp.sum(v * v))

    def inverse(self, x, aux) -> np.ndarray:
        d0, t1, t2 = aux
        x = np.asarray(x, np.float64)
        c = x @ d0
        if not c > 1e-6:
            raise FitError("direction outside the hemisphere of the chart around its initial direction")
        return np.array([x @ t1 / c, x @ t2 / c])

    @staticmethod
    def chart(d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d0 = np.asarray(d, np.float64)
        d0 = d0 / np.linalg.norm(d0)
        a = np.eye(3)[np.argmin(np.abs(d0))]
        t1 = np.cross(d0, a)
        t1 /= np.linalg.norm(t1)
        return d0, t1, np.cross(d0, t1)

    def describe(self) -> str:
        return "unit vector"
