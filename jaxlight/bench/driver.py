"""The benchmark suite's driver: ``jaxlight bench`` and ``python -m jaxlight.bench``.

    jaxlight bench [--quick | --size smoke|quick|full] [--out bench_out]
                   [--only SUITE ...] [--skip SUITE ...]

Runs each suite in a fresh interpreter (so that one suite's peak memory, x64 setting or
crash is its own) and writes into ``--out``:

* each suite's own ``<suite>.json`` and ``<suite>.md`` (as ``python -m
  jaxlight.bench.<module>`` writes them);
* ``report.json``: every measurement, flattened, each with the machine (CPU model, cores,
  JAX version, backend, devices), median / min / max of the repeats after warm-up, the
  compile time measured apart and the peak resident memory of the process that measured it;
  plus every suite's status, wall time and full results;
* ``report.md`` and PNG plots (matplotlib): time against size, and error against run time
  (Pareto fronts) for the forward images and the lighting kernel.

Suites (in this order): ``lighting`` (``bench_lighting``), ``render`` (``bench_render``),
``accuracy`` (``bench_accuracy``), ``per_fragment`` (``bench_per_fragment``) and ``fit``
(``bench_fit``), ``capture`` (``bench_capture``), ``startup`` (``bench_startup``: time to the
first picture, cold and warm compilation cache); a suite whose module is absent, or that needs an optional dependency that
is not installed (:mod:`.optional`), is skipped with a note. Sizes: ``smoke``
(seconds: the smallest sizes, for the tests; render, per_fragment, fit and the images of
accuracy are skipped),
``quick`` (under 5 minutes on the 2-core development machine) and ``full`` (under an hour).
The command runs unchanged on any JAX backend; the report names the device it ran on.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

from .optional import missing

HERE = Path(__file__).resolve().parent
SIZES = ("smoke", "quick", "full")
SUITES = ("lighting", "render", "accuracy", "per_fragment", "fit", "capture", "startup")
MODULES = {"lighting": "bench_lighting", "render": "bench_render", "accuracy": "bench_accuracy",
           "per_fragment": "bench_per_fragment", "fit": "bench_fit", "capture": "bench_capture",
           "startup": "bench_startup"}
# Wall-clock limit of one suite's process (s): a suite that overruns is reported, not waited for.
TIMEOUT_S = {"smoke": 300, "quick": 240, "full": 2400}
TIMEOUT_S_OF = {"startup": {"quick": 600}}  # five fresh processes, two of them compiling everything


# ----------------------------------------------------------------------------- one suite
def _lighting(size: str, out: Path) -> None:
    from . import bench_lighting as B

    if size == "quick":
        B.main(["--quick", "--out", str(out)])
    elif size == "full":
        B.main(["--out", str(out)])
    else:  # smoke: the smallest case, same schema
        from .measure import bandwidth_gbps, machine, peak_rss_mib, write_results

        bandwidth = bandwidth_gbps(mib=16)
        cases = [B.bench_case("1 directional light", B.one_directional(), 1000, 3, bandwidth)]
        results = {"machine": machine(), "bandwidth_gbps": bandwidth, "cases": cases, "peak_rss_mib": peak_rss_mib()}
        write_results(out, "lighting", results, B.markdown(results))


def _render(size: str, out: Path) -> None:
    from . import bench_render as B

    if size == "smoke":
        raise _Skip("not run at size smoke (one process per renderer and configuration); use --size quick")
    if size == "quick":  # one configuration: 20k faces at 256², every renderer
        B.main(["--quick", "--meshes", "20k", "--res", "256", "--budget-min", "2.5", "--out", str(out)])
    else:
        B.main(["--budget-min", "30", "--out", str(out)])


def _accuracy(size: str, out: Path) -> None:
    from . import bench_accuracy as B

    B.main(["--size", size, "--out", str(out)])


def _by_convention(name: str):
    """A suite written by someone else: ``main(argv)`` with ``--quick`` and ``--out``, the
    convention of bench_lighting and bench_render."""

    def run(size: str, out: Path) -> None:
        if size == "smoke":
            raise _Skip("not run at size smoke; use --size quick")
        mod = importlib.import_module(f"{__package__}.{MODULES[name]}")
        mod.main((["--quick"] if size == "quick" else []) + ["--out", str(out)])

    return run


def _per_fragment(size: str, out: Path) -> None:
    from . import bench_per_fragment as B  # its options: --meshes, --res (no --quick)

    if size == "smoke":
        raise _Skip("not run at size smoke; use --size quick")
    B.main((["--meshes", "2k", "--res", "256"] if size == "quick" else []) + ["--out", str(out)])


def _fit(size: str, out: Path) -> None:
    why = missing("tqdm")  # fit.solve imports it (its progress bar)
    if why and size != "smoke":
        raise _Skip(f"fit needs tqdm: {why}")
    _by_convention("fit")(size, out)


def _capture(size: str, out: Path) -> None:
    why = missing("tqdm")  # fit.capture's progress bar, as fit.solve's
    if why:
        raise _Skip(f"capture needs tqdm: {why}")
    _by_convention("capture")(size, out)


RUNNERS = {"lighting": _lighting, "render": _render, "accuracy": _accuracy, "per_fragment": _per_fragment,
           "fit": _fit, "capture": _capture, "startup": _by_convention("startup")}


class _Skip(Exception):
    """A suite that does not run at this size (the message says why)."""


def _peak_rss_mib() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, children) / 1024


def _worker(name: str, size: str, out: Path, status_path: Path) -> int:
    """Run one suite in this process and write its status (``ok`` / ``skipped`` / ``error``)."""
    t0 = time.perf_counter()
    status = {"suite": name, "module": f"{__package__}.{MODULES[name]}"}
    try:
        RUNNERS[name](size, out)
        failed = failed_measurements(out / f"{name}.json")
        status["status"] = "ok"
        if failed:  # a configuration's worker failed while the suite went on
            status.update(status="error", reason=f"{len(failed)} measurement(s) failed: {failed[0][:500]}")
    except _Skip as e:
        status.update(status="skipped", reason=str(e))
    except SystemExit as e:  # a suite's argparse refused the arguments
        status.update(status="error", reason=f"exited with {e.code!r} (does its main accept --quick / --out?)")
    except Exception as e:  # noqa: BLE001 -- reported in the report, the other suites go on
        status.update(status="error", reason=f"{type(e).__name__}: {e}", traceback=traceback.format_exc()[-3000:])
    status["wall_s"] = time.perf_counter() - t0
    status["peak_rss_mib"] = _peak_rss_mib()
    status_path.write_text(json.dumps(status, indent=1))
    return 0


_FAILURE = re.compile(r"(?:[A-Za-z_][\w.]*(?:Error|Exception)|Traceback|KeyboardInterrupt)\b")


def failed_measurements(path: Path) -> list[str]:
    """The ``"error"`` entries anywhere in a suite's results file that record an exception
    (``"TypeError: ..."``; an accuracy suite's ``"error"`` is a measured number or its
    description), as ``where: message``; none when the file is missing."""
    try:
        results = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return []

    def walk(x, where):
        if isinstance(x, dict):
            return [f"{where}: {v}" for k, v in x.items() if k == "error" and isinstance(v, str)
                    and _FAILURE.match(v)] + [
                e for k, v in x.items() if k != "error" for e in walk(v, f"{where}/{k}")]
        if isinstance(x, list):
            return [e for i, v in enumerate(x) for e in walk(v, f"{where}[{i}]")]
        return []

    return walk(results, "")


def _module_exists(name: str) -> bool:
    return (HERE / f"{MODULES[name]}.py").exists()


def run_suite(name: str, size: str, out: Path, tmp: Path) -> dict:
    """One suite in a fresh interpreter; its status dict."""
    if not _module_exists(name):
        return {"suite": name, "status": "skipped", "reason": f"jaxlight/bench/{MODULES[name]}.py does not exist (yet)"}
    status_path = tmp / f"{name}.status.json"
    env = dict(os.environ)
    import jax  # the parent's compilation cache (tests set one), so warm runs reuse kernels

    cache = jax.config.jax_compilation_cache_dir
    if cache and "JAX_COMPILATION_CACHE_DIR" not in env:
        env["JAX_COMPILATION_CACHE_DIR"] = str(cache)
        env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
                       str(jax.config.jax_persistent_cache_min_compile_time_secs))
    limit = TIMEOUT_S_OF.get(name, {}).get(size, TIMEOUT_S[size])
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", __package__, "--worker", name, size, str(out.resolve()),
                            str(status_path)], env=env, capture_output=True, text=True, timeout=limit)
    except subprocess.TimeoutExpired:
        return {"suite": name, "status": "error", "reason": f"did not finish within {limit} s",
                "wall_s": time.perf_counter() - t0}
    if status_path.exists():
        status = json.loads(status_path.read_text())
    else:
        why = "killed (out of memory?)" if p.returncode in (-9, 137) else f"exit status {p.returncode}"
        status = {"suite": name, "status": "error", "reason": f"the suite's process died: {why}"}
    status["process_wall_s"] = time.perf_counter() - t0
    status["stdout_tail"] = (p.stdout or "")[-2000:]
    if status["status"] == "error":
        status["stderr_tail"] = (p.stderr or "")[-3000:]
    return status


# ----------------------------------------------------------------------------- the driver
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"python -m {__package__}", description=__doc__.splitlines()[0])
    p.add_argument("--size", choices=SIZES, default=None, help="smoke (seconds), quick (< 5 min), full (< 1 h; default)")
    p.add_argument("--quick", action="store_true", help="the same as --size quick")
    p.add_argument("--out", type=Path, default=Path("bench_out"), help="the folder to write into (default bench_out)")
    p.add_argument("--only", nargs="+", choices=SUITES, metavar="SUITE", help=f"run only these ({', '.join(SUITES)})")
    p.add_argument("--skip", nargs="+", choices=SUITES, metavar="SUITE", default=[], help="do not run these")
    p.add_argument("--worker", nargs=4, metavar=("SUITE", "SIZE", "OUT", "STATUS"), help=argparse.SUPPRESS)
    return p


def resolve_size(args) -> str:
    if args.quick and args.size not in (None, "quick"):
        raise ValueError(f"--quick and --size {args.size} contradict each other; give one")
    return "quick" if args.quick else (args.size or "full")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.worker:
        name, size, out, status = args.worker
        return _worker(name, size, Path(out), Path(status))
    size = resolve_size(args)
    suites = [s for s in (args.only or SUITES) if s not in args.skip]
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    from . import report

    t0 = time.perf_counter()
    statuses = []
    with tempfile.TemporaryDirectory(prefix="jaxlight_bench_") as tmp:
        for name in suites:
            print(f"benchmarks: {name} ({size}) ...", flush=True)
            st = run_suite(name, size, out, Path(tmp))
            line = f"benchmarks: {name}: {st['status']}"
            if st.get("reason"):
                line += f" ({st['reason']})"
            if "wall_s" in st:
                line += f" in {st['wall_s']:.0f} s"
            print(line, flush=True)
            statuses.append(st)
    paths = report.write_report(out, statuses, size=size, wall_s=time.perf_counter() - t0)
    print(f"benchmarks: wrote {', '.join(str(p) for p in paths)}")
    return 0 if all(s["status"] != "error" for s in statuses) else 1
