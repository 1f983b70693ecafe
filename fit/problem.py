"""The least-squares problem: views (scene + target image + mask) and their residuals.

For view v with pixel mask w_v (mask, minus saturated and non-finite target pixels) the
residual is, per pixel and RGB channel,

    r_v = w_v * ( g_v * render(state_v(u))[..., :3]  -  target_v[..., :3] )

flattened and concatenated over views; ``g_v`` is the optional per-view gain (exposure),
``state_v(u)`` the view's own scene state with the free leaves taken from the raw vector
``u`` (shared parameters from its shared block, ``per_view`` ones from the view's block).
A robust loss replaces r by ``sqrt(w(r)) r`` with the weight ``w(r) = 2 rho(r) / r^2``, so
that ``0.5 * sum r~^2 = sum rho(r)``: Huber ``rho = r^2/2`` (|r| <= delta) else
``delta |r| - delta^2 / 2``; Cauchy ``rho = delta^2 / 2 log(1 + (r/delta)^2)``
(``delta = loss_scale``, in linear image units).

Visibility does not depend on materials or lights, so each view is rasterized once, when
the problem is built (hard mode: OpenGL's coverage; soft: SoftRas fragments), and only the
shading runs in the fit. Views whose scenes have the same shapes and the same static
lighting key are stacked and evaluated with one ``vmap``; when several JAX devices exist,
each stack is sharded over a ``"views"`` mesh axis (``jax.sharding.NamedSharding``) so each
device computes the residuals of its own views. Other views are evaluated one by one and
their residuals concatenated.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import jaxlight
from jaxlight.pipeline import SoftSettings, plan_scene, rasterize_scene, render

from .errors import FitError
from .params import FreeSet, Param
from .transforms import Bounded

__all__ = ["View", "Problem", "LOSSES"]

LOSSES = ("l2", "huber", "cauchy")
GAIN = Param("gain", "scalar", field="gain", transform=Bounded(0.0, None))


@dataclasses.dataclass(frozen=True, eq=False)
class View:
    """One target image and the scene that should reproduce it.

    ``target``: (H, W, 3) or (H, W, 4) float, linear (only RGB is compared), or an object with
    ``.image`` and ``.mask`` (what :func:`fit.load_target` returns). ``mask``: (H, W) bool,
    True where the pixel counts (default: every pixel). The size must match the scene's
    viewport. NaN or infinite target values inside the mask are an error.
    """

    scene: jaxlight.Scene
    target: np.ndarray
    mask: np.ndarray | None = None
    name: str = "v0"

    def __post_init__(self):
        target, mask = self.target, self.mask
        if hasattr(target, "image") and not isinstance(target, np.ndarray):
            if mask is None:
                mask = getattr(target, "mask", None)
            target = target.image
        target = np.asarray(target, np.float32)
        w, h = self.scene.camera.width, self.scene.camera.height
        if target.ndim != 3 or target.shape[2] not in (3, 4):
            raise FitError(f"view {self.name!r}: target has shape {target.shape}; allowed: (H, W, 3) or (H, W, 4)")
        if target.shape[:2] != (h, w):
            raise FitError(f"view {self.name!r}: target is {target.shape[1]}x{target.shape[0]} pixels but the "
                           f"scene's viewport is {w}x{h}; allowed: the viewport size")
        if mask is None:
            mask = np.ones((h, w), bool)
        mask = np.asarray(mask)
        if mask.shape != (h, w):
            raise FitError(f"view {self.name!r}: mask has shape {mask.shape}; allowed: ({h}, {w}) (H, W)")
        if mask.dtype != bool:
            raise FitError(f"view {self.name!r}: mask has dtype {mask.dtype}; allowed: bool")
        bad = ~np.all(np.isfinite(target[..., :3]), axis=-1) & mask
        if bad.any():
            raise FitError(f"view {self.name!r}: the target has {int(bad.sum())} pixels with NaN or infinite "
                           f"values inside the mask (of {int(mask.sum())} masked-in pixels); allowed: finite "
                           "values (mask such pixels out)")
        object.__setattr__(self, "target", target)
        object.__setattr__(self, "mask", mask)


def _robust(r, loss: str, delta: float):
    if loss == "l2":
        return r
    a = jnp.abs(r)
    if loss == "huber":
        safe = jnp.where(a > delta, a, 1.0)
        w = jnp.where(a > delta, (2 * delta * safe - delta**2) / safe**2, 1.0)
    else:  # cauchy
        u = (r / delta) ** 2
        safe = jnp.where(u > 1e-6, u, 1.0)
        w = jnp.where(u > 1e-6, jnp.log1p(safe) / safe, 1.0 - 0.5 * u)
    return jnp.sqrt(w) * r


def _signature(tree) -> tuple:
    leaves, treedef = jax.tree.flatten(tree)
    return (treedef, tuple((np.shape(x), np.dtype(x.dtype).str if hasattr(x, 'dtype') else type(x).__name__)
                           for x in leaves))


@dataclasses.dataclass(frozen=True, eq=False)
class _Group:
    """Views evaluated together: stacked data (leading axis = views) and their indices."""

    views: tuple[int, ...]  # indices into Problem.views; padded entries repeat the last
    real: int  # how many of ``views`` are real (the rest pad to a multiple of the devices)
    features: jaxlight.Features
    data: tuple  # (scene, fragments, target RGB, weight) stacked when batched
    batched: bool


class Problem:
    """Residuals of one or many views for the free parameters of ``spec``.

    Args:
        views: a :class:`View` or a list of them (names must differ).
        spec: the free parameters (:func:`fit.free`).
        mode: ``"hard"`` (OpenGL's rasterization, visibility computed once per view) or
            ``"soft"`` (SoftRas blending, ``soft`` settings).
        per_view: names of ``spec`` that take a separate value in each view (for example a
            light that moves between photographs); the others are shared.
        gain: add a per-view exposure gain ``g_v > 0`` (start 1) multiplying the render.
        loss: ``"l2"``, ``"huber"`` or ``"cauchy"`` (scale ``loss_scale``).
        exclude_saturated: leave out pixels whose target is >= 1 in any RGB channel (a clipped
            photograph says only "at least 1" there).
        devices: the devices to shard views over (default ``jax.devices()``; one device: no
            sharding).
        spot_antialias: render with the spot cone's edge box-filtered at the pixel scale
            (hard mode, per-fragment shading: ``jaxlight.render(..., spot_antialias=True)``),
            so that a freed ``spot_cutoff`` has a gradient wherever the edge crosses a pixel.
            With the exact (GL) cone, use :func:`fit.fit_cutoff` instead.
    """

    def __init__(self, views: View | Sequence[View], spec: FreeSet, mode: Literal["hard", "soft"] = "hard", *,
                 per_view: Sequence[str] = (), gain: bool = False, loss: str = "l2", loss_scale: float = 0.05,
                 exclude_saturated: bool = True, soft: SoftSettings = SoftSettings(), devices=None,
                 spot_antialias: bool = False):
        views = [views] if isinstance(views, View) else list(views)
        if spot_antialias and (mode != "hard" or any(v.scene.settings.shading != "PER_FRAGMENT" for v in views)):
            raise FitError("Problem: spot_antialias=True needs mode='hard' and every view's scene "
                           "settings.shading = 'PER_FRAGMENT'")
        self.spot_antialias = bool(spot_antialias)
        if not views:
            raise FitError("Problem: no views; allowed: one or more fit.View")
        names = [v.name for v in views]
        if len(set(names)) != len(names):
            raise FitError(f"Problem: view names {names} repeat; allowed: distinct names")
        if mode not in ("hard", "soft"):
            raise FitError(f"Problem: mode = {mode!r}; allowed: 'hard', 'soft'")
        if loss not in LOSSES:
            raise FitError(f"Problem: loss = {loss!r}; allowed: {', '.join(map(repr, LOSSES))}")
        if not loss_scale > 0:
            raise FitError(f"Problem: loss_scale = {loss_scale!r}; allowed: > 0")
        stray = [n for n in per_view if n not in spec.names]
        if stray:
            raise FitError(f"Problem: per_view name {stray[0]!r} is not among the free parameters {list(spec.names)}")
        self.views, self.spec, self.mode, self.soft = tuple(views), spec, mode, soft
        self.loss, self.loss_scale, self.gain = loss, float(loss_scale), bool(gain)
        self.shared = spec.subset([n for n in spec.names if n not in per_view])
        view_params = [spec[n] for n in spec.names if n in per_view] + ([GAIN] if gain else [])
        self.per_view = dataclasses.replace(spec, params=tuple(view_params))
        self.devices = list(jax.devices()) if devices is None else list(devices)

        # initial raw vector: shared block, then one block per view
        u0 = [self.shared.raw_init()]
        self.notes = list(spec.notes)
        for v in views:
            vals = {}
            for p in self.per_view.params:
                if p is GAIN:
                    vals["gain"] = np.float64(1.0)
                elif p.name in spec.explicit:
                    vals[p.name] = spec.init[p.name]
                else:
                    x = p.get(v.scene.state)
                    if isinstance(p.transform, Bounded):
                        x, _, outside = p.transform.inside(x)
                        if outside:
                            raise FitError(f"view {v.name!r}: {p.name} = {np.asarray(x).tolist()} is outside its bounds "
                                           f"{p.transform.describe()}")
                    vals[p.name] = x
            u0.append(self.per_view.raw_init(vals))
        self.u0 = np.concatenate(u0)

        # masks: user mask, finite, not saturated
        self.weights, excluded = [], 0
        for v in views:
            t = v.target[..., :3]
            w = v.mask & np.all(np.isfinite(t), axis=-1)
            if exclude_saturated:
                sat = np.any(t >= 1.0, axis=-1) & w
                excluded += int(sat.sum())
                w = w & ~sat
            self.weights.append(w)
        if excluded:
            self.notes.append(f"{excluded} saturated target pixels (>= 1 in some channel) left out")
        self.num_residuals = 3 * int(sum(w.sum() for w in self.weights))
        self.scale = 1.0 / np.sqrt(max(self.num_residuals, 1))

        # static key per view (the free terms kept live), visibility once per view
        keep = spec.keep
        feats = []
        for v in views:
            start = spec.apply(v.scene.state, {k: jnp.asarray(x, jnp.result_type(float)) for k, x in spec.init.items()
                                               if k in self.shared.names})
            feats.append(jaxlight.features_of(start, keep))
        self.fragments = _rasterize_all(views, mode, soft)
        self.groups = self._group(feats)

    @property
    def num_params(self) -> int:
        return len(self.u0)

    @property
    def names(self) -> list[str]:
        """Natural-value names: shared names, then ``"<view>:<name>"`` per view."""
        return list(self.shared.names) + [f"{v.name}:{p.name}" for v in self.views for p in self.per_view.params]

    def _data(self, k: int):
        v = self.views[k]
        target = jnp.asarray(np.where(self.weights[k][..., None], v.target[..., :3], 0.0), jnp.result_type(float))
        weight = jnp.asarray(self.weights[k], target.dtype)
        s = v.scene  # its arrays (the name and description are text, not data)
        return ((s.state, s.mesh, s.camera, s.settings), self.fragments[k], target, weight)

    def _group(self, feats) -> list[_Group]:
        buckets: dict = {}
        for k in range(len(self.views)):
            key = (feats[k], _signature(self._data(k)))
            buckets.setdefault(key, []).append(k)
        groups = []
        n_dev = len(self.devices)
        for (features, _), ks in buckets.items():
            if len(ks) == 1 and n_dev == 1:
                groups.append(_Group(tuple(ks), 1, features, self._data(ks[0]), False))
                continue
            padded = ks + [ks[-1]] * ((-len(ks)) % n_dev)
            data = [self._data(k) for k in padded]
            stacked = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *data)
            # padding views contribute nothing: weight 0
            w = stacked[3].at[len(ks):].set(0.0)
            stacked = (*stacked[:3], w)
            if n_dev > 1:
                mesh = jax.sharding.Mesh(np.array(self.devices), ("views",))
                sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("views"))
                stacked = jax.device_put(stacked, sharding)
            groups.append(_Group(tuple(padded), len(ks), features, stacked, True))
        return groups

    # -------------------------------------------------------------------- the residual function

    def args(self):
        """The traced data of the residual function (stacked, possibly sharded, views)."""
        return tuple(g.data for g in self.groups)

    def _view_residual(self, features, u_shared, u_view, data, robust=True):
        (state, mesh, camera, settings), fragments, target, weight = data
        values = {**self.shared.unpack(u_shared), **self.per_view.unpack(u_view)}
        scene = jaxlight.Scene(self.spec.apply(state, values), mesh, camera, settings)
        img = render(scene, self.mode, self.soft, features=features, fragments=fragments,
                     spot_antialias=self.spot_antialias)[..., :3]
        if self.gain:
            img = values["gain"] * img
        r = (img - target) * weight[..., None]
        r = _robust(r, self.loss, self.loss_scale) if robust else r
        # scaled to RMS units, so the solvers' damping and tolerances do not depend on the
        # number of pixels (the minimiser and the standard errors do not change)
        return (r * self.scale).reshape(-1)

    def residuals(self, u, args, robust: bool = True):
        """The flat residual vector at raw parameters ``u`` (traceable; ``args = self.args()``)."""
        ns = self.shared.raw_size
        nv = self.per_view.raw_size
        u_shared = u[:ns]
        u_views = u[ns:].reshape(len(self.views), nv)
        out = []
        for g, data in zip(self.groups, args):
            if g.batched:
                idx = jnp.asarray(g.views)
                f = jax.vmap(lambda uv, d: self._view_residual(g.features, u_shared, uv, d, robust))
                out.append(f(u_views[idx], data).reshape(-1))
            else:
                out.append(self._view_residual(g.features, u_shared, u_views[g.views[0]], data, robust))
        return jnp.concatenate(out) if len(out) > 1 else out[0]

    def values(self, u) -> dict[str, np.ndarray]:
        """Natural values ``{name: np.ndarray}`` at raw ``u`` (names as :attr:`names`)."""
        u = jnp.asarray(u)
        ns, nv = self.shared.raw_size, self.per_view.raw_size
        out = {k: np.asarray(x, np.float64) for k, x in self.shared.unpack(u[:ns]).items()}
        for j, v in enumerate(self.views):
            block = u[ns + j * nv: ns + (j + 1) * nv]
            out.update({f"{v.name}:{k}": np.asarray(x, np.float64) for k, x in self.per_view.unpack(block).items()})
        return out

    def natural_flat(self, u):
        """All natural values concatenated in :attr:`names` order (traceable)."""
        ns, nv = self.shared.raw_size, self.per_view.raw_size
        parts = [jnp.atleast_1d(x) for x in self.shared.unpack(u[:ns]).values()]
        for j in range(len(self.views)):
            parts += [jnp.atleast_1d(x) for x in self.per_view.unpack(u[ns + j * nv: ns + (j + 1) * nv]).values()]
        return jnp.concatenate(parts)

    def raw_owner(self) -> list[int]:
        """For each raw parameter, the index of its name in :attr:`names`."""
        out = [i for i, p in enumerate(self.shared.params) for _ in range(p.raw_size)]
        k = len(self.shared.params)
        for _ in self.views:
            for p in self.per_view.params:
                out += [k] * p.raw_size
                k += 1
        return out

    def hints(self) -> dict[str, str]:
        """Extra words for the warning about a parameter that has no effect."""
        out = {}
        for n in self.names:
            if n.split(":")[-1].endswith("spot_cutoff"):
                out[n] = ("; with per-vertex lighting the image depends on the cutoff only through which vertices "
                          "are inside the cone, so its gradient is zero almost everywhere; fit it with fit.fit_cutoff")
        return out

    def sizes(self) -> list[int]:
        """Number of natural values of each name in :attr:`names`."""
        return [p.size for p in self.shared.params] + [p.size for _ in self.views for p in self.per_view.params]

    def states(self, u) -> list[jaxlight.LightingState]:
        """Each view's fitted state at raw ``u`` (concrete)."""
        u = jnp.asarray(u)
        ns, nv = self.shared.raw_size, self.per_view.raw_size
        shared = self.shared.unpack(u[:ns])
        out = []
        for j, v in enumerate(self.views):
            vals = {**shared, **self.per_view.unpack(u[ns + j * nv: ns + (j + 1) * nv])}
            vals.pop("gain", None)
            st = self.spec.apply(v.scene.state, vals)
            st = _with_alpha(self.spec, st)
            out.append(st)
        return out


def _rasterize_all(views, mode: str, soft: SoftSettings) -> list:
    """Each view's fragments. Views whose draw calls have the same sizes share one
    rasterizer plan (the union of their plans: a plan is only a capacity), so the rasterizer
    compiles once for them instead of once per camera."""
    plans: dict = {}
    keys = []
    for v in views:
        s = v.scene
        key = (len(s.mesh.positions), len(s.mesh.triangles), s.camera.width, s.camera.height, s.settings)
        plan = plan_scene(s, mode, soft)
        plans[key] = plan if key not in plans else plans[key].union(plan)
        keys.append(key)
    return [rasterize_scene(v.scene, mode, soft, plan=plans[k], compact=True) for v, k in zip(views, keys)]


def _with_alpha(spec: FreeSet, state):
    from .params import _set_alpha

    for name, a in spec.init_alpha.items():
        p = spec[name]
        state = _set_alpha(p, state, jnp.asarray(p._leaf(state)).at[3].set(a))
    return state
