"""Capture fitting: wall time cold and warm, time to an albedo accuracy, and growth.

    python -m jaxlight.bench.bench_capture [--quick] [--out bench_out]

Captures are made by :mod:`fit.capture.synthetic` (the NumPy supersampling reference, not
jaxlight's renderer; their rendering is not timed): the issue's set-up, a 642-vertex sphere
with varying albedo, one point light, known ambient, 8-bit sRGB RGBA photos, cameras in a
transforms.json, scene shading per fragment.

(a) **Command**: ``jaxlight fit scene.json --views transforms.json --free mesh.colors -o
    FITTED.json`` in a fresh interpreter, the wall clock of the whole process (imports
    included): cold (an empty persistent compilation cache) and warm (the same cache again),
    with the command's own split of compile and solve time.
(b) **Accuracy against time**: the first fit of (c)'s base configuration (a fresh
    interpreter, an empty cache), from before the problem is built (rasterization and
    compilation included) to each colour step: the albedo RMS on the vertices facing a
    camera; the time to RMS 0.01 and 0.005.
(c) **Growth**: compile and solve time (cold, then warm in the same process) and the RMS
    against the number of views (4 x 128^2, ...), the resolution and the vertex count.

Results go to ``OUT/capture.json`` and ``OUT/capture.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .measure import machine, write_results

LEVELS = (0.01, 0.005)
LIGHT = (2.4, 2.2, 2.6)


def make_capture(folder: str, views: int = 4, size: int = 128, subdivisions: int = 3) -> dict:
    from fit.capture.synthetic import albedo_pattern, icosphere, lit_scene, orbit_views, write_capture

    P, N, T = icosphere(subdivisions)
    A = albedo_pattern(P)
    vs = orbit_views(views, size, size, seed=0)
    info = write_capture(folder, lit_scene(LIGHT), P, N, T, A, vs, size, size, colmap=False,
                         scene_extra={"shading": "PER_FRAGMENT"})
    np.save(os.path.join(folder, "albedo.npy"), A)
    facing = np.zeros(len(P), bool)
    for view, *_ in vs:
        eye = -view[:3, :3].T @ view[:3, 3]
        facing |= np.einsum("nk,nk->n", N, eye - P) > 0
    np.save(os.path.join(folder, "facing.npy"), facing)
    return info


def _env(cache: str) -> dict:
    env = dict(os.environ)
    env.update(JAX_COMPILATION_CACHE_DIR=cache, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
               JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    return env


def command_wall(folder: str, cache: str) -> dict:
    """One ``jaxlight fit --views`` process: wall seconds and the command's own split."""
    cmd = [sys.executable, "-m", "jaxlight.cli", "fit", os.path.join(folder, "scene.json"), "--views",
           os.path.join(folder, "transforms.json"), "--free", "mesh.colors", "-o", os.path.join(folder, "FITTED.json"),
           "--no-progress"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=_env(cache), capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"jaxlight fit failed: {p.stderr[-2000:]}")
    line = [x for x in p.stderr.splitlines() if "s wall (" in x][-1]
    nums = [float(w) for w in line.replace("(", " ").replace(",", " ").split() if w.replace(".", "", 1).isdigit()]
    return {"wall_s": wall, "run_wall_s": nums[-3], "compile_s": nums[-2], "solve_s": nums[-1]}


def _in_process(folder: str, repeats: int) -> dict:
    """Build and fit ``repeats`` times in this process (worker side of (b) and (c))."""
    import jaxlight
    from fit.capture import CaptureProblem, fit_capture, load_photos
    from fit.views import gl_cameras, read_views

    A = np.load(os.path.join(folder, "albedo.npy"))
    facing = np.load(os.path.join(folder, "facing.npy"))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        scene = jaxlight.load_scene(os.path.join(folder, "scene.json"))
        views, _ = read_views(os.path.join(folder, "transforms.json"))
        views, photos = load_photos(views)
        prob = CaptureProblem(scene, gl_cameras(views, scene.mesh.positions), photos, ["mesh.colors"])
        t_problem = time.perf_counter() - t0
        res = fit_capture(prob, progress=False)
        wall = time.perf_counter() - t0
        rms = lambda c: float(np.sqrt(np.mean((c[facing] - A[facing]) ** 2)))  # noqa: E731
        trace = [(t_problem + t, rms(c)) for t, c in res.iterates]
        runs.append({"problem_s": t_problem, "compile_s": res.compile_time, "solve_s": res.solve_time, "wall_s": wall,
                     "rms": rms(res.colours), "trace": trace, "vertices": prob.num_vertices,
                     "views": len(views), "pixels": int(prob.num_residuals // 3)})
    for r in runs:
        r["time_to"] = {str(lv): next((t for t, e in r["trace"] if e <= lv), None) for lv in LEVELS}
    return {"runs": runs}


def in_process(folder: str, cache: str, repeats: int) -> dict:
    cmd = [sys.executable, "-m", "jaxlight.bench.bench_capture", "--worker", folder, str(repeats)]
    p = subprocess.run(cmd, env=_env(cache), capture_output=True, text=True, timeout=1800)
    line = next((x for x in p.stdout.splitlines() if x.startswith("RESULT ")), None)
    if p.returncode != 0 or line is None:
        raise RuntimeError(f"worker failed: {p.stderr[-2000:]}")
    return json.loads(line[len("RESULT "):])


def run(quick: bool, tmp: str) -> dict:
    out: dict = {"machine": machine()}
    base = os.path.join(tmp, "sphere")
    make_capture(base)
    cache = os.path.join(tmp, "cache_command")
    out["command"] = {"cold": command_wall(base, cache),
                      "warm": [command_wall(base, cache) for _ in range(1 if quick else 3)]}
    grid = {"views": [4, 2] if quick else [4, 2, 8, 16], "size": [64] if quick else [64, 256],
            "subdivisions": [] if quick else [2, 4]}
    out["growth"], done = [], set()
    for axis, values in grid.items():
        for v in values:
            kw = {"views": 4, "size": 128, "subdivisions": 3, axis: v}
            key = tuple(kw.values())
            if key in done:  # the base configuration is measured once
                continue
            done.add(key)
            folder = os.path.join(tmp, "_".join(map(str, key)))
            make_capture(folder, **kw)
            runs = in_process(folder, os.path.join(tmp, "cache_" + "_".join(map(str, key))), 2)["runs"]
            out["growth"].append({"axis": axis, "value": v, **kw, "cold": runs[0], "warm": runs[1]})
    # (b): the base configuration's cold run, timed from before its problem was built
    out["accuracy"] = out["growth"][0]["cold"]
    return out


def markdown(r: dict) -> str:
    m = r["machine"]
    c = r["command"]
    lines = ["# Capture fitting", "", f"Machine: {m['cpu']}, {m['cores']} cores, JAX {m['jax']} ({m['backend']}).", "",
             "## (a) `jaxlight fit --views transforms.json --free mesh.colors` (642 vertices, 4 views of 128x128)", "",
             "| run | process wall s | command wall s | compile s | solve s |", "|---|---|---|---|---|"]
    for name, x in [("cold", c["cold"])] + [(f"warm {i + 1}", w) for i, w in enumerate(c["warm"])]:
        lines.append(f"| {name} | {x['wall_s']:.2f} | {x['run_wall_s']:.2f} | {x['compile_s']:.2f} | {x['solve_s']:.2f} |")
    a = r["accuracy"]
    tt = ", ".join(f"RMS {k}: {'%.2f s' % v if v is not None else 'not reached'}" for k, v in a["time_to"].items())
    lines += ["", "## (b) Albedo RMS (vertices facing a camera) against time, cold cache", "",
              f"From before the problem is built: {tt}; final RMS {a['rms']:.4f}.", "",
              "| t (s) | RMS |", "|---|---|"] + [f"| {t:.2f} | {e:.4f} |" for t, e in a["trace"]]
    lines += ["", "## (c) Growth (cold: first fit in a fresh process; warm: the second)", "",
              "| views | size | vertices | pixels | problem s (cold) | compile s cold / warm | solve s cold / warm "
              "| RMS |", "|---|---|---|---|---|---|---|---|"]
    for g in r["growth"]:
        co, wa = g["cold"], g["warm"]
        lines.append(f"| {co['views']} | {g['size']} | {co['vertices']} | {co['pixels']} | {co['problem_s']:.2f} | "
                     f"{co['compile_s']:.2f} / {wa['compile_s']:.2f} | {co['solve_s']:.2f} / {wa['solve_s']:.2f} | "
                     f"{co['rms']:.4f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer repeats and a smaller growth grid")
    p.add_argument("--out", type=Path, default=Path("bench_out"))
    p.add_argument("--worker", nargs=2, metavar=("FOLDER", "REPEATS"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        print("RESULT " + json.dumps(_in_process(args.worker[0], int(args.worker[1]))))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        results = run(args.quick, tmp)
    write_results(args.out, "capture", results, markdown(results))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
