"""The compiled programs of a capture fit, and one linearisation of it at (C, u).

Two programs are compiled per problem, whatever the number of views:

* per image size, :func:`fit.capture.model.linearization` for one chunk of views (the
  residuals and their JVPs along the K colour classes and the p globals, turned into the
  sparse colour Jacobian's non-zeros inside the same program); every chunk of that size
  reuses it;
* the colour step (:func:`fit.capture.linear.normal_solve` with the robust weights, the
  step's predicted residuals and the loss), and, when globals are free, the same solve for
  p right-hand sides at once (the reduced Jacobian of :mod:`fit.capture.varpro`).

Each is a pure function of its static configuration and its arrays, kept between processes
by :mod:`jaxlight.program_cache` (a warm start neither traces nor lowers them); their
compile time (or the time to read them back) is measured apart from the solve
(``Engine.compile_time``). All rows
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

from jaxlight import program_cache

from .colouring import neighbour_table, pair_slots
from .linear import LOSSES, SparseJacobian, assemble, normal_solve, robust_weights
from .model import linearization
from .problem import CaptureProblem

__all__ = ["Engine", "Linearization", "SolverConfig", "CG_RTOL", "CG_MAX_STEPS", "OPERATORS", "total_loss"]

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
        put = jax.device_put
        self._classes = put(np.asarray(problem.colouring, np.int32))
        corners = [[problem.chunk_corners(g, s) for s in range(len(g.chunks))] for g in problem.groups]
        self._corners = [[put(c) for c in cs] for cs in corners]
        self._rows = [[put(c.reshape(-1, 3)) for c in cs] for cs in corners]
        table = neighbour_table(problem.triangles, problem.num_vertices)
        self._neighbours = put(table)
        self._slots = [[put(pair_slots(c.reshape(-1, 3), table)) for c in cs] for cs in corners]
        self._onehot = put(problem.onehot)
        self._options = jaxlight.compiler_options()
        self._solver = SolverConfig(loss, self.delta, self.rtol, self.max_steps, operator)

    def _run(self, name: str, fun, static, *args):
        """``fun(static, *args)`` by its compiled program (prepared once per process and kind
        of arguments, the time it takes counted in ``compile_time``)."""
        key = (name, static)
        program = self._programs.get(key)
        if program is None:
            t0 = time.perf_counter()
            program = program_cache.prepare(name, fun, static, *args, compiler_options=self._options)
            self.compile_time += time.perf_counter() - t0
            self._programs[key] = program
        return program(*args)

    # -------------------------------------------------------------- the linearisation

    def _host(self, x):
        return x if isinstance(x, jax.Array) and x.dtype == self.dtype else np.asarray(x, self.dtype)

    def linearize(self, colours, u) -> Linearization:
        p = self.problem
        colours, u = self._host(colours), self._host(u)
        rs, ws, vs, jus, ss = [], [], [], [], []
        for gi, g in enumerate(p.groups):
            model = p.model(g.width, g.height)
            for s, data in enumerate(g.chunks):
                r, w, ju = self._run("capture.linearize", linearization, model, p.mesh_arrays, p.world_arrays,
                                     self._onehot, colours, u, data, self._corners[gi][s], self._classes)
                rs.append(r), ws.append(w), vs.append(self._rows[gi][s]), jus.append(ju)
                ss.append(self._slots[gi][s])
        cat = (lambda xs: xs[0]) if len(rs) == 1 else jnp.concatenate
        J = SparseJacobian(cat(ws), cat(vs), p.num_vertices)
        return Linearization(colours, u, cat(rs), J, cat(jus), cat(ss))

    # -------------------------------------------------------------- the colour step

    def colour_step(self, lin: Linearization):
        """(dC, CG steps, ok, loss at the point, predicted loss after the step): the robust
        Gauss-Newton step for the colours, u held."""
        return self._run("capture.step", colour_step, self._solver, lin.J, lin.r, lin.slots, self._neighbours)

    def projected_globals(self, lin: Linearization):
        """``X`` (N, 3, p) with ``(J^T H J) X_j = J^T H ju_j`` (p CG solves at once): the
        colours' least-squares response to each global, for the reduced Jacobian
        ``ju - J X`` (Kaufman's variable projection)."""
        return self._run("capture.project", projected_globals, self._solver, lin.J, lin.r, lin.ju, lin.slots,
                         self._neighbours)

    def loss_of(self, lin: Linearization) -> float:
        """sum rho(r) at the linearisation's point (float64, on the host)."""
        return float(total_loss(np.asarray(lin.r, np.float64), self.loss, self.delta, np))


def total_loss(r, loss: str, delta: float, xp=jnp):
    """sum rho(r): 0.5 r^2, or Huber's."""
    if loss == "l2":
        return 0.5 * xp.sum(r * r)
    a = xp.abs(r)
    return xp.sum(xp.where(a <= delta, 0.5 * r * r, delta * a - 0.5 * delta * delta))


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """The static configuration of the colour solves: the loss (``"l2"`` / ``"huber"``) and
    its scale ``delta``, CG's ``rtol`` and ``max_steps``, the ``operator`` (:data:`OPERATORS`)."""

    loss: str
    delta: float
    rtol: float
    max_steps: int
    operator: str


def _operator(cfg: SolverConfig, J: SparseJacobian, h, slots, neighbours):
    """(matvec, diagonal) of ``J^T H J`` (module docstring of :mod:`.linear`)."""
    if cfg.operator == "normal":
        A = assemble(J, h, slots, neighbours)
        return A.mv, A.diagonal()
    return (lambda x: J.normal_mv(h, x)), J.diagonal(h)


def colour_step(cfg: SolverConfig, J: SparseJacobian, r, slots, neighbours):
    """The program of :meth:`Engine.colour_step`."""
    h = robust_weights(r, cfg.loss, cfg.delta)
    mv, diag = _operator(cfg, J, h, slots, neighbours)
    x, steps, ok = normal_solve(mv, diag, -J.rmv(h * r), rtol=cfg.rtol, max_steps=cfg.max_steps)
    r2 = r + J.mv(x)
    return x, steps, ok, total_loss(r, cfg.loss, cfg.delta), total_loss(r2, cfg.loss, cfg.delta)


def projected_globals(cfg: SolverConfig, J: SparseJacobian, r, ju, slots, neighbours):
    """The program of :meth:`Engine.projected_globals`."""
    h = robust_weights(r, cfg.loss, cfg.delta)
    mv, diag = _operator(cfg, J, h, slots, neighbours)

    def one(col):
        x, _, _ = normal_solve(mv, diag, J.rmv(h * col), rtol=cfg.rtol, max_steps=cfg.max_steps)
        return x, col - J.mv(x)

    x, red = jax.vmap(one, in_axes=-1, out_axes=-1)(ju)
    return x, red, h
