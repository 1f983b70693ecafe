"""The benchmark report: ``report.json`` (every measurement), ``report.md`` and PNG plots.

:func:`write_report` reads the ``<suite>.json`` files the suites wrote into the output
folder, flattens every timing in them into one list of measurements (:func:`measurements`),
draws the plots (matplotlib, Agg) and writes the Markdown report, which embeds each suite's
own Markdown tables and the plots. Nothing here measures anything.

A *timing* is any dict with ``median_ms`` (and ``min_ms``, ``max_ms``, ``repeats``) in a
suite's results: that is the convention of ``jaxlight.bench.measure.timed`` and of
``bench_render``. Each flattened measurement carries the machine of the suite that made it,
the compile time that belongs to it (``compile_<key>_s`` or ``compile_s`` beside it; None
where nothing is compiled, as for NumPy, Mesa or Mitsuba) and the nearest peak resident
memory recorded with it (``peak_rss_mib``; process-wide: the peak of the process that
measured it, up to that point).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .optional import missing

SUITE_TITLES = {"lighting": "Per-vertex lighting", "render": "Rendering", "accuracy": "Error against run time",
                "per_fragment": "Per-fragment shading", "fit": "Fitting", "startup": "Time to the first picture"}
# Ancestor fields that say which configuration a timing belongs to.
CONTEXT_KEYS = ("case", "vertices", "faces", "res", "mode", "mesh", "dtype", "sigma", "gamma", "faces_per_pixel",
                "solver", "name", "label", "kind", "size")
# Timings of references that compile nothing.
NOT_COMPILED = ("numpy", "mesa", "mitsuba", "reference")
ERROR_FLOOR = 1e-9  # errors of exactly 0 are drawn a decade below the smallest non-zero one (or here)


# ----------------------------------------------------------------------------- flattening
def _is_timing(d) -> bool:
    return isinstance(d, dict) and isinstance(d.get("median_ms"), (int, float))


def _compile_for(parent: dict, key: str):
    """The compile time recorded for timing ``key`` of ``parent``: ``compile_<key>_s`` or
    ``<key>_compile_s``; else ``compile_s`` for ``time``/``forward``, or for any timing of a
    dict that records no other compile time (then it is the one program they share)."""
    for name in (f"compile_{key}_s", f"{key}_compile_s"):
        if isinstance(parent.get(name), (int, float)):
            return parent[name]
    c = parent.get("compile_s")
    if not isinstance(c, (int, float)):
        return None
    others = [k for k in parent if k != "compile_s" and "compile" in k]
    return c if key in ("time", "forward") or not others else None


def measurements(suite: str, results: dict) -> list[dict]:
    """Every timing in ``results`` as a flat record (see the module docstring)."""
    mach = results.get("machine", {})
    out = []

    def walk(node, path, ancestors):
        if isinstance(node, dict):
            for key, child in node.items():
                p = f"{path}.{key}" if path else key
                if _is_timing(child):
                    chain = ancestors + [node]
                    context = {}
                    for a in chain:
                        for k in CONTEXT_KEYS:
                            if isinstance(a.get(k), (str, int, float, bool)):
                                context[k] = a[k]
                        if isinstance(a.get("soft"), dict):
                            context.update({k: v for k, v in a["soft"].items() if k in CONTEXT_KEYS})
                    reference = any(r in p.lower() for r in NOT_COMPILED)
                    peak = next((a["peak_rss_mib"] for a in reversed(chain + [child])
                                 if isinstance(a.get("peak_rss_mib"), (int, float))), None)
                    out.append({
                        "suite": suite, "path": p, "context": context,
                        "median_ms": child["median_ms"], "min_ms": child.get("min_ms"), "max_ms": child.get("max_ms"),
                        "repeats": child.get("repeats"),
                        "compile_s": None if reference else _compile_for(node, key),
                        "peak_rss_mib": peak, "machine": mach,
                    })
                else:
                    walk(child, p, ancestors + [node])
        elif isinstance(node, list):
            for i, child in enumerate(node):
                walk(child, f"{path}[{i}]", ancestors)

    walk(results, "", [])
    return out


# ----------------------------------------------------------------------------- plots
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats in both time and error, by time."""
    idx = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in idx:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def _floor(values) -> float:
    """Where an error of exactly 0 is drawn on a log axis: a decade below the smallest one."""
    pos = [v for v in values if v > 0]
    return min(pos) / 10 if pos else ERROR_FLOOR


def _pareto_axes(ax, pts, labels, groups, xlabel, ylabel, title):
    floor = _floor([y for _, y in pts])
    pts = [(x, max(y, floor)) for x, y in pts]
    colors = {}
    for (x, y), g in zip(pts, groups):
        c = colors.setdefault(g, f"C{len(colors)}")
        ax.scatter([x], [y], color=c, s=22, zorder=3)
    for g, c in colors.items():
        ax.scatter([], [], color=c, label=g)
    # a Pareto front per group (hard mode alone is one point; the soft settings trade off)
    for g, c in colors.items():
        idx = [i for i, gi in enumerate(groups) if gi == g]
        front = [idx[j] for j in pareto_front([pts[i] for i in idx])]
        if len(front) > 1:
            ax.plot([pts[i][0] for i in front], [pts[i][1] for i in front], "--", color=c, lw=0.8,
                    label=f"Pareto front ({g})", zorder=2)
    for i, lab in enumerate(labels):
        ax.annotate(lab, (pts[i][0], pts[i][1]), fontsize=5, xytext=(3, 3),
                    textcoords="offset points")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=7)


def plot_accuracy_images(res: dict, path: Path) -> bool:
    pts = [p for p in res.get("images", {}).get("points", []) if "time" in p and "mean_abs" in p]
    if not pts:
        return False
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    t = [p["time"]["median_ms"] for p in pts]
    labels = [p["label"] for p in pts]
    groups = [p["mode"] for p in pts]
    for ax, key, name in zip(axes, ("max_abs", "mean_abs", "share_differ"),
                             ("max abs error", "mean abs error", "share of pixels differing by > 1/255")):
        _pareto_axes(ax, list(zip(t, [p[key] for p in pts])), labels, groups, "ms per frame (median)", name, name)
    fig.suptitle(res["images"].get("title", "forward images") + "; errors against Mesa's float framebuffer "
                 "(an error of 0 is drawn at the bottom)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def plot_accuracy_kernel(res: dict, path: Path) -> bool:
    pts = [p for p in res.get("kernel", {}).get("points", []) if "time" in p]
    if not pts:
        return False
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    t = [p["time"]["median_ms"] for p in pts]
    labels = [f"{p['case'].split(':')[0]}, {p['vertices']:.0e}" for p in pts]
    groups = [p["dtype"] for p in pts]
    for ax, key in zip(axes, ("max_abs", "mean_abs")):
        _pareto_axes(ax, list(zip(t, [p[key] for p in pts])), labels, groups, "ms per call (median)",
                     key.replace("_", " ") + " error", "lighting kernel vs the float64 NumPy reference")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def plot_lighting(res: dict, path: Path) -> bool:
    cases = res.get("cases", [])
    if not cases:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for i, name in enumerate(dict.fromkeys(c["case"] for c in cases)):
        cs = sorted((c for c in cases if c["case"] == name), key=lambda c: c["vertices"])
        n = [c["vertices"] for c in cs]
        ax.plot(n, [c["forward"]["median_ms"] for c in cs], "o-", color=f"C{i}", label=f"{name}: jaxlight")
        ax.plot(n, [c["numpy"]["median_ms"] for c in cs], "s:", color=f"C{i}", label=f"{name}: NumPy")
        ax.plot(n, [c["streaming_floor_ms"] for c in cs], "--", color=f"C{i}", lw=0.7, label=f"{name}: streaming floor")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("vertices")
    ax.set_ylabel("ms (median)")
    ax.set_title("per-vertex lighting, forward, float32", fontsize=9)
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def plot_render(res: dict, path: Path) -> bool:
    cfg = res.get("configs", [])
    series = [("Mesa", "mesa", None), ("hard fwd", "hard", "forward"), ("hard fwd+bwd", "hard", "forward_backward"),
              ("soft fwd", "soft", "forward"), ("soft fwd+bwd", "soft", "forward_backward"),
              ("Mitsuba fwd", "mitsuba", "forward"), ("Mitsuba fwd+bwd", "mitsuba", "forward_backward")]

    def ms(c, who, key):
        try:
            r = c[who] if key is None else c[who][key]
            return r["time"]["median_ms"]
        except (KeyError, TypeError):
            return None

    if not cfg or not any(ms(c, w, k) for c in cfg for _, w, k in series):
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(cfg) + 2), 4.2))
    width = 0.8 / len(series)
    for j, (name, who, key) in enumerate(series):
        xs = [i + (j - len(series) / 2) * width for i in range(len(cfg))]
        ys = [ms(c, who, key) for c in cfg]
        ax.bar([x for x, y in zip(xs, ys) if y], [y for y in ys if y], width, label=name, color=f"C{j}")
    ax.set_xticks(range(len(cfg)), [f"{c['faces']} faces\n{c['res']}²" for c in cfg], fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("ms per frame (median)")
    ax.set_title("whole-frame rendering", fontsize=9)
    ax.grid(True, axis="y", which="both", lw=0.3)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


PLOTS = {"lighting": [("lighting.png", plot_lighting)], "render": [("render.png", plot_render)],
         "accuracy": [("accuracy_images.png", plot_accuracy_images), ("accuracy_kernel.png", plot_accuracy_kernel)]}


# ----------------------------------------------------------------------------- the report
def _machine_line(m: dict) -> str:
    if not m:
        return "machine: not recorded"
    return (f"{m.get('cpu') or 'unknown CPU'}, {m.get('cores')} cores; JAX {m.get('jax')}, backend "
            f"**{m.get('backend')}** ({', '.join(m.get('devices', [])) or 'no devices listed'}); Python {m.get('python')}")


def write_report(out: Path, statuses: list[dict], *, size: str, wall_s: float) -> list[Path]:
    """Write ``report.json``, ``report.md`` and the plots into ``out``; the paths written."""
    out = Path(out)
    no_plots = missing("matplotlib")
    suites, all_m, plots, machines = {}, [], {}, {}
    for st in statuses:
        name = st["suite"]
        entry = {k: v for k, v in st.items() if k not in ("stdout_tail",)}
        rpath = out / f"{name}.json"
        if st["status"] == "ok" and rpath.exists():
            results = json.loads(rpath.read_text())
            entry["results"] = results
            machines[name] = results.get("machine", {})
            all_m += measurements(name, results)
            for fname, fn in [] if no_plots else PLOTS.get(name, []):
                try:
                    if fn(results, out / fname):
                        plots.setdefault(name, []).append(fname)
                except Exception as e:  # noqa: BLE001 -- a plot must not lose the numbers
                    entry.setdefault("plot_errors", []).append(f"{fname}: {type(e).__name__}: {e}")
        elif st["status"] == "ok":
            entry.update(status="error", reason=f"the suite wrote no {rpath.name}")
        # PNGs a suite drew itself (bench_fit's, say)
        own = sorted(p.name for p in out.glob(f"{name}*.png") if p.name not in plots.get(name, []))
        plots.setdefault(name, []).extend(own)
        suites[name] = entry
    machine = next((m for m in machines.values() if m), {})
    report = {"size": size, "wall_s": wall_s, "machine": machine, "suites": suites, "measurements": all_m,
              "plots": plots, "plots_not_drawn": no_plots}
    (out / "report.json").write_text(json.dumps(report, indent=1, default=_json_default))
    (out / "report.md").write_text(markdown(report, out))
    return [out / "report.json", out / "report.md"] + [out / p for ps in plots.values() for p in ps]


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def markdown(report: dict, out: Path) -> str:
    L = [f"# jaxlight benchmarks ({report['size']} run, {report['wall_s'] / 60:.1f} min)", "",
         f"Device: {_machine_line(report['machine'])}.", "",
         "Times are medians of repeats after warm-up (min and max beside each in `report.json`), compile time "
         "measured apart; peak memory is the peak resident set of the process that measured (each suite runs in "
         "its own process; `bench_render` runs one per configuration).", "",
         "| suite | status | wall (s) | peak RSS (MiB) | measurements | note |", "|---|---|---:|---:|---:|---|"]
    if report.get("plots_not_drawn"):
        L[-2:-2] = [f"Plots not drawn: {report['plots_not_drawn']}.", ""]
    counts = {}
    for m in report["measurements"]:
        counts[m["suite"]] = counts.get(m["suite"], 0) + 1
    for name, st in report["suites"].items():
        wall = st.get("wall_s")
        peak = st.get("peak_rss_mib")
        note = (st.get("reason") or "").replace("|", "/")[:120]
        L.append(f"| {name} | {st['status']} | {'—' if wall is None else f'{wall:.0f}'} | "
                 f"{'—' if peak is None else f'{peak:.0f}'} | {counts.get(name, 0)} | {note} |")
    for name, st in report["suites"].items():
        if st["status"] != "ok":
            continue
        L += ["", f"## {SUITE_TITLES.get(name, name)} (`{st.get('module', name).replace('.', '/')}.py`)", ""]
        for p in report["plots"].get(name, []):
            L += [f"![{p}]({p})", ""]
        md = Path(out) / f"{name}.md"
        if md.exists():
            text = md.read_text().rstrip()
            # the suites' own headings go one level below this report's
            L.append("\n".join(("#" + line) if line.startswith("#") else line for line in text.splitlines()))
    errors = [(n, st) for n, st in report["suites"].items() if st["status"] == "error"]
    if errors:
        L += ["", "## Errors", ""]
        for n, st in errors:
            L.append(f"- **{n}**: {st.get('reason')}")
            tail = st.get("traceback") or st.get("stderr_tail")
            if tail:
                L += ["", "```", tail.strip()[-1500:], "```"]
    return "\n".join(L) + "\n"
