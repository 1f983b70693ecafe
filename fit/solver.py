"""Run an optimistix solver on a :class:`~fit.problem.Problem`, one jitted step at a time.

The loop is optimistix's own (``solver.init``, then ``solver.step`` and
``solver.terminate`` until done), driven from Python so that it can show a progress bar,
record a history and stop early. One step (step + terminate + the loss at the accepted
point) is compiled once, ahead of time, and its compile time is reported apart.

Stopping, in order: the solver says it has converged (optimistix's Cauchy test with
``rtol``/``atol`` on the parameters and the residuals: code ``"successful"``); the loss has
not decreased by more than ``stall_rtol`` (relative) over ``stall_steps`` steps (default 10;
100 for Adam, whose loss is not monotone) (the fit is
at its working precision: ``"stalled"``), or the raw parameters have moved by at most
``stall_xtol`` (relative to ``1 + |u|``) over those steps (``"stalled"`` too; both default
to 100 machine epsilons of the working dtype); ``callback(step, loss, values)`` returned True
(``"callback"``); Ctrl-C (``"interrupted"``: seen while a step runs, since the loop waits for
each step by polling rather than blocking; the parameters of the last completed step are
kept and nothing more is compiled, so the result is ready at once, without standard errors);
``max_steps`` (``"nonlinear_max_steps_reached"``);
a solver failure (its optimistix name); a non-finite step (``"nonfinite"``: the last finite
parameters are kept, so no NaN reaches the state).
"""

from __future__ import annotations

import time
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from jaxlight import interrupts

from .errors import FitError
from .problem import Problem
from .result import Result, standard_errors

__all__ = ["solve", "SOLVERS", "LINEAR_SOLVERS", "MATRIX_FREE_ABOVE"]

SOLVERS = ("lm", "gn", "dogleg", "bfgs", "adam")
LINEAR_SOLVERS = ("auto", "qr", "lsmr", "normal_cg")
MATRIX_FREE_ABOVE = 64  # "auto" solves matrix-free (LSMR) above this many raw parameters

# optimistix's outcomes by name (optx.RESULTS's own and those of the lineax.RESULTS it
# extends), looked up through its public attributes; tests check that they are all named
_RESULT_NAMES = ("successful", "max_steps_reached", "singular", "breakdown", "stagnation", "conlim",
                 "nonfinite_input", "nonlinear_max_steps_reached", "nonlinear_divergence", "nonfinite")
_RESULTS = {name: getattr(optx.RESULTS, name) for name in _RESULT_NAMES if hasattr(optx.RESULTS, name)}
MESSAGES = {
    "successful": "converged: the steps and the change of the residuals fell below rtol/atol",
    "stalled": "converged to working precision: the loss stopped decreasing",
    "callback": "stopped by the callback",
    "interrupted": "interrupted (Ctrl-C); the parameters of the last completed step are returned",
    "no_residuals": "nothing to fit: no pixel of any view is inside its mask (after leaving out saturated "
                    "and non-finite target pixels); the initial state is returned",
    "nonfinite": "a step produced non-finite (NaN or inf) values; the last finite parameters are returned",
    "nonlinear_max_steps_reached": "stopped after max_steps without converging",
    "nonlinear_divergence": "the solver diverged",
    "unknown_result": "the solver reported an outcome this version of fit does not name",
}


def _result_flags(result) -> jax.Array:
    """(len(_RESULTS),) bool: which of optimistix's outcomes ``result`` is (traceable)."""
    return jnp.stack([result == item for item in _RESULTS.values()])


def _result_name(flags) -> str:
    """The name of the outcome :func:`_result_flags` marked."""
    hit = np.flatnonzero(np.asarray(flags))
    return list(_RESULTS)[hit[0]] if hit.size else "unknown_result"


def _message(code: str) -> str:
    """fit's message for ``code``, else the first line of optimistix's own."""
    if code in MESSAGES:
        return MESSAGES[code]
    return optx.RESULTS[_RESULTS[code]].split("\n")[0] or code


def _linear_solver(name: str, p: int, dtype):
    if name not in LINEAR_SOLVERS:
        raise ValueError(f"linear_solver = {name!r}; allowed: {', '.join(map(repr, LINEAR_SOLVERS))}")
    if name == "auto":
        name = "lsmr" if p > MATRIX_FREE_ABOVE else "qr"
    tol = 1e-6 if dtype == jnp.float32 else 1e-10
    if name == "qr":
        return lx.QR()
    if name == "lsmr":
        return lx.LSMR(rtol=tol, atol=tol)
    return lx.Normal(lx.CG(rtol=tol, atol=tol))  # CG on the normal equations (lineax's NormalCG)


class MarquardtTrustRegion(optx.ClassicalTrustRegion):
    """optimistix's classical trust region with the damping started at the problem's scale.

    optimistix starts Levenberg-Marquardt at lambda = 1 (step size 1) in absolute units,
    whatever the curvature of the problem; with residuals in RMS units a colour's
    ``J^T J`` is about 1e-3, so lambda = 1 makes the first steps short gradient steps and
    the trust region needs several accepted steps (x3.5 each) to reach Gauss-Newton's.
    Here the first step (optimistix's evaluation of the start point) sets
    lambda_0 = ``tau`` * (the Gauss-Newton curvature along the gradient g = J^T r),
    ``tau * |J g|^2 / |g|^2``, after Madsen, Nielsen and Tingleff ("Methods for non-linear
    least squares problems", 2004: lambda_0 = tau * max diag(J^T J)), with the curvature
    along g instead of the largest diagonal entry (one JVP and one VJP, also for the
    matrix-free linear solvers). ``tau = 1``: along the gradient the first step goes half as
    far as Gauss-Newton's. (Their ``tau = 1e-3`` is nearly Gauss-Newton from the start: on
    the material fit from GL's defaults it ran into the sigmoid bounds as Gauss-Newton does;
    1e-2 to 1 all converged, and the albedo race took 5 steps instead of 11.) Only the first
    step evaluates it (a ``lax.cond``). A zero gradient or non-finite curvature keeps
    optimistix's 1.
    """

    tau: float = 1.0

    def step(self, first_step, y, y_eval, f_info, f_eval_info, state):
        step_size, accept, result, new_state = super().step(first_step, y, y_eval, f_info, f_eval_info, state)

        def initial(step_size):
            r = f_eval_info.residual
            g = f_eval_info.jac.transpose().mv(r)
            gg = sum(jnp.sum(x * x) for x in jax.tree_util.tree_leaves(g))
            Jg = f_eval_info.jac.mv(g)
            q = sum(jnp.sum(x * x) for x in jax.tree_util.tree_leaves(Jg)) / jnp.where(gg > 0, gg, 1)
            lam = self.tau * q
            ok = (gg > 0) & (lam > jnp.finfo(lam.dtype).tiny) & jnp.isfinite(lam)
            return jnp.where(ok, 1 / jnp.where(ok, lam, 1), step_size).astype(step_size.dtype)

        step_size = jax.lax.cond(first_step, initial, lambda s: s, step_size)
        return step_size, accept, result, type(new_state)(step_size=step_size)


class LevenbergMarquardt(optx.AbstractGaussNewton):
    """``optimistix.LevenbergMarquardt`` (damped Newton steps, QR by default, classical
    trust region) with the damping started at the problem's scale
    (:class:`MarquardtTrustRegion`)."""

    rtol: float
    atol: float
    norm: Callable
    descent: optx.DampedNewtonDescent
    search: MarquardtTrustRegion
    verbose: Callable

    def __init__(self, rtol: float, atol: float, linear_solver: lx.AbstractLinearSolver = lx.QR(), tau: float = 1.0):
        self.rtol, self.atol, self.norm = rtol, atol, optx.max_norm
        self.descent = optx.DampedNewtonDescent(linear_solver=linear_solver)
        self.search = MarquardtTrustRegion(tau=tau)
        self.verbose = _quiet


def _quiet(**kwargs) -> None:
    return None


def make_solver(name: str, rtol: float, atol: float, linear_solver: str, p: int, dtype, learning_rate: float):
    """(optimistix solver, is it a least-squares solver?)"""
    if name not in SOLVERS:
        raise ValueError(f"solver = {name!r}; allowed: {', '.join(map(repr, SOLVERS))}")
    ls = _linear_solver(linear_solver, p, dtype)
    if linear_solver == "auto" and isinstance(ls, lx.QR) and name in ("gn", "dogleg"):
        # undamped steps meet rank-deficient Jacobians (a parameter saturated by its bounds
        # transform): the pseudo-inverse keeps them finite where QR returns inf
        ls = lx.AutoLinearSolver(well_posed=False)
    if name == "lm":
        return LevenbergMarquardt(rtol, atol, linear_solver=ls), True
    if name == "gn":
        return optx.GaussNewton(rtol, atol, linear_solver=ls), True
    if name == "dogleg":
        return optx.Dogleg(rtol, atol, linear_solver=ls), True
    if name == "bfgs":
        return optx.BFGS(rtol, atol), False
    try:
        import optax
    except ImportError:
        raise FitError("solver 'adam' needs optax, which is not installed; install it with "
                       "pip install 'jaxlight[adam]' (or pip install optax), or use another solver "
                       "(lm, gn, dogleg, bfgs)") from None

    return optx.OptaxMinimiser(optax.adam(learning_rate), rtol, atol), False


def _loss_of(state, least_squares: bool, scale: float = 1.0):
    """0.5 * sum r^2 at the solver's accepted point, if its state holds it (else None)."""
    f_info = getattr(state, "f_info", None)
    if least_squares and f_info is not None and hasattr(f_info, "residual"):
        return 0.5 * jnp.sum(f_info.residual ** 2)
    if not least_squares and f_info is not None and hasattr(f_info, "f"):
        return f_info.f / scale
    return None


def solve(problem: Problem, solver: str = "lm", max_steps: int = 200, rtol: float = 1e-8, atol: float = 1e-8,
          progress: bool = True, *, linear_solver: str = "auto", learning_rate: float = 1e-2,
          callback: Callable[[int, float, dict], bool] | None = None, stall_steps: int | None = None,
          stall_rtol: float | None = None, stall_xtol: float | None = None, jac: str = "fwd") -> Result:
    """Fit ``problem`` and return a :class:`~fit.result.Result`.

    ``solver``: ``"lm"`` (Levenberg-Marquardt, default), ``"gn"`` (Gauss-Newton),
    ``"dogleg"``, ``"bfgs"`` or ``"adam"`` (``optax.adam(learning_rate)`` through
    ``optimistix.OptaxMinimiser``, the first-order baseline). ``linear_solver`` for the
    least-squares solvers: ``"qr"`` (dense), ``"lsmr"`` or ``"normal_cg"`` (matrix-free:
    only Jacobian-vector products), ``"auto"`` = QR up to :data:`MATRIX_FREE_ABOVE` raw
    parameters, LSMR above. ``"normal_cg"`` squares the condition number of the damped
    system: on a 7-parameter material fit started on its bounds it breaks down in float32
    (lineax's ``"singular"`` code after 8 steps, the state stays finite) and converges under
    x64 (28 steps); LSMR converges in float32 there. (For GN and Dogleg "auto" takes lineax's least-squares choice,
``AutoLinearSolver(well_posed=False)``, which survives a singular Jacobian). See the module
docstring for when it stops.
    """
    if not (isinstance(max_steps, int) and max_steps >= 0):
        raise ValueError(f"max_steps = {max_steps!r}; allowed: an integer >= 0")
    args = problem.args()
    u = jnp.asarray(problem.u0, jnp.result_type(float))
    dtype = u.dtype
    eps = float(jnp.finfo(dtype).eps)
    if stall_steps is None:  # Adam's loss is not monotone: judge it over a longer window
        stall_steps = 100 if solver == "adam" else 10
    if stall_rtol is None:
        stall_rtol = 100 * eps
    if stall_xtol is None:
        stall_xtol = 100 * eps
    opt, least_squares = make_solver(solver, rtol, atol, linear_solver, len(u), dtype, learning_rate)
    history: list = []
    if problem.num_residuals == 0:
        return _finish(problem, u, args, 0, 0.0, 0.0, "no_residuals", history, final=False)

    def residual_fn(y, a):
        return problem.residuals(y, a), None

    # minimisers see the loss relative to its initial value: their first step is a
    # gradient step of length |grad|, which then has the right scale
    loss_scale = 1.0
    if not least_squares:
        r0 = jax.jit(problem.residuals)(u, args)
        loss_scale = 1.0 / max(0.5 * float(jnp.sum(r0 * r0)), float(jnp.finfo(dtype).tiny))

    def scalar_fn(y, a):
        r = problem.residuals(y, a)
        return loss_scale * 0.5 * jnp.sum(r * r), None

    fn = residual_fn if least_squares else scalar_fn
    options = {"jac": jac} if least_squares else {}
    tags = frozenset()
    t0 = time.perf_counter()
    f_struct, aux_struct = jax.eval_shape(fn, u, args)
    state = eqx.filter_jit(lambda y, a: opt.init(fn, y, a, options, f_struct, aux_struct, tags))(u, args)
    dynamic, static = eqx.partition(state, eqx.is_array)

    def step(y, dynamic, a):
        st = eqx.combine(dynamic, static)
        y2, st2, _ = opt.step(fn, y, a, options, st, tags)
        done, result = opt.terminate(fn, y2, a, options, st2, tags)
        loss = _loss_of(st2, least_squares, loss_scale)
        if loss is None:  # the optax minimiser keeps the loss of the previous point only
            loss = scalar_fn(y2, a)[0] / loss_scale
        dyn2, _ = eqx.partition(st2, eqx.is_array)
        # everything the loop reads, in one call: no eager dispatch per step on the host
        finite = jnp.isfinite(loss) & jnp.all(jnp.isfinite(y2))
        return y2, dyn2, done, _result_flags(result), loss, finite, problem.natural_flat(y2)

    compiled = jax.jit(step).lower(u, dynamic, args).compile()
    layout = [(k, np.shape(v)) for k, v in problem.values(u).items()]

    def unflatten(flat: np.ndarray) -> dict[str, np.ndarray]:
        out, i = {}, 0
        for k, shape in layout:
            n = int(np.prod(shape))
            out[k] = flat[i:i + n].reshape(shape)
            i += n
        return out
    compile_time = time.perf_counter() - t0

    import tqdm

    bar = tqdm.tqdm(total=max_steps, desc=f"fit [{solver}]", disable=not progress, leave=False)
    code, steps = None, 0
    losses: list[float] = []
    us: list[np.ndarray] = [np.asarray(u, np.float64)]
    t_start = time.perf_counter()
    try:
        with interrupts.catching():  # the command line raises Ctrl-C here instead of exiting
            for steps in range(1, max_steps + 1):
                u2, dynamic2, done, result, loss, finite, flat = compiled(u, dynamic, args)
                _wait(finite)
                # one transfer for everything the loop reads on the host
                u_host, done, result, loss, finite, flat = jax.device_get((u2, done, result, loss, finite, flat))
                loss = float(loss)
                if not bool(finite):
                    code = "nonfinite"
                    steps -= 1
                    break
                u, dynamic = u2, dynamic2
                elapsed = time.perf_counter() - t_start
                values = unflatten(np.asarray(flat, np.float64))
                history.append((elapsed, loss, values))
                losses.append(loss)
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.4e}")
                name = _result_name(result)
                if name != "successful":
                    code = name
                    break
                if bool(done):
                    code = "successful"
                    break
                if callback is not None and callback(steps, loss, values):
                    code = "callback"
                    break
                us.append(np.asarray(u_host, np.float64))
                if len(losses) > stall_steps:
                    old = losses[-stall_steps - 1]
                    moved = np.max(np.abs(np.asarray(us[-stall_steps:]) - us[-stall_steps - 1]) / (1 + np.abs(us[-1])))
                    if old - min(losses[-stall_steps:]) <= stall_rtol * abs(old) or moved <= stall_xtol:
                        code = "stalled"
                        break
    except KeyboardInterrupt:
        code = "interrupted"
        steps = len(history)
    finally:
        bar.close()
    wall = time.perf_counter() - t_start
    if code is None:
        code = "nonlinear_max_steps_reached"
    return _finish(problem, u, args, steps, wall, compile_time, code, history, final=code != "interrupted")


def _wait(x: jax.Array) -> None:
    """Wait for ``x`` (an output of the step just dispatched) by polling, so that Python's
    signal handlers, Ctrl-C's among them, run while the step computes."""
    delay = 1e-4
    while not x.is_ready():
        time.sleep(delay)
        delay = min(2 * delay, 0.02)


def _final_fn(problem: Problem):
    """jit(u, args) -> (robust residuals, their Jacobian, plain residuals)."""

    def final(u, a):
        r = problem.residuals(u, a)
        J = jax.jacfwd(lambda y: problem.residuals(y, a))(u)
        plain = problem.residuals(u, a, robust=False) if problem.loss != "l2" else r
        return r, J, plain

    return jax.jit(final)


def _finish(problem: Problem, u, args, steps: int, wall: float, compile_time: float, code: str, history: list,
            final: bool = True) -> Result:
    names = problem.names
    sizes = problem.sizes()
    values = problem.values(u)
    warnings: list[str] = []
    if final:
        t0 = time.perf_counter()
        fn = _final_fn(problem)
        lowered = fn.lower(u, args).compile()
        compile_time += time.perf_counter() - t0

        r, J, plain = lowered(u, args)
        r, J, plain = (np.asarray(x, np.float64) for x in (r, J, plain))
        ok = np.all(np.isfinite(J)) and np.all(np.isfinite(r))
        T = np.asarray(jax.jacfwd(problem.natural_flat)(u), np.float64)
        raw_owner = problem.raw_owner()
        nat_owner = [i for i, s in enumerate(sizes) for _ in range(s)]
        m = problem.num_residuals
        if ok:
            stderr, w = standard_errors(J, float(r @ r), m, T, raw_owner, nat_owner, names, problem.hints())
        else:
            stderr = {n: np.full(s, np.inf) if s > 1 else np.float64(np.inf) for n, s in zip(names, sizes)}
            w = ["the Jacobian at the solution is not finite: stderr = inf"]
        warnings += w
        rss = float(plain @ plain) / problem.scale**2
        rmse = float(np.sqrt(rss / m))
        loss = 0.5 * float(r @ r)
    else:
        stderr = {n: np.full(s, np.inf) if s > 1 else np.float64(np.inf) for n, s in zip(names, sizes)}
        warnings.append(MESSAGES[code])
        rmse, loss = 0.0, 0.0
        if history:  # interrupted: the last completed step's loss (of the robust residuals, if any)
            loss = float(history[-1][1])
            rmse = float(np.sqrt(2 * loss / max(problem.num_residuals, 1))) / problem.scale
    psnr = float(10 * np.log10(1.0 / rmse**2)) if rmse > 0 else float("inf")
    states = problem.states(u)
    scenes = [eqx.tree_at(lambda s: s.state, v.scene, st) for v, st in zip(problem.views, states)]
    message = f"{_message(code)} ({steps} steps, rmse {rmse:.3g})"
    return Result(state=states[0], states=states, scenes=scenes, values=values, stderr=stderr, rmse=rmse,
                  psnr=psnr, steps=steps, wall_time=wall, compile_time=compile_time, code=code, message=message,
                  history=history, warnings=warnings, loss=loss, u=np.asarray(u), notes=list(problem.notes))
