"""The capture solver's linear algebra, on a small capture (a 42-vertex sphere, 2 views of
24x24): the colour Jacobian recovered from K JVPs by the colouring equals ``jax.jacfwd``'s
dense one; the normal matrix equals ``J^T J``; the CG step equals a float64 NumPy
least-squares solve; unseen vertices keep their start value with every residual, step and
gradient finite; the visibility counts equal a direct count; Huber resists outliers; and
views sharded over two devices give the single-device residuals and colours.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlight
from fit.capture import CaptureProblem, Photo
from fit.capture.albedo import solve_colours
from fit.capture.colouring import neighbour_table, vertex_colouring
from fit.capture.engine import Engine
from fit.capture.linear import assemble
from fit.capture.stats import visibility
from fit.capture.synthetic import albedo_pattern, icosphere, lit_scene, orbit_views, torus
from fit.views import Intrinsics, ViewSpec, gl_cameras
from jaxlight.reference.supersample import supersample

ROOT = pathlib.Path(__file__).resolve().parent.parent
W = H = 24


def small_problem(subdivisions=1, n_views=2, free=("mesh.colors",), shading="PER_VERTEX", outliers=0, seed=0,
                  light=(2.5, 2.0, 2.2), per_pixel=False, samples=2, widths=None):
    P, N, T = icosphere(subdivisions)
    A = albedo_pattern(P)
    lit = lit_scene(light)
    views = orbit_views(n_views, W, H, distance=3.4, fovy=40.0, seed=seed)
    photos, specs = [], []
    rng = np.random.default_rng(seed)
    for k, (view, fx, fy, cx, cy) in enumerate(views):
        w = W if widths is None else widths[k]
        cx += (w - W) / 2
        img = supersample(lit, P, N, T, A, view, fx, fy, cx, cy, w, H, samples=samples, per_pixel=per_pixel)
        rgb = img[..., :3].copy()
        if outliers:
            idx = rng.choice(np.flatnonzero(img[..., 3].ravel() > 0.99), outliers, replace=False)
            rgb.reshape(-1, 3)[idx] = 1.0 - 1e-3  # specular-like spikes (not saturated codes)
        photos.append(Photo(rgb.astype(np.float32), img[..., 3].astype(np.float32), f"v{k}", ""))
        specs.append(ViewSpec(f"v{k}", "", view, Intrinsics(fx, fy, cx, cy, w, H), f"v{k}"))
    d = {**lit, "shading": shading, "mesh": {"positions": P, "normals": N, "triangles": T,
                                             "colors": np.c_[np.full((len(P), 3), 0.5), np.ones(len(P))]}}
    scene = jaxlight.scene_from_dict(d)
    prob = CaptureProblem(scene, gl_cameras(specs, P), photos, list(free))
    return prob, A


@pytest.fixture(scope="module")
def problem():
    return small_problem()


def _dense_jacobian(prob):
    """Residuals' Jacobian w.r.t. the colours by jax.jacfwd: (rows, 3, N, 3)."""
    g = prob.groups[0]

    def r(c):
        return prob.chunk_residuals(c, jnp.zeros(0), g.chunks[0], g.width, g.height).reshape(-1, 3)

    c0 = jnp.asarray(prob.colours0, jnp.float32)
    return np.asarray(jax.jit(jax.jacfwd(r))(c0), np.float64)


def test_colouring_is_proper():
    for P, N, T in (icosphere(3), torus()):
        col = vertex_colouring(T, len(P))
        assert np.all(col[T[:, 0]] != col[T[:, 1]]) and np.all(col[T[:, 1]] != col[T[:, 2]])
        assert np.all(col[T[:, 0]] != col[T[:, 2]])
        assert col.max() + 1 <= 8


@pytest.mark.slow
def test_compressed_jacobian_equals_jacfwd(problem):
    prob, _ = problem
    eng = Engine(prob)
    lin = eng.linearize(prob.colours0, prob.u0)
    dense = _dense_jacobian(prob)  # (R, 3, N, 3)
    rebuilt = np.zeros_like(dense)
    Wt, vid = np.asarray(lin.J.weights, np.float64), np.asarray(lin.J.vertices)
    rows = np.arange(len(vid))
    for k in range(3):
        for c in range(3):
            np.add.at(rebuilt, (rows, c, vid[:, k], c), Wt[:, k, c])
    assert np.abs(dense).max() > 0.1
    np.testing.assert_allclose(rebuilt, dense, atol=1e-6)
    # channels do not mix, and each row has at most its triangle's three vertices
    assert np.all(dense[:, 0, :, 1] == 0) and np.all(dense[:, 2, :, 0] == 0)


@pytest.mark.slow
def test_normal_matrix_and_cg_equal_numpy_least_squares(problem):
    prob, A = problem
    eng = Engine(prob, rtol=1e-7)
    lin = eng.linearize(prob.colours0, prob.u0)
    dense = _dense_jacobian(prob)
    table = neighbour_table(np.asarray(prob.triangles), prob.num_vertices)
    h = jnp.ones_like(lin.r)
    M = assemble(lin.J, h, lin.slots, jnp.asarray(table))
    r = np.asarray(lin.r, np.float64)
    for c in range(3):
        Jc = dense[:, c, :, c]
        JtJ = Jc.T @ Jc
        got = np.zeros_like(JtJ)
        vals = np.asarray(M.values, np.float64)[:, :, c]
        for v in range(prob.num_vertices):
            for s, b in enumerate(table[v]):
                if s == 0 or b != v:
                    got[v, b] += vals[v, s]
        np.testing.assert_allclose(got, JtJ, rtol=1e-5, atol=1e-6)  # float32 sums against float64
    steps = {}
    for op in ("normal", "jacobian"):
        dc, n, ok, _, _ = jax.device_get(Engine(prob, rtol=1e-7, operator=op).colour_step(lin))
        assert ok and 0 < n < 500
        steps[op] = np.asarray(dc, np.float64)
    np.testing.assert_allclose(steps["normal"], steps["jacobian"], atol=2e-4)
    for c in range(3):  # the minimum-norm least-squares step of the seen vertices
        Jc = dense[:, c, :, c]
        seen = np.abs(Jc).sum(0) > 0
        x, *_ = np.linalg.lstsq(Jc[:, seen], -r[:, c], rcond=None)
        np.testing.assert_allclose(steps["normal"][seen, c], x, atol=2e-3 * max(1, np.abs(x).max()))
        assert np.all(steps["normal"][~seen, c] == 0)


@pytest.mark.slow
def test_unseen_vertices_keep_start_and_everything_is_finite(problem):
    prob, A = problem
    eng = Engine(prob)
    sol = solve_colours(eng, prob.u0, prob.colours0)
    pixels, views = visibility(prob.corners, prob.weights, prob.num_vertices)
    unseen = pixels == 0
    assert unseen.sum() >= 1 and (~unseen).sum() >= 20  # two views leave part of the sphere unseen
    np.testing.assert_array_equal(sol.colours[unseen], prob.colours0[unseen])
    assert np.all(np.isfinite(sol.colours)) and np.all(np.isfinite(np.asarray(sol.lin.r)))
    g = prob.groups[0]

    def loss(c):
        r = prob.chunk_residuals(c, jnp.zeros(0), g.chunks[0], g.width, g.height)
        return 0.5 * jnp.sum(r * r)

    grad = np.asarray(jax.grad(loss)(jnp.asarray(prob.colours0, jnp.float32)))
    assert np.all(np.isfinite(grad)) and np.all(grad[unseen] == 0) and np.abs(grad).max() > 0
    # visibility counts against a direct count over the pixels of every view
    direct = np.zeros(prob.num_vertices, int)
    for k, fr in enumerate(prob.fragments):
        f = np.asarray(fr.face_id)
        for t in f[(f >= 0) & (prob.weights[k] > 0)]:
            direct[np.asarray(prob.triangles)[t]] += 1
    np.testing.assert_array_equal(pixels, direct)
    assert views.max() <= 2


def test_pixel_centre_photos_give_the_albedo_exactly():
    """Noise-free Gouraud photos sampled at the pixel centres by the NumPy rasterizer: the
    same image formation as the fit's model, through entirely separate code (cameras,
    rasterization, perspective-correct interpolation, lighting), so the albedo of every seen
    vertex comes back to float32 precision."""
    prob, A = small_problem(samples=1)
    sol = solve_colours(Engine(prob), prob.u0, prob.colours0)
    pixels, _ = visibility(prob.corners, prob.weights, prob.num_vertices)
    seen = pixels >= 3
    err = np.abs(sol.colours[seen] - A[seen])
    assert err.max() < 2e-3, err.max()


@pytest.mark.slow
def test_views_of_different_sizes():
    """Views of two sizes: two programs, one problem; pixel-centre photos give the albedo."""
    prob, A = small_problem(n_views=3, samples=1, widths=[24, 32, 24])
    assert sorted((g.width, len(g.views)) for g in prob.groups) == [(24, 2), (32, 1)]
    sol = solve_colours(Engine(prob), prob.u0, prob.colours0)
    pixels, views = visibility(prob.corners, prob.weights, prob.num_vertices)
    seen = pixels >= 3
    assert np.abs(sol.colours[seen] - A[seen]).max() < 2e-3 and views.max() >= 2


def test_huber_resists_outliers():
    prob, A = small_problem(outliers=25, seed=1)
    pixels, _ = visibility(prob.corners, prob.weights, prob.num_vertices)
    well = pixels >= 6
    errs = {}
    for loss in ("l2", "huber"):
        sol = solve_colours(Engine(prob, loss=loss, loss_scale=0.02), prob.u0, prob.colours0)
        errs[loss] = np.sqrt(np.mean((sol.colours[well] - A[well]) ** 2))
    assert errs["huber"] < 0.7 * errs["l2"], errs


SHARDED = textwrap.dedent(r"""
    import json
    import numpy as np
    import tests.conftest  # the persistent compilation cache
    import jax
    from tests.test_capture_linear import small_problem
    from fit.capture import CaptureProblem
    from fit.capture.engine import Engine
    from fit.capture.albedo import solve_colours

    assert len(jax.devices()) == 2, jax.devices()
    out = {}
    for name, devices in (("one", jax.devices()[:1]), ("two", jax.devices())):
        prob, A = small_problem(n_views=3)
        prob = CaptureProblem(prob.scene, prob.cameras, prob.photos, ["mesh.colors"], devices=devices)
        eng = Engine(prob)
        lin = eng.linearize(prob.colours0, prob.u0)
        data = prob.groups[0].chunks[0]
        sol = solve_colours(eng, prob.u0, prob.colours0)
        out[name] = {"chunk": prob.groups[0].chunk, "data_devices": len(data[3].sharding.device_set),
                     "r_devices": len(lin.r.sharding.device_set), "r": np.asarray(lin.r).tolist(),
                     "colours": sol.colours.tolist()}
    print("RESULT " + json.dumps(out))
""")


@pytest.mark.slow
def test_sharded_views_match_single_device():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-c", SHARDED], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=600)
    line = next((x for x in proc.stdout.splitlines() if x.startswith("RESULT ")), None)
    assert proc.returncode == 0 and line, proc.stderr[-4000:]
    out = json.loads(line[len("RESULT "):])
    assert out["one"]["chunk"] == 3 and out["two"]["chunk"] == 4  # 3 views padded to whole chunks of 2 devices
    assert out["one"]["data_devices"] == 1 and out["two"]["data_devices"] == 2
    r1, r2 = np.asarray(out["one"]["r"]), np.asarray(out["two"]["r"])
    n = len(r1)
    np.testing.assert_allclose(r2[:n], r1, atol=1e-6)
    assert np.all(r2[n:] == 0)  # the padding view has weight 0
    np.testing.assert_allclose(out["two"]["colours"], out["one"]["colours"], atol=1e-4)


def test_inverse_diagonal_dense_and_sparse_paths_agree(monkeypatch):
    """diag(A^-1) of the per-channel normal matrix: Cholesky (dense), sparse LU (large
    meshes) and numpy's inverse agree; a direction no photo determines gives inf."""
    import scipy.sparse

    from fit.capture import stats

    rng = np.random.default_rng(0)
    n = 300
    B = scipy.sparse.random(900, n, density=0.02, random_state=1) + scipy.sparse.eye(900, n)
    A = (B.T @ B).tocsc()
    want = np.diag(np.linalg.inv(A.toarray()))
    dense = stats._inverse_diagonal(A)
    monkeypatch.setattr(stats, "DENSE_LIMIT", 10)
    sparse = stats._inverse_diagonal(A)
    np.testing.assert_allclose(dense, want, rtol=1e-8)
    np.testing.assert_allclose(sparse, want, rtol=1e-8)
    monkeypatch.setattr(stats, "DENSE_LIMIT", 4000)
    v = rng.normal(size=n)
    S = A.toarray() + 1e3 * np.outer(v, v)  # well determined ...
    S[:2, :2] = [[1.0, 1.0], [1.0, 1.0]]  # ... except vertices 0 and 1 together
    S[:2, 2:] = S[2:, :2] = 0.0
    out = stats._inverse_diagonal(scipy.sparse.csc_matrix(S))
    assert np.all(np.isinf(out[:2])) and np.all(np.isfinite(out[2:]))
