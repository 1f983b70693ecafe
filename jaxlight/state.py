"""The OpenGL lighting state as pytrees, with OpenGL's defaults and strict validation.

Continuous values (colours, positions, exponents, attenuation) are traced array leaves:
differentiable, batchable with ``vmap``. Discrete switches (``glEnable`` flags and enums) are
static fields: part of the pytree structure, so ``jit`` specialises on them.

Defaults are OpenGL 2.1's (SPEC.md, "State and defaults"). Note that light 0 differs from
the others: its diffuse and specular are white, theirs black. Use :meth:`Light.default`
(or :meth:`LightingState.default`) to get a light with the defaults of its index.

Validation (:func:`validate`) checks concrete values against OpenGL's ranges and raises
:class:`StateError` naming the field path, the value and what is allowed. Nothing is
clamped. Validation runs whenever a :class:`LightingState` is constructed (and so when the GL
facade builds one or a scene file is read); traced values are skipped.
"""

from __future__ import annotations

from typing import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

MAX_LIGHTS = 8


class StateError(ValueError):
    """An invalid lighting-state value: names the field path, the value and what is allowed."""


def as_float_array(x):
    """x as a JAX array of the default float dtype; host data is converted on the host and
    transferred (``jnp.asarray`` would compile a small program per shape)."""
    dtype = jnp.result_type(float)
    if isinstance(x, jax.core.Tracer):
        return jnp.asarray(x, dtype)
    if isinstance(x, jax.Array):
        return x if x.dtype == dtype else x.astype(dtype)
    return jax.device_put(np.asarray(x, dtype=dtype))


def _vec(n: int):
    def convert(x):
        a = as_float_array(x)
        if a.shape[-1:] != (n,):
            raise StateError(f"expected {n} components, got an array of shape {a.shape}")
        return a

    return convert


def _scalar(x):
    return as_float_array(x)


def enum(allowed: Sequence[str], what: str):
    """Converter for an OpenGL enum given as a string: any case, optional ``GL_`` prefix."""

    def convert(value):
        if isinstance(value, str):
            name = value.upper()
            if name.startswith("GL_"):
                name = name[3:]
            if name in allowed:
                return name
        raise StateError(f"{what} = {value!r} is not allowed; allowed: {', '.join(allowed)}")

    return convert


def _bool(what: str):
    def convert(value):
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise StateError(f"{what} = {value!r} must be true or false")

    return convert


FACES = ("FRONT", "BACK", "FRONT_AND_BACK")
COLOR_MATERIAL_MODES = ("EMISSION", "AMBIENT", "DIFFUSE", "SPECULAR", "AMBIENT_AND_DIFFUSE")
COLOR_CONTROLS = ("SINGLE_COLOR", "SEPARATE_SPECULAR_COLOR")
SHADE_MODELS = ("SMOOTH", "FLAT")


class Light(eqx.Module):
    """One GL_LIGHTi, in eye space (as OpenGL stores it after glLight).

    ``position`` is homogeneous: w = 0 is a directional light shining along -xyz, w != 0 a
    positional light at xyz / w. ``spot_cutoff`` is the cone's half-angle in degrees.
    The field defaults are those of lights 1-7; :meth:`default` gives light 0's white
    diffuse and specular.
    """

    ambient: Float[Array, "4"] = eqx.field(converter=_vec(4), default=(0.0, 0.0, 0.0, 1.0))
    diffuse: Float[Array, "4"] = eqx.field(converter=_vec(4), default=(0.0, 0.0, 0.0, 1.0))
    specular: Float[Array, "4"] = eqx.field(converter=_vec(4), default=(0.0, 0.0, 0.0, 1.0))
    position: Float[Array, "4"] = eqx.field(converter=_vec(4), default=(0.0, 0.0, 1.0, 0.0))
    spot_direction: Float[Array, "3"] = eqx.field(converter=_vec(3), default=(0.0, 0.0, -1.0))
    spot_exponent: Float[Array, ""] = eqx.field(converter=_scalar, default=0.0)
    spot_cutoff: Float[Array, ""] = eqx.field(converter=_scalar, default=180.0)
    constant_attenuation: Float[Array, ""] = eqx.field(converter=_scalar, default=1.0)
    linear_attenuation: Float[Array, ""] = eqx.field(converter=_scalar, default=0.0)
    quadratic_attenuation: Float[Array, ""] = eqx.field(converter=_scalar, default=0.0)
    enabled: bool = eqx.field(static=True, converter=_bool("light.enabled"), default=False)

    @classmethod
    def default(cls, index: int, **overrides) -> "Light":
        """GL_LIGHT<index> with OpenGL's initial values, then ``overrides``."""
        if index == 0:
            overrides.setdefault("diffuse", (1.0, 1.0, 1.0, 1.0))
            overrides.setdefault("specular", (1.0, 1.0, 1.0, 1.0))
        return cls(**overrides)


class Material(eqx.Module):
    """glMaterial for one face. Colours are RGBA; shininess is the Blinn exponent in [0, 128]."""

    ambient: Float[Array, "4"] = eqx.field(converter=_vec(4), default=(0.2, 0.2, 0.2, 1.0))
    diffuse: Float[Array, "4"] = eqx.field(converter=_vec(4), default=(0.8, 0.8, 0.8, 1.0))
    specular: Float[Array, "4"] = eqx.field(converter=_vec(4), default=(0.0, 0.0, 0.0, 1.0))
    emission: Float[Array, "4"] = eqx.field(converter=_vec(4), default=(0.0, 0.0, 0.0, 1.0))
    shininess: Float[Array, ""] = eqx.field(converter=_scalar, default=0.0)


class LightModel(eqx.Module):
    """glLightModel: global ambient a_cs, local viewer, two-sided lighting, colour control."""

    ambient: Float[Array, "4"] = eqx.field(converter=_vec(4), default=(0.2, 0.2, 0.2, 1.0))
    local_viewer: bool = eqx.field(
        static=True, converter=_bool("light_model.local_viewer"), default=False
    )
    two_side: bool = eqx.field(static=True, converter=_bool("light_model.two_side"), default=False)
    color_control: str = eqx.field(
        static=True,
        converter=enum(COLOR_CONTROLS, "light_model.color_control"),
        default="SINGLE_COLOR",
    )


class ColorMaterial(eqx.Module):
    """glColorMaterial(face, mode) and whether GL_COLOR_MATERIAL is enabled."""

    enabled: bool = eqx.field(static=True, converter=_bool("color_material.enabled"), default=False)
    face: str = eqx.field(
        static=True, converter=enum(FACES, "color_material.face"), default="FRONT_AND_BACK"
    )
    mode: str = eqx.field(
        static=True,
        converter=enum(COLOR_MATERIAL_MODES, "color_material.mode"),
        default="AMBIENT_AND_DIFFUSE",
    )

    def replaces(self, face: str) -> frozenset[str]:
        """The material properties of ``face`` ("FRONT" or "BACK") that the vertex colour replaces."""
        if not self.enabled or self.face not in (face, "FRONT_AND_BACK"):
            return frozenset()
        if self.mode == "AMBIENT_AND_DIFFUSE":
            return frozenset({"ambient", "diffuse"})
        return frozenset({self.mode.lower()})


def _default_lights() -> tuple[Light, ...]:
    return tuple(Light.default(i) for i in range(MAX_LIGHTS))


class LightingState(eqx.Module):
    """Everything glEnable/glLight/glMaterial/glLightModel/glColorMaterial/glColor set.

    ``lights`` has one entry per GL_LIGHTi (8 by default; more are allowed). ``front`` and
    ``back`` are the two materials. ``current_color`` is glColor, used for every vertex that
    has no colour of its own. ``normalize`` and ``rescale_normal`` are GL_NORMALIZE and
    GL_RESCALE_NORMAL (applied by the transform stage). ``clamp_vertex_color`` = false keeps
    the raw lighting sum.
    """

    lighting: bool = eqx.field(static=True, converter=_bool("lighting"), default=False)
    lights: tuple[Light, ...] = eqx.field(converter=tuple, default_factory=_default_lights)
    front: Material = eqx.field(default_factory=Material)
    back: Material = eqx.field(default_factory=Material)
    light_model: LightModel = eqx.field(default_factory=LightModel)
    color_material: ColorMaterial = eqx.field(default_factory=ColorMaterial)
    current_color: Float[Array, "4"] = eqx.field(converter=_vec(4), default=(1.0, 1.0, 1.0, 1.0))
    normalize: bool = eqx.field(static=True, converter=_bool("normalize"), default=False)
    rescale_normal: bool = eqx.field(static=True, converter=_bool("rescale_normal"), default=False)
    clamp_vertex_color: bool = eqx.field(
        static=True, converter=_bool("clamp_vertex_color"), default=True
    )
    shade_model: str = eqx.field(
        static=True, converter=enum(SHADE_MODELS, "shade_model"), default="SMOOTH"
    )

    def __check_init__(self):
        validate(self)  # values are checked where a state is built, never inside traced code

    @classmethod
    def default(cls, num_lights: int = MAX_LIGHTS, **overrides) -> "LightingState":
        """OpenGL's initial state with ``num_lights`` lights, then ``overrides``."""
        overrides.setdefault("lights", tuple(Light.default(i) for i in range(num_lights)))
        return cls(**overrides)

    def with_light(self, index: int, **fields) -> "LightingState":
        """A copy with light ``index``'s fields replaced (e.g. ``enabled=True``)."""
        lights = list(self.lights)
        lights[index] = _replace(lights[index], **fields)
        return _replace(self, lights=tuple(lights))

    def material(self, face: str) -> Material:
        return self.front if face == "FRONT" else self.back


def _replace(module, **fields):
    """dataclasses.replace for an Equinox module, running its converters."""
    kwargs = {name: getattr(module, name) for name in module.__dataclass_fields__}
    kwargs.update(fields)
    return type(module)(**kwargs)


# ---------------------------------------------------------------------------------------------
# Validation


def _concrete(x) -> np.ndarray | None:
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


def _check_finite(path: str, x):
    a = _concrete(x)
    if a is not None and not np.all(np.isfinite(a)):
        raise StateError(f"{path} = {a.tolist()} must be finite")


def _check_range(path: str, x, lo: float, hi: float):
    a = _concrete(x)
    if a is None:
        return
    if not np.all(np.isfinite(a)) or np.any(a < lo) or np.any(a > hi):
        raise StateError(f"{path} = {a.tolist()} is out of range; allowed: [{lo:g}, {hi:g}]")


def _check_nonnegative(path: str, x):
    a = _concrete(x)
    if a is not None and (not np.all(np.isfinite(a)) or np.any(a < 0)):
        raise StateError(f"{path} = {a.tolist()} is out of range; allowed: finite and >= 0")


def _check_cutoff(path: str, x):
    a = _concrete(x)
    if a is None:
        return
    ok = ((a >= 0) & (a <= 90)) | (a == 180)
    if not np.all(ok):
        raise StateError(f"{path} = {a.tolist()} is out of range; allowed: [0, 90] or exactly 180")


def validate(state: LightingState) -> LightingState:
    """Raise :class:`StateError` for any value OpenGL rejects with GL_INVALID_VALUE.

    Checks concrete values only (traced values inside ``jit`` are skipped). Returns ``state``.
    """
    if len(state.lights) < 1:
        raise StateError("lights must have at least one entry (GL_MAX_LIGHTS >= 8)")
    for i, light in enumerate(state.lights):
        p = f"lights[{i}]"
        for name in ("ambient", "diffuse", "specular", "position", "spot_direction"):
            _check_finite(f"{p}.{name}", getattr(light, name))
        _check_range(f"{p}.spot_exponent", light.spot_exponent, 0, 128)
        _check_cutoff(f"{p}.spot_cutoff", light.spot_cutoff)
        for name in ("constant", "linear", "quadratic"):
            _check_nonnegative(f"{p}.{name}_attenuation", getattr(light, f"{name}_attenuation"))
    for face in ("front", "back"):
        m = getattr(state, face)
        for name in ("ambient", "diffuse", "specular", "emission"):
            _check_finite(f"{face}.{name}", getattr(m, name))
        _check_range(f"{face}.shininess", m.shininess, 0, 128)
    _check_finite("light_model.ambient", state.light_model.ambient)
    _check_finite("current_color", state.current_color)
    return state
