"""The static key of a lighting state: what the kernel has to compute.

Mesa generates one vertex program per fixed-function state key (``ffvertex_prog.c``); this
is jaxlight's equivalent. :func:`features_of` reads a concrete state and says, per enabled
light, whether it is positional, a spot, attenuated, and which of its ambient, diffuse and
specular terms can be non-zero. The kernel is jitted with the key as a static argument, so a
term the key leaves out is absent from the compiled program, not multiplied by zero.

A value at its default can remove a term (attenuation 1/0/0, cutoff 180, a black specular).
When that value is a free parameter (a fit), name it in ``keep`` to keep its term live:
``features_of(state, keep={"lights[0].linear_attenuation", "front.specular"})``.
``keep={"*"}`` keeps every term of every enabled light.

The key is read from the state's structure (which lights are enabled, the static switches)
and, where a value decides a term, from that value only when it is concrete: a traced value
(inside ``jax.grad``, ``jax.jit`` or ``jax.vmap``) counts as live, so differentiating or
jitting through :func:`features_of` never needs ``keep``. A traced light position makes the
light's kind (w = 0 directional, else positional) a run-time choice
(``LightKey.positional is None``). Values are checked where data enters (state construction,
scene loading), not here.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Iterable

import jax
import numpy as np

from .state import LightingState, StateError


@dataclasses.dataclass(frozen=True)
class LightKey:
    """What one enabled light contributes. ``index`` is its i in GL_LIGHTi."""

    index: int
    positional: bool | None  # w != 0: VP and d vary per vertex; None: w is traced, decided per value
    spot: bool  # cutoff != 180
    spot_exponent: bool  # spot and exponent != 0 (else the spot factor is a 0/1 cone test)
    attenuated: bool  # positional and (k_c, k_l, k_q) != (1, 0, 0)
    ambient: bool  # a_cm * a_cli can be non-zero
    diffuse: bool
    specular: bool


@dataclasses.dataclass(frozen=True)
class Features:
    """The static key of a :class:`~jaxlight.state.LightingState` (hashable)."""

    lighting: bool
    lights: tuple[LightKey, ...]
    local_viewer: bool
    two_side: bool
    separate_specular: bool
    color_material_front: frozenset[str]  # properties the vertex colour replaces, front face
    color_material_back: frozenset[str]
    clamp: bool

    @property
    def specular(self) -> bool:
        return any(k.specular for k in self.lights)

    @property
    def needs_vertex_colors(self) -> bool:
        return not self.lighting or bool(self.color_material_front or self.color_material_back)


_PATH = re.compile(r"^(?:lights\[(\d+)\]\.(\w+)|(front|back|material)\.(\w+)|light_model\.ambient|\*)$")


def _parse_keep(keep: Iterable[str], num_lights: int):
    light_keep: dict[int, set[str]] = {}
    material_keep: dict[str, set[str]] = {"front": set(), "back": set()}
    everything = False
    for path in keep:
        m = _PATH.match(path)
        if m is None:
            raise StateError(
                f"keep: {path!r} is not a state path; allowed: 'lights[i].<field>', "
                "'front.<field>', 'back.<field>', 'light_model.ambient' or '*'"
            )
        if path == "*":
            everything = True
        elif m.group(1) is not None:
            i = int(m.group(1))
            if i >= num_lights:
                raise StateError(f"keep: {path!r}: light {i} does not exist (the state has {num_lights})")
            light_keep.setdefault(i, set()).add(m.group(2))
        elif m.group(3) is not None:
            faces = ("front", "back") if m.group(3) == "material" else (m.group(3),)
            for face in faces:
                material_keep[face].add(m.group(4))
    return everything, light_keep, material_keep


def _traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _nonzero_rgb(x) -> bool:
    """Can the colour's R, G or B be non-zero? (A traced colour can.)"""
    return _traced(x) or bool(np.any(np.asarray(x)[..., :3] != 0))


def _differs(x, default: float) -> bool:
    """Can the value differ from ``default``? (A traced value can.)"""
    return _traced(x) or bool(np.any(np.asarray(x) != default))


def _positional(position) -> bool | None:
    """w != 0 (positional), w = 0 (directional), or None when w is traced."""
    if _traced(position):
        return None
    return bool(np.any(np.asarray(position)[..., 3] != 0))


def features_of(state: LightingState, keep: Iterable[str] = ()) -> Features:
    """The static key of ``state``. ``keep`` names free parameters whose terms must stay live
    whatever their current value (see the module docstring)."""
    everything, light_keep, material_keep = _parse_keep(keep, len(state.lights))
    cm = state.color_material
    cm_front, cm_back = cm.replaces("FRONT"), cm.replaces("BACK")
    two_side = state.light_model.two_side
    faces = [("front", state.front, cm_front)] + ([("back", state.back, cm_back)] if two_side else [])

    def material_live(prop: str) -> bool:
        """Can the material's ``prop`` be non-zero on a face that is lit?"""
        return everything or any(
            prop in cm_props or prop in material_keep[name] or _nonzero_rgb(getattr(m, prop))
            for name, m, cm_props in faces
        )

    shininess_free = any("shininess" in material_keep[name] for name, _, _ in faces)

    keys = []
    if state.lighting:
        for i, light in enumerate(state.lights):
            if not light.enabled:
                continue
            kept = light_keep.get(i, set())

            def live(name: str) -> bool:
                return everything or name in kept or _nonzero_rgb(getattr(light, name))

            positional = _positional(light.position)
            spot = everything or "spot_cutoff" in kept or _differs(light.spot_cutoff, 180)
            spot_exponent = spot and (everything or "spot_exponent" in kept or _differs(light.spot_exponent, 0))
            att_free = any(f"{n}_attenuation" in kept for n in ("constant", "linear", "quadratic"))
            att_default = not (_differs(light.constant_attenuation, 1) or _differs(light.linear_attenuation, 0)
                               or _differs(light.quadratic_attenuation, 0))
            attenuated = positional is not False and (everything or att_free or not att_default)
            key = LightKey(
                index=i,
                positional=positional,
                spot=spot,
                spot_exponent=spot_exponent,
                attenuated=attenuated,
                ambient=live("ambient") and material_live("ambient"),
                diffuse=live("diffuse") and material_live("diffuse"),
                specular=live("specular") and (material_live("specular") or shininess_free),
            )
            if key.ambient or key.diffuse or key.specular:
                keys.append(key)
    return Features(
        lighting=state.lighting,
        lights=tuple(keys),
        local_viewer=state.light_model.local_viewer and any(k.specular for k in keys),
        two_side=state.lighting and two_side,
        separate_specular=state.lighting and state.light_model.color_control == "SEPARATE_SPECULAR_COLOR",
        color_material_front=cm_front if state.lighting else frozenset(),
        color_material_back=cm_back if state.lighting and two_side else frozenset(),
        clamp=state.clamp_vertex_color,
    )
