"""Which leaves of the lighting state are free: names, defaults, initial values.

Every free parameter lives on an unbounded *raw* vector ``u`` and is mapped to its
*natural* (GL) value ``x`` by a transform of :mod:`fit.transforms` that keeps its bounds.
Colours free their R, G, B (the alpha keeps its value: the image's alpha is the diffuse
alpha, which a photograph does not measure). A bound is never reached by its transform, so
an initial value lying exactly on a bound (GL's default specular and emission are 0, the
shininess 0) is moved inside by 1 % of the interval (or by 0.01 from a one-sided bound) and
the move is listed in :attr:`FreeSet.notes`. An initial value outside its bounds, an unknown
name or a disabled light is a :class:`FitError` naming the parameter, the value and what is
allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
from typing import Iterable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from jaxlight.state import LightingState, StateError, _replace

from .errors import FitError
from .transforms import Bounded, Direction

__all__ = ["FitError", "FreeSet", "Param", "free", "ALLOWED_NAMES"]


MATERIAL_COLOURS = ("ambient", "diffuse", "specular", "emission")
LIGHT_COLOURS = ("ambient", "diffuse", "specular")
LIGHT_SCALARS = ("spot_exponent", "spot_cutoff", "constant_attenuation", "linear_attenuation",
                 "quadratic_attenuation")
ALLOWED_NAMES = (
    "front.<ambient|diffuse|specular|emission|shininess>", "back.<...>",
    "material.<...> (front and back tied to one value)",
    "lights[i].<ambient|diffuse|specular|position|spot_direction|spot_exponent|spot_cutoff|"
    "constant_attenuation|linear_attenuation|quadratic_attenuation>",
    "light_model.ambient", "current_color",
)
_NAME = re.compile(
    r"^(?:(?P<face>front|back|material)\.(?P<mfield>ambient|diffuse|specular|emission|shininess)"
    r"|lights\[(?P<light>\d+)\]\.(?P<lfield>ambient|diffuse|specular|position|spot_direction|spot_exponent"
    r"|spot_cutoff|constant_attenuation|linear_attenuation|quadratic_attenuation)"
    r"|(?P<global>light_model\.ambient|current_color))$"
)


# ---------------------------------------------------------------------------------------------
# one free parameter


@dataclasses.dataclass(frozen=True)
class Param:
    """One free parameter: its name, where it lives in the state, its transform.

    ``size`` is the number of natural values (3 for a colour's RGB or a position's xyz, 1 for
    a scalar), ``raw_size`` the number of raw values, ``aux`` the direction chart (or None).
    """

    name: str
    kind: str  # "colour" | "scalar" | "point" | "direction"
    faces: tuple[str, ...] = ()  # material faces ("front", "back")
    light: int | None = None
    field: str = ""
    transform: Bounded | Direction = Bounded(None, None)
    aux: tuple | None = dataclasses.field(default=None, compare=False)

    @property
    def size(self) -> int:
        return 1 if self.kind == "scalar" else 3

    @property
    def raw_size(self) -> int:
        return self.transform.raw_size(self.size)

    def natural(self, u):
        x = self.transform.forward(u, self.aux)
        return x[0] if self.kind == "scalar" else x

    def raw(self, x) -> np.ndarray:
        return np.atleast_1d(self.transform.inverse(np.atleast_1d(x), self.aux))

    @property
    def keep(self) -> tuple[str, ...]:
        """Keep paths for :func:`jaxlight.features_of` (``current_color`` needs none)."""
        if self.light is not None:
            return (f"lights[{self.light}].{self.field}",)
        if self.faces:
            return tuple(f"{f}.{self.field}" for f in self.faces)
        return ("light_model.ambient",) if self.field == "light_model.ambient" else ()

    def get(self, state: LightingState) -> np.ndarray:
        """The parameter's current natural value in ``state`` (float64)."""
        v = np.asarray(self._leaf(state), np.float64)
        return v[:3] if v.ndim else v

    def _leaf(self, state: LightingState):
        if self.light is not None:
            return getattr(state.lights[self.light], self.field)
        if self.faces:
            return getattr(getattr(state, self.faces[0]), self.field)
        if self.field == "light_model.ambient":
            return state.light_model.ambient
        return state.current_color

    def set(self, state: LightingState, x) -> LightingState:
        """``state`` with this parameter's natural value ``x`` (traceable)."""

        def merged(old):
            old = jnp.asarray(old)
            x_ = jnp.asarray(x, old.dtype)
            return x_ if old.ndim == 0 else old.at[:3].set(x_)

        if self.light is not None:
            light = state.lights[self.light]
            return state.with_light(self.light, **{self.field: merged(getattr(light, self.field))})
        if self.faces:
            for f in self.faces:
                m = getattr(state, f)
                state = _replace(state, **{f: _replace(m, **{self.field: merged(getattr(m, self.field))})})
            return state
        if self.field == "light_model.ambient":
            lm = state.light_model
            return _replace(state, light_model=_replace(lm, ambient=merged(lm.ambient)))
        return _replace(state, current_color=merged(state.current_color))


def _default_bounds(kind: str, owner: str, field: str) -> tuple[float | None, float | None] | None:
    if kind == "colour":
        return (0.0, 1.0) if owner in ("material", "current_color") else (0.0, None)
    if field in ("shininess", "spot_exponent"):
        return (0.0, 128.0)
    if field == "spot_cutoff":
        return (0.0, 90.0)
    if field.endswith("_attenuation"):
        return (0.0, None)
    if kind == "point":
        return (None, None)
    return None  # direction


def _parse(name: str, state: LightingState) -> Param:
    if not isinstance(name, str):
        raise FitError(f"free: {name!r} is not a parameter name; allowed: {'; '.join(ALLOWED_NAMES)}")
    m = _NAME.match(name)
    if m is None:
        candidates = [f"{f}.{p}" for f in ("front", "back") for p in MATERIAL_COLOURS + ("shininess",)]
        candidates += [f"lights[0].{p}" for p in LIGHT_COLOURS + ("position", "spot_direction") + LIGHT_SCALARS]
        close = difflib.get_close_matches(name, candidates + ["light_model.ambient", "current_color"], n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise FitError(f"free: unknown parameter {name!r}{hint}; allowed: {'; '.join(ALLOWED_NAMES)}")
    if m.group("face"):
        face, field = m.group("face"), m.group("mfield")
        faces = ("front", "back") if face == "material" else (face,)
        kind = "scalar" if field == "shininess" else "colour"
        return Param(name, kind, faces=faces, field=field)
    if m.group("light") is not None:
        i, field = int(m.group("light")), m.group("lfield")
        if i >= len(state.lights):
            raise FitError(f"free: {name!r}: light {i} does not exist (the state has {len(state.lights)} lights)")
        light = state.lights[i]
        if not (state.lighting and light.enabled):
            why = "lighting is disabled" if not state.lighting else f"lights[{i}] is disabled"
            raise FitError(f"free: {name!r} has no effect because {why}; enable it in the state first")
        if field in LIGHT_COLOURS:
            kind = "colour"
        elif field == "position":
            kind = "point" if float(np.asarray(light.position)[3]) != 0 else "direction"
        elif field == "spot_direction":
            kind = "direction"
        else:
            kind = "scalar"
        return Param(name, kind, light=i, field=field)
    g = m.group("global")
    return Param(name, "colour", field=g)


def _owner(p: Param) -> str:
    if p.faces:
        return "material"
    if p.light is not None:
        return "light"
    return "current_color" if p.field == "current_color" else "light_model"


def _bounds_of(p: Param, user) -> Bounded | Direction:
    if p.kind == "direction":
        if user is not None:
            raise FitError(f"bounds[{p.name!r}] = {user!r}: a direction is kept unit-length by its transform "
                           "and takes no bounds")
        return Direction()
    if user is None:
        lo, hi = _default_bounds(p.kind, _owner(p), p.field)
    else:
        try:
            lo, hi = user
            lo = None if lo is None or lo == -np.inf else float(lo)
            hi = None if hi is None or hi == np.inf else float(hi)
        except (TypeError, ValueError):
            raise FitError(f"bounds[{p.name!r}] = {user!r}; allowed: a pair (lo, hi) of numbers or None") from None
        if lo is not None and hi is not None and not lo < hi:
            raise FitError(f"bounds[{p.name!r}] = {user!r}: lo must be below hi")
        glo, ghi = _default_bounds(p.kind, _owner(p), p.field) if p.kind == "scalar" else (None, None)
        if (glo is not None and (lo is None or lo < glo)) or (ghi is not None and (hi is None or hi > ghi)):
            raise FitError(f"bounds[{p.name!r}] = {user!r} exceeds what OpenGL allows for {p.field}: "
                           f"[{glo if glo is not None else '-inf'}, {ghi if ghi is not None else 'inf'}]")
    return Bounded(lo, hi)


def _init_value(p: Param, value, state: LightingState) -> np.ndarray:
    a = np.asarray(value, np.float64)
    if p.kind == "scalar":
        if a.shape not in ((), (1,)):
            raise FitError(f"init[{p.name!r}] = {value!r}; allowed: one number")
        return a.reshape(())
    if p.field == "position" and a.shape == (4,):
        w_state = float(np.asarray(state.lights[p.light].position)[3])
        if (a[3] == 0) != (w_state == 0):
            raise FitError(f"init[{p.name!r}] = {value!r} changes the light between directional (w = 0) and "
                           f"positional (w != 0), which is not a continuous parameter; the state has w = {w_state:g}")
        if a[3] != 0 and a[3] != w_state:
            a = a * (w_state / a[3])
        return a[:3]
    if a.shape == (4,) and p.kind == "colour":
        return a[:3]
    if a.shape != (3,):
        raise FitError(f"init[{p.name!r}] = {value!r}; allowed: {'3 or 4 numbers (RGB or RGBA)' if p.kind == 'colour' else '3 numbers'}")
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class FreeSet:
    """The free parameters of a fit (static description) and their initial values.

    Attributes:
        params: one :class:`Param` per name, in the order given.
        state: the state the set was made from, with the ``init`` values (and any values
            moved off a bound) written in.
        init: the natural initial values ``{name: np.ndarray}``.
        notes: initial values that were moved off a bound, as sentences.
    """

    params: tuple[Param, ...]
    state: LightingState
    init: dict
    init_alpha: dict
    notes: tuple[str, ...] = ()
    explicit: tuple[str, ...] = ()  # names whose init was given (per-view ones then start there)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    @property
    def keep(self) -> tuple[str, ...]:
        """Keep paths for ``features_of(state, keep=...)`` / ``render(..., keep=...)``: the
        terms of every free parameter stay live whatever its value."""
        out: list[str] = []
        for p in self.params:
            out += [k for k in p.keep if k not in out]
        return tuple(out)

    @property
    def raw_size(self) -> int:
        return sum(p.raw_size for p in self.params)

    def __getitem__(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    def subset(self, names: Iterable[str]) -> "FreeSet":
        names = set(names)
        return dataclasses.replace(self, params=tuple(p for p in self.params if p.name in names))

    def raw_init(self, values: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        """The raw vector (float64) of natural values (default: :attr:`init`)."""
        values = self.init if values is None else values
        parts = [p.raw(values[p.name]) for p in self.params]
        return np.concatenate(parts) if parts else np.zeros(0)

    def unpack(self, u: Float[Array, " p"]) -> dict:
        """Natural values ``{name: array}`` of a raw vector (traceable)."""
        out, k = {}, 0
        for p in self.params:
            out[p.name] = p.natural(u[k:k + p.raw_size])
            k += p.raw_size
        return out

    def apply(self, state: LightingState, values: Mapping[str, Array]) -> LightingState:
        """``state`` with the free leaves replaced by natural ``values`` (traceable)."""
        for p in self.params:
            if p.name in values:
                state = p.set(state, values[p.name])
        return state


def free(
    state: LightingState,
    names: Iterable[str],
    *,
    bounds: Mapping[str, tuple] | None = None,
    init: Mapping[str, object] | None = None,
) -> FreeSet:
    """Free the named leaves of ``state`` (everything else stays fixed).

    ``names`` are state paths as in :func:`jaxlight.features_of`'s ``keep``
    (``"front.diffuse"``, ``"lights[0].position"``, ``"light_model.ambient"``, ...; see
    :data:`ALLOWED_NAMES`). ``bounds`` overrides a parameter's default bounds with
    ``(lo, hi)`` (either may be None); ``init`` gives initial natural values (a colour as RGB
    or RGBA, a position as xyz or xyzw, a direction as xyz). Returns a :class:`FreeSet`.
    """
    names = list(names)
    bounds = dict(bounds or {})
    init = dict(init or {})
    if not names:
        raise FitError("free: no parameter named; allowed: a non-empty list of names such as ['front.diffuse']")
    for what, d in (("bounds", bounds), ("init", init)):
        stray = [k for k in d if k not in names]
        if stray:
            raise FitError(f"{what}: {stray[0]!r} is not among the free parameters {names}")
    seen: dict[str, str] = {}
    params, values, alpha, notes = [], {}, {}, []
    for name in names:
        p = _parse(name, state)
        slots = [f"{f}.{p.field}" for f in p.faces] if p.faces else list(p.keep or (p.field,))
        for key in slots:
            if key in seen:
                raise FitError(f"free: {name!r} overlaps {seen[key]!r} (both free {key})")
            seen[key] = name
        transform = _bounds_of(p, bounds.get(name))
        x0 = _init_value(p, init[name], state) if name in init else p.get(state)
        if p.kind == "direction":
            if not np.linalg.norm(x0) > 0:
                raise FitError(f"init[{name!r}] = {x0.tolist()}: a direction must be non-zero")
            aux = Direction.chart(x0)
            p = dataclasses.replace(p, transform=transform, aux=aux)
            x0 = aux[0]
        else:
            p = dataclasses.replace(p, transform=transform)
            x_in, moved, outside = transform.inside(x0)
            if outside:
                hint = (" (180 means 'not a spot': give the cone an init in (0, 90))"
                        if p.field == "spot_cutoff" and name not in init else "")
                raise FitError(f"{'init' if name in init else 'the state'}[{name!r}] = {np.asarray(x0).tolist()} "
                               f"is outside its bounds {transform.describe()}{hint}")
            if moved:
                notes.append(f"{name}: the initial value {np.asarray(x0).tolist()} lies on a bound of "
                             f"{transform.describe()}; started from {np.round(x_in, 6).tolist()} instead")
            x0 = x_in
        if name in init and p.kind == "colour" and np.asarray(init[name]).shape == (4,):
            alpha[name] = float(np.asarray(init[name])[3])
        params.append(p)
        values[name] = np.asarray(x0, np.float64)
    fs = FreeSet(tuple(params), state, values, alpha, tuple(notes), tuple(init))
    start = fs.apply(state, {k: jnp.asarray(v, jnp.result_type(float)) for k, v in values.items()})
    for name, a in alpha.items():  # an RGBA init also sets the alpha
        p = fs[name]
        old = jnp.asarray(p._leaf(start))
        start = _set_alpha(p, start, old.at[3].set(a))
    try:
        from jaxlight.state import validate

        validate(start)
    except StateError as e:  # pragma: no cover - bounds already keep GL's ranges
        raise FitError(f"free: the initial state is invalid: {e}") from None
    return dataclasses.replace(fs, state=start)


def _set_alpha(p: Param, state: LightingState, rgba) -> LightingState:
    if p.light is not None:
        return state.with_light(p.light, **{p.field: rgba})
    if p.faces:
        for f in p.faces:
            state = _replace(state, **{f: _replace(getattr(state, f), **{p.field: rgba})})
        return state
    if p.field == "light_model.ambient":
        return _replace(state, light_model=_replace(state.light_model, ambient=rgba))
    return _replace(state, current_color=rgba)


def natural_jacobian(spec: FreeSet, u: np.ndarray) -> np.ndarray:
    """d(natural values, concatenated) / d(raw values), float64 (q x p)."""
    def flat(v):
        vals = spec.unpack(v)
        return jnp.concatenate([jnp.atleast_1d(vals[p.name]) for p in spec.params])

    return np.asarray(jax.jit(jax.jacfwd(flat))(jnp.asarray(u)), np.float64)

