"""Time to the first picture: ``jaxlight render`` and ``jaxlight demo`` as a user runs them,
each in a fresh process, with an empty compilation cache folder (cold: every kernel is
compiled) and with the folder the cold run filled (warm), imports included; beside them the
time of ``import jaxlight`` with what a render needs, and of ``jaxlight --help``.

    python -m jaxlight.bench.bench_startup [--quick] [--out DIR]

Each timing is the wall time of the whole process (median, min, max over the repeats); a
cold repeat gets a new empty folder. ``--quick``: the 96x96 sphere only (2 cold, 3 warm
runs); the default adds ``jaxlight demo`` at 512x384 (3 cold, 5 warm each).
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

SPHERE = {"name": "a lit sphere", "viewport": {"width": 96, "height": 96},
          "camera": {"eye": [0, 0, 3], "center": [0, 0, 0], "up": [0, 1, 0], "fovy": 45, "near": 0.5, "far": 10},
          "lighting": True, "lights": [{"enabled": True, "position": [1, 1, 1, 0]}],
          "material": {"diffuse": [0.8, 0.3, 0.2, 1], "specular": [0.5, 0.5, 0.5, 1], "shininess": 30},
          "mesh": {"primitive": {"type": "sphere"}}}


def _env(cache: Path | None) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COMPILATION_CACHE", "JAXLIGHT_CACHE",
                                                                      "JAX_PERSISTENT_CACHE"))}
    if cache is not None:
        env["JAXLIGHT_CACHE_DIR"] = str(cache)
    return env


def _wall(argv: list[str], cwd: Path, cache: Path | None) -> float:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, *argv], cwd=cwd, env=_env(cache), capture_output=True, text=True,
                       timeout=900)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({p.returncode}): {p.stderr[-1500:]}")
    return wall


def _timing(seconds: list[float]) -> dict:
    ms = [1e3 * s for s in seconds]
    return {"median_ms": float(np.median(ms)), "min_ms": float(np.min(ms)), "max_ms": float(np.max(ms)),
            "repeats": len(ms)}


def cold_and_warm(name: str, argv: list[str], work: Path, cold: int, warm: int) -> dict:
    """``argv`` (after ``python``) run ``cold`` times with a new empty cache folder each, then
    ``warm`` times with the folder the last cold run filled."""
    cold_s, folder = [], None
    for i in range(cold):
        folder = work / f"cache_{name}_{i}"
        cold_s.append(_wall(argv, work, folder))
    entries = sum(1 for p in folder.iterdir() if p.name.endswith("-cache"))
    size = sum(p.stat().st_size for p in folder.iterdir() if p.is_file())
    warm_s = [_wall(argv, work, folder) for _ in range(warm)]
    c, w = _timing(cold_s), _timing(warm_s)
    return {"name": name, "command": "jaxlight " + " ".join(argv[2:]), "cold": c, "warm": w,
            "warm_over_cold": w["median_ms"] / c["median_ms"], "cache_entries": entries, "cache_bytes": size}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=Path("bench_out"))
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    cold, warm = (2, 3) if args.quick else (3, 5)
    rows = []
    with tempfile.TemporaryDirectory(prefix="jaxlight_startup_") as tmp:
        work = Path(tmp)
        (work / "scene.json").write_text(json.dumps(SPHERE))
        imports = [_wall(["-c", "import jaxlight.pipeline, jaxlight.scene, jaxlight.io"], work, None) for _ in range(3)]
        help_ = [_wall(["-m", "jaxlight.cli", "--help"], work, None) for _ in range(3)]
        rows.append(cold_and_warm("render 96x96 sphere", ["-m", "jaxlight.cli", "render", "scene.json", "-o", "a.png"],
                                  work, cold, warm))
        if not args.quick:
            rows.append(cold_and_warm("demo 512x384", ["-m", "jaxlight.cli", "demo"], work, cold, warm))
    results = {"machine": machine(), "load_average": os.getloadavg(), "imports": _timing(imports),
               "help": _timing(help_), "commands": rows}
    write_results(args.out, "startup", results, markdown(results))
    return 0


def markdown(results: dict) -> str:
    ld = ", ".join(f"{x:.1f}" for x in results["load_average"])
    lines = ["## Time to the first picture", "",
             "Each command in a fresh process, imports included: *cold* with an empty compilation cache folder "
             "(every kernel compiled), *warm* with the folder the cold run filled (JAX's persistent compilation "
             f"cache, on by default on the command line). Load average during the run: {ld}.", "",
             "| command | cold (s) | warm (s) | warm / cold | cache entries | cache size |",
             "|---|---|---|---|---|---|"]
    for r in results["commands"]:
        c, w = r["cold"], r["warm"]
        lines.append(f"| `{r['command']}` | {c['median_ms'] / 1e3:.2f} ({c['min_ms'] / 1e3:.2f}-{c['max_ms'] / 1e3:.2f}) "
                     f"| {w['median_ms'] / 1e3:.2f} ({w['min_ms'] / 1e3:.2f}-{w['max_ms'] / 1e3:.2f}) | "
                     f"{r['warm_over_cold']:.2f} | {r['cache_entries']} | {r['cache_bytes'] / 2**20:.1f} MiB |")
    lines += ["", f"`import jaxlight` with what a render needs: {results['imports']['median_ms'] / 1e3:.2f} s; "
              f"`jaxlight --help`: {results['help']['median_ms'] / 1e3:.2f} s (median of 3).", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
