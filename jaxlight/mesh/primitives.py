"""Primitive meshes with strict parameter checks.

Every primitive here is built with counter-clockwise winding seen from outside, so that
the cross product ``(p1 - p0) x (p2 - p0)`` of every triangle points the same way as its
vertex normals (outward), which is what ``front_face = CCW`` and back-face culling expect.

Primitives (all centred at the origin):

==========  ================================================================================
sphere      UV sphere around the z axis (poles at +-z, like ``gluSphere``): ``radius``,
            ``segments`` (around the axis, >= 3), ``rings`` (pole to pole, >= 2)
torus       around the z axis: ``major_radius`` (centre of the tube to the axis),
            ``minor_radius`` (of the tube, < major_radius), ``segments`` (around the axis,
            >= 3), ``sides`` (around the tube, >= 3)
plane       in z = 0, normal +z: ``width`` (along x), ``height`` (along y),
            ``segments_x``, ``segments_y`` (>= 1)
box         axis-aligned, 24 vertices with flat face normals: ``size`` (a number for a cube
            or ``[sx, sy, sz]``)
cylinder    around the z axis from z = -height/2 to height/2: ``radius``, ``height``,
            ``segments`` (>= 3), ``caps`` (bool: close both ends with flat discs)
==========  ================================================================================

Scene files name a primitive as ``{"type": "sphere", "radius": 2, ...}``; see
:func:`primitive_from_spec`.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from .. import limits
from .arrays import Mesh, _make


def _grid_triangles(nu: int, nv: int) -> np.ndarray:
    """Two triangles per cell of a (nu+1) x (nv+1) vertex grid, index ``i * (nv + 1) + j``.

    The triangles are ``(i,j), (i+1,j), (i,j+1)`` and ``(i,j+1), (i+1,j), (i+1,j+1)``: they
    are counter-clockwise seen from the side that ``d/di x d/dj`` points to.
    """
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = i * (nv + 1) + j
    b = a + (nv + 1)  # (i+1, j)
    c = a + 1  # (i, j+1)
    d = b + 1  # (i+1, j+1)
    tri = np.stack([np.stack([a, b, c], -1), np.stack([c, b, d], -1)], axis=2)
    return tri.reshape(-1, 3)


def _sphere(radius, segments, rings) -> Mesh:
    theta = np.linspace(0.0, math.pi, rings + 1)  # polar angle from +z: rows
    phi = np.linspace(0.0, 2.0 * math.pi, segments + 1)  # azimuth: columns (seam doubled)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    st = np.sin(th)
    n = np.stack([st * np.cos(ph), st * np.sin(ph), np.cos(th)], axis=-1)
    n[0] = (0.0, 0.0, 1.0)  # exact poles and seam
    n[-1] = (0.0, 0.0, -1.0)
    n[:, -1] = n[:, 0]
    n = n.reshape(-1, 3)
    # d/dtheta x d/dphi points outward; the first and last ring are poles, where one of
    # each cell's two triangles is degenerate: drop it.
    tri = _grid_triangles(rings, segments).reshape(rings, segments, 2, 3)
    keep = np.ones((rings, segments, 2), dtype=bool)
    keep[0, :, 0] = False  # (0,j), (1,j), (0,j+1): two pole vertices
    keep[-1, :, 1] = False  # (i,j+1), (i+1,j), (i+1,j+1): two pole vertices
    tri = tri[keep]
    return _make(n * radius, n, tri)


def _torus(major_radius, minor_radius, segments, sides) -> Mesh:
    u = np.linspace(0.0, 2.0 * math.pi, segments + 1)  # around the z axis: rows
    v = np.linspace(0.0, 2.0 * math.pi, sides + 1)  # around the tube: columns
    uu, vv = np.meshgrid(u, v, indexing="ij")
    cu, su, cv, sv = np.cos(uu), np.sin(uu), np.cos(vv), np.sin(vv)
    n = np.stack([cv * cu, cv * su, sv], axis=-1)
    n[-1] = n[0]  # exact seams
    n[:, -1] = n[:, 0]
    ring = np.stack([cu, su, np.zeros_like(cu)], axis=-1)
    ring[-1] = ring[0]
    p = major_radius * ring + minor_radius * n
    # d/du x d/dv points outward
    return _make(p.reshape(-1, 3), n.reshape(-1, 3), _grid_triangles(segments, sides))


def _plane(width, height, segments_x, segments_y) -> Mesh:
    x = np.linspace(-0.5 * width, 0.5 * width, segments_x + 1)  # rows
    y = np.linspace(-0.5 * height, 0.5 * height, segments_y + 1)  # columns
    xx, yy = np.meshgrid(x, y, indexing="ij")
    p = np.stack([xx, yy, np.zeros_like(xx)], axis=-1).reshape(-1, 3)
    n = np.zeros_like(p)
    n[:, 2] = 1.0
    # d/dx x d/dy = +z
    return _make(p, n, _grid_triangles(segments_x, segments_y))


def _box(size) -> Mesh:
    half = 0.5 * np.asarray(size, dtype=np.float64)
    positions, normals, tris = [], [], []
    # (normal axis, sign): tangents u, v with u x v = normal
    for axis in range(3):
        for sign in (1.0, -1.0):
            nrm = np.zeros(3)
            nrm[axis] = sign
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            v = np.cross(nrm, u)
            base = len(positions) * 4
            corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)]  # CCW seen from outside (u x v = n)
            positions.append([(nrm + a * u + b * v) * half for a, b in corners])
            normals.append([nrm] * 4)
            tris += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return _make(np.concatenate(positions), np.concatenate(normals), tris)


def _cylinder(radius, height, segments, caps) -> Mesh:
    phi = np.linspace(0.0, 2.0 * math.pi, segments + 1)  # rows (seam doubled)
    c, s = np.cos(phi), np.sin(phi)
    c[-1], s[-1] = c[0], s[0]
    z = np.array([-0.5 * height, 0.5 * height])  # columns
    cc, zz = np.meshgrid(c, z, indexing="ij")
    ss, _ = np.meshgrid(s, z, indexing="ij")
    n_side = np.stack([cc, ss, np.zeros_like(cc)], axis=-1).reshape(-1, 3)
    p_side = np.stack([radius * cc, radius * ss, zz], axis=-1).reshape(-1, 3)
    tri = [_grid_triangles(segments, 1)]  # d/dphi x d/dz points outward
    positions, normals = [p_side], [n_side]
    if caps:
        k = np.arange(segments)
        for sign in (1.0, -1.0):
            base = sum(len(q) for q in positions)
            ring = np.stack(
                [radius * c[:segments], radius * s[:segments], np.full(segments, sign * 0.5 * height)],
                axis=-1,
            )
            centre = np.array([[0.0, 0.0, sign * 0.5 * height]])
            positions.append(np.concatenate([centre, ring]))
            normals.append(np.tile([0.0, 0.0, sign], (segments + 1, 1)))
            a, b = base + 1 + k, base + 1 + (k + 1) % segments
            centre_idx = np.full(segments, base)
            # increasing phi is counter-clockwise seen from +z
            cap = np.stack([centre_idx, a, b] if sign > 0 else [centre_idx, b, a], axis=-1)
            tri.append(cap)
    return _make(np.concatenate(positions), np.concatenate(normals), np.concatenate(tri))


# --------------------------------------------------------------------------------------
# strict parameter validation shared by the functions and primitive_from_spec


def _is_real(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))


def _positive(path, name, value):
    if not _is_real(value) or not math.isfinite(float(value)) or float(value) <= 0:
        raise ValueError(f"{path}.{name}: got {value!r}; allowed: a finite number > 0")
    return float(value)


def _int_at_least(minimum):
    def check(path, name, value):
        if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{path}.{name}: got {value!r}; allowed: an integer >= {minimum}")
        if int(value) < minimum:
            raise ValueError(f"{path}.{name}: got {value!r}; allowed: an integer >= {minimum}")
        return int(value)

    check.minimum = minimum
    return check


def _boolean(path, name, value):
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{path}.{name}: got {value!r}; allowed: true or false")
    return bool(value)


def _size3(path, name, value):
    allowed = "a finite number > 0 or a list of 3 finite numbers > 0"
    if _is_real(value):
        v = float(value)
        if math.isfinite(v) and v > 0:
            return (v, v, v)
        raise ValueError(f"{path}.{name}: got {value!r}; allowed: {allowed}")
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ValueError(f"{path}.{name}: got {value!r}; allowed: {allowed}")
    out = []
    for k, x in enumerate(value):
        if not _is_real(x) or not math.isfinite(float(x)) or float(x) <= 0:
            raise ValueError(f"{path}.{name}[{k}]: got {x!r}; allowed: {allowed}")
        out.append(float(x))
    return tuple(out)


# type -> (builder, {parameter: (checker, default)}, (vertices, triangles) from checked params,
#         the parameters the counts grow with)
PRIMITIVES: dict[str, tuple] = {
    "sphere": (
        _sphere,
        {"radius": (_positive, 1.0), "segments": (_int_at_least(3), 32), "rings": (_int_at_least(2), 16)},
        lambda q: ((q["segments"] + 1) * (q["rings"] + 1), 2 * q["segments"] * (q["rings"] - 1)),
        ("segments", "rings"),
    ),
    "torus": (
        _torus,
        {
            "major_radius": (_positive, 1.0),
            "minor_radius": (_positive, 0.3),
            "segments": (_int_at_least(3), 48),
            "sides": (_int_at_least(3), 24),
        },
        lambda q: ((q["segments"] + 1) * (q["sides"] + 1), 2 * q["segments"] * q["sides"]),
        ("segments", "sides"),
    ),
    "plane": (
        _plane,
        {
            "width": (_positive, 2.0),
            "height": (_positive, 2.0),
            "segments_x": (_int_at_least(1), 1),
            "segments_y": (_int_at_least(1), 1),
        },
        lambda q: ((q["segments_x"] + 1) * (q["segments_y"] + 1), 2 * q["segments_x"] * q["segments_y"]),
        ("segments_x", "segments_y"),
    ),
    "box": (_box, {"size": (_size3, (1.0, 1.0, 1.0))}, lambda q: (24, 12), ()),
    "cylinder": (
        _cylinder,
        {
            "radius": (_positive, 1.0),
            "height": (_positive, 2.0),
            "segments": (_int_at_least(3), 32),
            "caps": (_boolean, True),
        },
        lambda q: (2 * (q["segments"] + 1) + 2 * (q["segments"] + 1), 2 * q["segments"] + 2 * q["segments"]),
        ("segments",),
    ),
}


def _build(kind: str, params: dict, path: str) -> Mesh:
    builder, schema, count, grows = PRIMITIVES[kind]
    checked = {}
    for name in params:
        if name not in schema:
            raise ValueError(
                f"{path}.{name}: unknown parameter {name!r} for primitive {kind!r}; "
                f"allowed: {', '.join(schema)}"
            )
    for name, (check, default) in schema.items():
        value = params.get(name, default)
        if isinstance(value, limits.TooLongNumber):
            raise ValueError(f"{path}.{name}: {value.problem()}")
        checked[name] = check(path, name, value) if name in params else default
    if kind == "torus" and checked["minor_radius"] >= checked["major_radius"]:
        major, minor = checked["major_radius"], checked["minor_radius"]
        if "minor_radius" in params:
            raise ValueError(
                f"{path}.minor_radius: got {params['minor_radius']!r}; "
                f"allowed: a number > 0 and < major_radius ({major!r})"
            )
        raise ValueError(
            f"{path}.major_radius: got {params['major_radius']!r}; "
            f"allowed: a number > minor_radius (default {minor!r})"
        )
    problem = limits.mesh_budget_problem(*count(checked))
    if problem:  # before anything is allocated
        given = " and ".join(f"{path}.{g} = {checked[g]}" for g in grows)
        raise ValueError(f"{given} give {problem}")
    return builder(**checked)


def sphere(radius: float = 1.0, segments: int = 32, rings: int = 16) -> Mesh:
    """UV sphere around the z axis with analytic unit normals.

    ``segments`` (>= 3) vertices around the axis (the seam is doubled), ``rings`` (>= 2)
    bands from the +z pole to the -z pole; ``(segments+1)*(rings+1)`` vertices and
    ``2*segments*(rings-1)`` triangles (no degenerate triangles at the poles).
    """
    return _build("sphere", dict(radius=radius, segments=segments, rings=rings), "sphere")


def torus(major_radius: float = 1.0, minor_radius: float = 0.3, segments: int = 48, sides: int = 24) -> Mesh:
    """Torus around the z axis: tube of radius ``minor_radius`` whose centre circle has radius
    ``major_radius`` (> minor_radius) in z = 0; ``segments`` around the axis, ``sides``
    around the tube (both >= 3). Analytic unit normals."""
    return _build(
        "torus",
        dict(major_radius=major_radius, minor_radius=minor_radius, segments=segments, sides=sides),
        "torus",
    )


def plane(width: float = 2.0, height: float = 2.0, segments_x: int = 1, segments_y: int = 1) -> Mesh:
    """Rectangle in z = 0 centred at the origin, ``width`` along x and ``height`` along y,
    split into ``segments_x * segments_y`` cells; normal +z, counter-clockwise seen from +z."""
    return _build(
        "plane", dict(width=width, height=height, segments_x=segments_x, segments_y=segments_y), "plane"
    )


def box(size=(1.0, 1.0, 1.0)) -> Mesh:
    """Axis-aligned box centred at the origin; ``size`` is a number (cube edge) or
    ``(sx, sy, sz)``. 24 vertices (4 per face) with flat face normals, 12 triangles."""
    return _build("box", dict(size=size), "box")


def cylinder(radius: float = 1.0, height: float = 2.0, segments: int = 32, caps: bool = True) -> Mesh:
    """Cylinder around the z axis from z = -height/2 to +height/2 with ``segments`` (>= 3)
    around. The side has radial normals; with ``caps`` both ends are closed by discs with
    their own vertices and flat normals (+z / -z)."""
    return _build("cylinder", dict(radius=radius, height=height, segments=segments, caps=caps), "cylinder")


def primitive_from_spec(spec: dict, path: str = "mesh.primitive") -> Mesh:
    """Build a primitive from a scene file's ``mesh.primitive`` object.

    ``spec`` is ``{"type": NAME, **parameters}`` with NAME one of :data:`PRIMITIVES` and the
    parameters of the function of that name (missing ones take its defaults). Validation is
    strict: an unknown type or parameter, a wrong type (``segments`` must be an integer,
    ``caps`` a boolean), a non-positive or non-finite size, too few segments or a torus whose
    tube is not thinner than its ring raise ``ValueError`` naming the field path (e.g.
    ``mesh.primitive.segments``), the value and what is allowed.
    """
    if not isinstance(spec, dict):
        raise ValueError(f"{path}: got {spec!r}; allowed: an object with a 'type' and size parameters")
    allowed_types = ", ".join(repr(k) for k in PRIMITIVES)
    if "type" not in spec:
        raise ValueError(f"{path}.type: missing; allowed: one of {allowed_types}")
    kind = spec["type"]
    if not isinstance(kind, str) or kind not in PRIMITIVES:
        raise ValueError(f"{path}.type: got {kind!r}; allowed: one of {allowed_types}")
    params = {k: v for k, v in spec.items() if k != "type"}
    for k in params:
        if not isinstance(k, str):
            raise ValueError(f"{path}: parameter name {k!r} is not a string")
    return _build(kind, params, path)
