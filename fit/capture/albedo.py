"""The per-vertex colours for fixed globals: projected Gauss-Newton, each step one CG solve.

With lighting, geometry and cameras fixed the image is affine in the vertex colours inside
the [0, 1] clamps of vertex and fragment colours, so one Gauss-Newton step from any start
solves the least-squares problem; the loop

    C_{k+1} = clip(C_k + dC_k, 0, 1),   (J_k^T H_k J_k) dC_k = -J_k^T H_k r_k   (:mod:`.linear`)

re-linearises at the new point only to account for what moved across a clamp or a bound
(and, with the Huber loss, to update the IRLS weights ``H``). It stops when the largest
step is below ``tol`` (default 1e-4) or after ``max_iterations``. Vertex channels that no
pixel sees keep their start value.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from .engine import Engine, Linearization

__all__ = ["ColourSolve", "solve_colours"]


@dataclasses.dataclass
class ColourSolve:
    """The colours at fixed globals ``u``: ``colours`` (N, 3), the linearisation at them
    (``lin``, for the statistics), ``loss`` (sum rho of the residuals there), the ``history``
    of ``(seconds, loss)`` per Gauss-Newton step, the CG steps of each, ``iterates`` (the
    colours after each step, for the benchmark's time to an accuracy) and ``warnings``."""

    colours: np.ndarray
    lin: Linearization
    loss: float
    history: list
    cg_steps: list
    iterations: int
    warnings: list
    iterates: list = dataclasses.field(default_factory=list)


def solve_colours(engine: Engine, u, colours0, *, max_iterations: int = 8, tol: float = 1e-4,
                  progress=None, t0: float | None = None) -> ColourSolve:
    """Solve the colours at raw globals ``u`` from ``colours0`` (module docstring).
    ``progress``: a tqdm bar to update, or None."""
    t0 = time.perf_counter() if t0 is None else t0
    colours = np.asarray(colours0, engine.dtype)
    history, steps, warnings, iterates = [], [], [], []
    lin = engine.linearize(colours, u)
    loss = None
    it = 0
    for it in range(1, max_iterations + 1):
        dc, n, ok, loss_here, predicted = engine.colour_step(lin)
        dc, n, ok, loss_here = jax.device_get((dc, n, ok, loss_here))
        loss = float(loss_here)
        if it == 1:
            history.append((time.perf_counter() - t0, loss))
        if not bool(ok):
            warnings.append(f"colour step {it}: CG broke down at its working precision; the step was dropped")
            break
        steps.append(int(n))
        new = np.clip(np.asarray(colours, np.float64) + dc, 0.0, 1.0)
        moved = float(np.max(np.abs(new - np.asarray(colours, np.float64)), initial=0.0))
        colours = new.astype(engine.dtype)
        iterates.append((time.perf_counter() - t0, new))
        lin = engine.linearize(colours, u)
        loss = engine.loss_of(lin)
        history.append((time.perf_counter() - t0, loss))
        if progress is not None:
            progress.update(1)
            progress.set_postfix(loss=f"{loss:.4e}", cg=int(n))
        if moved < tol:
            break
    else:
        warnings.append(f"the colours still moved after {max_iterations} Gauss-Newton steps")
    return ColourSolve(np.asarray(colours, np.float64), lin, float(loss), history, steps, it, warnings, iterates)
