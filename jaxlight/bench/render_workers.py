"""The rendering benchmark's workers: one configuration each, in a process of its own
(``python -m jaxlight.bench.render_workers KIND SPEC.json RESULT.json``, started by
:func:`.bench_render.run_worker`), so that its peak resident memory is its own.

KIND: ``jax`` (jaxlight hard or soft: compile apart, forward and forward+backward, XLA's
``memory_analysis``), ``mesa`` (Mesa llvmpipe's clear + draw + glFinish through
:mod:`jaxlight.mesa`) or ``mitsuba`` (Mitsuba 3, ``llvm_ad_rgb``). A renderer that cannot run
here (no Mesa, no Mitsuba) gives ``{"skipped": reason}``.
"""

from __future__ import annotations

import glob
import json
import math
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from .optional import missing, one_line
from .sphere_scene import scene_dict

TARGET_VALUE = 0.5
# A compiled program whose XLA temporaries exceed this is not run (the machine has 24 GiB,
# shared): the table says so.
MAX_TEMP_GIB = 14.0
MIB = 2**20


def _rss_mib() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _adaptive_repeats(first_s: float, target_s: float, lo: int, hi: int) -> int:
    return int(max(lo, min(hi, math.floor(target_s / max(first_s, 1e-6)))))


def _measure(fn, block, *, target_s, min_repeats, max_repeats, warmup=1) -> dict:
    """Warm-up call(s), then as many repeats as fit ``target_s`` (within the bounds)."""
    t0 = time.perf_counter()
    block(fn())
    first = time.perf_counter() - t0
    for _ in range(warmup - 1):
        block(fn())
    repeats = _adaptive_repeats(first, target_s, min_repeats, max_repeats)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        block(fn())
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": float(np.median(times)), "min_ms": float(np.min(times)), "max_ms": float(np.max(times)),
            "repeats": repeats, "warmup_first_ms": first * 1e3}


# ----------------------------------------------------------------------------- workers
def worker_jax(spec: dict) -> dict:
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import jaxlight as jl

    from jaxlight import pipeline as R, raster, transform
    from jaxlight.scene import scene_from_dict

    res, mode = spec["res"], spec["mode"]
    d = scene_dict(spec["segments"], res)
    scene = scene_from_dict(d)
    n_faces = int(scene.mesh.triangles.shape[0])
    soft = R.SoftSettings(sigma=spec["sigma"], gamma=spec["gamma"], faces_per_pixel=spec["faces_per_pixel"])
    features = jl.features_of(scene.state)
    cam = scene.camera
    out = {"faces": n_faces, "vertices": int(scene.mesh.positions.shape[0]), "res": res, "mode": mode,
           "rss_setup_mib": _rss_mib()}
    if mode == "soft":
        out["soft"] = {"sigma": soft.sigma, "gamma": soft.gamma, "faces_per_pixel": soft.faces_per_pixel}

    # --- planning (outside the timed region; timed apart)
    P = jnp.asarray(scene.mesh.positions)
    tri = jnp.asarray(scene.mesh.triangles, jnp.int32)

    def plan_once():
        if hasattr(R, "plan_scene"):  # the scene's own cull / front face / blur settings
            return R.plan_scene(scene, mode, soft)
        clip = transform.clip_positions(cam.projection, cam.modelview, P)
        if mode == "hard":
            return raster.plan_rasterize(clip, tri, res, res, cull="BACK")
        return raster.plan_rasterize_soft(clip, tri, res, res, sigma=soft.sigma, cull="BACK")

    t0 = time.perf_counter()
    plan = plan_once()
    plan_first = time.perf_counter() - t0
    plan_times = []
    for _ in range(3):
        t0 = time.perf_counter()
        plan_once()
        plan_times.append((time.perf_counter() - t0) * 1e3)
    out["plan"] = {"first_s": plan_first, "median_ms": float(np.median(plan_times)), "tile_size": plan.tile_size,
                   "pair_capacity": plan.pair_capacity, "classes": [list(c) for c in plan.classes],
                   "candidate_slots": int(sum(f * t for f, t in plan.classes)) * plan.tile_size ** 2}
    out["rss_plan_mib"] = _rss_mib()

    scene_arrays, scene_rest = eqx.partition(scene, eqx.is_array)  # the scene's name and description are text

    def image(state, positions, arrays):
        scene = eqx.combine(arrays, scene_rest)
        sc = eqx.tree_at(lambda s: (s.state, s.mesh.positions), scene, (state, positions))
        frags = R.rasterize_scene(sc, mode, soft, plan=plan, compact=True)  # inside the timed region
        return R.render(sc, mode, soft, features=features, fragments=frags)

    target = jnp.full((res, res, 4), TARGET_VALUE, jnp.float32)

    def loss(state, positions, arrays):
        return jnp.sum(jnp.square(image(state, positions, arrays) - target))

    argnums = (0, 1) if mode == "soft" else 0
    opts = jl.compiler_options()  # as jaxlight's own jitted kernels
    programs = {"forward": jax.jit(image, compiler_options=opts),
                "forward_backward": jax.jit(jax.value_and_grad(loss, argnums=argnums), compiler_options=opts)}
    args = (scene.state, P, scene_arrays)
    measure = dict(target_s=spec["target_s"], min_repeats=spec["min_repeats"], max_repeats=spec["max_repeats"])
    for name, jitted in programs.items():
        t0 = time.perf_counter()
        compiled = jitted.lower(*args).compile()
        compile_s = time.perf_counter() - t0
        ma = compiled.memory_analysis()
        mem = None if ma is None else {
            "temp_mib": ma.temp_size_in_bytes / MIB, "argument_mib": ma.argument_size_in_bytes / MIB,
            "output_mib": ma.output_size_in_bytes / MIB}
        r = {"compile_s": compile_s, "xla_memory": mem, "rss_after_compile_mib": _rss_mib()}
        if mem is not None and mem["temp_mib"] > MAX_TEMP_GIB * 1024:
            r["skipped"] = f"XLA temporaries {mem['temp_mib'] / 1024:.1f} GiB > {MAX_TEMP_GIB} GiB"
            out[name] = r
            continue
        r["time"] = _measure(lambda: compiled(*args), jax.block_until_ready, **measure)
        r["peak_rss_mib"] = _rss_mib()
        result = compiled(*args)
        if name == "forward":
            img = np.asarray(result, np.float32)
            r["mean_rgb"] = float(img[..., :3].mean())
            r["finite"] = bool(np.isfinite(img).all())
            if spec.get("image_path"):
                np.save(spec["image_path"], img)
        else:
            value, grads = result
            leaves = jax.tree_util.tree_leaves(grads)
            r["loss"] = float(value)
            r["grad_finite"] = bool(all(np.isfinite(np.asarray(x)).all() for x in leaves))
            if mode == "soft":
                gs, gp = grads
                r["grad_norm_state"] = float(np.sqrt(sum(np.sum(np.square(np.asarray(x)))
                                                         for x in jax.tree_util.tree_leaves(gs))))
                r["grad_norm_positions"] = float(np.linalg.norm(np.asarray(gp)))
            else:
                r["grad_norm_state"] = float(np.sqrt(sum(np.sum(np.square(np.asarray(x))) for x in leaves)))
        del result
        out[name] = r
    out["peak_rss_mib"] = _rss_mib()
    return out


def worker_mesa(spec: dict) -> dict:
    import resource

    from .. import mesa

    reason = mesa.unavailable_reason(needs="images")
    if reason:
        return {"skipped": f"Mesa unavailable: {reason}"}
    d = scene_dict(spec["segments"], spec["res"])
    r = mesa.render_images_timed(d, repeats=spec["repeats"], warmup=3)
    times = np.asarray(r["times"]) * 1e3
    out = {"faces": int(d["mesh"]["triangles"].shape[0]), "res": spec["res"], "renderer": r.get("renderer"),
           "threads": r.get("threads"),
           "time": {"median_ms": float(np.median(times)), "min_ms": float(times.min()), "max_ms": float(times.max()),
                    "repeats": int(times.size)},
           # the GL child: max RSS of the waited-for subprocesses (the probe and the draw)
           "peak_rss_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}
    if "clear_median" in r:
        out["clear_median_ms"] = float(r["clear_median"]) * 1e3
    if spec.get("image_path"):
        np.save(spec["image_path"], np.asarray(r["image"], np.float32))
    return out


def _llvm19() -> str | None:
    hits = sorted(glob.glob("/usr/lib/*/libLLVM.so.19*") + glob.glob("/usr/lib/*/libLLVM-19.so*")
                  + glob.glob("/usr/lib/llvm-19/lib/libLLVM*.so*"))
    return hits[0] if hits else None


def worker_mitsuba(spec: dict) -> dict:
    why = missing("mitsuba") or missing("drjit")
    if why:
        return {"skipped": f"Mitsuba 3 unavailable: {why}"}
    llvm = os.environ.get("DRJIT_LIBLLVM_PATH") or _llvm19()
    if llvm:
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm
    try:
        import drjit as dr
        import mitsuba as mi

        mi.set_variant("llvm_ad_rgb")
    except Exception as e:  # noqa: BLE001
        return {"skipped": one_line(f"mitsuba llvm_ad_rgb unavailable: {type(e).__name__}: {e}")}
    from jaxlight import mesh as M

    res = spec["res"]
    m = M.sphere(1.0, spec["segments"], spec["segments"] + 1)
    t0 = time.perf_counter()
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "roughplastic", "distribution": "ggx", "alpha": 0.1,
                                  "diffuse_reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}})
    mesh = mi.Mesh("sphere", m.positions.shape[0], m.triangles.shape[0], props, True)
    mp = mi.traverse(mesh)
    mp["vertex_positions"] = dr.ravel(mi.Point3f(np.ascontiguousarray(m.positions.T)))
    mp["vertex_normals"] = dr.ravel(mi.Normal3f(np.ascontiguousarray(m.normals.T)))
    mp["faces"] = dr.ravel(mi.Vector3u(np.ascontiguousarray(m.triangles.T.astype(np.uint32))))
    mp.update()
    # GL's directional lights (eye space = world here: the camera only translates): Mitsuba's
    # direction is where the light travels; irradiance pi x colour so a Lambertian albedo
    # gives GL's diffuse term (no ambient in Mitsuba).
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "direct"},
        "sensor": {"type": "perspective", "fov": 40.0, "fov_axis": "y", "near_clip": 0.5, "far_clip": 10.0,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "key": {"type": "directional", "direction": [-1.0, -1.0, -1.0],
                "irradiance": {"type": "rgb", "value": [math.pi] * 3}},
        "fill": {"type": "directional", "direction": [1.0, -0.2, -0.5],
                 "irradiance": {"type": "rgb", "value": [0.3 * math.pi, 0.3 * math.pi, 0.4 * math.pi]}},
        "obj": mesh,
    })
    setup_s = time.perf_counter() - t0
    params = mi.traverse(scene)
    key = "obj.bsdf.diffuse_reflectance.value"
    target = mi.TensorXf(np.full((res, res, 3), TARGET_VALUE, np.float32))
    seed = [0]

    def forward():
        seed[0] += 1
        img = mi.render(scene, params, spp=1, seed=seed[0])
        dr.eval(img)
        dr.sync_thread()
        return img

    def forward_backward():
        seed[0] += 1
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(scene, params, spp=1, seed=seed[0])
        loss = dr.sum(dr.square(img - target), axis=None)
        dr.backward(loss)
        g = dr.grad(params[key])
        dr.eval(g)
        dr.sync_thread()
        dr.disable_grad(params[key])
        params.update()
        return g

    out = {"faces": int(m.triangles.shape[0]), "res": res, "variant": mi.variant(), "mitsuba": mi.__version__,
           "drjit": dr.__version__, "DRJIT_LIBLLVM_PATH": os.environ.get("DRJIT_LIBLLVM_PATH"),
           "scene_setup_s": setup_s, "rss_setup_mib": _rss_mib()}
    measure = dict(target_s=spec["target_s"], min_repeats=spec["min_repeats"], max_repeats=spec["max_repeats"] * 2)
    for name, fn in (("forward", forward), ("forward_backward", forward_backward)):
        t0 = time.perf_counter()
        res_ = fn()  # first call: Dr.Jit traces and compiles (or loads from its kernel cache)
        first = time.perf_counter() - t0
        r = {"first_call_s": first, "time": _measure(fn, lambda x: x, **measure), "peak_rss_mib": _rss_mib()}
        if name == "forward":
            img = np.asarray(res_)
            r["mean_rgb"] = float(img.mean())
        else:
            r["grad"] = np.asarray(res_).ravel().tolist()
        out[name] = r
    out["peak_rss_mib"] = _rss_mib()
    return out


WORKERS = {"jax": worker_jax, "mesa": worker_mesa, "mitsuba": worker_mitsuba}


def _worker_main(kind: str, spec_path: str, result_path: str) -> int:
    spec = json.loads(Path(spec_path).read_text())
    try:
        out = WORKERS[kind](spec)
    except Exception as e:  # noqa: BLE001
        out = {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()[-4000:]}
    Path(result_path).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(_worker_main(*sys.argv[1:]))
