"""Whole images against Mesa: jaxlight's hard render (float32) vs Mesa llvmpipe's framebuffer.

For every scene of ``tests/render_scenes.py``:

* coverage: Mesa's is measured robustly by drawing the scene twice, with two clear colours
  that differ in every channel (and have negative alpha, which no fragment here has); a
  pixel is covered when either image differs from its clear colour.  jaxlight's is ``rasterize_scene(...).face_id
  >= 0`` (and its image must hold the clear colour exactly everywhere else).  The two must
  agree on at least 99.9 % of the pixels, per scene and over all scenes together;
* colour: where both cover a pixel, max |jaxlight - Mesa| over RGBA <= 1e-4.

All Mesa images come from ONE ``render_images`` call (a module-scoped fixture: one
subprocess).  Run with ``-s`` to see the per-scene table.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.mesa_required import require_mesa
from tests.render_scenes import render_scenes, shared_plans

pytestmark = pytest.mark.mesa

COVERAGE_MIN = 0.999  # fraction of pixels where coverage agrees
COLOUR_TOL = 1e-4  # max abs RGBA difference where both cover
# Two clear colours that differ in every channel (Mesa never clamps the clear colour): a
# fragment can equal at most one of them, so "differs from the clear colour in either draw"
# is exactly Mesa's coverage. (No fragment here has a negative alpha anyway.)
CLEAR_A = (0.0625, -1.0, 0.5, -2.0)
CLEAR_B = (0.75, 0.125, -1.0, -3.0)

SCENES = render_scenes()
NAMES = [n for n, _ in SCENES]
# Scenes where jaxlight is known to differ from Mesa (bugs reported, not yet fixed): strict
# xfail, so the test turns red once the bug is fixed and the entry must go.
KNOWN_BUGS: dict[str, str] = {}


# ----------------------------------------------------------------------------- compile sharing
# jaxlight's hard rasterizer compiles once per (vertex count, triangle count, viewport,
# depth_test, RasterPlan) (culling and winding are traced, they do not recompile); its kernel
# is not kept in JAX's persistent compilation cache (eqx.error_if's host callback), so every
# distinct key costs 2-5 s in every process.  To keep this file fast, scenes are padded to
# shared mesh sizes, and each group of scenes with the same key is rasterized under ONE plan
# that holds all its members (a plan is only a capacity: the kernel raises if it is too
# small and never drops a face).  Padding appends vertices behind the camera (eye z = +10)
# and degenerate triangles on them: outside the view volume and of zero area, so OpenGL
# draws nothing for them.  Mesa and jaxlight draw the same padded scene, and a padding
# triangle in jaxlight's face_id fails the test.
SIZE_BUCKETS = (4096, 131072)


def _bucket(n: int) -> int:
    return next(b for b in SIZE_BUCKETS if b > n)


def _modelview(scene: dict) -> np.ndarray:
    from jaxlight.mesa import look_at

    if "camera" in scene:
        c = scene["camera"]
        return look_at(c.get("eye", (0, 0, 0)), c.get("center", (0, 0, -1)), c.get("up", (0, 1, 0)))
    return np.asarray(scene.get("modelview", np.eye(4)), np.float64)


def padded(scene: dict) -> dict:
    """The scene with its mesh padded to a size bucket (see above)."""
    m = scene["mesh"]
    P, T = np.asarray(m["positions"], np.float32), np.asarray(m["triangles"], np.int32)
    n, k = _bucket(max(len(P), len(T))), len(P)
    behind = np.linalg.solve(_modelview(scene), [0.0, 0.0, 10.0, 1.0])
    mesh = {
        "positions": np.concatenate([P, np.tile((behind / behind[3])[:P.shape[1]].astype(np.float32), (n - k, 1))]),
        "triangles": np.concatenate([T, np.full((n - len(T), 3), k, np.int32)]),
    }
    if "normals" in m:
        mesh["normals"] = np.concatenate([np.asarray(m["normals"], np.float32), np.tile(np.float32([0, 0, 1]), (n - k, 1))])
    if "colors" in m:
        mesh["colors"] = np.concatenate([np.asarray(m["colors"], np.float32), np.tile(np.float32([0, 0, 0, 1]), (n - k, 1))])
    return {**scene, "mesh": mesh}


def _jaxlight_all(scenes: list[dict]):
    """([(image float32 (H, W, 4), face_id (H, W))], number of rasterizer kernels)."""
    from jaxlight.pipeline import rasterize_scene, render

    planned, n_plans = shared_plans(scenes)
    out = []
    for sc, plan in planned:
        frags = rasterize_scene(sc, "hard", plan=plan)
        img = np.asarray(render(sc, "hard", fragments=frags))
        assert img.dtype == np.float32, f"expected a float32 render, got {img.dtype} (is jax_enable_x64 on?)"
        out.append((img, np.asarray(frags.face_id)))
    return out, n_plans


@pytest.fixture(scope="module")
def results():
    require_mesa()
    from jaxlight.mesa import render_images

    scenes = [padded(s) for _, s in SCENES]
    t0 = time.perf_counter()
    variants = []
    for s in scenes:
        variants += [{**s, "clear_color": list(CLEAR_A)}, {**s, "clear_color": list(CLEAR_B)}]
    mesa = render_images(variants)
    t_mesa = time.perf_counter() - t0

    t1 = time.perf_counter()
    jax_out, n_kernels = _jaxlight_all(scenes)
    t_jax = time.perf_counter() - t1

    out = {}
    for k, ((name, scene), (j_img, face_id)) in enumerate(zip(SCENES, jax_out)):
        a, b = mesa[2 * k], mesa[2 * k + 1]
        m_cov = np.any(a != np.asarray(CLEAR_A), axis=-1) | np.any(b != np.asarray(CLEAR_B), axis=-1)
        j_cov = face_id >= 0
        both = m_cov & j_cov
        err = np.abs(j_img.astype(np.float64) - a).max(axis=-1)[both] if both.any() else np.zeros(0)
        clear = np.asarray(scene.get("clear_color", (0, 0, 0, 0)), np.float32)
        out[name] = {
            "pixels": m_cov.size,
            "agree": int(np.sum(m_cov == j_cov)),
            "mesa_only": int(np.sum(m_cov & ~j_cov)),
            "jax_only": int(np.sum(j_cov & ~m_cov)),
            "covered": int(m_cov.sum()),
            "both": int(both.sum()),
            "max_err": float(err.max()) if err.size else 0.0,
            "mean_err": float(err.mean()) if err.size else 0.0,
            # Mesa's two draws agree where covered (same fragments, only the clear differs)
            "mesa_stable": bool(np.array_equal(a[m_cov], b[m_cov])),
            # jaxlight: exactly the clear colour where no face covers a pixel
            "jax_clear_ok": bool(np.array_equal(j_img[~j_cov], np.broadcast_to(clear, j_img[~j_cov].shape))),
            "padding_drawn": int(np.sum(face_id >= len(scene["mesh"]["triangles"]))),
            "worst_pixel": tuple(int(v) for v in np.argwhere(both)[np.argmax(err)]) if err.size else None,
        }
    _print_table(out, t_mesa, t_jax, n_kernels)
    return out


def _print_table(out, t_mesa, t_jax, n_kernels):
    lines = ["", f"{'scene':40s} {'pixels':>6s} {'cov%':>6s} {'agree%':>8s} {'m-only':>6s} {'j-only':>6s} "
             f"{'max err':>9s} {'mean err':>9s}"]
    for name, r in out.items():
        lines.append(
            f"{name + (' *' if name in KNOWN_BUGS else ''):40s} {r['pixels']:6d} {100 * r['covered'] / r['pixels']:6.1f} {100 * r['agree'] / r['pixels']:8.3f} "
            f"{r['mesa_only']:6d} {r['jax_only']:6d} {r['max_err']:9.2e} {r['mean_err']:9.2e}")
    out = {n: r for n, r in out.items() if n not in KNOWN_BUGS}
    px = sum(r["pixels"] for r in out.values())
    agree = sum(r["agree"] for r in out.values())
    both = sum(r["both"] for r in out.values())
    mean = sum(r["mean_err"] * r["both"] for r in out.values()) / max(both, 1)
    lines.append(f"{'ALL (' + str(len(out)) + ' scenes)':40s} {px:6d} {'':6s} {100 * agree / px:8.3f} "
                 f"{sum(r['mesa_only'] for r in out.values()):6d} {sum(r['jax_only'] for r in out.values()):6d} "
                 f"{max(r['max_err'] for r in out.values()):9.2e} {mean:9.2e}")
    if KNOWN_BUGS:
        lines.append("* known jaxlight bug (xfail, not in ALL): " + "; ".join(KNOWN_BUGS))
    lines.append(f"Mesa: {t_mesa:.1f} s ({2 * len(out)} draws, one subprocess); jaxlight: {t_jax:.1f} s "
                 f"({n_kernels} rasterizer compilations)")
    print("\n".join(lines))


@pytest.mark.slow
@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_BUGS[n])) if n in KNOWN_BUGS else n
    for n in NAMES])
def test_scene_matches_mesa(results, name):
    r = results[name]
    assert r["mesa_stable"], "Mesa drew different fragments under the two clear colours"
    assert r["padding_drawn"] == 0, "jaxlight drew a degenerate padding triangle behind the camera"
    assert r["jax_clear_ok"], "jaxlight's image is not the clear colour where no face covers a pixel"
    frac = r["agree"] / r["pixels"]
    assert frac >= COVERAGE_MIN, (
        f"coverage agrees on {100 * frac:.3f}% of pixels (< {100 * COVERAGE_MIN}%): "
        f"{r['mesa_only']} covered only by Mesa, {r['jax_only']} only by jaxlight")
    assert r["max_err"] <= COLOUR_TOL, (
        f"max colour error {r['max_err']:.3g} > {COLOUR_TOL} at pixel (row, col) {r['worst_pixel']}")


@pytest.mark.slow
def test_aggregate_matches_mesa(results):
    results = {n: r for n, r in results.items() if n not in KNOWN_BUGS}
    px = sum(r["pixels"] for r in results.values())
    agree = sum(r["agree"] for r in results.values())
    assert agree / px >= COVERAGE_MIN, f"aggregate coverage agreement {100 * agree / px:.4f}%"
    worst = max(results.items(), key=lambda kv: kv[1]["max_err"])
    assert worst[1]["max_err"] <= COLOUR_TOL, f"worst colour error {worst[1]['max_err']:.3g} in {worst[0]}"
    # The scenes really draw something: all but the two FRONT_AND_BACK-culled ones cover >= 5 %.
    assert sum(r["covered"] > 0.05 * r["pixels"] for r in results.values()) >= len(results) - 2
    assert len(results) >= 20
