"""Per-fragment against per-vertex shading at 512^2, beside Mesa running the same equation
as a GLSL fragment shader (and Mesa's fixed-function, per-vertex pipeline).

    python -m jaxlight.bench.bench_per_fragment [--out bench_out] [--meshes 2k,20k,200k] [--res 512]

The scene is the rendering benchmark's (:mod:`.sphere_scene`: a UV sphere of about 2k, 20k
and 200k triangles, back faces culled, two directional lights with specular). For each mesh,
in one process:

* jaxlight, hard mode: a frame is two jitted calls, rasterize (with a plan measured
  beforehand; the same for both shadings) and shade + blend (``render`` with the fragments,
  ``shading="PER_VERTEX"`` or ``"PER_FRAGMENT"``); the shading alone (fragments
  precomputed: light + interpolate + blend) is the part the option changes.
  Compile time apart; medians of repeats after a warm-up call.
* Mesa llvmpipe (OSMesa, ``RGBA32F`` FBO): fixed-function (per-vertex lighting,
  ``jaxlight.mesa.render_images_timed``) and the per-fragment GLSL program of
  ``jaxlight.mesa`` (``render_images_glsl_timed``): clear + draw + glFinish per frame.
* Agreement of jaxlight's per-fragment image with Mesa's GLSL image (max |difference| where
  both cover a pixel, and the fraction of pixels whose coverage agrees).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from .measure import machine, write_results
from .sphere_scene import MESHES, scene_dict

TARGET_S = 1.5  # seconds of timed repeats per measurement (at least MIN_REPEATS)
MIN_REPEATS, MAX_REPEATS = 3, 50


def _measure(fn, block) -> dict:
    t0 = time.perf_counter()
    block(fn())  # warm-up (already compiled)
    first = time.perf_counter() - t0
    repeats = int(max(MIN_REPEATS, min(MAX_REPEATS, math.floor(TARGET_S / max(first, 1e-6)))))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        block(fn())
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": float(np.median(times)), "min_ms": float(np.min(times)), "max_ms": float(np.max(times)),
            "repeats": repeats}


def bench_jax(d: dict) -> tuple[dict, np.ndarray]:
    """A frame is two jitted calls: rasterize (with the plan; shared by both shadings) and
    shade + blend (``render`` with the fragments), timed together; the second alone too."""
    import equinox as eqx
    import jax

    import jaxlight as jl
    from jaxlight.pipeline import plan_scene, rasterize_scene, render
    from jaxlight.scene import scene_from_dict

    scene = scene_from_dict(d)
    features = jl.features_of(scene.state)
    plan = plan_scene(scene)

    rasterize = eqx.filter_jit(lambda sc: rasterize_scene(sc, plan=plan))  # the scene's name is text
    t0 = time.perf_counter()
    rasterize.lower(scene).compile()
    out = {"rasterize_compile_s": time.perf_counter() - t0}
    fragments = jax.block_until_ready(rasterize(scene))
    out["rasterize"] = _measure(lambda: rasterize(scene), jax.block_until_ready)

    for shading in ("PER_VERTEX", "PER_FRAGMENT"):
        @jax.jit
        def shade(state, fragments, scene=scene, shading=shading):
            sc = eqx.tree_at(lambda s: s.state, scene, state)
            return render(sc, features=features, fragments=fragments, shading=shading)

        t0 = time.perf_counter()
        shade.lower(scene.state, fragments).compile()
        compile_s = time.perf_counter() - t0
        out[shading] = {
            "frame": _measure(lambda: shade(scene.state, rasterize(scene)), jax.block_until_ready),
            "shade_only": _measure(lambda: shade(scene.state, fragments), jax.block_until_ready),
            "compile_s": compile_s,
            "image": np.asarray(shade(scene.state, fragments)),
        }
    return out, np.asarray(fragments.face_id)


def bench_mesa(d: dict) -> dict:
    from .. import mesa

    reason = mesa.unavailable_reason(needs="glsl")
    if reason:
        return {"skipped": f"Mesa unavailable: {reason}"}
    out = {}
    for name, fn in (("fixed_function", mesa.render_images_timed), ("glsl_per_fragment", mesa.render_images_glsl_timed)):
        first = fn(d, repeats=3, warmup=1)
        repeats = int(max(MIN_REPEATS, min(MAX_REPEATS, math.floor(TARGET_S / max(first["median"], 1e-6)))))
        r = fn(d, repeats=repeats, warmup=3)
        t = np.asarray(r["times"]) * 1e3
        out[name] = {"median_ms": float(np.median(t)), "min_ms": float(t.min()), "max_ms": float(t.max()),
                     "repeats": int(t.size), "clear_median_ms": r["clear_median"] * 1e3, "renderer": r.get("renderer"),
                     "image": r["image"]}
    return out


def agreement(jax_img, face_id, mesa_img, clear) -> dict:
    j_cov = face_id >= 0
    m_cov = np.any(mesa_img != np.asarray(clear), axis=-1)
    both = j_cov & m_cov
    err = np.abs(jax_img.astype(np.float64) - mesa_img).max(-1)[both]
    return {"coverage_agree": float(np.mean(j_cov == m_cov)), "max_abs": float(err.max()) if err.size else None,
            "mean_abs": float(err.mean()) if err.size else None}


def markdown(results: dict) -> str:
    lines = [f"# Per-fragment vs per-vertex shading, {results['res']}^2 (ms, medians; compile apart)", "",
             f"Machine: {results['machine']['cpu']}, {results['machine']['cores']} cores, jax {results['machine']['jax']}.",
             "", "| faces | jaxlight per-vertex frame | per-fragment frame | ratio | per-vertex shade only | "
             "per-fragment shade only | Mesa fixed-function | Mesa GLSL per-fragment | Mesa ratio | "
             "jaxlight pf / Mesa GLSL | max err vs Mesa GLSL | coverage agrees | compile raster / pv / pf (s) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results["rows"]:
        pv, pf, m = r["jax"]["PER_VERTEX"], r["jax"]["PER_FRAGMENT"], r["mesa"]
        mff = m.get("fixed_function", {}).get("median_ms", float("nan"))
        mgl = m.get("glsl_per_fragment", {}).get("median_ms", float("nan"))
        ag = r.get("agreement", {})
        lines.append(
            f"| {r['faces']} | {pv['frame']['median_ms']:.1f} | {pf['frame']['median_ms']:.1f} | "
            f"{pf['frame']['median_ms'] / pv['frame']['median_ms']:.2f}x | {pv['shade_only']['median_ms']:.1f} | "
            f"{pf['shade_only']['median_ms']:.1f} | {mff:.2f} | {mgl:.2f} | {mgl / mff:.2f}x | "
            f"{pf['frame']['median_ms'] / mgl:.1f}x | {ag.get('max_abs', float('nan')):.1e} | "
            f"{100 * ag.get('coverage_agree', float('nan')):.3f}% | "
            f"{r['jax']['rasterize_compile_s']:.1f} / {pv['compile_s']:.1f} / {pf['compile_s']:.1f} |")
    skipped = sorted({r["mesa"]["skipped"] for r in results["rows"] if r["mesa"].get("skipped")})
    lines += [""] + [f"Mesa not measured: {why}." for why in skipped] if skipped else []
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench_out")
    ap.add_argument("--meshes", default="2k,20k,200k")
    ap.add_argument("--res", type=int, default=512)
    args = ap.parse_args(argv)
    results = {"machine": machine(), "res": args.res, "rows": []}
    for key in args.meshes.split(","):
        d = scene_dict(MESHES[key], args.res)
        t0 = time.perf_counter()
        jax_out, face_id = bench_jax(d)
        mesa = bench_mesa(d)
        row = {"mesh": key, "faces": int(d["mesh"]["triangles"].shape[0]), "jax": jax_out, "mesa": mesa}
        if "glsl_per_fragment" in mesa:
            row["agreement"] = agreement(jax_out["PER_FRAGMENT"]["image"], face_id, mesa["glsl_per_fragment"]["image"],
                                         d.get("clear_color", (0, 0, 0, 0)))
        for part in list(jax_out.values()) + list(mesa.values()):
            if isinstance(part, dict):
                part.pop("image", None)
        row["wall_s"] = time.perf_counter() - t0
        results["rows"].append(row)
        print(f"{key}: {row['wall_s']:.1f} s", flush=True)
    md = markdown(results)
    write_results(Path(args.out), "per_fragment", results, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
