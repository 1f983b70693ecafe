"""Whole-frame rendering: jaxlight hard and soft, forward and forward+backward, against Mesa
llvmpipe's fixed-function pipeline (OSMesa) and Mitsuba 3 (``llvm_ad_rgb``, direct, 1 spp).

    python -m jaxlight.bench.bench_render [--quick] [--out bench_out]   (or: jaxlight bench --only render)

The scene (:mod:`.sphere_scene`): a UV sphere (``mesh.sphere``, about 2k, 20k and 200k
triangles) seen by a perspective camera, back faces culled, two directional lights with
specular and a shiny material; the same scene dict goes to jaxlight (``scene_from_dict``)
and to Mesa (``jaxlight.mesa.render_images_timed``). Resolutions 256^2, 512^2, 1024^2 (``--quick``:
256^2 and 512^2, 2k and 20k triangles, fewer repeats).

Every configuration runs in its own subprocess, so that the peak resident memory
(``getrusage``) is that configuration's: one per (mesh, resolution) for Mesa and for
Mitsuba, and one per (mesh, resolution, mode) for jaxlight, which runs the forward pass
first and the forward+backward second (so its peak after the backward is the backward's
peak; the peak after the forward is reported too, with XLA's own ``memory_analysis`` of
each compiled program).

jaxlight: one jitted function rasterizes (with a precomputed plan, ``plan_rasterize`` /
``plan_rasterize_soft``: planning is timed apart) and renders; the forward+backward is
``value_and_grad`` of ``sum((image - 0.5)^2)`` with respect to the whole ``LightingState``
(materials, lights, light model) and, in soft mode, the vertex positions. Soft settings
sigma = 1e-5, gamma = 1e-4, K = 8 (and sigma = 1e-4 for the 20k mesh). Times are medians
after warm-up, compile apart. Mesa: clear + glDrawElements + glFinish per frame (the image
oracle's timing helper, llvmpipe's default thread count). Mitsuba 3: ``mi.render`` at 1 spp
with the ``direct`` integrator, a ``roughplastic`` BSDF, two directional emitters; its
forward+backward is the gradient of the same loss with respect to the BSDF's diffuse
reflectance (``dr.backward``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .measure import machine, write_results
from .render_tables import _fmt_ms, _ms, _why, markdown, scaling, targets
from .sphere_scene import MESHES, RESOLUTIONS, SOFT_DEFAULT, SOFT_WIDE_SIGMA


def run_worker(kind: str, spec: dict, tmp: Path, timeout: float) -> dict:
    """One configuration in a fresh interpreter; its JSON result (or why there is none)."""
    tag = f"{kind}_{spec.get('tag', 'x')}"
    spec_path, result_path = tmp / f"{tag}.spec.json", tmp / f"{tag}.result.json"
    spec_path.write_text(json.dumps(spec))
    load_before = os.getloadavg()[0]  # other processes competing for the 2 cores
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "jaxlight.bench.render_workers", kind, str(spec_path),
                            str(result_path)], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"skipped": f"did not finish within the {timeout:.0f} s limit", "wall_s": time.perf_counter() - t0,
                "loadavg_before": load_before}
    wall = time.perf_counter() - t0
    if result_path.exists():
        out = json.loads(result_path.read_text())
    else:
        tail = (p.stderr or "")[-1500:]
        why = "killed (out of memory?)" if p.returncode in (-9, 137) else f"exit status {p.returncode}"
        out = {"error": f"worker died: {why}", "stderr_tail": tail}
    out["wall_s"] = wall
    out["loadavg_before"] = load_before
    return out


def image_agreement(a_path: Path, b_path: Path) -> dict | None:
    if not (a_path.exists() and b_path.exists()):
        return None
    a, b = np.load(a_path), np.load(b_path)
    if a.shape != b.shape:
        return {"shape_mismatch": [list(a.shape), list(b.shape)]}
    d = np.abs(a.astype(np.float64) - b.astype(np.float64)).max(axis=-1)
    return {"max_abs": float(d.max()), "mean_abs": float(d.mean()), "pixels_over_1_255": float(np.mean(d > 1 / 255)),
            "pixels_over_0.1": float(np.mean(d > 0.1))}


# ----------------------------------------------------------------------------- driver
def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="256² and 512², 2k and 20k faces, few repeats")
    parser.add_argument("--out", type=Path, default=Path("bench_out"))
    parser.add_argument("--meshes", nargs="*", choices=list(MESHES), help="subset of meshes (development)")
    parser.add_argument("--res", nargs="*", type=int, help="subset of resolutions (development)")
    parser.add_argument("--no-mitsuba", action="store_true")
    parser.add_argument("--budget-min", type=float, default=None,
                        help="skip configurations once the run has taken this long (default 25, quick 5)")
    args = parser.parse_args(argv)

    meshes = args.meshes or (["2k", "20k"] if args.quick else list(MESHES))
    resolutions = tuple(args.res or ((256, 512) if args.quick else RESOLUTIONS))
    meshes = [m for m in MESHES if m in meshes]
    if args.quick:
        measure = dict(target_s=1.0, min_repeats=3, max_repeats=5)
        mesa_repeats = 10
    else:
        measure = dict(target_s=3.0, min_repeats=3, max_repeats=10)
        mesa_repeats = 30
    budget_s = 60 * (args.budget_min if args.budget_min is not None else (5 if args.quick else 25))
    worker_timeout = 300 if args.quick else 600
    wide_at = {("20k", 512)} if args.quick else {("20k", r) for r in resolutions}

    t_start = time.perf_counter()
    notes, cfg = [], []
    tmp = Path(tempfile.mkdtemp(prefix="bench_render_"))
    mitsuba_version, mesa_renderer = None, None
    # the configurations the targets name first (so a spent time budget skips others), then
    # the rest from cheap to expensive; the tables list them in order of size
    order = [(m, r) for m in meshes for r in resolutions]
    first = [k for k in (("20k", 512), ("200k", 1024)) if k in order]
    order = first + sorted((k for k in order if k not in first), key=lambda k: MESHES[k[0]] ** 2 * k[1] ** 2)
    for mname, res in order:
        seg = MESHES[mname]
        base = {"segments": seg, "res": res}
        c = {"mesh": mname, "faces": 2 * seg * seg, "res": res}
        over = time.perf_counter() - t_start > budget_s

        def run(kind, tag, **extra):
            if over:
                return {"skipped": f"time budget ({budget_s / 60:.0f} min) spent"}
            spec = dict(base, tag=f"{mname}_{res}_{tag}", **extra)
            r = run_worker(kind, spec, tmp, worker_timeout)
            print(f"  {kind:8s} {tag:10s} {mname:>4s} {res:4d}²: "
                  + (f"fwd {_fmt_ms(_ms(r))} ms, fwd+bwd {_fmt_ms(_ms(r, 'forward_backward'))} ms"
                     if kind != "mesa" else f"{_fmt_ms(_ms(r, None))} ms")
                  + (f"  [{_why(r)}]" if _why(r) else "") + f"  ({r.get('wall_s', 0):.0f} s)", flush=True)
            return r

        img_mesa, img_hard = tmp / f"mesa_{mname}_{res}.npy", tmp / f"hard_{mname}_{res}.npy"
        c["mesa"] = run("mesa", "mesa", repeats=mesa_repeats, image_path=str(img_mesa))
        mesa_renderer = mesa_renderer or c["mesa"].get("renderer")
        c["hard"] = run("jax", "hard", mode="hard", sigma=0.0, gamma=0.0, faces_per_pixel=1,
                        image_path=str(img_hard), **measure)
        c["soft"] = run("jax", "soft", mode="soft", **SOFT_DEFAULT, **measure)
        if (mname, res) in wide_at:
            c["soft_wide"] = run("jax", "soft_wide", mode="soft", **dict(SOFT_DEFAULT, sigma=SOFT_WIDE_SIGMA),
                                 **measure)
        if args.no_mitsuba:
            c["mitsuba"] = {"skipped": "--no-mitsuba"}
        else:
            c["mitsuba"] = run("mitsuba", "mitsuba", **measure)
            mitsuba_version = mitsuba_version or (
                f"{c['mitsuba']['mitsuba']} (drjit {c['mitsuba']['drjit']}, {c['mitsuba']['variant']})"
                if "mitsuba" in c["mitsuba"] else None)
        c["agreement"] = image_agreement(img_hard, img_mesa)
        cfg.append(c)

    cfg.sort(key=lambda c: (c["faces"], c["res"]))
    shutil.rmtree(tmp, ignore_errors=True)
    skipped = [(c["mesh"], c["res"], k, _why(c.get(k))) for c in cfg for k in ("mesa", "hard", "soft", "soft_wide", "mitsuba")
               if isinstance(c.get(k), dict) and _why(c.get(k))]
    for m, r, k, w in skipped:
        notes.append(f"{m} faces at {r}²: {k} not measured: {w}.")
    bad = [f"{c['mesh']} {c['res']}² {k}" for c in cfg for k in ("hard", "soft", "soft_wide")
           if isinstance(c.get(k), dict) and isinstance(c[k].get("forward_backward"), dict)
           and c[k]["forward_backward"].get("grad_finite") is False]
    if bad:
        notes.append("NON-FINITE gradients: " + ", ".join(bad) + ".")
    mits = [c.get("mitsuba") for c in cfg if isinstance(c.get("mitsuba"), dict) and "DRJIT_LIBLLVM_PATH" in c["mitsuba"]]
    if mits:
        notes.append(f"Mitsuba ran with DRJIT_LIBLLVM_PATH={mits[0]['DRJIT_LIBLLVM_PATH']} (Debian libllvm19); its BSDF "
                     "is roughplastic (GGX, alpha 0.1) standing in for Blinn-Phong, with no ambient term; its first "
                     "call may load kernels from Dr.Jit's on-disk cache.")
    notes.append("Back faces are culled in every renderer; jaxlight's timed region is rasterization (with the "
                 "precomputed plan) + per-vertex lighting + interpolation + blend, i.e. a whole frame.")
    loads = [c[k]["loadavg_before"] for c in cfg for k in ("mesa", "hard", "soft", "soft_wide", "mitsuba")
             if isinstance(c.get(k), dict) and "loadavg_before" in c[k]]
    notes.append("Mesa's per-frame time includes glClear; llvmpipe uses its default thread count (one per core). "
                 "JAX and Dr.Jit use both cores too. The 2 cores were shared with other work: the 1-minute load "
                 "average before each configuration ranged "
                 + (f"{min(loads):.1f}-{max(loads):.1f}" if loads else "—")
                 + " (about 1 is this benchmark alone); the JSON keeps min and max beside each median.")

    results = {"machine": machine(), "quick": args.quick, "soft_default": SOFT_DEFAULT,
               "soft_wide_sigma": SOFT_WIDE_SIGMA, "meshes": {m: 2 * MESHES[m] ** 2 for m in meshes},
               "resolutions": list(resolutions), "measure": measure, "configs": cfg,
               "mesa_renderer": mesa_renderer, "mitsuba_version": mitsuba_version, "notes": notes,
               "wall_s": time.perf_counter() - t_start}
    results["scaling"] = scaling(cfg, meshes, resolutions)
    results["targets"] = targets(cfg)
    md = markdown(results)
    write_results(args.out, "render", results, md)
    print(md)
    return results


if __name__ == "__main__":
    sys.exit(main() and 0)
