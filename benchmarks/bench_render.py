"""Whole-frame rendering: jaxlight hard and soft, forward and forward+backward, against Mesa
llvmpipe's fixed-function pipeline (OSMesa) and Mitsuba 3 (``llvm_ad_rgb``, direct, 1 spp).

    python -m benchmarks.bench_render [--quick] [--out bench_out]

The scene: a UV sphere (``mesh.sphere``, about 2k, 20k and 200k triangles) seen by a
perspective camera, back faces culled, two directional lights with specular and a shiny
material; the same scene dict goes to jaxlight (``scene_from_dict``) and to Mesa
(``tests.mesa_images.render_images_timed``). Resolutions 256^2, 512^2, 1024^2 (``--quick``:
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
import glob
import importlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

from benchmarks.common import machine, write_results

REPO = Path(__file__).resolve().parent.parent

# triangles = 2 * segments^2 (sphere(segments, rings=segments + 1))
MESHES = {"2k": 32, "20k": 100, "200k": 316}
RESOLUTIONS = (256, 512, 1024)
SOFT_DEFAULT = dict(sigma=1e-5, gamma=1e-4, faces_per_pixel=8)
SOFT_WIDE_SIGMA = 1e-4
TARGET_VALUE = 0.5
# A compiled program whose XLA temporaries exceed this is not run (the machine has 24 GiB,
# shared): the table says so.
MAX_TEMP_GIB = 14.0
GIB = 2**30
MIB = 2**20


# ----------------------------------------------------------------------------- the scene
def scene_dict(segments: int, res: int) -> dict:
    """The benchmark scene in the JSON scene format (arrays as numpy)."""
    M = importlib.import_module("jaxlight.mesh")

    m = M.sphere(1.0, segments, segments + 1)
    return {
        "name": f"sphere {m.triangles.shape[0]} faces, {res}x{res}",
        "viewport": [res, res],
        "camera": {"eye": [0.0, 0.0, 3.5], "center": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
                   "fovy": 40.0, "near": 0.5, "far": 10.0},
        "lighting": True,
        "cull_face": {"enabled": True, "mode": "BACK"},
        "lights": [
            {"enabled": True, "position": [1.0, 1.0, 1.0, 0.0], "diffuse": [1.0, 1.0, 1.0, 1.0],
             "specular": [1.0, 1.0, 1.0, 1.0]},
            {"enabled": True, "position": [-1.0, 0.2, 0.5, 0.0], "diffuse": [0.3, 0.3, 0.4, 1.0],
             "specular": [0.3, 0.3, 0.3, 1.0]},
        ],
        "material": {"diffuse": [0.7, 0.5, 0.3, 1.0], "specular": [0.8, 0.8, 0.8, 1.0], "shininess": 40.0},
        "mesh": {"positions": m.positions, "normals": m.normals, "triangles": m.triangles},
    }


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

    # the submodules by name: ``jaxlight.render`` the attribute is the function
    R = importlib.import_module("jaxlight.render")
    raster = importlib.import_module("jaxlight.raster")
    transform = importlib.import_module("jaxlight.transform")
    scene_from_dict = importlib.import_module("jaxlight.scene").scene_from_dict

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

    def image(state, positions, scene):
        sc = eqx.tree_at(lambda s: (s.state, s.mesh.positions), scene, (state, positions))
        frags = R.rasterize_scene(sc, mode, soft, plan=plan, compact=True)  # inside the timed region
        return R.render(sc, mode, soft, features=features, fragments=frags)

    target = jnp.full((res, res, 4), TARGET_VALUE, jnp.float32)

    def loss(state, positions, scene):
        return jnp.sum(jnp.square(image(state, positions, scene) - target))

    argnums = (0, 1) if mode == "soft" else 0
    opts = jl.compiler_options()  # as jaxlight's own jitted kernels
    programs = {"forward": jax.jit(image, compiler_options=opts),
                "forward_backward": jax.jit(jax.value_and_grad(loss, argnums=argnums), compiler_options=opts)}
    args = (scene.state, P, scene)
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

    try:
        from tests.mesa_images import mesa_images_unavailable_reason, render_images_timed
    except Exception as e:  # noqa: BLE001
        return {"skipped": f"tests.mesa_images not importable: {type(e).__name__}: {e}"}
    reason = mesa_images_unavailable_reason()
    if reason:
        return {"skipped": f"Mesa unavailable: {reason}"}
    d = scene_dict(spec["segments"], spec["res"])
    r = render_images_timed(d, repeats=spec["repeats"], warmup=3)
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
    llvm = os.environ.get("DRJIT_LIBLLVM_PATH") or _llvm19()
    if llvm:
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm
    try:
        import drjit as dr
        import mitsuba as mi

        mi.set_variant("llvm_ad_rgb")
    except Exception as e:  # noqa: BLE001
        return {"skipped": f"mitsuba llvm_ad_rgb unavailable: {type(e).__name__}: {e}"}
    M = importlib.import_module("jaxlight.mesh")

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


def run_worker(kind: str, spec: dict, tmp: Path, timeout: float) -> dict:
    """One configuration in a fresh interpreter; its JSON result (or why there is none)."""
    tag = f"{kind}_{spec.get('tag', 'x')}"
    spec_path, result_path = tmp / f"{tag}.spec.json", tmp / f"{tag}.result.json"
    spec_path.write_text(json.dumps(spec))
    load_before = os.getloadavg()[0]  # other processes competing for the 2 cores
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "benchmarks.bench_render", "--worker", kind, str(spec_path),
                            str(result_path)], cwd=REPO, capture_output=True, text=True, timeout=timeout)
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


# ----------------------------------------------------------------------------- report
def _ms(r, key="forward"):
    try:
        x = r[key]["time"]["median_ms"] if key else r["time"]["median_ms"]
    except (KeyError, TypeError):
        return None
    return x


def _fmt_ms(x):
    if x is None:
        return "—"
    return f"{x:.0f}" if x >= 100 else f"{x:.1f}" if x >= 10 else f"{x:.2f}"


def _why(r, key=None):
    """A short reason a cell is empty."""
    if r is None:
        return "not run"
    for src in ([r.get(key)] if key and isinstance(r.get(key), dict) else []) + [r]:
        for k in ("skipped", "error"):
            if src.get(k):
                return src[k].split("\n")[0][:70]
    return None


def _cell(r, key="forward"):
    x = _ms(r, key)
    if x is not None:
        return _fmt_ms(x)
    w = _why(r, key)
    return f"skipped ({w})" if w else "—"


def _mem(r, key=None):
    try:
        return (r[key] if key else r)["peak_rss_mib"]
    except (KeyError, TypeError):
        return None


def _fmt_mib(x):
    return "—" if x is None else f"{x:.0f}"


def _ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


def _fmt_ratio(x):
    return "—" if x is None else f"{x:.1f}x" if x >= 1 else f"{x:.2f}x"


def image_agreement(a_path: Path, b_path: Path) -> dict | None:
    if not (a_path.exists() and b_path.exists()):
        return None
    a, b = np.load(a_path), np.load(b_path)
    if a.shape != b.shape:
        return {"shape_mismatch": [list(a.shape), list(b.shape)]}
    d = np.abs(a.astype(np.float64) - b.astype(np.float64)).max(axis=-1)
    return {"max_abs": float(d.max()), "mean_abs": float(d.mean()), "pixels_over_1_255": float(np.mean(d > 1 / 255)),
            "pixels_over_0.1": float(np.mean(d > 0.1))}


def _exp(t1, t2, n1, n2):
    if t1 is None or t2 is None or t1 <= 0 or t2 <= 0:
        return None
    return math.log(t2 / t1) / math.log(n2 / n1)


def markdown(results: dict) -> str:
    mach = results["machine"]
    cfg = results["configs"]
    soft = results["soft_default"]
    L = [f"Machine: {mach['cpu']}, {mach['cores']} cores, JAX {mach['jax']} ({mach['backend']}); "
         f"{'quick run' if results['quick'] else 'full run'}, {results['wall_s'] / 60:.1f} min. "
         f"Medians after warm-up (repeats in the JSON), compile and planning apart. "
         f"Soft: sigma={soft['sigma']:g}, gamma={soft['gamma']:g}, K={soft['faces_per_pixel']}. "
         f"Mesa: {results.get('mesa_renderer') or 'llvmpipe'} through OSMesa, clear + draw + glFinish, "
         f"RGBA32F FBO. Mitsuba: {results.get('mitsuba_version') or 'not run (see the notes)'}.", "",
         "### Time per frame (ms)", "",
         "| faces | pixels | Mesa llvmpipe | hard fwd | hard / Mesa | hard fwd+bwd | soft fwd | soft fwd+bwd "
         "| Mitsuba fwd | Mitsuba fwd+bwd | soft fwd+bwd / Mitsuba fwd+bwd |",
         "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for c in cfg:
        mesa, hard, sft, mit = c.get("mesa"), c.get("hard"), c.get("soft"), c.get("mitsuba")
        L.append(f"| {c['faces']} | {c['res']}² | {_cell(mesa, None)} | {_cell(hard)} | "
                 f"{_fmt_ratio(_ratio(_ms(hard), _ms(mesa, None)))} | {_cell(hard, 'forward_backward')} | "
                 f"{_cell(sft)} | {_cell(sft, 'forward_backward')} | {_cell(mit)} | "
                 f"{_cell(mit, 'forward_backward')} | "
                 f"{_fmt_ratio(_ratio(_ms(sft, 'forward_backward'), _ms(mit, 'forward_backward')))} |")
    L += ["", "### Peak resident memory per configuration (MiB; each its own process)", "",
          "jaxlight: peak RSS after the forward runs / after the forward+backward runs (the process includes "
          "JAX's runtime, about the 'setup' figure), and XLA's temporaries of the compiled forward+backward. "
          "Mesa: the GL child process. Mitsuba: the whole process after forward+backward.", "",
          "| faces | pixels | Mesa | hard: setup / fwd / fwd+bwd | hard XLA temp fwd+bwd | "
          "soft: setup / fwd / fwd+bwd | soft XLA temp fwd / fwd+bwd | Mitsuba |",
          "|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def trio(r):
        if not r or "rss_setup_mib" not in r:
            return "—"
        return (f"{_fmt_mib(r.get('rss_setup_mib'))} / {_fmt_mib(_mem(r, 'forward'))} / "
                f"{_fmt_mib(_mem(r, 'forward_backward'))}")

    def temp(r, key):
        try:
            return _fmt_mib(r[key]["xla_memory"]["temp_mib"])
        except (KeyError, TypeError):
            return "—"

    for c in cfg:
        mesa, hard, sft, mit = c.get("mesa"), c.get("hard"), c.get("soft"), c.get("mitsuba")
        L.append(f"| {c['faces']} | {c['res']}² | {_fmt_mib(_mem(mesa))} | {trio(hard)} | "
                 f"{temp(hard, 'forward_backward')} | {trio(sft)} | {temp(sft, 'forward')} / "
                 f"{temp(sft, 'forward_backward')} | {_fmt_mib(_mem(mit))} |")

    L += ["", "### Compile and planning", "",
          "| faces | pixels | hard compile fwd / fwd+bwd (s) | hard plan (ms; first call s) | "
          "soft compile fwd / fwd+bwd (s) | soft plan (ms; first call s) | Mitsuba first call fwd / fwd+bwd (s) |",
          "|---:|---:|---:|---:|---:|---:|---:|"]

    def comp(r):
        try:
            return f"{r['forward']['compile_s']:.1f} / {r['forward_backward']['compile_s']:.1f}"
        except (KeyError, TypeError):
            return "—"

    def plan(r):
        try:
            return f"{r['plan']['median_ms']:.1f} ({r['plan']['first_s']:.1f})"
        except (KeyError, TypeError):
            return "—"

    def first(r):
        try:
            return f"{r['forward']['first_call_s']:.2f} / {r['forward_backward']['first_call_s']:.2f}"
        except (KeyError, TypeError):
            return "—"

    for c in cfg:
        L.append(f"| {c['faces']} | {c['res']}² | {comp(c.get('hard'))} | {plan(c.get('hard'))} | "
                 f"{comp(c.get('soft'))} | {plan(c.get('soft'))} | {first(c.get('mitsuba'))} |")

    wide = [c for c in cfg if c.get("soft_wide")]
    if wide:
        L += ["", f"### Soft with sigma = {SOFT_WIDE_SIGMA:g} (wider blur: more candidates per pixel)", "",
              "| faces | pixels | fwd (ms) | fwd+bwd (ms) | vs sigma=1e-5 fwd+bwd | peak RSS fwd+bwd (MiB) | "
              "XLA temp fwd+bwd (MiB) | candidate slots (plan) |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for c in wide:
            w, s = c["soft_wide"], c.get("soft")
            slots = w.get("plan", {}).get("candidate_slots") if isinstance(w, dict) else None
            slots0 = s.get("plan", {}).get("candidate_slots") if isinstance(s, dict) else None
            L.append(f"| {c['faces']} | {c['res']}² | {_cell(w)} | {_cell(w, 'forward_backward')} | "
                     f"{_fmt_ratio(_ratio(_ms(w, 'forward_backward'), _ms(s, 'forward_backward')))} | "
                     f"{_fmt_mib(_mem(w, 'forward_backward'))} | {temp(w, 'forward_backward')} | "
                     f"{slots if slots else '—'} (vs {slots0 if slots0 else '—'}) |")

    sc = results.get("scaling", {})
    if sc:
        L += ["", "### Scaling (exponent p in time ∝ n^p; 1 = linear)", "",
              "Faces: 2k → 20k → 200k (10x each) at fixed resolution; pixels: 256² → 512² → 1024² "
              "(4x each) at fixed mesh. Each cell: the exponent of the first step, then the second.", "",
              "| what | across faces (per resolution) | across pixels (per mesh) |", "|---|---|---|"]
        for k, v in sc.items():
            L.append(f"| {k} | {v['faces']} | {v['pixels']} |")

    ag = [(c["faces"], c["res"], c.get("agreement")) for c in cfg if c.get("agreement")]
    if ag:
        L += ["", "### Same scene? jaxlight hard vs Mesa (per-pixel max over RGBA)", "",
              "| faces | pixels | max abs | mean abs | pixels > 1/255 | pixels > 0.1 |", "|---:|---:|---:|---:|---:|---:|"]
        for f, r, a in ag:
            if "max_abs" in a:
                L.append(f"| {f} | {r}² | {a['max_abs']:.2e} | {a['mean_abs']:.2e} | {a['pixels_over_1_255']:.2%} | "
                         f"{a['pixels_over_0.1']:.2%} |")

    L += ["", "### Targets", ""]
    for t in results["targets"]:
        L.append(f"- {'MET' if t['met'] else 'NOT MET' if t['met'] is False else 'NOT MEASURED'}: {t['target']} — "
                 f"{t['measured']}")
    if results.get("notes"):
        L += ["", "### Notes", ""] + [f"- {n}" for n in results["notes"]]
    return "\n".join(L) + "\n"


def scaling(cfg, meshes, resolutions) -> dict:
    by = {(c["mesh"], c["res"]): c for c in cfg}

    def series(get):
        faces = []
        for res in resolutions:
            vals = [(by.get((m, res)) and get(by[(m, res)])) for m in meshes]
            nf = [by[(m, res)]["faces"] if (m, res) in by else None for m in meshes]
            ex = [_exp(vals[i], vals[i + 1], nf[i], nf[i + 1]) if nf[i] and nf[i + 1] else None
                  for i in range(len(meshes) - 1)]
            faces.append(f"{res}²: " + ", ".join("—" if e is None else f"{e:.2f}" for e in ex))
        pixels = []
        for m in meshes:
            vals = [(by.get((m, r)) and get(by[(m, r)])) for r in resolutions]
            ex = [_exp(vals[i], vals[i + 1], resolutions[i] ** 2, resolutions[i + 1] ** 2)
                  for i in range(len(resolutions) - 1)]
            pixels.append(f"{m}: " + ", ".join("—" if e is None else f"{e:.2f}" for e in ex))
        return {"faces": "; ".join(faces), "pixels": "; ".join(pixels)}

    def t(who, key):
        return lambda c: _ms(c.get(who), key)

    def temp(who, key):
        def g(c):
            try:
                return c[who][key]["xla_memory"]["temp_mib"]
            except (KeyError, TypeError):
                return None
        return g

    out = {
        "Mesa time": series(t("mesa", None)),
        "hard fwd time": series(t("hard", "forward")),
        "hard fwd+bwd time": series(t("hard", "forward_backward")),
        "soft fwd time": series(t("soft", "forward")),
        "soft fwd+bwd time": series(t("soft", "forward_backward")),
        "Mitsuba fwd+bwd time": series(t("mitsuba", "forward_backward")),
        "soft fwd+bwd XLA temp memory": series(temp("soft", "forward_backward")),
        "soft fwd+bwd peak RSS": series(lambda c: _mem(c.get("soft"), "forward_backward")),
    }
    return out


def targets(cfg) -> list[dict]:
    by = {(c["mesh"], c["res"]): c for c in cfg}
    out = []
    c = by.get(("20k", 512))
    hard, mesa = (_ms(c.get("hard")), _ms(c.get("mesa"), None)) if c else (None, None)
    r = _ratio(hard, mesa)
    out.append({"target": "20k faces, 512²: hard forward within 5x of Mesa llvmpipe",
                "met": None if r is None else r <= 5.0,
                "measured": "—" if r is None else f"hard {_fmt_ms(hard)} ms vs Mesa {_fmt_ms(mesa)} ms = {r:.1f}x"})
    sfb, mfb = (_ms(c.get("soft"), "forward_backward"), _ms(c.get("mitsuba"), "forward_backward")) if c else (None, None)
    r = _ratio(sfb, mfb)
    why = _why(c.get("mitsuba")) if c else None
    out.append({"target": "20k faces, 512²: soft forward+backward faster than Mitsuba 3's forward+backward",
                "met": None if r is None else r < 1.0,
                "measured": (f"soft {_fmt_ms(sfb)} ms vs Mitsuba {_fmt_ms(mfb)} ms = {r:.1f}x" if r is not None
                             else f"soft {_fmt_ms(sfb)} ms; Mitsuba: {why or 'not run'}")})
    c = by.get(("200k", 1024))
    s = c.get("soft") if c else None
    peak = _mem(s, "forward_backward")
    tmp = None
    try:
        tmp = s["forward_backward"]["xla_memory"]["temp_mib"]
    except (KeyError, TypeError):
        pass
    out.append({"target": "200k faces, 1024²: soft forward+backward within 8 GiB",
                "met": None if peak is None else peak <= 8 * 1024,
                "measured": ("not run" + (f" ({_why(s, 'forward_backward')})" if s else "") if peak is None else
                             f"peak RSS {peak / 1024:.2f} GiB (XLA temporaries {tmp / 1024:.2f} GiB)"
                             if tmp is not None else f"peak RSS {peak / 1024:.2f} GiB")})
    return out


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
    parser.add_argument("--worker", nargs=3, metavar=("KIND", "SPEC", "RESULT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return _worker_main(*args.worker)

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
