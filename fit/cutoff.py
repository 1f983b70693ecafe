"""An honest fit of a spot cutoff: an exact search over the cutoffs where the image changes.

With per-vertex lighting a spot's cutoff enters the image only through the cone test of
each vertex, ``v_i . s >= cos(cutoff)``, i.e. ``theta_i <= cutoff`` with ``theta_i`` the
angle (degrees) between the spot direction and the ray from the light to vertex i. Sorting
the angles cuts [0, 90] into intervals ``[theta_(k), theta_(k+1))`` on each of which the set
of lit vertices, hence the image, is constant: the loss is a step function of the cutoff
and its gradient is zero almost everywhere. :func:`fit_cutoff` therefore evaluates the
exact loss once per interval (at its midpoint), takes the best, merges it with its
neighbours that give the same loss (the same image), and reports that interval: every
cutoff in it explains the images equally well, and no finer answer exists.

The other parameters are held at ``u`` (default: the problem's start; pass a smooth fit's
``result.u`` to search after it). The light's position and spot direction are taken from
each view's state at ``u``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxlight import transform

from .errors import FitError
from .problem import Problem

__all__ = ["CutoffResult", "fit_cutoff", "cone_angles"]


@dataclasses.dataclass
class CutoffResult:
    """The best cutoff (``value``, the interval's midpoint, degrees), the ``interval``
    ``[lo, hi)`` of cutoffs that give the same image, the loss there (``0.5 * sum r^2``
    of the problem's scaled residuals), the raw parameters with the cutoff set (``u``), and
    every candidate interval with its loss (``candidates``: (lo, hi, loss) rows)."""

    name: str
    value: float
    interval: tuple[float, float]
    loss: float
    rmse: float
    u: np.ndarray
    candidates: np.ndarray
    evaluations: int


def cone_angles(scene, light: int, state=None) -> np.ndarray:
    """Angle (degrees, float64) between light ``light``'s spot direction and the ray from
    the light to each mesh vertex, in eye space; NaN for a vertex at the light."""
    state = scene.state if state is None else state
    L = state.lights[light]
    V = np.asarray(transform.eye_positions(jnp.asarray(scene.camera.modelview),
                                           jnp.asarray(scene.mesh.positions, scene.camera.modelview.dtype)),
                   np.float64)
    pos = np.asarray(L.position, np.float64)
    s = np.asarray(L.spot_direction, np.float64)
    s = s / np.linalg.norm(s)
    if pos[3] != 0:
        v = V - pos[:3] / pos[3]
    else:  # a directional spot: one ray for every vertex (Mesa and SPEC.md)
        v = np.broadcast_to(-pos[:3], V.shape)
    n = np.linalg.norm(v, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.clip((v @ s) / n, -1.0, 1.0)
    return np.degrees(np.arccos(c))


def fit_cutoff(problem: Problem, name: str = "lights[0].spot_cutoff", u=None, *, batch: int = 32,
               window: tuple[float, float] | None = None) -> CutoffResult:
    """Exact search of the cutoff ``name`` (a free, shared parameter of ``problem``);
    ``window=(lo, hi)`` searches only the intervals inside it (degrees)."""
    if name not in problem.shared.names:
        raise FitError(f"fit_cutoff: {name!r} is not a shared free parameter of the problem "
                       f"(free: {list(problem.shared.names)})")
    p = problem.shared[name]
    if not name.endswith("spot_cutoff"):
        raise FitError(f"fit_cutoff: {name!r} is not a spot cutoff; allowed: 'lights[i].spot_cutoff'")
    per_fragment = [v.name for v in problem.views if v.scene.settings.shading == "PER_FRAGMENT"]
    if per_fragment:
        raise FitError(f"fit_cutoff: views {per_fragment} use PER_FRAGMENT shading, where the cone test is per "
                       "pixel, not per vertex; allowed: PER_VERTEX views")
    light = p.light
    u = np.asarray(problem.u0 if u is None else u, np.float64).copy()
    offset = sum(q.raw_size for q in problem.shared.params[:problem.shared.params.index(p)])
    states = problem.states(jnp.asarray(u, jnp.result_type(float)))
    angles = np.concatenate([cone_angles(v.scene, light, st) for v, st in zip(problem.views, states)])
    angles = np.unique(angles[np.isfinite(angles) & (angles > 0) & (angles < 90)])
    lo, hi = p.transform.lo, p.transform.hi
    if window is not None:
        lo, hi = max(lo, float(window[0])), min(hi, float(window[1]))
        if not lo < hi:
            raise FitError(f"fit_cutoff: window = {window!r} is outside the bounds {p.transform.describe()}")
    edges = np.concatenate([[lo], angles[(angles > lo) & (angles < hi)], [hi]])
    mids = 0.5 * (edges[:-1] + edges[1:])
    raw = p.transform.inverse(mids)

    args = problem.args()
    base = jnp.asarray(u, jnp.result_type(float))
    cache = problem.__dict__.setdefault("_cutoff_losses", {})  # one compiled search per problem and offset
    if offset not in cache:
        @jax.jit
        def losses(raws, base, args):
            def one(r):
                r_ = problem.residuals(base.at[offset].set(r), args)
                return 0.5 * jnp.sum(r_ * r_)

            return jax.lax.map(one, raws)

        cache[offset] = losses
    losses = cache[offset]

    pad = (-len(raw)) % batch
    raws = np.concatenate([raw, np.full(pad, raw[-1])]).reshape(-1, batch)
    L = np.concatenate([np.asarray(losses(jnp.asarray(r, base.dtype), base, args), np.float64)
                        for r in raws])[:len(raw)]
    k = int(np.argmin(L))
    a = b = k
    while a > 0 and L[a - 1] == L[k]:
        a -= 1
    while b < len(L) - 1 and L[b + 1] == L[k]:
        b += 1
    interval = (float(edges[a]), float(edges[b + 1]))
    value = 0.5 * (interval[0] + interval[1])
    u_best = u.copy()
    u_best[offset] = p.transform.inverse(np.atleast_1d(value))[0]
    rmse = float(np.sqrt(2 * L[k]) / problem.scale / np.sqrt(max(problem.num_residuals, 1)))
    return CutoffResult(name=name, value=value, interval=interval, loss=float(L[k]), rmse=rmse, u=u_best,
                        candidates=np.stack([edges[:-1], edges[1:], L], axis=1), evaluations=len(raw))
