"""The rendering benchmark's Markdown tables, scaling exponents and targets, from its results
(nothing here measures anything)."""

from __future__ import annotations

import math

from .sphere_scene import SOFT_WIDE_SIGMA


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
