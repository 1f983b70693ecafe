"""Per-vertex lighting throughput: jaxlight (float32, jitted, specialised) against a
vectorised float32 NumPy implementation of the same equation, in the same process.

    python -m jaxlight.bench.bench_lighting [--quick] [--out bench_out]   (or: jaxlight bench --only lighting)

Reports, per vertex count (10^4, 10^5, 10^6) and light set-up (one directional light with
specular; eight attenuated spot lights with specular and a local viewer): compile time
apart, forward median, the NumPy median, the backward pass (gradient of the summed colours
with respect to every state parameter) against the forward, and the memory-streaming floor
of the bytes the kernel must read and write, from the bandwidth measured in the same run.
Every evaluation of the equation side by side (:data:`VARIANTS`): the reference
(:mod:`jaxlight.lighting`) and the CPU evaluation (:mod:`jaxlight.lighting_cpu`), each
specialised on the scene's static key or with every term kept live, compiled with
:func:`jaxlight.compiler_options` as jaxlight's own kernels are, and the CPU evaluation with
XLA's default options: what the specialisation, the CPU layout and the vector-width option
each buy, in time, compile time and memory.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxlight as jl
from ..reference import numpy_shade
from .measure import bandwidth_gbps, compile_seconds, machine, peak_rss_mib, timed, write_results

SHINY = jl.Material(specular=(0.8, 0.8, 0.8, 1.0), shininess=20.0)


def one_directional():
    return jl.LightingState.default(lighting=True, front=SHINY).with_light(0, enabled=True, position=(0.3, 0.5, 1.0, 0.0))


def eight_spots():
    state = jl.LightingState.default(lighting=True, front=SHINY, light_model=jl.LightModel(local_viewer=True))
    for i in range(8):
        a = 2 * np.pi * i / 8
        state = state.with_light(
            i, enabled=True, position=(2 * np.cos(a), 2 * np.sin(a), 2.0, 1.0), diffuse=(0.4, 0.35, 0.3, 1),
            specular=(0.3, 0.3, 0.3, 1), spot_direction=(-np.cos(a), -np.sin(a), -1.5), spot_cutoff=40.0,
            spot_exponent=6.0, constant_attenuation=1.0, linear_attenuation=0.1, quadratic_attenuation=0.02)
    return state


def numpy_args(state: jl.LightingState, features: jl.Features):
    lights = []
    for key in features.lights:
        L = state.lights[key.index]
        lights.append({"position": np.asarray(L.position), "ambient": np.asarray(L.ambient),
                       "diffuse": np.asarray(L.diffuse), "specular": np.asarray(L.specular),
                       "spot_direction": np.asarray(L.spot_direction), "spot_exponent": float(L.spot_exponent),
                       "spot_cutoff": float(L.spot_cutoff),
                       "attenuation": (float(L.constant_attenuation), float(L.linear_attenuation),
                                       float(L.quadratic_attenuation))})
    m = state.front
    material = {k: np.asarray(getattr(m, k)) for k in ("ambient", "diffuse", "specular", "emission")}
    material["shininess"] = float(m.shininess)
    return lights, material, np.asarray(state.light_model.ambient), features.local_viewer


# (evaluation, key, compile options): every way jaxlight can evaluate the equation, side by side
VARIANTS = (
    ("cpu", "specialised", "jaxlight"),     # what shade_vertices and render run on the CPU
    ("cpu", "all live", "jaxlight"),        # the same with every term kept live (keep={"*"})
    ("reference", "specialised", "jaxlight"),
    ("reference", "all live", "jaxlight"),
    ("cpu", "specialised", "xla default"),  # without jaxlight's vector-width option
)


def _evaluate(evaluation):
    from ..lighting_cpu import shade_with

    return lambda features, s, V, n: shade_with(evaluation, features, s, V, n)


def _temp_mib(compiled) -> float | None:
    try:
        return compiled.memory_analysis().temp_size_in_bytes / 2**20
    except Exception:  # noqa: BLE001 -- not every backend reports it
        return None


def bench_variant(state, Vj, Nj, evaluation, key, options, repeats):
    """Forward and backward (gradient of the summed colours w.r.t. every state parameter) of
    one evaluation: medians, compile times, temporary memory of the compiled programs."""
    features = jl.features_of(state, keep={"*"} if key == "all live" else ())
    opts = jl.compiler_options() if options == "jaxlight" else {}
    shade = _evaluate(evaluation)
    forward = jax.jit(lambda s, V, n: shade(features, s, V, n).front, compiler_options=opts)
    backward = jax.jit(jax.grad(lambda s, V, n: jnp.sum(shade(features, s, V, n).front)), compiler_options=opts)
    out = {"evaluation": evaluation, "key": key, "options": options}
    for name, f in (("forward", forward), ("backward", backward)):
        t0 = time.perf_counter()
        compiled = f.lower(state, Vj, Nj).compile()
        out[f"compile_{name}_s"] = time.perf_counter() - t0
        out[f"temp_{name}_mib"] = _temp_mib(compiled)
        out[name] = timed(compiled, state, Vj, Nj, repeats=repeats)
    return out


def bench_case(name, state, n, repeats, bandwidth):
    rng = np.random.default_rng(0)
    V = rng.uniform(-1, 1, (n, 3)).astype(np.float32) + np.float32([0, 0, -3])
    N = rng.normal(size=(n, 3)).astype(np.float32)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    Vj, Nj = jnp.asarray(V), jnp.asarray(N)
    features = jl.features_of(state)
    variants = [bench_variant(state, Vj, Nj, *v, repeats) for v in VARIANTS]
    main_variant = variants[0]

    lights, material, a_cs, local_viewer = numpy_args(state, features)
    Vs, Ns = np.ascontiguousarray(V.T), np.ascontiguousarray(N.T)
    np_t = timed(lambda: numpy_shade(Vs, Ns, lights, material, a_cs, local_viewer), repeats=max(3, repeats // 3),
                 warmup=1, block=lambda x: x)
    ours = np.asarray(jl.shade(features, state, Vj, Nj).front)
    ref = numpy_shade(Vs, Ns, lights, material, a_cs, local_viewer).T
    max_diff = float(np.max(np.abs(ours - ref)))

    needs_positions = any(k.positional for k in features.lights) or features.local_viewer
    bytes_per_vertex = (12 if needs_positions else 0) + 12 + 16  # V?, n in; RGBA out (float32)
    floor_ms = n * bytes_per_vertex / (bandwidth * 1e9) * 1e3
    fwd = main_variant["forward"]["median_ms"]
    return {
        "case": name, "vertices": n, "variants": variants,
        "compile_s": main_variant["compile_forward_s"], "forward": main_variant["forward"],
        "backward": main_variant["backward"], "numpy": np_t,
        "speedup_vs_numpy": np_t["median_ms"] / fwd,
        "backward_over_forward": main_variant["backward"]["median_ms"] / fwd,
        "streaming_floor_ms": floor_ms, "over_streaming_floor": fwd / floor_ms,
        "bytes_per_vertex": bytes_per_vertex, "max_abs_diff_vs_numpy": max_diff,
        "vertices_per_second": n / (fwd / 1e3),
    }


def _cell(x, fmt="{:.2f}"):
    return "–" if x is None else fmt.format(x)


def markdown(results) -> str:
    lines = [
        f"Machine: {results['machine']['cpu']}, {results['machine']['cores']} cores, JAX {results['machine']['jax']} "
        f"({results['machine']['backend']}); copy bandwidth {results['bandwidth_gbps']:.1f} GB/s (read + write).",
        "",
        "jaxlight's CPU evaluation (`evaluation=\"auto\"` on the CPU), specialised on the scene's key:",
        "",
        "| case | vertices | compile (s) | jaxlight (ms) | NumPy (ms) | speed-up | backward / forward | streaming floor (ms) | / floor |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results["cases"]:
        lines.append(
            f"| {r['case']} | {r['vertices']:.0e} | {r['compile_s']:.2f} | {r['forward']['median_ms']:.2f} | "
            f"{r['numpy']['median_ms']:.2f} | {r['speedup_vs_numpy']:.1f}x | {r['backward_over_forward']:.2f} | "
            f"{r['streaming_floor_ms']:.2f} | {r['over_streaming_floor']:.1f}x |")
    lines += [
        "",
        "Every evaluation side by side, same run (medians; compile time and the compiled programs' temporary "
        "memory, forward / backward): the reference (`jaxlight.lighting`, the equation term by term) and the "
        "CPU evaluation (`jaxlight.lighting_cpu`), each specialised on the scene's key or with every term live "
        "(`keep={\"*\"}`), and the CPU evaluation without jaxlight's vector-width compile option:",
        "",
        "| case | vertices | evaluation | key | options | forward (ms) | backward (ms) | compile (s) | temp (MiB) |",
        "|---|---:|---|---|---|---:|---:|---:|---:|",
    ]
    for r in results["cases"]:
        for v in r.get("variants", []):
            lines.append(
                f"| {r['case']} | {r['vertices']:.0e} | {v['evaluation']} | {v['key']} | {v['options']} | "
                f"{v['forward']['median_ms']:.2f} | {v['backward']['median_ms']:.2f} | "
                f"{v['compile_forward_s']:.2f} / {v['compile_backward_s']:.2f} | "
                f"{_cell(v['temp_forward_mib'], '{:.1f}')} / {_cell(v['temp_backward_mib'], '{:.1f}')} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10^4 and 10^5 vertices only, fewer repeats")
    parser.add_argument("--out", type=Path, default=Path("bench_out"))
    args = parser.parse_args(argv)
    sizes = [10**4, 10**5] if args.quick else [10**4, 10**5, 10**6]
    repeats = 5 if args.quick else 15
    bandwidth = bandwidth_gbps()
    cases = []
    for name, make in [("1 directional light", one_directional), ("8 attenuated spot lights", eight_spots)]:
        for n in sizes:
            r = bench_case(name, make(), n, repeats, bandwidth)
            print(f"{name:26s} {n:>8d}: {r['forward']['median_ms']:8.2f} ms  numpy {r['numpy']['median_ms']:8.2f} ms "
                  f"({r['speedup_vs_numpy']:.1f}x)  bwd/fwd {r['backward_over_forward']:.2f}  "
                  f"floor {r['streaming_floor_ms']:.2f} ms ({r['over_streaming_floor']:.1f}x)  "
                  f"compile {r['compile_s']:.2f} s", flush=True)
            for v in r["variants"]:
                print(f"    {v['evaluation']:9s} {v['key']:11s} {v['options']:11s} forward "
                      f"{v['forward']['median_ms']:8.2f} ms  backward {v['backward']['median_ms']:8.2f} ms", flush=True)
            cases.append(r)
    results = {"machine": machine(), "bandwidth_gbps": bandwidth, "cases": cases, "peak_rss_mib": peak_rss_mib()}
    md = markdown(results)
    write_results(args.out, "lighting", results, md)
    print(md)
    return results


if __name__ == "__main__":
    main()
