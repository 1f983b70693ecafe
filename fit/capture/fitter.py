"""One capture fit from start to result: the solve, the statistics, the fitted scene.

    problem = CaptureProblem(scene, cameras, photos, ["mesh.colors", "lights[0].position"])
    result = fit_capture(problem)          # CaptureResult
    result.colours, result.stderr, result.pixels, result.views, result.seen
    result.values, result.value_stderr     # the globals, natural units (world frame)

Colours only: :func:`fit.capture.albedo.solve_colours`. With globals:
:func:`fit.capture.varpro.solve_joint`. A free global whose reduced gradient column is zero
at the start (it has no effect on any photo there, e.g. a spot cutoff under per-vertex
lighting, a light term the material cannot reflect) is refused before anything is solved:
never reported fitted while it did not move.
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import numpy as np

import jaxlight
from jaxlight.mesh import Mesh

from ..errors import FitError
from ..params import natural_jacobian
from .albedo import solve_colours
from .engine import Engine
from .problem import CaptureProblem
from .stats import colour_variances, noise_variance, visibility
from .varpro import solve_joint

__all__ = ["CaptureResult", "fit_capture"]


@dataclasses.dataclass
class CaptureResult:
    """Colours (N, 3) and their ``stderr``; ``pixels``/``views`` that saw each vertex and
    ``seen`` (determined; the others kept their start value); the globals ``values`` and
    ``value_stderr`` (natural units, world frame); ``u`` (raw globals); ``rmse`` (weighted
    RMS of the residuals in linear units), ``loss``; ``history`` ``(seconds, loss, stage)``;
    ``compile_time``, ``solve_time`` (seconds, apart); ``cg_steps``; ``scene`` (the start
    scene with the fitted colours and globals, lights in world coordinates);
    ``warnings``/``notes``."""

    colours: np.ndarray
    stderr: np.ndarray
    pixels: np.ndarray
    views: np.ndarray
    seen: np.ndarray
    values: dict
    value_stderr: dict
    u: np.ndarray
    rmse: float
    loss: float
    history: list
    compile_time: float
    solve_time: float
    cg_steps: list
    scene: jaxlight.Scene
    warnings: list
    notes: list
    iterates: list = dataclasses.field(default_factory=list)  # (seconds, colours) after each colour step

    @property
    def unseen(self) -> int:
        return int((~self.seen).sum())

    def table(self) -> str:
        lines = [f"colours: {len(self.seen)} vertices, {int(self.seen.sum())} determined by the photos, "
                 f"{self.unseen} not seen (kept their start value); median stderr "
                 f"{np.median(self.stderr[self.seen]) if self.seen.any() else float('nan'):.3g}"]
        for k, v in self.values.items():
            se = np.atleast_1d(self.value_stderr[k])
            vals = ", ".join(f"{a:.5g} +- {b:.2g}" for a, b in zip(np.atleast_1d(v), se))
            lines.append(f"{k}: [{vals}]")
        lines.append(f"rmse {self.rmse:.4g}  compile {self.compile_time:.2f} s  solve {self.solve_time:.2f} s")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


ABSORBED = 1e-4  # |reduced column| / |column| below this: the colours absorb the parameter's effect


def _check_effect(engine: Engine, lin) -> None:
    """FitError for a free global with no effect on the photos at the start, or one whose
    effect the free colours absorb exactly (its reduced Jacobian column vanishes)."""
    prob = engine.problem
    if not prob.num_globals:
        return
    ju = np.asarray(lin.ju, np.float64)
    full = np.sqrt(np.sum(ju ** 2, axis=(0, 1)))
    if prob.free_colours:
        _, jr, _ = jax.device_get(engine.projected_globals(lin))
        reduced = np.sqrt(np.sum(np.asarray(jr, np.float64) ** 2, axis=(0, 1)))
    else:
        reduced = full
    k = 0
    for p in prob.spec.params:
        f, r = full[k:k + p.raw_size], reduced[k:k + p.raw_size]
        k += p.raw_size
        cutoff = (" (per vertex the photos depend on a spot cutoff only through which vertices are inside the "
                  "cone, so its gradient is zero: use shading PER_FRAGMENT, whose fit smooths the cone's edge over a "
                  "pixel, or fix the cutoff)") if p.field == "spot_cutoff" else ""
        if np.all(f <= 1e-12 * max(full.max(initial=0.0), 1e-300)):
            raise FitError(f"--free {p.name}: changing it does not change any photo at the start (its gradient is "
                           f"zero){cutoff}; allowed: parameters that affect the images: fix it, or start it where it "
                           "matters")
        if np.all(r <= ABSORBED * f):
            raise FitError(f"--free {p.name}: with the per-vertex colours free, its effect on the photos is absorbed "
                           "by the colours (with the colours solved its gradient is zero: "
                           f"{float(np.max(r / np.maximum(f, 1e-300))):.1e} of its own), so the photos do not determine "
                           "it; allowed: a parameter the colours cannot mimic: with per-vertex (Gouraud) shading a "
                           "diffuse light's change is a per-vertex factor, so fit lights with shading PER_FRAGMENT "
                           "(the light then varies inside each triangle), or fix it")


def fit_capture(problem: CaptureProblem, *, loss: str = "l2", loss_scale: float = 0.05, progress: bool = True,
                search_evaluations: int = 200, lm_steps: int = 30) -> CaptureResult:
    """Fit ``problem`` (module docstring)."""
    import tqdm  # as fit.solve: only when a fit runs

    engine = Engine(problem, loss=loss, loss_scale=loss_scale)
    t0 = time.perf_counter()
    bar = tqdm.tqdm(desc="fit [capture]", disable=not progress, leave=False)
    try:
        if problem.num_globals:
            _check_effect(engine, engine.linearize(problem.colours0, problem.u0))
            js = solve_joint(engine, search_evaluations=search_evaluations, lm_steps=lm_steps, progress=bar, t0=t0)
            sol, u, x, jr, h = js.colours, js.u, js.x, js.jr, js.h
            history, warnings = js.history, js.colours.warnings + js.warnings
        else:
            sol = solve_colours(engine, problem.u0, problem.colours0, progress=bar, t0=t0)
            u, x, jr, h = problem.u0, None, None, None
            history, warnings = [(t, l, "colours") for t, l in sol.history], list(sol.warnings)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    lin = sol.lin
    r = np.asarray(lin.r, np.float64)
    W = np.asarray(lin.J.weights, np.float64)
    vid = np.asarray(lin.J.vertices)
    if h is None:
        from .linear import robust_weights

        h = np.asarray(robust_weights(np.asarray(lin.r), loss, loss_scale, np), np.float64)
    pixels, views = visibility(problem.corners, problem.weights, problem.num_vertices)
    diag = np.zeros((problem.num_vertices, 3))
    np.add.at(diag, vid.reshape(-1), ((W ** 2) * h[:, None, :]).reshape(-1, 3))
    determined = (diag > 1e-20) & (pixels[:, None] > 0) & problem.free_colours
    m = problem.num_residuals
    sigma2 = noise_variance(r, h, m, int(determined.sum()), problem.num_globals)
    var = colour_variances(W, vid, h, problem.num_vertices, determined) * sigma2 if problem.free_colours else \
        np.full((problem.num_vertices, 3), np.inf)
    values = problem.global_values(u)
    value_se: dict = {}
    if problem.num_globals:
        A = np.einsum("rcp,rc,rcq->pq", jr, h, jr)
        try:
            cov_u = np.linalg.inv(A) * sigma2
        except np.linalg.LinAlgError:
            cov_u = np.full(A.shape, np.inf)
        T = natural_jacobian(problem.spec, u)
        cov_x = T @ cov_u @ T.T
        se = np.sqrt(np.where(np.diag(cov_x) >= 0, np.diag(cov_x), np.inf))
        k = 0
        for p in problem.spec.params:
            value_se[p.name] = se[k] if p.size == 1 else se[k:k + p.size]
            k += p.size
        if problem.free_colours:
            var = var + np.einsum("ncp,pq,ncq->nc", x, cov_u, x)
    stderr = np.where(determined, np.sqrt(np.maximum(var, 0.0)), np.inf)
    seen = determined.all(axis=1) if problem.free_colours else pixels > 0
    rgba = np.c_[sol.colours, np.asarray(problem.alpha, np.float64)]
    scene = _fitted_scene(problem, rgba, u)
    rmse = float(np.sqrt(np.sum(r * r) / max(m, 1)))
    notes = list(problem.notes)
    at_bound = int(((sol.colours <= 0) | (sol.colours >= 1))[determined].sum()) if problem.free_colours else 0
    if at_bound:
        notes.append(f"{at_bound} determined colour channels ended on a bound of [0, 1]")
    return CaptureResult(colours=sol.colours, stderr=stderr, pixels=pixels, views=views, seen=seen, values=values,
                         value_stderr=value_se, u=np.asarray(u, np.float64), rmse=rmse, loss=sol.loss,
                         history=history, compile_time=engine.compile_time,
                         solve_time=max(wall - engine.compile_time, 0.0), cg_steps=sol.cg_steps, scene=scene,
                         warnings=warnings, notes=notes, iterates=list(sol.iterates))


def _fitted_scene(problem: CaptureProblem, rgba: np.ndarray, u) -> jaxlight.Scene:
    s = problem.scene
    m = s.mesh
    dtype = np.asarray(m.positions).dtype
    mesh = Mesh(m.positions, m.normals, m.triangles, rgba.astype(dtype if dtype.kind == "f" else np.float32))
    state = problem.world_state(jax.numpy.asarray(u, problem.alpha.dtype)) if problem.num_globals else s.state
    return eqx.tree_at(lambda sc: (sc.state, sc.mesh), s, (state, mesh), is_leaf=lambda x: x is None)
