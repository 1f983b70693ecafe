"""The albedo race of ``bench_fit``: Mitsuba 3's own gradient-descent inverse-rendering loop
against jaxlight's fit on the equivalent OpenGL set-up.

The set-up (both renderers, each recovering the albedo from a target it rendered itself with
the true albedo ``TRUE_ALBEDO``, from the start ``START_ALBEDO`` = GL's default diffuse 0.8):

* a unit UV sphere (the same triangle mesh, ``jaxlight.mesh.sphere``, with its analytic
  vertex normals) seen from ``(0, 0, 3.5)`` with a 40 degree vertical field of view;
* one point light at ``LIGHT_EYE`` (eye space; world ``LIGHT_WORLD``). Mitsuba: a ``point``
  emitter of intensity ``pi * INTENSITY`` and a ``diffuse`` BSDF, so that the radiance is
  ``albedo * INTENSITY * cos / d^2``. OpenGL: light diffuse colour ``INTENSITY``, attenuation
  ``(k_c, k_l, k_q) = (0, 0, 1)``, no ambient anywhere, no specular: ``d_cm * INTENSITY *
  (n . L) / d^2``, the same expression, evaluated per vertex (Gouraud) instead of per sample.
  ``INTENSITY`` is low enough that no colour reaches 1 from the start value (GL clamps at 1,
  Mitsuba does not), so both problems are linear least squares in the albedo.
* Mitsuba: ``llvm_ad_rgb``, ``direct`` integrator, ``spp`` samples per pixel with one fixed
  seed for the target and every iteration (its image is then a deterministic function of the
  albedo, which is Mitsuba's best case: no Monte Carlo noise in the gradient), loss = mean
  squared error, ``mi.ad.Adam(lr)`` and clamping to [0, 1] after each step, as in Mitsuba's
  tutorial "Gradient-based optimization". Each learning rate of ``MITSUBA_LRS`` is run and the
  fastest to the accuracy is compared (all are in the table and the JSON).
* jaxlight: ``fit.solve`` on ``front.diffuse`` with the target rendered in hard mode,
  Levenberg-Marquardt (its default) and Adam (the same algorithm as Mitsuba's loop) at each
  learning rate of ``JAXLIGHT_ADAM_LRS``.

The clock: the time from the start of the first iteration until the first iterate whose
largest per-channel relative albedo error is <= ``ACCURACY`` (every iteration reads the
albedo back, in both). Compilation is apart: ``bench_fit`` runs each contender once for a
few steps first (jaxlight compiles; Dr.Jit traces and compiles its kernels, or finds them in
its on-disk cache) and reports that cost separately; the timed runs follow. Setting up
(Mitsuba's scene and BVH, jaxlight's problem with its one rasterization) and rendering the
targets are outside the clock for both.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

TRUE_ALBEDO = (0.6, 0.4, 0.25)
START_ALBEDO = 0.8
INTENSITY = 10.0
LIGHT_WORLD = (2.0, 2.0, 3.0)
EYE_Z = 3.5
LIGHT_EYE = (LIGHT_WORLD[0], LIGHT_WORLD[1], LIGHT_WORLD[2] - EYE_Z)
FOVY = 40.0
ACCURACY = 1e-3
# (a first run also tried 0.01: 157 steps, slower than both)
MITSUBA_LRS = (0.02, 0.05)
# jaxlight's Adam steps the logit of the albedo (fit's sigmoid bound): d albedo / d u =
# a (1 - a) ~ 0.2 here, so these are about Mitsuba's rates in albedo units
JAXLIGHT_ADAM_LRS = (0.1, 0.25)  # (0.05 took 148 steps in a first run)


def rel_error(albedo) -> float:
    a = np.asarray(albedo, np.float64).ravel()[:3]
    t = np.asarray(TRUE_ALBEDO, np.float64)
    return float(np.max(np.abs(a - t) / t))


def sphere_mesh(segments: int):
    from jaxlight.mesh import sphere

    return sphere(1.0, segments, segments // 2 + 1)


def gl_scene_dict(res: int, segments: int, albedo) -> dict:
    """The OpenGL set-up in the scene format (lights in eye space)."""
    m = sphere_mesh(segments)
    a = [float(v) for v in np.broadcast_to(np.asarray(albedo, np.float64), (3,))]
    return {
        "name": "albedo race", "viewport": [res, res],
        "camera": {"eye": [0.0, 0.0, EYE_Z], "center": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
                   "fovy": FOVY, "near": 0.5, "far": 10.0},
        "lighting": True,
        "cull_face": {"enabled": True, "mode": "BACK"},
        "light_model": {"ambient": [0.0, 0.0, 0.0, 1.0]},
        "lights": [{"enabled": True, "position": [*LIGHT_EYE, 1.0], "diffuse": [INTENSITY] * 3 + [1.0],
                    "specular": [0.0, 0.0, 0.0, 1.0], "ambient": [0.0, 0.0, 0.0, 1.0],
                    "constant_attenuation": 0.0, "linear_attenuation": 0.0, "quadratic_attenuation": 1.0}],
        "material": {"diffuse": a + [1.0], "ambient": [0.0, 0.0, 0.0, 1.0], "specular": [0.0, 0.0, 0.0, 1.0]},
        "mesh": {"positions": m.positions, "normals": m.normals, "triangles": m.triangles},
    }


# ----------------------------------------------------------------------------- jaxlight
def jaxlight_setup(res: int, segments: int):
    """(scene at the start value, linear target (H, W, 3)) for jaxlight."""
    import jaxlight as jl
    from jaxlight.scene import scene_from_dict

    truth = scene_from_dict(gl_scene_dict(res, segments, TRUE_ALBEDO))
    target = np.asarray(jl.render(truth, "hard"))[..., :3]
    start = scene_from_dict(gl_scene_dict(res, segments, START_ALBEDO))
    return start, target


def jaxlight_race(start, target, solver: str, max_steps: int, lr: float = 1e-2) -> dict:
    """One fit (``lr``: Adam's learning rate, on the solver's raw, logit-scale parameter);
    the time to ``ACCURACY`` from its history."""
    import fit

    spec = fit.free(start.state, ["front.diffuse"])
    problem = fit.Problem([fit.View(start, target, name="sphere")], spec, mode="hard")
    t0 = time.perf_counter()
    # Adam's loss oscillates: fit's stall test (no decrease in 10 steps) would stop it where
    # Mitsuba's loop goes on, so it is off for Adam
    result = fit.solve(problem, solver=solver, max_steps=max_steps, rtol=0.0, atol=1e-12, progress=False,
                       learning_rate=lr, stall_steps=max_steps + 1 if solver == "adam" else 10)
    total = time.perf_counter() - t0
    hist = [(float(t), float(loss), rel_error(v["front.diffuse"])) for t, loss, v in result.history]
    reach = next(((t, i + 1) for i, (t, _, e) in enumerate(hist) if e <= ACCURACY), None)
    return {
        "solver": solver, "lr": lr if solver == "adam" else None, "steps": int(result.steps), "code": str(result.code),
        "final_albedo": np.asarray(result.values["front.diffuse"]).ravel()[:3].tolist(),
        "final_rel_error": rel_error(result.values["front.diffuse"]),
        "compile_s": float(result.compile_time), "wall_s": float(result.wall_time), "call_s": total,
        "time_to_accuracy_s": None if reach is None else reach[0], "steps_to_accuracy": None if reach is None else reach[1],
        "history": hist,
    }


# ----------------------------------------------------------------------------- Mitsuba
def mitsuba_import():
    """(dr, mi) with the llvm_ad_rgb variant, on Debian's LLVM 19 (the PyPI wheel's backward
    pass aborts on LLVM 15, PERF_NOTES); raises ImportError/RuntimeError when unavailable."""
    if not os.environ.get("DRJIT_LIBLLVM_PATH"):
        import glob

        hits = sorted(glob.glob("/usr/lib/*/libLLVM.so.19*") + glob.glob("/usr/lib/*/libLLVM-19.so*"))
        if hits:
            os.environ["DRJIT_LIBLLVM_PATH"] = hits[0]
    import drjit as dr
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    return dr, mi


def mitsuba_scene(res: int, segments: int, spp: int):
    dr, mi = mitsuba_import()
    m = sphere_mesh(segments)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": list(TRUE_ALBEDO)}})
    mesh = mi.Mesh("sphere", m.positions.shape[0], m.triangles.shape[0], props, True)
    mp = mi.traverse(mesh)
    mp["vertex_positions"] = dr.ravel(mi.Point3f(np.ascontiguousarray(m.positions.T)))
    mp["vertex_normals"] = dr.ravel(mi.Normal3f(np.ascontiguousarray(m.normals.T)))
    mp["faces"] = dr.ravel(mi.Vector3u(np.ascontiguousarray(m.triangles.T.astype(np.uint32))))
    mp.update()
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "direct"},
        "sensor": {"type": "perspective", "fov": FOVY, "fov_axis": "y", "near_clip": 0.5, "far_clip": 10.0,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, EYE_Z], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "light": {"type": "point", "position": list(LIGHT_WORLD),
                  "intensity": {"type": "rgb", "value": [math.pi * INTENSITY] * 3}},
        "obj": mesh,
    })


def mitsuba_race(scene, spp: int, lr: float, max_steps: int, seed: int = 0) -> dict:
    """Mitsuba's tutorial loop (render, MSE, ``dr.backward``, ``opt.step``, clamp, update)
    from the start albedo until ``ACCURACY`` or ``max_steps``."""
    dr, mi = mitsuba_import()
    key = "obj.bsdf.reflectance.value"
    params = mi.traverse(scene)
    params[key] = mi.Color3f(*TRUE_ALBEDO)
    params.update()
    target = mi.render(scene, params, spp=spp, seed=seed)
    dr.eval(target)
    params[key] = mi.Color3f(START_ALBEDO, START_ALBEDO, START_ALBEDO)
    params.update()
    opt = mi.ad.Adam(lr=lr)
    opt[key] = params[key]
    params.update(opt)
    times, hist = [], []
    t_start = time.perf_counter()
    for it in range(max_steps):
        t0 = time.perf_counter()
        image = mi.render(scene, params, spp=spp, seed=seed)
        loss = dr.mean(dr.square(image - target), axis=None)
        dr.backward(loss)
        opt.step()
        opt[key] = dr.clip(opt[key], 0.0, 1.0)
        params.update(opt)
        albedo = np.array(params[key]).ravel()  # reads back: every iteration is evaluated
        times.append(time.perf_counter() - t0)
        hist.append((time.perf_counter() - t_start, float(np.asarray(loss).ravel()[0]), rel_error(albedo)))
        if hist[-1][2] <= ACCURACY:
            break
    reach = len(hist) if hist and hist[-1][2] <= ACCURACY else None
    first = times[0] if times else float("nan")
    return {
        "lr": lr, "steps": len(hist), "first_iteration_s": first,
        "median_iteration_ms": float(np.median(times[1:]) * 1e3) if len(times) > 1 else None,
        "time_to_accuracy_s": None if reach is None else float(sum(times[:reach])),
        "time_to_accuracy_without_first_s": None if reach is None else float(sum(times[1:reach])),
        "steps_to_accuracy": reach, "final_albedo": albedo.tolist(), "final_rel_error": hist[-1][2],
        "history": hist,
    }
