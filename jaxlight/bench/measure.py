"""Measurement helpers shared by the benchmarks: machine description, medians after warm-up,
compile time apart, peak memory, memory bandwidth."""

from __future__ import annotations

import json
import os
import platform
import resource
import time
from pathlib import Path

import numpy as np


def machine() -> dict:
    import jax

    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "python": platform.python_version(),
    }


def timed(fn, *args, repeats: int = 10, warmup: int = 2, block=None) -> dict:
    """Median and spread (min, max) in milliseconds of ``fn(*args)`` after warm-up."""
    block = block or _block
    for _ in range(warmup):
        block(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        block(fn(*args))
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": float(np.median(times)), "min_ms": float(np.min(times)), "max_ms": float(np.max(times)),
            "repeats": repeats}


def compile_seconds(jitted, *args) -> float:
    """Lower and compile ``jitted`` for ``args`` (bypassing the persistent cache's effect on
    timing only as far as JAX allows): the compile time reported apart from run times."""
    t0 = time.perf_counter()
    jitted.lower(*args).compile()
    return time.perf_counter() - t0


def _block(x):
    import jax

    return jax.block_until_ready(x)


def peak_rss_mib() -> float:
    """Peak resident memory of this process so far (MiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def bandwidth_gbps(mib: int = 256, repeats: int = 5) -> float:
    """Memory copy bandwidth, counting read + write bytes (GB/s)."""
    a = np.ones(mib * 2**20 // 4, np.float32)
    b = np.empty_like(a)
    np.copyto(b, a)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.copyto(b, a)
        times.append(time.perf_counter() - t0)
    return 2 * a.nbytes / np.median(times) / 1e9


def write_results(out: Path, name: str, results: dict, markdown: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(results, indent=2))
    (out / f"{name}.md").write_text(markdown)
