"""The compiled programs of a capture fit, and one linearisation of it at (C, u).

Two programs are compiled per problem, whatever the number of views:

* per image size, :meth:`CaptureProblem.linearization_program` for one chunk of views
  (the residuals and their JVPs along the K colour classes and the p globals, turned into
  the sparse colour Jacobian's non-zeros inside the same program); every chunk of that size
  reuses it;
* the colour step (:func:`fit.capture.linear.normal_solve` with the robust weights, the
  step's predicted residuals and the loss), and, when globals are free, the same solve for
  p right-hand sides at once (the reduced Jacobian of :mod:`fit.capture.varpro`).

Their compile time is measured apart from the solve (``Engine.compile_time``). All rows
(pixels x views) are kept in image order, padding views and uncovered pixels with weight 0:
the operator costs one gather and one segment sum per application.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxlight

from .colouring import neighbour_table, pair_slots
from .linear import LOSSES, SparseJacobian, assemble, normal_solve, robust_weights
from .problem import CaptureProblem

__all__ = ["Engine", "Linearization", "CG_RTOL", "CG_MAX_STEPS", "OPERATORS"]

CG_RTOL = 1e-6  # lineax CG: |r_i| <= atol + rtol |b_i| elementwise, the same for the step
CG_MAX_STEPS = 2000
OPERATORS = ("normal", "jacobian")  # J^T H J assembled once per linearisation, or applied as J^T (h J x)


@dataclasses.dataclass
class Linearization:
    """The problem linearised at ``(colours, u)``: rows r (R, 3), the colour Jacobian J
    (:class:`SparseJacobian`), the global Jacobian ``ju`` (R, 3, p) and the rows' corner
    pair slots in the normal matrix (R, 3, 3)."""

    colours: jax.Array
    u: jax.Array
    r: jax.Array
    J: SparseJacobian
    ju: jax.Array
    slots: jax.Array


class Engine:
    """Compiled programs of ``problem`` and the operations the solvers need."""

    def __init__(self, problem: CaptureProblem, loss: str = "l2", loss_scale: float = 0.05,
                 rtol: float = CG_RTOL, max_steps: int = CG_MAX_STEPS, operator: str = "normal"):
        if loss not in LOSSES:
            raise ValueError(f"loss = {loss!r}; allowed: {', '.join(map(repr, LOSSES))}")
        if operator not in OPERATORS:
            raise ValueError(f"operator = {operator!r}; allowed: {', '.join(map(repr, OPERATORS))}")
        self.operator = operator
        if not loss_scale > 0:
            raise ValueError(f"loss_scale = {loss_scale!r}; allowed: > 0")
        self.problem, self.loss, self.delta = problem, loss, float(loss_scale)
        self.rtol, self.max_steps = float(rtol), int(max_steps)
        self.dtype = problem.alpha.dtype
        self.compile_time = 0.0
        self._programs: dict = {}
        self._classes = jnp.asarray(problem.colouring, jnp.int32)
        corners = [[problem.chunk_corners(g, s) for s in range(len(g.chunks))] for g in problem.groups]
        self._corners = [[jnp.asarray(c) for c in cs] for cs in corners]
        table = neighbour_table(np.asarray(problem.triangles), problem.num_vertices)
        self._neighbours = jnp.asarray(table)
        self._slots = [[jnp.asarray(pair_slots(c.reshape(-1, 3), table)) for c in cs] for cs in corners]
        options = jaxlight.compiler_options()
        self._jit = lambda f: jax.jit(f, compiler_options=options) if options else jax.jit(f)

    def _compiled(self, key, make, *args):
        if key not in self._programs:
            t0 = time.perf_counter()
            self._programs[key] = self._jit(make()).lower(*args).compile()
            self.compile_time += time.perf_counter() - t0
        return self._programs[key]

    # -------------------------------------------------------------- the linearisation

    def linearize(self, colours, u) -> Linearization:
        p = self.problem
        colours = jnp.asarray(colours, self.dtype)
        u = jnp.asarray(u, self.dtype)
        rs, ws, vs, jus, ss = [], [], [], [], []
        for gi, g in enumerate(p.groups):
            def make(g=g):
                return p.linearization_program(g.width, g.height)

            for s, data in enumerate(g.chunks):
                args = (colours, u, data, self._corners[gi][s], self._classes)
                r, w, ju = self._compiled(("lin", gi), make, *args)(*args)
                rs.append(r), ws.append(w), vs.append(self._corners[gi][s].reshape(-1, 3)), jus.append(ju)
                ss.append(self._slots[gi][s])
        cat = (lambda xs: xs[0]) if len(rs) == 1 else jnp.concatenate
        J = SparseJacobian(cat(ws), cat(vs), p.num_vertices)
        return Linearization(colours, u, cat(rs), J, cat(jus), cat(ss))

    def _operator(self, J: SparseJacobian, h, slots):
        """(matvec, diagonal) of ``J^T H J`` (module docstring of :mod:`.linear`)."""
        if self.operator == "normal":
            A = assemble(J, h, slots, self._neighbours)
            return A.mv, A.diagonal()
        return (lambda x: J.normal_mv(h, x)), J.diagonal(h)

    # -------------------------------------------------------------- the colour step

    def colour_step(self, lin: Linearization):
        """(dC, CG steps, ok, loss at the point, predicted loss after the step): the robust
        Gauss-Newton step for the colours, u held."""
        def make():
            loss, delta, rtol, ms = self.loss, self.delta, self.rtol, self.max_steps

            def prog(J, r, slots):
                h = robust_weights(r, loss, delta)
                mv, diag = self._operator(J, h, slots)
                x, steps, ok = normal_solve(mv, diag, -J.rmv(h * r), rtol=rtol, max_steps=ms)
                r2 = r + J.mv(x)
                return x, steps, ok, self._loss(r, loss, delta), self._loss(r2, loss, delta)

            return prog

        return self._compiled("step", make, lin.J, lin.r, lin.slots)(lin.J, lin.r, lin.slots)

    def projected_globals(self, lin: Linearization):
        """``X`` (N, 3, p) with ``(J^T H J) X_j = J^T H ju_j`` (p CG solves at once): the
        colours' least-squares response to each global, for the reduced Jacobian
        ``ju - J X`` (Kaufman's variable projection)."""
        def make():
            loss, delta, rtol, ms = self.loss, self.delta, self.rtol, self.max_steps

            def prog(J, r, ju, slots):
                h = robust_weights(r, loss, delta)
                mv, diag = self._operator(J, h, slots)

                def one(col):
                    x, _, _ = normal_solve(mv, diag, J.rmv(h * col), rtol=rtol, max_steps=ms)
                    return x, col - J.mv(x)

                x, red = jax.vmap(one, in_axes=-1, out_axes=-1)(ju)
                return x, red, h

            return prog

        args = (lin.J, lin.r, lin.ju, lin.slots)
        return self._compiled("project", make, *args)(*args)

    def loss_of(self, lin: Linearization) -> float:
        """sum rho(r) at the linearisation's point (float64, on the host)."""
        return float(self._loss(np.asarray(lin.r, np.float64), self.loss, self.delta, np))

    @staticmethod
    def _loss(r, loss: str, delta: float, xp=jnp):
        """sum rho(r): 0.5 r^2, or Huber's."""
        if loss == "l2":
            return 0.5 * xp.sum(r * r)
        a = xp.abs(r)
        return xp.sum(xp.where(a <= delta, 0.5 * r * r, delta * a - 0.5 * delta * delta))
