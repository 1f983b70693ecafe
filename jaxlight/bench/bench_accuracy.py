"""Error against run time, each error against an independent reference in the same run.

    python -m jaxlight.bench.bench_accuracy [--size smoke|quick|full] [--out bench_out]

Sizes: ``smoke`` (seconds: the kernel and one stability family, no images), ``quick``
(512 faces at 64², six soft settings, 10^5 vertices), ``full`` (2k faces at 128², the whole
sigma x gamma x K grid, 10^4 to 10^6 vertices, wider stability grids).

* **Forward images**: the lit UV sphere of ``bench_render`` (two directional lights, a
  shiny material, back faces culled), drawn by Mesa llvmpipe into an ``RGBA32F`` framebuffer
  object (``jaxlight.mesa.render_images``: the reference) and by jaxlight in hard mode
  and in soft mode over a sweep of sigma, gamma and faces_per_pixel (K). Per point: max and
  mean absolute error over the image (per pixel the max over RGBA), the share of pixels that
  differ by more than 1/255 (visible in 8 bits) and by more than 1e-4, against the median
  milliseconds per frame (rasterize with a precomputed plan + light + interpolate + blend;
  compile and planning apart). ``quick`` sweeps one setting at a time around sigma = 1e-5,
  gamma = 1e-4, K = 8; ``full`` the whole grid.
* **Lighting kernel**: float32 and float64 (``jax.enable_x64``) against the float64 NumPy
  reference ``jaxlight.reference`` (written from SPEC.md alone), unclamped colours (so the
  clamp hides no error), inputs rounded to float32 first (so every side sees the same
  numbers and the error is the kernel's arithmetic), against the median time per call.
* **Stability sweep** (the wide version of ``tests/test_stability.py``): extreme shininess
  against n·h, spot exponent and cutoff against the angle to the cone, attenuation
  coefficients 0 to 1e8 against distances 0 to 1e6, and zero / denormal / huge normals with
  and without NORMALIZE, each cell in float32 and float64: the largest error against the
  reference, and whether every value and every gradient (reverse mode, w.r.t. the state
  and the vertex positions and normals) is finite. Cells where the reference has no answer
  (an attenuation denominator of 0) are counted apart.
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

from .measure import compile_seconds, machine, peak_rss_mib, timed, write_results

SOFT_CENTER = (1e-5, 1e-4, 8)
SIGMAS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7)
GAMMAS = (1e-2, 1e-3, 1e-4, 1e-6)
KS = (1, 2, 4, 8)
# size -> (sphere segments, resolution, kernel vertex counts, repeats)
SIZES = {"smoke": (8, 32, (1000,), 3), "quick": (16, 64, (10**5,), 5), "full": (32, 128, (10**4, 10**5, 10**6), 10)}


def soft_sweep(size: str) -> list[tuple[float, float, int]]:
    if size == "full":
        return list(itertools.product(SIGMAS, GAMMAS, KS))
    s0, g0, k0 = SOFT_CENTER
    return [(s, g0, k0) for s in (1e-4, 1e-5, 1e-6, 1e-7)] + [(s0, 1e-6, k0), (s0, g0, 2)]


# ----------------------------------------------------------------------------- images
def image_errors(img: np.ndarray, ref: np.ndarray) -> dict:
    d = np.abs(img.astype(np.float64) - ref).max(axis=-1)
    return {"max_abs": float(d.max()), "mean_abs": float(d.mean()), "share_differ": float(np.mean(d > 1 / 255)),
            "share_over_1e-4": float(np.mean(d > 1e-4)), "finite": bool(np.isfinite(img).all())}


def bench_images(size: str) -> dict:
    import equinox as eqx

    import jaxlight as jl
    from .sphere_scene import scene_dict
    from jaxlight.scene import scene_from_dict

    from jaxlight import pipeline as R
    from .. import mesa

    if size == "smoke":
        return {"skipped": "not at size smoke (each rasterizer kernel compiles for 5-15 s here)"}
    reason = mesa.unavailable_reason(needs="images")
    if reason:
        return {"skipped": f"Mesa unavailable: {reason}"}
    segments, res, _, repeats = SIZES[size]
    d = scene_dict(segments, res)
    t0 = time.perf_counter()
    ref = mesa.render_images([d])[0]
    mesa_s = time.perf_counter() - t0
    scene = scene_from_dict(d)
    features = jl.features_of(scene.state)
    n_faces = int(scene.mesh.triangles.shape[0])

    def point(mode, soft, label):
        t0 = time.perf_counter()
        plan = R.plan_scene(scene, mode, soft)
        plan_s = time.perf_counter() - t0

        def frame(sc):
            frags = R.rasterize_scene(sc, mode, soft, plan=plan, compact=True)
            return R.render(sc, mode, soft, features=features, fragments=frags)

        f = eqx.filter_jit(frame)  # the scene's name and description are text, not arrays
        compile_s = compile_seconds(f, scene)
        t = timed(f, scene, repeats=repeats)
        img = np.asarray(f(scene))
        r = {"mode": mode, "label": label, "time": t, "compile_s": compile_s, "plan_s": plan_s,
             "peak_rss_mib": peak_rss_mib(), **image_errors(img, ref)}
        if mode == "soft":
            r.update(sigma=soft.sigma, gamma=soft.gamma, faces_per_pixel=soft.faces_per_pixel)
        print(f"  images {label:32s} {t['median_ms']:8.2f} ms  max {r['max_abs']:.2e}  mean {r['mean_abs']:.2e}  "
              f"> 1/255 {r['share_differ']:.2%}", flush=True)
        return r

    points = [point("hard", R.SoftSettings(), "hard")]
    for sigma, gamma, k in soft_sweep(size):
        points.append(point("soft", R.SoftSettings(sigma=sigma, gamma=gamma, faces_per_pixel=k),
                            f"soft s={sigma:g} g={gamma:g} K={k}"))
    return {"title": f"lit UV sphere, {n_faces} faces, {res}x{res}: jaxlight vs Mesa llvmpipe (RGBA32F FBO)",
            "faces": n_faces, "res": res, "reference": "Mesa llvmpipe through OSMesa, GL_RGBA32F FBO",
            "mesa_subprocess_s": mesa_s, "points": points}


# ----------------------------------------------------------------------------- kernel
def _f32(x):
    return np.asarray(np.asarray(x, np.float64).astype(np.float32), np.float64)


def kernel_cases() -> dict:
    """Scene dicts (without the mesh) of the kernel cases: what ``bench_lighting`` times, and
    a stiff one (shininess and spot exponent 128 with a local viewer)."""
    shiny = {"specular": [0.8, 0.8, 0.8, 1.0], "shininess": 20.0}
    spots = []
    for i in range(8):
        a = 2 * np.pi * i / 8
        spots.append({"enabled": True, "position": _f32([2 * np.cos(a), 2 * np.sin(a), 2.0, 1.0]).tolist(),
                      "diffuse": [0.4, 0.35, 0.3, 1.0], "specular": [0.3, 0.3, 0.3, 1.0],
                      "spot_direction": _f32([-np.cos(a), -np.sin(a), -1.5]).tolist(), "spot_cutoff": 40.0,
                      "spot_exponent": 6.0, "constant_attenuation": 1.0, "linear_attenuation": 0.1,
                      "quadratic_attenuation": 0.02})
    base = {"lighting": True, "clamp_vertex_color": False}
    return {
        "1 directional light": {**base, "material": shiny,
                                "lights": [{"enabled": True, "position": [0.3, 0.5, 1.0, 0.0]}]},
        "8 attenuated spot lights": {**base, "material": shiny, "light_model": {"local_viewer": True}, "lights": spots},
        "stiff: shininess 128, spot exponent 128": {
            **base, "material": {"specular": [1.0, 1.0, 1.0, 1.0], "shininess": 128.0},
            "light_model": {"local_viewer": True},
            "lights": [{"enabled": True, "position": [0.0, 0.0, 1.0, 1.0], "spot_direction": [0.0, 0.0, -1.0],
                        "spot_cutoff": 60.0, "spot_exponent": 128.0, "linear_attenuation": 0.3}]},
    }


def random_mesh(n: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    V = rng.uniform(-1, 1, (n, 3)) + np.array([0.0, 0.0, -3.0])
    N = rng.normal(size=(n, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    return {"positions": _f32(V), "normals": _f32(N), "triangles": np.zeros((0, 3), np.int32)}


def _cast_state(state, dtype):
    import jax
    import jax.numpy as jnp

    def cast(x):
        if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(x, dtype)
        return x

    return jax.tree_util.tree_map(cast, state)


def _kernel_fn(scene_d: dict, dtype, keep=()):
    """(jitted f(state, P, N) -> front colours, state, P, N) in ``dtype``."""
    import jax
    import jax.numpy as jnp

    import jaxlight as jl
    from jaxlight.scene import scene_from_dict
    from jaxlight.vertex import _shade_vertices

    scene = scene_from_dict(scene_d)
    features = jl.features_of(scene.state, keep)
    state = _cast_state(scene.state, dtype)
    P = jnp.asarray(scene.mesh.positions, dtype)
    N = jnp.asarray(scene.mesh.normals, dtype)
    # the modelview traced, as render and shade_vertices pass it (as a jit constant XLA:CPU
    # fused the 8-light kernel 3x slower, measured)
    g = jax.jit(lambda s, mv, P, N: _shade_vertices(features, s, mv, P, N, None).front)
    return _WithModelview(g, jnp.eye(4, dtype=dtype)), state, P, N


class _WithModelview:
    """``f(state, P, N)`` (and its ``lower`` for ``compile_seconds``) of a jitted
    ``g(state, modelview, P, N)`` with the modelview fixed as an argument."""

    def __init__(self, g, mv):
        self.g, self.mv = g, mv

    def __call__(self, s, P, N):
        return self.g(s, self.mv, P, N)

    def lower(self, s, P, N):
        return self.g.lower(s, self.mv, P, N)


def bench_kernel(size: str) -> dict:
    import jax
    import jax.numpy as jnp

    from ..reference import reference_shade

    _, _, counts, repeats = SIZES[size]
    cases = kernel_cases()
    if size == "smoke":
        cases = dict(list(cases.items())[:1])
    points, reference_ms = [], {}
    for name, d0 in cases.items():
        for n in counts:
            d = {**d0, "mesh": random_mesh(n)}
            t0 = time.perf_counter()
            ref = reference_shade(d)["front"]
            reference_ms[f"{name}, {n}"] = (time.perf_counter() - t0) * 1e3
            scale = float(np.abs(ref).max())
            for dtype in ("float32", "float64"):
                with jax.enable_x64(dtype == "float64"):
                    f, state, P, N = _kernel_fn(d, jnp.dtype(dtype))
                    compile_s = compile_seconds(f, state, P, N)
                    t = timed(f, state, P, N, repeats=repeats)
                    out = np.asarray(f(state, P, N), np.float64)
                err = np.abs(out - ref)
                r = {"case": name, "vertices": n, "dtype": dtype, "time": t, "compile_s": compile_s,
                     "peak_rss_mib": peak_rss_mib(), "max_abs": float(err.max()), "mean_abs": float(err.mean()),
                     "max_abs_over_max_ref": float(err.max() / scale) if scale > 0 else None,
                     "finite": bool(np.isfinite(out).all())}
                points.append(r)
                print(f"  kernel {name:40s} {n:>8d} {dtype}: {t['median_ms']:8.3f} ms  max {r['max_abs']:.2e}  "
                      f"mean {r['mean_abs']:.2e}", flush=True)
    return {"reference": "jaxlight.reference (float64 NumPy, from SPEC.md)", "points": points,
            "reference_single_run_ms": reference_ms,
            "note": "unclamped colours; inputs rounded to float32 before all three computations"}


# ----------------------------------------------------------------------------- stability
def _angles_normals(c):
    """Normals n in the xz-plane with n · ĥ = c for VP = normalize(1, 0, 1), ĥ = normalize(VP + z)
    (infinite viewer), all with n · VP > 0 (so f = 1 and the highlight is evaluated)."""
    th = np.deg2rad(22.5) + np.arccos(np.asarray(c, np.float64))
    return np.stack([np.sin(th), np.zeros_like(th), np.cos(th)], -1)


def stability_families(size: str) -> dict:
    """name -> (base scene dict with its mesh, list of (label, overrides of lights[0] / the scene))."""
    dense = size == "full"
    c = [0.0, 1e-7, 1e-4, 1e-2, 0.5, 1 - 1e-7, 1.0]
    shin = [0.0, 1e-6, 1e-3, 1.0, 10.0, 128.0] if dense else [0.0, 1e-6, 1.0, 128.0]
    spec_mesh = {"positions": np.tile([[0.0, 0.0, -1.0]], (len(c), 1)), "normals": _f32(_angles_normals(c)),
                 "triangles": np.zeros((0, 3), np.int32)}
    spec = ({"lighting": True, "clamp_vertex_color": False, "mesh": spec_mesh,
             "material": {"specular": [1, 1, 1, 1], "diffuse": [0, 0, 0, 1], "ambient": [0, 0, 0, 1]},
             "light_model": {"ambient": [0, 0, 0, 1]},
             "lights": [{"enabled": True, "position": [1.0, 0.0, 1.0, 0.0]}]},
            [(f"shininess {s:g}", {"material.shininess": s}) for s in shin])

    # spot: light at the origin along -z, vertices at angle phi from the axis, at distance 1
    cutoffs = [0.0, 1e-4, 30.0, 89.9999, 90.0, 180.0]
    exps = [0.0, 1e-6, 1.0, 128.0]
    phis = sorted({0.0, 1e-4, 30.0, 60.0, 89.9999, 90.0, 120.0, 180.0}
                  | {a + e for a in (30.0, 89.9999) for e in (-1e-7 * 180 / np.pi, 1e-7 * 180 / np.pi)})
    ph = np.deg2rad(np.asarray(phis))
    spot_mesh = {"positions": _f32(np.stack([np.sin(ph), np.zeros_like(ph), -np.cos(ph)], -1)),
                 "normals": np.tile([[0.0, 0.0, 1.0]], (len(phis), 1)), "triangles": np.zeros((0, 3), np.int32)}
    spot = ({"lighting": True, "clamp_vertex_color": False, "mesh": spot_mesh,
             "material": {"ambient": [1, 1, 1, 1]}, "light_model": {"ambient": [0, 0, 0, 1]},
             "lights": [{"enabled": True, "position": [0.0, 0.0, 0.0, 1.0], "ambient": [1, 1, 1, 1]}]},
            [(f"cutoff {co:g}, exponent {ex:g}", {"lights[0].spot_cutoff": co, "lights[0].spot_exponent": ex})
             for co in cutoffs for ex in exps])

    # attenuation: a point light at the origin, vertices at distance d along -z
    ds = [0.0, 1e-6, 1.0, 1e6]
    ks = [0.0, 1e-8, 1.0, 1e8] if not dense else [0.0, 1e-8, 1e-4, 1.0, 1e4, 1e8]
    att_mesh = {"positions": np.asarray([[0.0, 0.0, -d] for d in ds]), "normals": np.tile([[0.0, 0.0, 1.0]], (len(ds), 1)),
                "triangles": np.zeros((0, 3), np.int32)}
    att = ({"lighting": True, "clamp_vertex_color": False, "mesh": att_mesh,
            "material": {"ambient": [1, 1, 1, 1], "specular": [1, 1, 1, 1], "shininess": 10.0},
            "light_model": {"ambient": [0, 0, 0, 1]},
            "lights": [{"enabled": True, "position": [0.0, 0.0, 0.0, 1.0], "ambient": [0.5, 0.5, 0.5, 1],
                        "diffuse": [-0.5, 1.0, 2.0, 1.0]}]},  # a negative light colour: legal in GL
           [(f"k_c {a:g}, k_l {b:g}, k_q {q:g}", {"lights[0].constant_attenuation": a,
                                                   "lights[0].linear_attenuation": b,
                                                   "lights[0].quadratic_attenuation": q})
            for a, b, q in itertools.product(ks, ks, ks)])

    # normals: magnitudes from zero through denormal to huge, with and without NORMALIZE
    mags = [0.0, 1e-40, 1e-30, 1e-6, 1.0, 1e6, 1e30]
    dirn = _f32(np.array([0.3, 0.4, np.sqrt(1 - 0.25)]))
    nrm_mesh = {"positions": np.tile([[0.1, 0.2, -1.0]], (len(mags), 1)), "normals": np.outer(mags, dirn),
                "triangles": np.zeros((0, 3), np.int32)}
    nrm = ({"lighting": True, "mesh": nrm_mesh, "material": {"specular": [1, 1, 1, 1], "shininess": 10.0},
            "lights": [{"enabled": True, "position": [0.2, 0.3, 1.0, 0.0]}]},
           [("without NORMALIZE", {"normalize": False}), ("with NORMALIZE", {"normalize": True})])
    return {"specular: shininess x n·h in [0, 1]": spec, "spot: cutoff x exponent x angle": spot,
            "attenuation: k_c x k_l x k_q x d": att, "normals: magnitude 0 .. 1e30, NORMALIZE": nrm}


def _apply(d: dict, overrides: dict) -> dict:
    d = {**d, "lights": [dict(L) for L in d.get("lights", [])], "material": dict(d.get("material", {}))}
    for path, v in overrides.items():
        if path.startswith("lights[0]."):
            d["lights"][0][path.split(".", 1)[1]] = v
        elif path.startswith("material."):
            d["material"][path.split(".", 1)[1]] = v
        else:
            d[path] = v
    return d


def stability_error(out: np.ndarray, ref: np.ndarray) -> float:
    """max |out - ref| / max(1, |ref|): the absolute error for colours in [0, 1], the relative
    error for the huge unclamped sums of tiny attenuation denominators."""
    return float(np.max(np.abs(out - ref) / np.maximum(1.0, np.abs(ref))))


TOLERANCE = {"float32": 1e-4, "float64": 1e-9}  # a cell above this is listed by name


def bench_stability(size: str) -> dict:
    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    import jaxlight as jl
    from jaxlight.scene import scene_from_dict
    from jaxlight.vertex import _shade_vertices

    from ..reference import reference_shade

    fams = stability_families(size)
    if size == "smoke":
        fams = dict(list(fams.items())[:1])
    families = {}
    for fam, (base, cells) in fams.items():
        rows, compiled = [], {}
        for label, ov in cells:
            d = _apply(base, ov)
            try:
                ref, why = reference_shade(d)["front"], None
            except ValueError as e:
                ref, why = None, str(e)
            row = {"cell": label}
            if ref is None:
                row["reference"] = f"undefined: {why}"
            for dtype in ("float32", "float64"):
                with jax.enable_x64(dtype == "float64"):
                    dt = jnp.dtype(dtype)
                    scene = scene_from_dict(d)
                    features = jl.features_of(scene.state, keep={"*"})
                    state = _cast_state(scene.state, dt)
                    flat, unravel = ravel_pytree(state)
                    P, N = jnp.asarray(scene.mesh.positions, dt), jnp.asarray(scene.mesh.normals, dt)
                    key = (dtype, features, state.normalize)
                    if key not in compiled:
                        mv = jnp.eye(4, dtype=dt)

                        def fwd(flat, P, N, unravel=unravel, features=features, mv=mv):
                            return _shade_vertices(features, unravel(flat), mv, P, N, None).front

                        # the whole Jacobian, entry by entry: a sum of huge finite colours could
                        # overflow where no single derivative does
                        compiled[key] = (jax.jit(fwd), jax.jit(jax.jacrev(fwd, argnums=(0, 1, 2))))
                    f, jac = compiled[key]
                    out = np.asarray(f(flat, P, N), np.float64)
                    J = [np.asarray(x) for x in jac(flat, P, N)]
                bad = [name for name, x in zip(("state", "positions", "normals"), J) if not np.isfinite(x).all()]
                row[dtype] = {"finite": bool(np.isfinite(out).all()), "grad_finite": not bad,
                              "nonfinite_gradient_wrt": bad,
                              "error": None if ref is None else stability_error(out, ref),
                              "values": out[:, :3].max(axis=1).tolist()}
            rows.append(row)
        summary = {"reference_undefined": sum("reference" in r for r in rows)}
        for dtype in ("float32", "float64"):
            errs = [(r[dtype]["error"], r["cell"]) for r in rows if r[dtype]["error"] is not None]
            worst = max(errs) if errs else (None, None)
            summary[dtype] = {"cells": len(rows), "nonfinite_values": sum(not r[dtype]["finite"] for r in rows),
                              "nonfinite_gradients": sum(not r[dtype]["grad_finite"] for r in rows),
                              "nonfinite_gradient_cells": [r["cell"] for r in rows if not r[dtype]["grad_finite"]],
                              "max_error": worst[0], "worst_cell": worst[1],
                              "median_error": float(np.median([e for e, _ in errs])) if errs else None,
                              "cells_over_tolerance": [c for e, c in errs if e > TOLERANCE[dtype]]}
        families[fam] = {"summary": summary, "rows": rows}
        s32, s64 = summary["float32"], summary["float64"]
        print(f"  stability {fam:45s} f32 max {_e(s32['max_error'])} ({s32['worst_cell']}), "
              f"f64 max {_e(s64['max_error'])}, non-finite {s32['nonfinite_values'] + s64['nonfinite_values']} values, "
              f"{s32['nonfinite_gradients'] + s64['nonfinite_gradients']} gradients", flush=True)
    return {"families": families, "error": "max |jaxlight - reference| / max(1, |reference|) over the cell's vertices",
            "tolerance": TOLERANCE}


# ----------------------------------------------------------------------------- report
def _e(x):
    return "—" if x is None else f"{x:.2e}"


def markdown(results: dict) -> str:
    m = results["machine"]
    L = [f"Machine: {m['cpu']}, {m['cores']} cores, JAX {m['jax']} ({m['backend']}); size {results['size']}. "
         "Medians after warm-up, compile and planning apart.", ""]
    im = results["images"]
    L += ["### Forward images against Mesa's float framebuffer", ""]
    if "skipped" in im:
        L.append(f"Not measured: {im['skipped']}.")
    else:
        L += [f"{im['title']}. Error per pixel = max over RGBA of |jaxlight - Mesa|; 'differ' = by more than 1/255.",
              "", "| mode | sigma | gamma | K | ms / frame (min-max) | compile (s) | max abs | mean abs | "
              "pixels differ | pixels > 1e-4 | Pareto |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
        from .report import pareto_front

        pts = im["points"]
        front = set(pareto_front([(p["time"]["median_ms"], p["mean_abs"]) for p in pts]))
        for i, p in enumerate(pts):
            t = p["time"]
            L.append(f"| {p['mode']} | {p.get('sigma', '—')} | {p.get('gamma', '—')} | {p.get('faces_per_pixel', '—')} | "
                     f"{t['median_ms']:.2f} ({t['min_ms']:.2f}-{t['max_ms']:.2f}) | {p['compile_s']:.1f} | "
                     f"{_e(p['max_abs'])} | {_e(p['mean_abs'])} | {p['share_differ']:.2%} | {p['share_over_1e-4']:.2%} | "
                     f"{'yes' if i in front else ''} |")
        L += ["", "Pareto: no other point is both faster and lower in mean error."]
    L += ["", "### Lighting kernel against the float64 NumPy reference", "",
          f"{results['kernel']['note']}.", "",
          "| case | vertices | dtype | ms (min-max) | compile (s) | max abs | mean abs | max abs / max ref |",
          "|---|---:|---|---:|---:|---:|---:|---:|"]
    for p in results["kernel"]["points"]:
        t = p["time"]
        L.append(f"| {p['case']} | {p['vertices']:.0e} | {p['dtype']} | {t['median_ms']:.3f} ({t['min_ms']:.3f}-"
                 f"{t['max_ms']:.3f}) | {p['compile_s']:.2f} | {_e(p['max_abs'])} | {_e(p['mean_abs'])} | "
                 f"{_e(p['max_abs_over_max_ref'])} |")
    st = results["stability"]
    L += ["", "### Stability sweep (float32 / float64 against the float64 reference)", "",
          f"Error: {st['error']}; every value and every entry of the Jacobian (w.r.t. the state, the positions "
          "and the normals; all terms kept live) checked for finiteness.", "",
          "| family | cells | reference undefined | f32 max error (worst cell) | f32 median | f64 max error (worst cell) | "
          "non-finite values f32/f64 | non-finite gradients f32/f64 |", "|---|---:|---:|---|---:|---|---:|---:|"]
    for fam, r in st["families"].items():
        s, a, b = r["summary"], r["summary"]["float32"], r["summary"]["float64"]
        L.append(f"| {fam} | {a['cells']} | {s['reference_undefined']} | {_e(a['max_error'])} ({a['worst_cell']}) | "
                 f"{_e(a['median_error'])} | {_e(b['max_error'])} ({b['worst_cell']}) | "
                 f"{a['nonfinite_values']}/{b['nonfinite_values']} | {a['nonfinite_gradients']}/{b['nonfinite_gradients']} |")
    L += ["", "Reading the cells: the spot family puts vertices exactly on and 1e-7 rad either side of the cone "
          "edge, which float32 cannot resolve (cos changes by less than an ulp there), so float32 decides some of "
          "them the other way (the error is then the whole spot contribution); its float64 cells at cutoff 180 are "
          "the known bug of a kept-live spot term (tests/test_stability.py, strict xfail). In the normals family, "
          "float32's error is the denormal normal under NORMALIZE (XLA:CPU flushes it to zero: the zero normal), "
          "its non-finite derivative the huge raw normal (pow overflows; strict xfail). The attenuation family's "
          "non-finite derivative is the all-zero, unclamped cell (GL divides by 0 there).", ""]
    for fam, r in st["families"].items():
        for dtype in ("float32", "float64"):
            s = r["summary"][dtype]
            over, nf = s["cells_over_tolerance"], s["nonfinite_gradient_cells"]
            if over:
                L.append(f"- {fam}, {dtype}: error above {st['tolerance'][dtype]:g} in {len(over)} of {s['cells']} "
                         f"cells: {'; '.join(over[:8])}{' ...' if len(over) > 8 else ''}")
            if nf:
                L.append(f"- {fam}, {dtype}: a non-finite derivative in: {'; '.join(nf[:8])}")
    return "\n".join(L) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=tuple(SIZES), default="full")
    parser.add_argument("--quick", action="store_true", help="the same as --size quick")
    parser.add_argument("--out", type=Path, default=Path("bench_out"))
    args = parser.parse_args(argv)
    size = "quick" if args.quick else args.size
    t0 = time.perf_counter()
    results = {"machine": machine(), "size": size}
    results["images"] = bench_images(size)
    results["kernel"] = bench_kernel(size)
    results["stability"] = bench_stability(size)
    results["peak_rss_mib"] = peak_rss_mib()
    results["wall_s"] = time.perf_counter() - t0
    md = markdown(results)
    write_results(args.out, "accuracy", results, md)
    print(md)
    return results


if __name__ == "__main__":
    main()
