"""A GL-style facade: type the lecture's OpenGL commands in Python, get a pure state out.

    from jaxlight.gl import *
    ctx = Context()
    ctx.enable(LIGHTING); ctx.enable(LIGHT0)
    ctx.light(LIGHT0, POSITION, (1, 1, 1, 0))
    ctx.material(FRONT, SHININESS, 50)
    ctx.shade_model(FLAT)
    state = ctx.state()

The same commands exist as module-level functions acting on a current context
(``enable(LIGHTING)``, ``light(LIGHT0, DIFFUSE, ...)``; :func:`reset` starts a fresh one), so a
notebook can read like the lecture. Semantics are OpenGL's: a light's POSITION is transformed
by the modelview in effect when it is set and SPOT_DIRECTION by its upper 3x3; a bad value
raises :class:`~jaxlight.state.StateError` naming the command, the value and what is allowed
(where OpenGL would set GL_INVALID_VALUE or GL_INVALID_ENUM).
"""

from __future__ import annotations

import numpy as np

from . import transform
from .state import (
    COLOR_MATERIAL_MODES,
    FACES,
    MAX_LIGHTS,
    ColorMaterial,
    Light,
    LightingState,
    LightModel,
    Material,
    StateError,
    validate,
)

# Enums are their names, so they print readably and match the scene format's strings.
LIGHTING, COLOR_MATERIAL, NORMALIZE, RESCALE_NORMAL = "LIGHTING", "COLOR_MATERIAL", "NORMALIZE", "RESCALE_NORMAL"
CULL_FACE, DEPTH_TEST = "CULL_FACE", "DEPTH_TEST"
LIGHT0, LIGHT1, LIGHT2, LIGHT3, LIGHT4, LIGHT5, LIGHT6, LIGHT7 = (f"LIGHT{i}" for i in range(8))
AMBIENT, DIFFUSE, SPECULAR, EMISSION, SHININESS = "AMBIENT", "DIFFUSE", "SPECULAR", "EMISSION", "SHININESS"
AMBIENT_AND_DIFFUSE, POSITION, SPOT_DIRECTION = "AMBIENT_AND_DIFFUSE", "POSITION", "SPOT_DIRECTION"
SPOT_EXPONENT, SPOT_CUTOFF = "SPOT_EXPONENT", "SPOT_CUTOFF"
CONSTANT_ATTENUATION, LINEAR_ATTENUATION, QUADRATIC_ATTENUATION = (
    "CONSTANT_ATTENUATION",
    "LINEAR_ATTENUATION",
    "QUADRATIC_ATTENUATION",
)
FRONT, BACK, FRONT_AND_BACK = "FRONT", "BACK", "FRONT_AND_BACK"
LIGHT_MODEL_AMBIENT, LIGHT_MODEL_LOCAL_VIEWER = "LIGHT_MODEL_AMBIENT", "LIGHT_MODEL_LOCAL_VIEWER"
LIGHT_MODEL_TWO_SIDE, LIGHT_MODEL_COLOR_CONTROL = "LIGHT_MODEL_TWO_SIDE", "LIGHT_MODEL_COLOR_CONTROL"
SINGLE_COLOR, SEPARATE_SPECULAR_COLOR = "SINGLE_COLOR", "SEPARATE_SPECULAR_COLOR"
SMOOTH, FLAT = "SMOOTH", "FLAT"
MODELVIEW, PROJECTION = "MODELVIEW", "PROJECTION"
TRIANGLES = "TRIANGLES"
TRUE, FALSE = True, False

_LIGHT_VECTORS = {AMBIENT: 4, DIFFUSE: 4, SPECULAR: 4, POSITION: 4, SPOT_DIRECTION: 3}
_LIGHT_SCALARS = {
    SPOT_EXPONENT: "spot_exponent",
    SPOT_CUTOFF: "spot_cutoff",
    CONSTANT_ATTENUATION: "constant_attenuation",
    LINEAR_ATTENUATION: "linear_attenuation",
    QUADRATIC_ATTENUATION: "quadratic_attenuation",
}


def _name(value, what: str) -> str:
    if not isinstance(value, str):
        raise StateError(f"{what}: {value!r} is not an OpenGL enum name")
    name = value.upper()
    return name[3:] if name.startswith("GL_") else name


def _floats(command: str, value, n: int) -> tuple[float, ...]:
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise StateError(f"{command}: {value!r} must be {n} finite numbers")
    return tuple(float(x) for x in a)


class Context:
    """OpenGL's lighting state machine plus the modelview and projection matrix stacks."""

    def __init__(self, max_lights: int = MAX_LIGHTS):
        if max_lights < MAX_LIGHTS:
            raise StateError(f"max_lights = {max_lights}: OpenGL guarantees at least {MAX_LIGHTS}")
        self._lights = [
            {f: np.asarray(getattr(Light.default(i), f)) for f in Light.__dataclass_fields__ if f != "enabled"}
            for i in range(max_lights)
        ]
        self._enabled_lights = [False] * max_lights
        default = {f: np.asarray(getattr(Material(), f)) for f in Material.__dataclass_fields__}
        self._material = {FRONT: dict(default), BACK: dict(default)}
        self._model = {"ambient": np.asarray(LightModel().ambient), "local_viewer": False,
                       "two_side": False, "color_control": SINGLE_COLOR}
        self._caps = {LIGHTING: False, COLOR_MATERIAL: False, NORMALIZE: False,
                      RESCALE_NORMAL: False, CULL_FACE: False, DEPTH_TEST: False}
        self._color_material = (FRONT_AND_BACK, AMBIENT_AND_DIFFUSE)
        self._shade_model = SMOOTH
        self._color = (1.0, 1.0, 1.0, 1.0)
        self._normal = (0.0, 0.0, 1.0)
        self._mode = MODELVIEW
        self._stacks = {MODELVIEW: [np.eye(4)], PROJECTION: [np.eye(4)]}
        self._vertices: list[tuple] | None = None
        self._mesh: list[tuple] = []

    # -- enables --------------------------------------------------------------------------
    def _cap(self, cap) -> str:
        name = _name(cap, "glEnable")
        if name.startswith("LIGHT") and name[5:].isdigit():
            i = int(name[5:])
            if i >= len(self._lights):
                raise StateError(f"glEnable: {cap!r}: only LIGHT0..LIGHT{len(self._lights) - 1} exist")
            return name
        if name not in self._caps:
            raise StateError(f"glEnable: {cap!r} is not allowed; allowed: {', '.join(self._caps)}, LIGHTi")
        return name

    def enable(self, cap) -> None:
        self._set_cap(self._cap(cap), True)

    def disable(self, cap) -> None:
        self._set_cap(self._cap(cap), False)

    def is_enabled(self, cap) -> bool:
        name = self._cap(cap)
        if name.startswith("LIGHT") and name[5:].isdigit():
            return self._enabled_lights[int(name[5:])]
        return self._caps[name]

    def _set_cap(self, name: str, on: bool) -> None:
        if name.startswith("LIGHT") and name[5:].isdigit():
            self._enabled_lights[int(name[5:])] = on
        else:
            self._caps[name] = on

    # -- glLight ----------------------------------------------------------------------------
    def light(self, which, pname, value) -> None:
        """glLight(LIGHTi, pname, value). POSITION goes through the current modelview,
        SPOT_DIRECTION through its upper 3x3 (both stored in eye space)."""
        name = _name(which, "glLight")
        if not (name.startswith("LIGHT") and name[5:].isdigit() and int(name[5:]) < len(self._lights)):
            raise StateError(f"glLight: {which!r} is not a light; allowed: LIGHT0..LIGHT{len(self._lights) - 1}")
        light = self._lights[int(name[5:])]
        p = _name(pname, "glLight")
        command = f"glLight({name}, {p})"
        if p in _LIGHT_VECTORS:
            v = np.asarray(_floats(command, value, _LIGHT_VECTORS[p]))
            m = self._stacks[MODELVIEW][-1]
            if p == POSITION:
                v = m @ v
            elif p == SPOT_DIRECTION:
                v = m[:3, :3] @ v
            light[p.lower()] = v
        elif p in _LIGHT_SCALARS:
            (v,) = _floats(command, value, 1)
            if p in (SPOT_EXPONENT,) and not 0 <= v <= 128:
                raise StateError(f"{command}: {v:g} is out of range; allowed: [0, 128]")
            if p == SPOT_CUTOFF and not (0 <= v <= 90 or v == 180):
                raise StateError(f"{command}: {v:g} is out of range; allowed: [0, 90] or exactly 180")
            if p.endswith("ATTENUATION") and v < 0:
                raise StateError(f"{command}: {v:g} is out of range; allowed: >= 0")
            light[_LIGHT_SCALARS[p]] = np.asarray(v)
        else:
            allowed = ", ".join(list(_LIGHT_VECTORS) + list(_LIGHT_SCALARS))
            raise StateError(f"glLight: {pname!r} is not allowed; allowed: {allowed}")

    # -- glMaterial ---------------------------------------------------------------------------
    def material(self, face, pname, value) -> None:
        """glMaterial(face, pname, value); face FRONT, BACK or FRONT_AND_BACK."""
        f = _name(face, "glMaterial")
        if f not in FACES:
            raise StateError(f"glMaterial: face {face!r} is not allowed; allowed: {', '.join(FACES)}")
        p = _name(pname, "glMaterial")
        command = f"glMaterial({f}, {p})"
        faces = (FRONT, BACK) if f == FRONT_AND_BACK else (f,)
        if p == SHININESS:
            (v,) = _floats(command, value, 1)
            if not 0 <= v <= 128:
                raise StateError(f"{command}: {v:g} is out of range; allowed: [0, 128]")
            updates = {"shininess": np.asarray(v)}
        elif p in (AMBIENT, DIFFUSE, SPECULAR, EMISSION, AMBIENT_AND_DIFFUSE):
            v = np.asarray(_floats(command, value, 4))
            props = ("ambient", "diffuse") if p == AMBIENT_AND_DIFFUSE else (p.lower(),)
            updates = {prop: v for prop in props}
        else:
            raise StateError(
                f"glMaterial: {pname!r} is not allowed; allowed: AMBIENT, DIFFUSE, SPECULAR, "
                "EMISSION, SHININESS, AMBIENT_AND_DIFFUSE"
            )
        for face_name in faces:
            self._material[face_name].update(updates)

    # -- glLightModel, glColorMaterial, glShadeModel, glColor, glNormal -------------------------
    def light_model(self, pname, value) -> None:
        p = _name(pname, "glLightModel")
        command = f"glLightModel({p})"
        if p == LIGHT_MODEL_AMBIENT:
            self._model["ambient"] = np.asarray(_floats(command, value, 4))
        elif p in (LIGHT_MODEL_LOCAL_VIEWER, LIGHT_MODEL_TWO_SIDE):
            key = "local_viewer" if p == LIGHT_MODEL_LOCAL_VIEWER else "two_side"
            self._model[key] = bool(_floats(command, value, 1)[0]) if not isinstance(value, bool) else value
        elif p == LIGHT_MODEL_COLOR_CONTROL:
            v = _name(value, command)
            if v not in (SINGLE_COLOR, SEPARATE_SPECULAR_COLOR):
                raise StateError(f"{command}: {value!r} is not allowed; allowed: SINGLE_COLOR, SEPARATE_SPECULAR_COLOR")
            self._model["color_control"] = v
        else:
            raise StateError(
                f"glLightModel: {pname!r} is not allowed; allowed: LIGHT_MODEL_AMBIENT, "
                "LIGHT_MODEL_LOCAL_VIEWER, LIGHT_MODEL_TWO_SIDE, LIGHT_MODEL_COLOR_CONTROL"
            )

    def color_material(self, face, mode) -> None:
        f, m = _name(face, "glColorMaterial"), _name(mode, "glColorMaterial")
        if f not in FACES:
            raise StateError(f"glColorMaterial: face {face!r} is not allowed; allowed: {', '.join(FACES)}")
        if m not in COLOR_MATERIAL_MODES:
            raise StateError(f"glColorMaterial: mode {mode!r} is not allowed; allowed: {', '.join(COLOR_MATERIAL_MODES)}")
        self._color_material = (f, m)

    def shade_model(self, mode) -> None:
        m = _name(mode, "glShadeModel")
        if m not in (SMOOTH, FLAT):
            raise StateError(f"glShadeModel: {mode!r} is not allowed; allowed: SMOOTH, FLAT")
        self._shade_model = m

    def color(self, r, g, b, a=1.0) -> None:
        self._color = _floats("glColor", (r, g, b, a), 4)

    def normal(self, x, y, z) -> None:
        self._normal = _floats("glNormal", (x, y, z), 3)

    # -- matrices -----------------------------------------------------------------------------
    def matrix_mode(self, mode) -> None:
        m = _name(mode, "glMatrixMode")
        if m not in self._stacks:
            raise StateError(f"glMatrixMode: {mode!r} is not allowed; allowed: MODELVIEW, PROJECTION")
        self._mode = m

    def _top(self) -> np.ndarray:
        return self._stacks[self._mode][-1]

    def _mult(self, m) -> None:
        self._stacks[self._mode][-1] = self._top() @ np.asarray(m, dtype=float)

    def load_identity(self) -> None:
        self._stacks[self._mode][-1] = np.eye(4)

    def load_matrix(self, m) -> None:
        """Row-major, as written in math (transpose of what glLoadMatrixf takes)."""
        self._stacks[self._mode][-1] = np.asarray(m, dtype=float).reshape(4, 4)

    def mult_matrix(self, m) -> None:
        self._mult(np.asarray(m, dtype=float).reshape(4, 4))

    def push_matrix(self) -> None:
        self._stacks[self._mode].append(self._top().copy())

    def pop_matrix(self) -> None:
        if len(self._stacks[self._mode]) == 1:
            raise StateError("glPopMatrix: stack underflow")
        self._stacks[self._mode].pop()

    def translate(self, x, y, z) -> None:
        m = np.eye(4)
        m[:3, 3] = (x, y, z)
        self._mult(m)

    def scale(self, x, y, z) -> None:
        self._mult(np.diag([x, y, z, 1.0]))

    def rotate(self, angle_degrees, x, y, z) -> None:
        axis = np.asarray([x, y, z], dtype=float)
        axis = axis / np.linalg.norm(axis)
        c, s = np.cos(np.radians(angle_degrees)), np.sin(np.radians(angle_degrees))
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        m = np.eye(4)
        m[:3, :3] = c * np.eye(3) + s * k + (1 - c) * np.outer(axis, axis)
        self._mult(m)

    def look_at(self, eye, center, up) -> None:
        self._mult(np.asarray(transform.look_at(eye, center, up), dtype=float))

    def perspective(self, fovy, aspect, near, far) -> None:
        self._mult(np.asarray(transform.perspective(fovy, aspect, near, far), dtype=float))

    def ortho(self, left, right, bottom, top, near, far) -> None:
        self._mult(np.asarray(transform.ortho(left, right, bottom, top, near, far), dtype=float))

    @property
    def modelview(self) -> np.ndarray:
        return self._stacks[MODELVIEW][-1].copy()

    @property
    def projection(self) -> np.ndarray:
        return self._stacks[PROJECTION][-1].copy()

    # -- immediate mode -----------------------------------------------------------------------
    def begin(self, mode=TRIANGLES) -> None:
        if _name(mode, "glBegin") != TRIANGLES:
            raise StateError(f"glBegin: {mode!r}: only TRIANGLES is supported")
        self._vertices = []

    def vertex(self, x, y, z, w=1.0) -> None:
        """glVertex: records the object-space position with the current normal and colour
        (drawn under the modelview in effect at glEnd)."""
        if self._vertices is None:
            raise StateError("glVertex outside glBegin/glEnd")
        self._vertices.append((_floats("glVertex", (x, y, z, w), 4), self._normal, self._color))

    def end(self) -> None:
        if self._vertices is None or len(self._vertices) % 3:
            raise StateError("glEnd: TRIANGLES needs a multiple of 3 vertices inside glBegin/glEnd")
        m = self.modelview
        self._mesh.extend((m @ np.asarray(p), np.linalg.inv(m[:3, :3]).T @ np.asarray(n), c)
                          for p, n, c in self._vertices)
        self._vertices = None

    def vertex_arrays(self):
        """What glBegin/glEnd recorded, in eye space: (positions (N,4), normals (N,3) before
        NORMALIZE/RESCALE_NORMAL, colours (N,4), triangles (N/3,3))."""
        if not self._mesh:
            raise StateError("nothing was drawn between glBegin and glEnd")
        p, n, c = (np.array([v[k] for v in self._mesh], dtype=float) for k in range(3))
        return p, n, c, np.arange(len(p), dtype=np.int32).reshape(-1, 3)

    # -- the pure state -----------------------------------------------------------------------
    def state(self) -> LightingState:
        """The lighting state these commands have built (validated)."""
        lights = tuple(
            Light(enabled=on, **fields) for on, fields in zip(self._enabled_lights, self._lights)
        )
        face, mode = self._color_material
        return validate(
            LightingState(
                lighting=self._caps[LIGHTING],
                lights=lights,
                front=Material(**self._material[FRONT]),
                back=Material(**self._material[BACK]),
                light_model=LightModel(**self._model),
                color_material=ColorMaterial(enabled=self._caps[COLOR_MATERIAL], face=face, mode=mode),
                current_color=self._color,
                normalize=self._caps[NORMALIZE],
                rescale_normal=self._caps[RESCALE_NORMAL],
                shade_model=self._shade_model,
            )
        )


_current = Context()


def current_context() -> Context:
    return _current


def reset(max_lights: int = MAX_LIGHTS) -> Context:
    """Start a fresh context with every state at its default (a new OpenGL context)."""
    global _current
    _current = Context(max_lights)
    return _current


def _forward(name: str):
    def command(*args, **kwargs):
        return getattr(_current, name)(*args, **kwargs)

    command.__name__ = name
    command.__doc__ = getattr(Context, name).__doc__
    return command


enable, disable, is_enabled = _forward("enable"), _forward("disable"), _forward("is_enabled")
light, material, light_model = _forward("light"), _forward("material"), _forward("light_model")
color_material, shade_model = _forward("color_material"), _forward("shade_model")
color, normal, vertex, begin, end = (_forward(n) for n in ("color", "normal", "vertex", "begin", "end"))
matrix_mode, load_identity, load_matrix = _forward("matrix_mode"), _forward("load_identity"), _forward("load_matrix")
mult_matrix, push_matrix, pop_matrix = _forward("mult_matrix"), _forward("push_matrix"), _forward("pop_matrix")
translate, rotate, scale = _forward("translate"), _forward("rotate"), _forward("scale")
look_at, perspective, ortho = _forward("look_at"), _forward("perspective"), _forward("ortho")


def state() -> LightingState:
    return _current.state()
