"""What a capture fit writes: the fitted scene, the per-vertex file, a summary, the report.

``write_fitted("FITTED.json", result, problem)`` writes, all or none (one atomic write):

* ``FITTED.json``: the start scene with the fitted colours in ``mesh.colors`` (N x 4 float,
  the original vertex order, written inline: exact, and read by :func:`jaxlight.load_scene`)
  and the fitted globals; lights stay in the start scene's (world) frame, so the file is a
  valid start for another ``--views`` fit;
* ``FITTED.vertices.npz``: ``colors`` (N, 4), ``stderr`` (N, 3; inf where not determined),
  ``pixels`` and ``views`` (N,) that saw each vertex, ``seen`` (N,) bool;
* ``FITTED.fit.json``: the globals with their standard errors, the RMSE, the number of
  vertices not seen, timings, the loss history, warnings and notes.

``write_report(folder, result, problem, names)``: per view ``<name>_report.png``, photo | fit |
``10 x |photo - fit|`` (the photo and the fit sRGB-encoded for display, the error linear,
zero outside the weights), and ``history.json`` (the loss per step).
"""

from __future__ import annotations

import io
import json
import os
import re

import numpy as np

from jaxlight import io as jio
from jaxlight.files import atomic_write
from jaxlight.scene import scene_to_dict

from ..photo import side_by_side

__all__ = ["write_fitted", "write_report", "report_paths", "outputs_of"]


def outputs_of(path: str) -> tuple[str, str]:
    """(per-vertex .npz, summary .json) written beside ``path``."""
    stem = os.path.splitext(path)[0]
    return stem + ".vertices.npz", stem + ".fit.json"


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None  # JSON has no inf: null = not determined
    if isinstance(x, np.integer):
        return int(x)
    return x


def summary(result, names) -> dict:
    return _plain({
        "views": list(names),
        "globals": {k: {"value": result.values[k], "stderr": result.value_stderr[k]} for k in result.values},
        "rmse": result.rmse, "loss": result.loss,
        "vertices": len(result.seen), "seen": int(result.seen.sum()), "unseen": result.unseen,
        "compile_time_s": result.compile_time, "solve_time_s": result.solve_time,
        "history": [{"t_s": t, "loss": l, "stage": s} for t, l, s in result.history],
        "warnings": result.warnings, "notes": result.notes,
    })


def write_fitted(path, result, problem, names=None) -> list[str]:
    """Write the three files of the module docstring atomically; returns their paths."""
    path = os.fspath(path)
    npz, info = outputs_of(path)
    text = json.dumps(scene_to_dict(result.scene), allow_nan=False) + "\n"
    buf = io.BytesIO()
    np.savez(buf, colors=np.asarray(result.scene.mesh.colors, np.float64), stderr=result.stderr,
             pixels=result.pixels, views=result.views, seen=result.seen)
    meta = json.dumps(summary(result, names or problem.names), indent=1, allow_nan=False) + "\n"
    atomic_write({path: lambda f: f.write(text.encode()), npz: lambda f: f.write(buf.getvalue()),
                  info: lambda f: f.write(meta.encode())})
    return [path, npz, info]


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "view"


def report_paths(folder, names) -> list[str]:
    """The files :func:`write_report` writes into ``folder``: ``<view>_report.png`` per view
    (distinct names), then ``history.json``."""
    out, used = [], set()
    for name in names:
        base = _safe(os.path.splitext(name)[0]) + "_report"
        while base in used:
            base += "_"
        used.add(base)
        out.append(os.path.join(os.fspath(folder), base + ".png"))
    return out + [os.path.join(os.fspath(folder), "history.json")]


def write_report(folder, result, problem, names=None) -> list[str]:
    """Write the report of the module docstring into ``folder`` (created); returns the paths."""
    folder = os.fspath(folder)
    os.makedirs(folder, exist_ok=True)
    names = list(names or problem.names)
    import jax.numpy as jnp

    colours = jnp.asarray(result.colours, problem.alpha.dtype)
    written = []
    for k, p in enumerate(report_paths(folder, names)[:-1]):
        img = problem.colours_image(colours, result.u, k)
        photo = problem.photos[k]
        row, _ = side_by_side(photo.image, img[..., :3], problem.weights[k] > 0, scale=10.0)
        jio.write_image(p, row)
        written.append(p)
    hist = report_paths(folder, names)[-1]
    text = json.dumps(_plain([{"t_s": t, "loss": l, "stage": s} for t, l, s in result.history]), indent=1)
    atomic_write({hist: lambda f: f.write(text.encode())})
    return written + [hist]
