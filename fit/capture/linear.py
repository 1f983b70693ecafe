"""The colour least-squares step: the sparse Jacobian, its normal matrix, CG.

With the non-zeros ``W`` (rows, 3 corners, 3 channels) of ``J = d r / d C`` at the current
point and their vertex ids ``I`` (rows, 3) (:mod:`fit.capture.colouring`),

    (J x)[p, c]   = sum_k W[p, k, c] x[I[p, k], c]
    (J^T y)[v, c] = sum_{p, k : I[p, k] = v} W[p, k, c] y[p, c]

and the Gauss-Newton step for the colours (a robust loss by iteratively reweighted least
squares, row weights ``h``) solves the normal equations

    (J^T H J) dC = -J^T H r,        H = diag(h),

by conjugate gradients (``lineax.CG``), preconditioned by the diagonal ``D[v, c] = sum h
W^2`` (Jacobi, as the symmetric scaling of :func:`normal_solve`). The operator is either
the Jacobian applied twice (``J^T (h J x)``: a gather and a segment sum over the rows per
CG step, :class:`SparseJacobian`) or, the default, the normal matrix assembled once per
linearisation in the mesh's sparsity (:class:`NormalMatrix`: one segment sum over 9 x rows,
then every CG step is a gather over vertices x neighbours, hundreds of times cheaper on a
CPU). Both are exactly ``J^T H J``; neither is ever dense. A vertex channel that no pixel
sees has ``D = 0``: its scale is 0 and CG, started at 0, never moves it, so it keeps its
start value and the residual, the step and its norm stay finite. Huber's weights (scale
``delta``) are ``h = min(1, delta / |r|)``, the IRLS weights of ``rho(r) = r^2 / 2``
(``|r| <= delta``) else ``delta |r| - delta^2 / 2``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

__all__ = ["SparseJacobian", "NormalMatrix", "assemble", "normal_solve", "robust_weights", "LOSSES"]

LOSSES = ("l2", "huber")


class SparseJacobian(eqx.Module):
    """The colour Jacobian's non-zeros: ``weights`` (R, 3, 3), ``vertices`` (R, 3)."""

    weights: Float[Array, "R 3 3"]
    vertices: Int[Array, "R 3"]
    num_vertices: int = eqx.field(static=True)

    def mv(self, x: Float[Array, "N 3"]) -> Float[Array, "R 3"]:
        return jnp.einsum("rkc,rkc->rc", self.weights, x[self.vertices])

    def rmv(self, y: Float[Array, "R 3"]) -> Float[Array, "N 3"]:
        contrib = self.weights * y[:, None, :]  # (R, 3, 3)
        return jax.ops.segment_sum(contrib.reshape(-1, 3), self.vertices.reshape(-1), self.num_vertices)

    def normal_mv(self, h: Float[Array, "R 3"], x: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
        return self.rmv(h * self.mv(x))

    def diagonal(self, h: Float[Array, "R 3"]) -> Float[Array, "N 3"]:
        """``diag(J^T H J)`` per vertex and channel."""
        contrib = self.weights ** 2 * h[:, None, :]
        return jax.ops.segment_sum(contrib.reshape(-1, 3), self.vertices.reshape(-1), self.num_vertices)


class NormalMatrix(eqx.Module):
    """``J^T H J`` per channel in ELLPACK form: ``values[v, s, c]`` is the entry of vertex v
    and its slot-s neighbour ``neighbours[v, s]`` (slot 0: v itself)."""

    values: Float[Array, "N D 3"]
    neighbours: Int[Array, "N D"]

    def mv(self, x: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
        return jnp.einsum("nsc,nsc->nc", self.values, x[self.neighbours])

    def diagonal(self) -> Float[Array, "N 3"]:
        return self.values[:, 0, :]


def assemble(J: SparseJacobian, h: Float[Array, "R 3"], slots: Int[Array, "R 3 3"],
             neighbours: Int[Array, "N D"]) -> NormalMatrix:
    """The normal matrix ``J^T H J`` (:class:`NormalMatrix`); ``slots`` from
    :func:`fit.capture.colouring.pair_slots`."""
    w = J.weights
    prod = w[:, :, None, :] * w[:, None, :, :] * h[:, None, None, :]  # (R, 3, 3, 3)
    n, d = neighbours.shape
    flat = jax.ops.segment_sum(prod.reshape(-1, 3), slots.reshape(-1), n * d)
    return NormalMatrix(flat.reshape(n, d, 3), neighbours)


def robust_weights(r: Float[Array, "R 3"], loss: str, delta: float, xp=jnp) -> Float[Array, "R 3"]:
    """IRLS row weights: 1 for ``"l2"``, ``min(1, delta / |r|)`` for ``"huber"`` (``xp``:
    ``jax.numpy``, or ``numpy`` on the host)."""
    if loss == "l2":
        return xp.ones_like(r)
    a = xp.abs(r)
    return xp.where(a > delta, delta / xp.where(a > delta, a, 1.0), 1.0)


def normal_solve(matvec, diagonal: Float[Array, "N 3"], rhs: Float[Array, "N 3"], *, rtol: float, max_steps: int):
    """``x`` with ``A x = rhs`` for the symmetric positive semi-definite ``A`` applied by
    ``matvec`` with diagonal ``diagonal``, by Jacobi-preconditioned CG (lineax); the number
    of CG steps; whether the solution is finite.

    The preconditioning is the symmetric scaling ``z = sqrt(D) x``: CG runs on
    ``D^-1/2 A D^-1/2`` (unit diagonal) with ``D^-1/2 rhs``, which puts the residual and the
    iterate in the same units, so lineax's elementwise test ``|r_i| <= atol + rtol |b_i|``
    and ``|dz_i| <= atol + rtol |z_i|`` can share ``atol = rtol max |b|``. Channels with
    ``D = 0`` stay 0; a non-finite solution (CG breaking down at its working precision) is
    replaced by 0 and reported (``ok = False``)."""
    import lineax as lx  # only where a program is traced (a warm start reads them back)

    d = diagonal
    seen = d > 1e3 * jnp.finfo(d.dtype).tiny
    s = jnp.where(seen, jax.lax.rsqrt(jnp.where(seen, d, 1.0)), 0.0)
    b = s * rhs
    struct = jax.ShapeDtypeStruct(rhs.shape, rhs.dtype)
    op = lx.FunctionLinearOperator(lambda z: s * matvec(s * z), struct,
                                   tags=(lx.symmetric_tag, lx.positive_semidefinite_tag))
    atol = rtol * jnp.max(jnp.abs(b)) + jnp.finfo(b.dtype).tiny
    sol = lx.linear_solve(op, b, lx.CG(rtol=rtol, atol=atol, max_steps=max_steps), throw=False)
    x = s * sol.value
    ok = jnp.all(jnp.isfinite(x))
    return jnp.where(ok, x, 0.0), sol.stats["num_steps"], ok
