"""What the photos say about each vertex: who saw it, and the standard errors of the fit.

* ``pixels[v]``: pixels (of every view, weight > 0) whose triangle has v as a corner;
  ``views[v]``: the views with at least one such pixel. ``seen[v]``: ``pixels[v] > 0`` and
  every channel of v has a non-zero diagonal in ``J^T H J`` (a vertex whose light is black
  in some channel is not determined there): the others kept their start value.
* Standard errors from the Gauss-Newton covariance at the solution (m residuals with weight
  > 0, q determined vertex channels, p globals):

      sigma^2 = sum h r^2 / (m - q - p)
      Cov(C_c) = sigma^2 A_c^-1,            A_c = J_c^T H J_c  (sparse, per channel c)

  the diagonal of ``A_c^-1`` from a dense Cholesky factor (LAPACK ``potrf``/``potri``) up to
  ``DENSE_LIMIT`` determined vertices, and by sparse LU solves for unit vectors beyond.
  Where the unit-diagonal ``A_c`` is not safely positive definite, an eigendecomposition
  finds the directions the photos do not determine (eigenvalues below ``RCOND``, a
  checkerboard of vertices smaller than a pixel): ``inf`` for the vertices in them, never
  NaN. With
  free globals, the colours' marginal variance adds the globals' part: ``X Cov(u) X^T``
  with X the colours' response to each global (:mod:`fit.capture.varpro`), and
  ``Cov(u) = sigma^2 (J_r^T H J_r)^-1`` with the reduced Jacobian ``J_r``.
"""

from __future__ import annotations

import contextlib

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse
import scipy.sparse.linalg

__all__ = ["visibility", "colour_variances", "noise_variance", "DENSE_LIMIT", "RCOND"]

DENSE_LIMIT = 4000
RCOND = 1e-10


def visibility(corners: list[np.ndarray], weights: list[np.ndarray], num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """(pixels, views) per vertex (module docstring); ``corners[k]`` (H, W, 3) vertex ids,
    ``weights[k]`` (H, W) pixel weights of view k."""
    pixels = np.zeros(num_vertices, np.int64)
    views = np.zeros(num_vertices, np.int64)
    for c, w in zip(corners, weights):
        ids = c[w > 0].reshape(-1)
        n = np.bincount(ids, minlength=num_vertices)
        pixels += n
        views += n > 0
    return pixels, views


def noise_variance(r: np.ndarray, h: np.ndarray, m: int, q: int, p: int) -> float:
    """sigma^2 = sum h r^2 / (m - q - p) (inf without degrees of freedom)."""
    dof = m - q - p
    return float(np.sum(h * r * r) / dof) if dof > 0 else float("inf")


def _normal_matrix(W, vid, h, c: int, n: int) -> scipy.sparse.csc_matrix:
    w = W[:, :, c] * np.sqrt(h[:, c])[:, None]  # (R, 3)
    keep = np.any(w != 0, axis=1)
    w, v = w[keep], vid[keep]
    rows = np.repeat(v, 3, axis=1).reshape(-1)
    cols = np.tile(v, (1, 3)).reshape(-1)
    data = (w[:, :, None] * w[:, None, :]).reshape(-1)
    return scipy.sparse.coo_matrix((data, (rows, cols)), shape=(n, n)).tocsc()


def _inverse_diagonal(A: scipy.sparse.csc_matrix) -> np.ndarray:
    """diag(A^-1) of a symmetric positive semi-definite A with a positive diagonal; inf on
    the vertices of the directions it does not determine."""
    n = A.shape[0]
    d = np.sqrt(A.diagonal())
    S = scipy.sparse.diags(1 / d) @ A @ scipy.sparse.diags(1 / d)  # unit diagonal
    if n <= DENSE_LIMIT:
        M = S.toarray()
        c, info = scipy.linalg.lapack.dpotrf(M, lower=1)
        if info == 0 and np.all(np.abs(np.diag(c)) > np.sqrt(RCOND)):  # positive definite: from the Cholesky factor
            inv, info = scipy.linalg.lapack.dpotri(c, lower=1)
            if info == 0:
                return np.diag(inv) / d ** 2
        lam, V = np.linalg.eigh(M)
        null = lam < RCOND * max(lam.max(initial=0.0), 1e-300)
        inv = (V[:, ~null] ** 2 / lam[~null]).sum(axis=1)
        bad = (np.abs(V[:, null]) >= 0.05).any(axis=1) if null.any() else np.zeros(n, bool)
        return np.where(bad, np.inf, inv) / d ** 2
    try:
        lu = scipy.sparse.linalg.splu(S.tocsc())
    except RuntimeError:  # exactly singular: some direction is not determined, and sparse LU cannot say which
        return np.full(n, np.inf)
    out = np.empty(n)
    for s in range(0, n, 256):
        e = np.zeros((n, min(256, n - s)))
        e[np.arange(s, s + e.shape[1]), np.arange(e.shape[1])] = 1.0
        x = lu.solve(e)
        out[s:s + e.shape[1]] = x[np.arange(s, s + e.shape[1]), np.arange(e.shape[1])]
    return np.where(np.isfinite(out) & (out > 0), out, np.inf) / d ** 2


def colour_variances(W: np.ndarray, vid: np.ndarray, h: np.ndarray, num_vertices: int,
                     determined: np.ndarray) -> np.ndarray:
    """diag(A_c^-1) (N, 3) for the determined vertex channels ``determined`` (N, 3) bool,
    inf elsewhere (module docstring); multiply by sigma^2 for variances."""
    out = np.full((num_vertices, 3), np.inf)
    with _one_blas_thread():
        for c in range(3):
            A = _normal_matrix(W, vid, h, c, num_vertices)
            idx = np.flatnonzero(determined[:, c])
            if len(idx):
                out[idx, c] = _inverse_diagonal(A[idx][:, idx])
    return out


def _one_blas_thread():
    """BLAS on one thread: the factorisations here are small, and BLAS's threads only wait
    on each other for cores that XLA's threads (and other processes) hold."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a dependency; without it BLAS keeps its threads
        return contextlib.nullcontext()
    return threadpool_limits(1, user_api="blas")
