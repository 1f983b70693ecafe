"""Inverse rendering: error against wall time for each solver, and the albedo race against
Mitsuba 3's own gradient-descent loop.

    python -m jaxlight.bench.bench_fit [--quick] [--out bench_out] [--no-mitsuba]

(a) **Solvers.** The problems of :mod:`.fit_problems` (a material's diffuse,
specular and shininess; a point light's position and colour; a stiff one: shininess 100 on
a dim diffuse), each on a sphere of about 1k triangles at 64x64 (``--quick``: the first
problem only, at 32x32: every solver compiles its own programs, and compiling dominates),
target rendered by jaxlight from the true values, start from GL's defaults. Each solver of
``SOLVERS`` runs ``fit.solve`` once from the same start: fit compiles first and reports that
apart (``compile_time``; the persistent cache is a fresh folder, so the compile is cold),
and its history (wall time, loss, parameter values after each step) gives the parameter
error (largest relative error over the freed parameters) and the RMSE against the wall
time: a Markdown table and a PNG plot (log scales).

(b) **Mitsuba 3 race** (:mod:`.fit_mitsuba`): the albedo of a Lambertian sphere
under a point light, Mitsuba's ``mi.ad.Adam`` loop against jaxlight's fit on the equivalent
GL set-up (diffuse, quadratic attenuation 1/d^2, the same intensity, no ambient), each from
its own target; the time to 1e-3 relative albedo error, compile time apart. Both run in this
process, interleaved (jaxlight LM, jaxlight Adam, Mitsuba at each learning rate, repeated),
medians reported. Issue 4's target: jaxlight at least 10x faster.

Results go to ``OUT/fit.json``, ``OUT/fit.md`` and ``OUT/fit_solvers.png``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from . import fit_mitsuba as race
from . import fit_problems
from .measure import machine, write_results
from .optional import missing, one_line

SOLVERS = ("lm", "gn", "dogleg", "bfgs", "adam")
MAX_STEPS = {"lm": 100, "gn": 100, "dogleg": 100, "bfgs": 400, "adam": 1000}
QUICK_MAX_STEPS = {"lm": 60, "gn": 60, "dogleg": 60, "bfgs": 200, "adam": 400}
ERROR_LEVELS = (1e-2, 1e-3, 1e-6)


# ----------------------------------------------------------------------------- (a) solvers
def _scene(d):
    from jaxlight.scene import scene_from_dict

    return scene_from_dict(d)


def build_problem(defn: dict):
    """(fit.Problem, number of pixels) for a problem definition: target from the true values."""
    import fit
    import jaxlight as jl

    truth = _scene(fit_problems.with_values(defn["scene"], defn["truth"]))
    start = _scene(fit_problems.with_values(defn["scene"], defn["start"]))
    target = np.asarray(jl.render(truth, "hard"))[..., :3]
    spec = fit.free(start.state, list(defn["truth"]))
    return fit.Problem([fit.View(start, target, name=defn["name"])], spec, mode="hard")


def run_solver(problem, truth: dict, solver: str, max_steps: int) -> dict:
    import fit

    # one call: fit compiles first (cold: the persistent cache is a fresh folder) and reports
    # that apart; its history's clock starts after the compile
    kw = dict(rtol=1e-10, atol=1e-12, progress=False)
    if solver == "adam":  # its loss oscillates: no stall test (see fit_mitsuba.jaxlight_race)
        kw["stall_steps"] = max_steps + 1
    r = fit.solve(problem, solver=solver, max_steps=max_steps, **kw)
    n = max(problem.num_residuals, 1)
    scale = float(getattr(problem, "scale", 1.0))  # fit may scale its residuals (to RMS units)
    series = []
    for t, loss, values in r.history:
        # fit's loss is 0.5 * sum((scale * r)^2) over the residuals r (pixels x RGB)
        series.append((float(t), float(np.sqrt(2 * max(float(loss), 0.0) / n) / scale),
                       fit_problems.param_error(values, truth)))
    out = {
        "solver": solver, "steps": int(r.steps), "code": str(r.code), "message": str(r.message),
        "compile_s": float(r.compile_time),
        "wall_s": float(r.wall_time), "rmse": float(r.rmse), "psnr": float(r.psnr),
        "param_error": fit_problems.param_error(r.values, truth),
        "values": {k: np.asarray(v).tolist() for k, v in r.values.items()},
        "series": series,
    }
    steps_t = np.diff([0.0] + [x[0] for x in series])
    out["median_step_ms"] = float(np.median(steps_t) * 1e3) if len(steps_t) else None
    for level in ERROR_LEVELS:
        hit = next(((t, i + 1) for i, (t, _, e) in enumerate(series) if e <= level), None)
        out[f"time_to_{level:g}_s"] = None if hit is None else hit[0]
        out[f"steps_to_{level:g}"] = None if hit is None else hit[1]
    return out


def solver_section(res: int, segments: int, steps: dict, solvers, problems=fit_problems.PROBLEMS) -> list[dict]:
    out = []
    for make in problems:
        defn = make(res, segments)
        t0 = time.perf_counter()
        problem = build_problem(defn)
        entry = {"name": defn["name"], "label": defn["label"], "free": list(defn["truth"]),
                 "truth": defn["truth"], "start": defn["start"], "pixels": res * res,
                 "residuals": int(problem.num_residuals), "setup_s": time.perf_counter() - t0, "solvers": {}}
        for s in solvers:
            t1 = time.perf_counter()
            why = missing("optax") if s == "adam" else None  # fit's Adam is optax's
            try:
                r = {"solver": s, "skipped": why} if why else run_solver(problem, defn["truth"], s, steps[s])
            except Exception as e:  # noqa: BLE001 - report and go on
                r = {"solver": s, "error": f"{type(e).__name__}: {e}"}
            r["bench_s"] = time.perf_counter() - t1
            entry["solvers"][s] = r
            print(f"  {defn['name']:12s} {s:7s} " + (
                f"steps {r['steps']:5d}  wall {r['wall_s'] * 1e3:9.1f} ms  compile {r['compile_s']:6.2f} s  "
                f"param err {r['param_error']:.2e}  rmse {r['rmse']:.2e}  [{r['code']}]"
                if "error" not in r and "skipped" not in r else r.get("error") or f"skipped: {r['skipped']}"),
                flush=True)
        out.append(entry)
    return out


def plot(problems: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(problems), figsize=(5 * len(problems), 7.5), squeeze=False)
    for j, p in enumerate(problems):
        for s, r in p["solvers"].items():
            if "series" not in r or not r["series"]:
                continue
            t = np.maximum(np.array([x[0] for x in r["series"]]), 1e-5)
            axes[0, j].plot(t, np.maximum([x[2] for x in r["series"]], 1e-12), label=s, marker=".", ms=3)
            axes[1, j].plot(t, np.maximum([x[1] for x in r["series"]], 1e-12), label=s, marker=".", ms=3)
        axes[0, j].set_title(p["label"], fontsize=10)
        axes[0, j].set_ylabel("parameter error (max relative)")
        axes[1, j].set_ylabel("RMSE (linear)")
        for i in range(2):
            axes[i, j].set_xscale("log")
            axes[i, j].set_yscale("log")
            axes[i, j].set_xlabel("wall time (s, compile apart)")
            axes[i, j].grid(True, which="both", alpha=0.3)
            axes[i, j].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- (b) Mitsuba
def race_section(res: int, segments: int, repeats: int, mitsuba: bool, jax_steps: dict, mi_steps: int,
                 mi_lrs, jax_lrs) -> dict:
    out = {"res": res, "segments": segments, "true_albedo": race.TRUE_ALBEDO, "start_albedo": race.START_ALBEDO,
           "intensity": race.INTENSITY, "accuracy": race.ACCURACY, "repeats": repeats, "runs": [], "warmup": []}
    start, target = race.jaxlight_setup(res, segments)
    mi_scene, why = None, None
    if mitsuba:
        try:
            dr, mi = race.mitsuba_import()
            mi_scene = race.mitsuba_scene(res, segments, spp=1)
            out["mitsuba"] = f"{mi.__version__} (drjit {dr.__version__}, {mi.variant()}, spp 1, fixed seed)"
            out["DRJIT_LIBLLVM_PATH"] = os.environ.get("DRJIT_LIBLLVM_PATH")
        except Exception as e:  # noqa: BLE001
            why = one_line(f"Mitsuba unavailable: {missing('mitsuba') or f'{type(e).__name__}: {e}'}")
    else:
        why = "--no-mitsuba"
    out["mitsuba_skipped"] = why

    contenders = [("jaxlight LM", lambda n: race.jaxlight_race(start, target, "lm", n))]
    out["adam_skipped"] = missing("optax")  # fit's Adam is optax's
    if not out["adam_skipped"]:
        contenders += [(f"jaxlight Adam lr {lr:g}", lambda n, lr=lr: race.jaxlight_race(start, target, "adam", n, lr))
                       for lr in jax_lrs]
    if mi_scene is not None:
        contenders += [(f"Mitsuba Adam lr {lr:g}", lambda n, lr=lr: race.mitsuba_race(mi_scene, 1, lr, n))
                       for lr in mi_lrs]
    steps_of = lambda who: jax_steps["lm"] if who == "jaxlight LM" else (  # noqa: E731
        jax_steps["adam"] if who.startswith("jaxlight") else mi_steps)
    # warm-up: jaxlight compiles (cold, into this run's fresh persistent cache), Dr.Jit traces
    # and compiles its kernels (or finds them in its own on-disk cache); a few steps each
    compile_of = {}
    for who, run in contenders:
        r = run(3)
        compile_of[who] = r.get("compile_s", r.get("first_iteration_s"))
        out["warmup"].append({"who": who, "compile_or_first_iteration_s": compile_of[who]})
    for rep in range(repeats):
        load = os.getloadavg()[0]
        for who, run in contenders:
            r = run(steps_of(who))
            out["runs"].append(dict(r, who=who, rep=rep, loadavg_before=load))
            print(f"  race rep {rep} {who:24s}: to 1e-3 {_s(r['time_to_accuracy_s'])} "
                  f"({r['steps_to_accuracy']} steps)", flush=True)
    summary = {}
    for who, _ in contenders:
        runs = [r for r in out["runs"] if r["who"] == who]
        times = [r["time_to_accuracy_s"] for r in runs if r["time_to_accuracy_s"] is not None]
        v = {
            "reached": f"{len(times)}/{len(runs)}",
            "time_to_accuracy_s": float(np.median(times)) if times else None,
            "min_s": float(np.min(times)) if times else None, "max_s": float(np.max(times)) if times else None,
            "steps_to_accuracy": runs[0]["steps_to_accuracy"],
            "compile_s": compile_of[who],
            "final_rel_error": float(np.median([r["final_rel_error"] for r in runs])),
        }
        per = [(r["history"][-1][0] - r["history"][0][0]) / (len(r["history"]) - 1) * 1e3
               for r in runs if len(r["history"]) > 1]
        v["median_iteration_ms"] = float(np.median(per)) if per else None
        summary[who] = v
    out["summary"] = summary

    def best(prefix):
        c = {k: v for k, v in summary.items() if k.startswith(prefix) and v["time_to_accuracy_s"] is not None}
        return min(c, key=lambda k: c[k]["time_to_accuracy_s"]) if c else None

    out["best_mitsuba"], out["best_jaxlight_adam"] = best("Mitsuba"), best("jaxlight Adam")
    for key, who in (("lm", "jaxlight LM"), ("adam", out["best_jaxlight_adam"])):
        j = summary.get(who, {}).get("time_to_accuracy_s") if who else None
        if out["best_mitsuba"] and j:
            out[f"speedup_{key}"] = summary[out["best_mitsuba"]]["time_to_accuracy_s"] / j
            out[f"speedup_{key}_who"] = who
            mi_with = summary[out["best_mitsuba"]]["time_to_accuracy_s"] + summary[out["best_mitsuba"]]["compile_s"]
            out[f"speedup_{key}_with_compile"] = mi_with / (j + summary[who]["compile_s"])
    return out


def _s(x):
    return "—" if x is None else (f"{x * 1e3:.1f} ms" if x < 1 else f"{x:.2f} s")


def _e(x):
    return "—" if x is None else f"{x:.1e}"


# ----------------------------------------------------------------------------- report
def markdown(results: dict) -> str:
    m = results["machine"]
    lines = [
        "# Inverse rendering: solvers, and jaxlight against Mitsuba 3", "",
        f"{m['cpu']}, {m['cores']} cores, JAX {m['jax']} ({m['backend']}). "
        f"`python -m jaxlight.bench.bench_fit{' --quick' if results['quick'] else ''}`; whole run "
        f"{results['wall_s']:.0f} s. The machine was shared with other engineers' work: the 1-minute load "
        f"average was {results['load_start']:.1f} at the start and {results['load_end']:.1f} at the end "
        "(about 1 is this benchmark alone); treat the times as upper bounds.", "",
        "## (a) Error against wall time for each solver", "",
        f"Sphere of {results['faces']} triangles at {results['res']}x{results['res']}, target rendered by jaxlight "
        "(hard mode, float32) from the true values; start from GL's defaults. One `fit.solve` per solver "
        "(compile apart: fit compiles first and reports it; the times are from the solve's history, whose clock "
        "starts after the compile, and count every step, including fit's per-step read-back of the values). "
        "Adam: optax Adam, learning rate 1e-2 (fit's default) on the raw (reparametrised) parameters, no stall "
        "test. Parameter error = the largest relative error |x - x*| / |x*| over the "
        "freed parameters. Plot: `fit_solvers.png`.", "",
    ]
    for p in results["solvers"]:
        lines += [f"### {p['label']}", "",
                  f"free: {', '.join('`' + n + '`' for n in p['free'])}; {p['residuals']} residuals", "",
                  "| solver | steps | wall (ms) | per step (ms, median) | compile (s) | final param error | final RMSE | "
                  "to 1e-2 (steps) | to 1e-3 | to 1e-6 | result |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
        for s, r in p["solvers"].items():
            if "error" in r or "skipped" in r:
                why = r.get("error") or f"not run: {r['skipped']}"
                lines.append(f"| {s} | — | — | — | — | — | — | — | — | — | {why} |")
                continue
            to = [f"{_s(r[f'time_to_{lv:g}_s'])} ({r[f'steps_to_{lv:g}']})" if r[f"time_to_{lv:g}_s"] is not None
                  else "not reached" for lv in ERROR_LEVELS]
            code = r["code"]
            if code in ("successful", "stalled") and r["param_error"] > 1e-3:
                code += f" — **at a wrong point** (param error {r['param_error']:.2g})"
            per = "—" if r.get("median_step_ms") is None else f"{r['median_step_ms']:.1f}"
            lines.append(f"| {s} | {r['steps']} | {r['wall_s'] * 1e3:.1f} | {per} | {r['compile_s']:.2f} | "
                         f"{_e(r['param_error'])} | {_e(r['rmse'])} | {' | '.join(to)} | {code} |")
        lines.append("")
    rc = results.get("race")
    if rc:
        lines += [
            "## (b) Albedo of a Lambertian sphere: jaxlight against Mitsuba 3's gradient-descent loop", "",
            f"{rc['res']}x{rc['res']} pixels, the same UV sphere mesh ({results['race_faces']} triangles) in both; "
            f"true albedo {list(rc['true_albedo'])}, start {rc['start_albedo']} (GL's default diffuse); one point "
            f"light, intensity {rc['intensity']:g} (Mitsuba: `point` emitter of intensity pi x that, `diffuse` BSDF, "
            "`direct` integrator, 1 spp with one fixed seed for target and iterations, i.e. noise-free "
            "gradients, its best case; GL: light diffuse colour = intensity, attenuation (0, 0, 1), no ambient, "
            "per-vertex lighting). Each recovers the albedo from a target rendered by itself. Time to "
            f"{rc['accuracy']:g} relative albedo error (largest over R, G, B), from the first iteration; "
            "compile apart: each contender first runs a few steps (jaxlight compiles cold into a fresh "
            "persistent cache; Mitsuba's first iteration traces and JIT-compiles, or loads its kernels from "
            "Dr.Jit's on-disk cache), listed under compile / first iteration; the problem set-up (Mitsuba's "
            "scene and BVH, jaxlight's single rasterization) and the targets are outside the clock for both. "
            f"Medians of {rc['repeats']} interleaved repeats (jaxlight LM, jaxlight Adam, Mitsuba at each "
            "learning rate, then again) in one process.", ""]
        if rc.get("adam_skipped"):
            lines += [f"jaxlight Adam not run: {rc['adam_skipped']}.", ""]
        if rc.get("mitsuba_skipped"):
            lines += [f"Mitsuba not run: {rc['mitsuba_skipped']}.", ""]
        else:
            lines += [f"Mitsuba {rc['mitsuba']}, DRJIT_LIBLLVM_PATH={rc['DRJIT_LIBLLVM_PATH']}.", ""]
        lines += ["| contender | reached | time to 1e-3 (median, min-max) | steps | per iteration (ms) | "
                  "compile / first iteration (s) | final rel. error |", "|---|---:|---:|---:|---:|---:|---:|"]
        for who, v in rc["summary"].items():
            per = v.get("median_iteration_ms")
            lines.append(f"| {who} | {v['reached']} | {_s(v['time_to_accuracy_s'])} "
                         f"({_s(v['min_s'])}-{_s(v['max_s'])}) | {v['steps_to_accuracy'] or '—'} | "
                         f"{'—' if per is None else f'{per:.2f}'} | {v['compile_s']:.2f} | {_e(v['final_rel_error'])} |")
        lines.append("")
        if rc.get("best_mitsuba"):
            for k in ("lm", "adam"):
                sp = rc.get(f"speedup_{k}")
                if sp:
                    lines.append(f"* {rc[f'speedup_{k}_who']} against the fastest Mitsuba ({rc['best_mitsuba']}): "
                                 f"**{sp:.1f}x** faster to {rc['accuracy']:g}, compile apart (issue 4's target "
                                 f">= 10x: {'met' if sp >= 10 else 'NOT met'}); counting compile / first iteration "
                                 f"too: {rc[f'speedup_{k}_with_compile']:.2f}x.")
            lines.append("")
    lines += [f"* {n}" for n in results.get("notes", [])]
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="the material problem only at 32x32, fewer steps; one race repeat, one learning rate")
    parser.add_argument("--out", type=Path, default=Path("bench_out"))
    parser.add_argument("--no-mitsuba", action="store_true")
    parser.add_argument("--solvers", nargs="*", choices=SOLVERS, help="subset of solvers (development)")
    args = parser.parse_args(argv)

    # a fresh persistent compilation cache: each program's first compile is cold and reported,
    # its later compiles (the timed calls) are cache loads
    import jax

    cache = tempfile.mkdtemp(prefix="bench_fit_jax_cache_")
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

    res = 32 if args.quick else 64
    segments = 32
    steps = QUICK_MAX_STEPS if args.quick else MAX_STEPS
    solvers = args.solvers or SOLVERS
    t0 = time.perf_counter()
    load_start = os.getloadavg()[0]
    print("(a) solvers", flush=True)
    problems = solver_section(res, segments, steps, solvers,
                              fit_problems.PROBLEMS[:1] if args.quick else fit_problems.PROBLEMS)
    print("(b) albedo race", flush=True)
    rc = race_section(64, segments, 1 if args.quick else 3, not args.no_mitsuba, {"lm": 50, "adam": 1500}, 600,
                      race.MITSUBA_LRS[:1] if args.quick else race.MITSUBA_LRS,
                      race.JAXLIGHT_ADAM_LRS[-1:] if args.quick else race.JAXLIGHT_ADAM_LRS)
    m = fit_problems._sphere(segments)
    results = {"machine": machine(), "quick": args.quick, "res": res, "faces": int(len(m.triangles)),
               "race_faces": int(len(race.sphere_mesh(segments).triangles)), "solvers": problems, "race": rc,
               "load_start": load_start, "load_end": os.getloadavg()[0], "wall_s": time.perf_counter() - t0,
               "notes": []}
    args.out.mkdir(parents=True, exist_ok=True)
    no_plot = missing("matplotlib")
    if no_plot:
        results["notes"].append(f"fit_solvers.png not drawn: {no_plot}")
    else:
        plot(problems, args.out / "fit_solvers.png")
    md = markdown(results)
    write_results(args.out, "fit", results, md)
    shutil.rmtree(cache, ignore_errors=True)
    print(md)
    return results


if __name__ == "__main__":
    sys.exit(main() and 0)
