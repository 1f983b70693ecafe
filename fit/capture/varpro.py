"""Colours and a few globals together: variable projection, a global search, then LM.

For globals u (a light's position and colour, a material's specular, ...) the colours enter
linearly, so they are eliminated: the reduced problem is

    phi(u) = min_C sum rho(r(C, u)) = sum rho(r(C*(u), u)),

with ``C*(u)`` one colour step (:func:`fit.capture.albedo`, warm-started from the best
colours so far) per evaluation. A gradient-only method from a rough start crawls along
phi's curved valley (the terminator has zero slope and the per-vertex colours absorb
smooth lighting changes), so:

1. **Global search**: Nelder-Mead (``scipy.optimize``) on phi over the raw globals, with an
   initial simplex of ``search_scale`` (per parameter kind: 0.5 of the light's distance to
   the mesh for a position, 0.3 in the raw (softplus / sigmoid) units of a colour or a
   scalar, 0.2 for a direction's chart); at most ``search_evaluations`` evaluations.
2. **Polish**: Levenberg-Marquardt on the reduced residuals ``r~(u) = r(C*(u), u)`` with
   Kaufman's Jacobian ``J_r = (I - J_C (J_C^T H J_C)^+ J_C^T H) J_u`` (p colour solves at
   once, :meth:`Engine.projected_globals`): steps ``(J_r^T H J_r + lambda diag) du = -J_r^T
   H r~``, lambda x10 on a rejected step, /3 on an accepted one, until the step or the
   relative decrease is below ``1e-6``.

This is Gauss-Newton on the joint problem with the colour block eliminated exactly (its
Schur complement), so ``Cov(u) = sigma^2 (J_r^T H J_r)^-1`` at the end is the globals'
marginal covariance (:mod:`fit.capture.stats`).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from .albedo import solve_colours
from .engine import Engine

__all__ = ["JointSolve", "solve_joint", "search_scales"]


@dataclasses.dataclass
class JointSolve:
    """``u`` (raw globals), the colour solve at it (``colours``), the reduced Jacobian
    ``jr`` (R, 3, p) and the colours' response ``x`` (N, 3, p) there, ``history`` of
    ``(seconds, loss, stage)``, evaluation counts and warnings."""

    u: np.ndarray
    colours: object  # ColourSolve
    jr: np.ndarray
    x: np.ndarray
    h: np.ndarray
    history: list
    evaluations: int
    lm_steps: int
    warnings: list


def search_scales(problem) -> np.ndarray:
    """The Nelder-Mead simplex size per raw global (module docstring)."""
    centre = np.asarray(problem.positions, np.float64).mean(axis=0)
    radius = float(np.linalg.norm(np.asarray(problem.positions) - centre, axis=1).max())
    out = []
    for p in problem.spec.params:
        if p.kind == "point":
            x = np.asarray(p.get(problem.world), np.float64)
            out += [0.5 * max(np.linalg.norm(x - centre), radius)] * p.raw_size
        elif p.kind == "direction":
            out += [0.2] * p.raw_size
        else:
            out += [0.3] * p.raw_size
    return np.asarray(out)


def solve_joint(engine: Engine, *, search_evaluations: int = 200, lm_steps: int = 30, progress=None,
                t0: float | None = None) -> JointSolve:
    """Fit colours and globals (module docstring) from the problem's start."""
    prob = engine.problem
    t0 = time.perf_counter() if t0 is None else t0
    history, warnings = [], []
    best = {"c": np.asarray(prob.colours0, np.float64)}
    count = [0]

    def reduced(u) -> float:
        count[0] += 1
        lin = engine.linearize(best["c"], u)
        if prob.free_colours:
            dc, _, ok, _, pred = jax.device_get(engine.colour_step(lin))
            if not ok:
                return float("inf")
            loss = float(pred)
            c = np.clip(best["c"] + dc, 0, 1)
        else:
            loss, c = engine.loss_of(lin), best["c"]
        if not np.isfinite(loss):
            return float("inf")
        if loss < best.get("loss", np.inf):
            best.update(loss=loss, c=c, u=np.array(u))
        history.append((time.perf_counter() - t0, loss, "search"))
        if progress is not None:
            progress.set_postfix(stage="search", loss=f"{best['loss']:.4e}")
        return loss

    import scipy.optimize  # only for a fit with free globals

    u0 = np.asarray(prob.u0, np.float64)
    f0 = reduced(u0)
    if search_evaluations > 0:
        simplex = u0 + np.vstack([np.zeros_like(u0), np.diag(search_scales(prob))])
        scipy.optimize.minimize(reduced, u0, method="Nelder-Mead",
                                options={"initial_simplex": simplex, "maxfev": search_evaluations,
                                         "xatol": 1e-4, "fatol": 1e-7 * max(f0, 1e-30)})
    u = np.asarray(best.get("u", u0), np.float64)

    # LM polish on the reduced residuals (Kaufman's Jacobian)
    lam, steps = 1e-3, 0
    sol = solve_colours(engine, u, best["c"], t0=t0)
    loss = sol.loss
    for steps in range(1, lm_steps + 1):
        x, jr, h = jax.device_get(engine.projected_globals(sol.lin))
        r = np.asarray(sol.lin.r, np.float64)
        A = np.einsum("rcp,rc,rcq->pq", jr, h, jr)
        g = np.einsum("rcp,rc,rc->p", jr, h, r)
        D = np.diag(np.maximum(np.diag(A), 1e-30))
        accepted = False
        while lam < 1e12:
            du = -np.linalg.solve(A + lam * D, g)
            trial = solve_colours(engine, u + du, sol.colours, t0=t0)
            if trial.loss < loss:
                accepted = True
                break
            lam *= 10
        history.append((time.perf_counter() - t0, min(loss, trial.loss), "lm"))
        if progress is not None:
            progress.update(1)
            progress.set_postfix(stage="lm", loss=f"{min(loss, trial.loss):.4e}")
        if not accepted:
            break
        rel = (loss - trial.loss) / max(loss, 1e-300)
        u, sol, loss, lam = u + du, trial, trial.loss, max(lam / 3, 1e-9)
        if rel < 1e-6 or np.max(np.abs(du) / (1 + np.abs(u))) < 1e-6:
            break
    else:
        warnings.append(f"the LM polish did not converge in {lm_steps} steps")
    x, jr, h = jax.device_get(engine.projected_globals(sol.lin))
    return JointSolve(u=u, colours=sol, jr=np.asarray(jr, np.float64), x=np.asarray(x, np.float64),
                      h=np.asarray(h, np.float64), history=history, evaluations=count[0], lm_steps=steps,
                      warnings=warnings)
