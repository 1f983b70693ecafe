"""A vectorised float32 NumPy implementation of SPEC.md's lighting equation.

The baseline the lighting benchmark (:mod:`jaxlight.bench.bench_lighting`) compares the JAX
kernel against: what a competent NumPy programmer would write. Structure of arrays ((3, N)
positions and normals, one (N,) vector per component), float32 throughout, a Python loop
over lights and none over vertices. Each light computes only the terms its parameters need
(attenuation only for a positional light whose coefficients are not (1, 0, 0), the spot
factor only when the cutoff is not 180, specular only when material and light specular are
nonzero, per-vertex vectors only where they vary per vertex), just as the JAX kernel
specialises on its static features.

Front colour only, clamped to [0, 1], SINGLE_COLOR (the specular is in the primary colour),
no colour material, no two-sided lighting. The edge cases follow MESA_NOTES.md's jaxlight
column, like the float64 reference (:mod:`.equation`): 0^0 = 1, a vertex on the cone edge
is inside, cos(90) is exactly 0, and a light exactly at the vertex gives VP = 0 (ambient
times attenuation only)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["numpy_shade"]

_F32 = np.float32


def _vec(value, size: int) -> np.ndarray:
    a = np.asarray(value, dtype=_F32)
    if a.shape != (size,):
        raise ValueError(f"expected a vector of {size} numbers, got shape {a.shape}")
    return a


def _cos_cutoff(cutoff: float) -> np.float32:
    return _F32(0.0) if cutoff == 90.0 else _F32(math.cos(math.radians(cutoff)))


def numpy_shade(V: np.ndarray, n: np.ndarray, lights: Sequence[Mapping],
                material: Mapping, global_ambient, local_viewer: bool = False) -> np.ndarray:
    """Front colour of every vertex, (4, N) float32, clamped to [0, 1].

    Parameters
    ----------
    V, n:
        (3, N) eye-space vertex positions and normals (normals used as given).
    lights:
        The enabled lights, each a mapping with eye-space ``position`` (4,),
        ``ambient``, ``diffuse``, ``specular`` (4,), and optionally ``spot_direction`` (3,)
        (default (0, 0, -1)), ``spot_exponent`` (0), ``spot_cutoff`` (180) and
        ``attenuation`` = (k_c, k_l, k_q) (default (1, 0, 0)).
    material:
        ``ambient``, ``diffuse``, ``specular``, ``emission`` (4,) and ``shininess``.
    global_ambient:
        LIGHT_MODEL_AMBIENT (4,).
    local_viewer:
        LIGHT_MODEL_LOCAL_VIEWER.
    """
    V = np.asarray(V, dtype=_F32)
    n = np.asarray(n, dtype=_F32)
    if V.ndim != 2 or V.shape[0] != 3 or n.shape != V.shape:
        raise ValueError(f"V and n must both be (3, N), got {V.shape} and {n.shape}")
    num = V.shape[1]
    x, y, z = V
    nx, ny, nz = n

    m_amb = _vec(material["ambient"], 4)
    m_dif = _vec(material["diffuse"], 4)
    m_spe = _vec(material["specular"], 4)
    m_emi = _vec(material["emission"], 4)
    shininess = _F32(material.get("shininess", 0.0))

    # Per-vertex constant part; ambient of lights without attenuation or spot joins it.
    base = m_emi[:3] + m_amb[:3] * _vec(global_ambient, 4)[:3]

    if local_viewer:  # VP_e = normalize(-V), zero at the eye
        length = np.sqrt(x * x + y * y + z * z)
        inv = np.divide(_F32(-1.0), length, out=np.zeros_like(length), where=length > 0)
        ex, ey, ez = x * inv, y * inv, z * inv

    acc = np.zeros((3, num), dtype=_F32)
    tmp = np.empty((3, num), dtype=_F32)

    def add(color: np.ndarray, weight: np.ndarray) -> None:
        np.multiply(color[:, None], weight, out=tmp)
        np.add(acc, tmp, out=acc)

    for light in lights:
        P = _vec(light["position"], 4)
        l_amb = _vec(light["ambient"], 4)[:3] * m_amb[:3]
        l_dif = _vec(light["diffuse"], 4)[:3] * m_dif[:3]
        l_spe = _vec(light["specular"], 4)[:3] * m_spe[:3]
        kc, kl, kq = (float(k) for k in light.get("attenuation", (1.0, 0.0, 0.0)))
        cutoff = float(light.get("spot_cutoff", 180.0))
        positional = P[3] != 0
        has_specular = bool(np.any(l_spe != 0))

        # VP and n . VP; for a directional light VP is one vector for all vertices.
        if positional:
            lx = P[0] / P[3] - x
            ly = P[1] / P[3] - y
            lz = P[2] / P[3] - z
            d = np.sqrt(lx * lx + ly * ly + lz * lz)
            inv_d = np.divide(_F32(1.0), d, out=np.zeros_like(d), where=d > 0)
            lx *= inv_d
            ly *= inv_d
            lz *= inv_d
        else:
            lx, ly, lz = P[:3] / np.sqrt(P[0] * P[0] + P[1] * P[1] + P[2] * P[2])
        n_dot_l = nx * lx + ny * ly + nz * lz

        # att * spot: None means 1 everywhere.
        weight = None
        if positional and (kc, kl, kq) != (1.0, 0.0, 0.0):
            weight = _F32(1.0) / (_F32(kc) + d * (_F32(kl) + _F32(kq) * d))
        if cutoff != 180.0:
            s = _vec(light.get("spot_direction", (0.0, 0.0, -1.0)), 3)
            s = s / np.sqrt(np.dot(s, s))
            v_dot_s = -(lx * s[0] + ly * s[1] + lz * s[2])  # v = -VP
            exponent = _F32(light.get("spot_exponent", 0.0))
            if cutoff == 90.0:
                inside = v_dot_s >= _F32(0.0)
            else:  # |v - s|^2 <= 4 sin^2(c/2): v . s >= cos c without cancelling near c = 0
                dx, dy, dz = -lx - s[0], -ly - s[1], -lz - s[2]
                half = _F32(math.sin(math.radians(cutoff) / 2))
                inside = dx * dx + dy * dy + dz * dz <= _F32(4) * half * half
                if positional:  # the light at the vertex (v = 0): v . s = 0 against cos c
                    inside = np.where(d > 0, inside, v_dot_s >= _cos_cutoff(cutoff))
            if exponent == 0:
                spot = inside.astype(_F32)
            else:
                spot = np.where(inside, np.maximum(v_dot_s, _F32(0.0)) ** exponent, _F32(0.0))
            spot = np.asarray(spot, dtype=_F32)
            weight = spot if weight is None else weight * spot
        if weight is not None and weight.ndim == 0:  # a directional spot: one number
            if weight == 0:
                continue
            l_amb, l_dif, l_spe = l_amb * weight, l_dif * weight, l_spe * weight
            weight = None

        diffuse = np.maximum(n_dot_l, _F32(0.0))
        if weight is None:
            base = base + l_amb
        else:
            add(l_amb, weight)
            diffuse *= weight
        add(l_dif, diffuse)

        if has_specular:
            if shininess == 0:  # 0^0 = 1: the factor is 1 wherever n . VP > 0
                specular = (n_dot_l > 0).astype(_F32)
            else:
                if local_viewer:
                    hx, hy, hz = lx + ex, ly + ey, lz + ez
                else:
                    hx, hy, hz = lx, ly, lz + _F32(1.0)
                h_len = np.sqrt(hx * hx + hy * hy + hz * hz)
                n_dot_h = nx * hx + ny * hy + nz * hz
                if np.ndim(h_len) == 0:  # directional light, viewer at infinity
                    n_dot_h = n_dot_h / h_len if h_len > 0 else np.zeros_like(n_dot_h)
                else:
                    n_dot_h = np.divide(n_dot_h, h_len, out=np.zeros_like(n_dot_h),
                                        where=h_len > 0)
                specular = np.maximum(n_dot_h, _F32(0.0)) ** shininess
                np.copyto(specular, _F32(0.0), where=n_dot_l <= 0)
            if weight is not None:
                specular *= weight
            add(l_spe, specular)

    out = np.empty((4, num), dtype=_F32)
    np.add(acc, base[:, None], out=out[:3])
    np.clip(out[:3], 0.0, 1.0, out=out[:3])
    out[3] = np.clip(m_dif[3], 0.0, 1.0)
    return out
