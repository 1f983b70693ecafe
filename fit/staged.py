"""Every freed parameter really fitted: a solve that refuses, or fits by another method,
what a gradient method cannot move.

``fit.solve_all(problem, **solve_kwargs)`` is :func:`fit.solve` (what ``jaxlight fit``
runs) with two guards:

1. Before solving, the Jacobian at the start is computed (``jax.jacfwd``, float32/64 as
   the problem) and every free parameter whose column is zero (``|J_j| <= 1e-12 max |J|``)
   is dealt with:

   * a shared ``lights[i].spot_cutoff`` of per-vertex (Gouraud) views: the photos depend on
     it only through which vertices are inside the cone, a step function. It is fitted by
     the exact 1-D search of :func:`fit.fit_cutoff` (one loss per interval between vertex
     angles), alternating with the smooth solve of the others (the cutoff held, where its
     zero column keeps the Levenberg-Marquardt step at 0): search, solve, search, ... until
     the cutoff's interval and the loss stop changing (at most ``rounds``). Its reported
     value is the midpoint of the interval of cutoffs that give the same images, its
     standard error half that interval's width (every cutoff in it fits equally well);
   * any other (a light term the material cannot reflect, a per-view cutoff, ...): a
     :class:`~fit.params.FitError` that names it, says why and what to do.

   (Per fragment, a free cutoff is smooth with ``Problem(spot_antialias=True)``, which
   ``jaxlight fit`` turns on by itself.)
2. After solving, a parameter whose raw value did not change at all and whose gradient is
   zero at the end too (the solve could not move it) makes the result's ``code``
   ``"not_fitted"`` (not a success) with a warning naming it: never a reported success with
   a parameter that did not move. (One that started at the optimum has a gradient column
   and passes.)
"""

from __future__ import annotations

import copy

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .cutoff import fit_cutoff
from .errors import FitError
from .problem import Problem, View
from .result import Result
from .solver import solve

__all__ = ["solve_all", "zero_gradient"]


def zero_gradient(problem: Problem, u=None) -> list[str]:
    """Names (as :attr:`Problem.names`) whose Jacobian columns are all zero at ``u``
    (default: the start)."""
    u = jnp.asarray(problem.u0 if u is None else u, jnp.result_type(float))
    J = np.asarray(jax.jit(jax.jacfwd(problem.residuals))(u, problem.args()), np.float64)
    norms = np.sqrt(np.sum(J * J, axis=0))
    top = max(float(norms.max(initial=0.0)), 1e-300)
    owner = np.asarray(problem.raw_owner())
    names = problem.names
    return [n for i, n in enumerate(names) if np.all(norms[owner == i] <= 1e-12 * top)]


def _step_parameter(problem: Problem, name: str) -> bool:
    return (name.endswith("spot_cutoff") and name in problem.shared.names
            and all(v.scene.settings.shading == "PER_VERTEX" for v in problem.views))


def solve_all(problem: Problem, *, rounds: int = 8, **solve_kwargs) -> Result:
    """:func:`fit.solve` with every freed parameter fitted or refused (module docstring)."""
    zero = zero_gradient(problem)
    steps = [n for n in zero if _step_parameter(problem, n)]
    for n in zero:
        if n in steps:
            continue
        why = ""
        if n.split(":")[-1].endswith("spot_cutoff"):
            why = ("; a per-view spot cutoff cannot be searched exactly: make it shared, or use per-fragment "
                   "shading (smooth with spot_antialias)")
        raise FitError(f"{n}: changing it does not change the images at the start (its gradient is zero: the images "
                       f"do not depend on it there){why}; allowed: parameters that affect the images: fix it, or give "
                       "it a start value where it matters")
    if not steps:
        return _checked(problem, solve(problem, **solve_kwargs), problem.u0)
    u = _surrogate_start(problem, solve_kwargs)
    result, searches, last = None, {}, None
    for _ in range(max(1, rounds)):
        for n in steps:
            searches[n] = fit_cutoff(problem, n, u, window=_window(problem, n, u))
            u = searches[n].u
        staged = copy.copy(problem)
        staged.u0 = u
        result = solve(staged, **solve_kwargs)
        if result.code == "interrupted":  # Ctrl-C: the last completed step's fit, no more searches
            return result
        u = np.asarray(result.u, np.float64)
        key = (tuple(searches[n].interval for n in steps), result.loss)
        if last is not None and key[0] == last[0] and abs(key[1] - last[1]) <= 1e-6 * max(abs(last[1]), 1e-30):
            break
        last = key
    for n in steps:  # the cutoff at the final smooth parameters
        searches[n] = fit_cutoff(problem, n, u, window=_window(problem, n, u))
        u = searches[n].u
    result.u = u
    for n, c in searches.items():
        result.values[n] = np.float64(c.value)
        result.stderr[n] = np.float64(0.5 * (c.interval[1] - c.interval[0]))
        result.warnings = [w for w in result.warnings if not w.startswith(f"{n} has no effect")]
        result.notes.append(f"{n}: fitted by the exact interval search (fit.fit_cutoff): every cutoff in "
                            f"[{c.interval[0]:.6g}, {c.interval[1]:.6g}) gives the same images; the value is its "
                            "midpoint and the stderr half its width")
    states = problem.states(jnp.asarray(u, jnp.result_type(float)))
    result.states, result.state = states, states[0]
    result.scenes = [eqx.tree_at(lambda s: s.state, v.scene, st) for v, st in zip(problem.views, states)]
    return _checked(problem, result, problem.u0, exempt=steps)


WINDOW = 3.0  # degrees either side of the current cutoff that the exact search looks at


def _window(problem: Problem, name: str, u) -> tuple[float, float]:
    c = float(problem.values(jnp.asarray(u, jnp.result_type(float)))[name])
    return (c - WINDOW, c + WINDOW)


def _surrogate_start(problem: Problem, solve_kwargs) -> np.ndarray:
    """The raw parameters of a smooth surrogate fit: the same views and parameters with
    per-fragment shading and the spot cone's edge box-filtered over a pixel
    (``spot_antialias``), where a cutoff has a gradient; it starts the exact search near
    the answer (the two models differ only inside the triangles)."""
    views = [View(eqx.tree_at(lambda s: s.settings, v.scene, _per_fragment(v.scene.settings)), v.target,
                  mask=w, name=v.name) for v, w in zip(problem.views, problem.weights)]
    surrogate = Problem(views, problem.spec, problem.mode, per_view=[n for n in problem.spec.names
                                                                     if n not in problem.shared.names],
                        gain=problem.gain, loss=problem.loss, loss_scale=problem.loss_scale,
                        exclude_saturated=False, soft=problem.soft, devices=problem.devices, spot_antialias=True)
    result = solve(surrogate, **solve_kwargs)
    if result.code == "interrupted":  # Ctrl-C before the real fit began: nothing to keep
        raise KeyboardInterrupt
    return np.asarray(result.u if np.all(np.isfinite(result.u)) else problem.u0, np.float64)


def _per_fragment(settings):
    kw = {f: getattr(settings, f) for f in settings.__dataclass_fields__}
    kw["shading"] = "PER_FRAGMENT"
    return type(settings)(**kw)


def _checked(problem: Problem, result: Result, u0, exempt=()) -> Result:
    """``result`` with ``code = "not_fitted"`` when a parameter (not in ``exempt``) did not
    move (beyond the working precision's rounding of the start) and has no gradient at the
    end either: the solve could not have moved it."""
    if not result.success:
        return result
    owner = np.asarray(problem.raw_owner())
    u0 = np.asarray(u0, np.float64)
    du = np.abs(np.asarray(result.u, np.float64) - u0)
    eps = float(jnp.finfo(jnp.result_type(float)).eps)  # u0 goes through the working dtype and back
    fixed = du <= 64 * eps * (1 + np.abs(u0))
    still = [n for i, n in enumerate(problem.names) if n not in exempt and np.all(fixed[owner == i])]
    if still:
        dead = set(zero_gradient(problem, result.u))
        still = [n for n in still if n in dead]
    if still:
        result.code = "not_fitted"
        result.warnings.append(f"{', '.join(still)} did not move from the start value and has no gradient: not "
                               "fitted")
        result.message = f"not fitted: {', '.join(still)} did not move ({result.message})"
    return result
