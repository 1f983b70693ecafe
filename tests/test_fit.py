"""The fit package's machinery: naming and bounding parameters, the problem's residuals and
masks, every solver, robust losses, many views, standard errors and degenerate set-ups.

References: the true parameters a target was rendered with (recovery), a float64 NumPy
linear regression (standard errors), central finite differences in float64 (the bounds
transforms). The Mesa-rendered recovery evidence is in ``tests/test_fit_mesa.py``. Scenes
are small (a 144-triangle sphere at 24x24) and share their compiled kernels.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fit
import jaxlight as jl
from fit.params import FitError, natural_jacobian
from fit.result import standard_errors
from jaxlight import mesh as jm
from jaxlight.scene import scene_from_dict

W = H = 24


def _scene(material=None, lights=None, viewport=(W, H), eye=(0.0, 0.0, 3.2), **extra):
    m = jm.sphere(1.0, 12, 7)
    d = {"viewport": list(viewport), "lighting": True,
         "mesh": {"positions": m.positions, "normals": m.normals, "triangles": m.triangles},
         "camera": {"eye": list(eye), "center": [0, 0, 0], "fovy": 45, "near": 1, "far": 10},
         "material": material or {},
         "lights": lights if lights is not None else [
             {"enabled": True, "position": [1.5, 1.5, 0.0, 1.0], "ambient": [0.2, 0.2, 0.2, 1.0]}]}
    d.update(extra)
    return scene_from_dict(d)


TRUE = {"diffuse": [0.55, 0.35, 0.25, 1.0], "specular": [0.5, 0.45, 0.4, 1.0], "shininess": 18.0}
NAMES = ["front.diffuse", "front.specular", "front.shininess"]


def _target(scene):
    return np.asarray(jl.render(scene))[..., :3]


def _check_recovered(result, tol):
    truth = {"front.diffuse": TRUE["diffuse"][:3], "front.specular": TRUE["specular"][:3],
             "front.shininess": TRUE["shininess"]}
    for k, v in truth.items():
        got = result.values[k]
        assert np.allclose(got, v, rtol=tol, atol=0), f"{k}: {got} vs {v}"


@pytest.fixture(scope="module")
def material_problem():
    target = _target(_scene(TRUE))
    start = _scene()
    spec = fit.free(start.state, NAMES)
    return fit.Problem([fit.View(start, target)], spec)


# --------------------------------------------------------------------------------- fit.free


def test_free_names_keep_and_kinds():
    s = _scene(lights=[{"enabled": True, "position": [1, 1, 1, 1]},
                       {"enabled": True, "position": [0, 0, 1, 0], "spot_cutoff": 45.0,
                        "diffuse": [1, 1, 1, 1]}]).state
    spec = fit.free(s, ["front.diffuse", "back.shininess", "lights[0].position", "lights[1].spot_direction",
                        "lights[1].spot_exponent", "lights[1].spot_cutoff", "lights[0].linear_attenuation",
                        "light_model.ambient", "material.emission", "lights[1].position", "current_color"])
    kinds = {p.name: (p.kind, p.raw_size) for p in spec.params}
    assert kinds["front.diffuse"] == ("colour", 3)
    assert kinds["back.shininess"] == ("scalar", 1)
    assert kinds["lights[0].position"] == ("point", 3)
    assert kinds["lights[1].position"] == ("direction", 2)  # w = 0: a direction
    assert kinds["lights[1].spot_direction"] == ("direction", 2)
    assert set(spec.keep) == {"front.diffuse", "back.shininess", "lights[0].position", "lights[1].spot_direction",
                              "lights[1].spot_exponent", "lights[1].spot_cutoff", "lights[0].linear_attenuation",
                              "light_model.ambient", "front.emission", "back.emission", "lights[1].position"}
    # a freed parameter keeps its term live at a value that would otherwise remove it
    f = jl.features_of(s, spec.keep)
    k0 = next(k for k in f.lights if k.index == 0)
    k1 = next(k for k in f.lights if k.index == 1)
    assert k0.attenuated and k1.spot_exponent
    assert not next(k for k in jl.features_of(s).lights if k.index == 0).attenuated
    # GL's default specular 0 and shininess 0 lie on their bounds: moved inside, and said so
    spec2 = fit.free(s, ["front.specular", "front.shininess"])
    assert np.allclose(spec2.init["front.specular"], 0.01) and np.isclose(spec2.init["front.shininess"], 1.28)
    assert len(spec2.notes) == 2 and "front.shininess" in spec2.notes[1]
    assert jl.features_of(s, spec2.keep).lights[0].specular


@pytest.mark.parametrize("names, kwargs, match", [
    (["front.difuse"], {}, r"unknown parameter 'front.difuse' \(did you mean 'front.diffuse'\?\)"),
    (["lights[9].diffuse"], {}, "light 9 does not exist"),
    (["lights[1].diffuse"], {}, r"lights\[1\] is disabled"),
    (["front.shininess"], {"init": {"front.shininess": 200.0}}, r"init\['front.shininess'\] = 200.0 is outside its bounds \[0, 128\]"),
    (["front.diffuse"], {"init": {"front.diffuse": [2, 0, 0]}}, "outside its bounds"),
    (["front.diffuse"], {"init": {"front.diffuse": [1, 0]}}, "allowed: 3 or 4 numbers"),
    (["front.diffuse"], {"init": {"front.specular": [1, 0, 0]}}, "not among the free parameters"),
    (["lights[0].spot_direction"], {"bounds": {"lights[0].spot_direction": (0, 1)}}, "takes no bounds"),
    (["lights[0].spot_cutoff"], {}, r"\[0, 90\]"),  # the state's 180 (no spot) is not a cone
    (["front.shininess"], {"bounds": {"front.shininess": (0, 500)}}, "exceeds what OpenGL allows"),
    (["front.diffuse", "material.diffuse"], {}, "overlaps"),
    (["lights[0].position"], {"init": {"lights[0].position": [0, 0, 1, 0]}}, "directional"),
    ([], {}, "no parameter named"),
])
def test_free_errors(names, kwargs, match):
    s = _scene(lights=[{"enabled": True, "position": [1, 1, 1, 1]}]).state
    with pytest.raises(FitError, match=match):
        fit.free(s, names, **kwargs)


def test_transforms_round_trip_and_match_finite_differences():
    s = _scene(lights=[{"enabled": True, "position": [1, 1, 1, 1], "spot_cutoff": 40.0,
                        "spot_direction": [0.2, -0.1, -1]}]).state
    names = ["front.diffuse", "front.shininess", "lights[0].diffuse", "lights[0].position",
             "lights[0].spot_direction", "lights[0].quadratic_attenuation"]
    spec = fit.free(s, names, bounds={"lights[0].position": (None, 5.0)},
                    init={"front.diffuse": [0.3, 0.6, 0.9], "lights[0].quadratic_attenuation": 0.3})
    u0 = spec.raw_init()
    with jax.enable_x64(True):
        back = jax.jit(spec.unpack)(jnp.asarray(u0))
        for p in spec.params:  # natural -> raw -> natural is the identity
            assert np.allclose(np.asarray(back[p.name]), spec.init[p.name], atol=1e-12), p.name
        T = natural_jacobian(spec, u0)

        @jax.jit
        def flat_(u):
            v = spec.unpack(u)
            return jnp.concatenate([jnp.atleast_1d(v[p.name]) for p in spec.params])

        def flat(u):
            return np.asarray(flat_(jnp.asarray(u)))

        h = 1e-6
        fd = np.stack([(flat(u0 + h * e) - flat(u0 - h * e)) / (2 * h) for e in np.eye(len(u0))], axis=1)
    assert np.allclose(T, fd, atol=1e-7), np.abs(T - fd).max()
    # the direction stays unit length wherever the raw values go
    d = spec.unpack(jnp.asarray(u0 + 3.0))["lights[0].spot_direction"]
    assert np.isclose(float(jnp.linalg.norm(d)), 1.0, atol=1e-6)


def test_apply_writes_only_the_free_leaves():
    s = _scene(material={"diffuse": [0.1, 0.2, 0.3, 0.5]}).state
    spec = fit.free(s, ["material.diffuse", "lights[0].position"])
    out = spec.apply(s, {"material.diffuse": jnp.asarray([0.7, 0.8, 0.9]),
                         "lights[0].position": jnp.asarray([1.0, 2.0, 3.0])})
    assert np.allclose(out.front.diffuse, [0.7, 0.8, 0.9, 0.5]) and np.allclose(out.back.diffuse, [0.7, 0.8, 0.9, 0.5])
    assert np.allclose(out.lights[0].position, [1, 2, 3, 1])  # w kept
    assert np.allclose(out.front.ambient, s.front.ambient)


# ------------------------------------------------------------------------------ View, Problem


@pytest.mark.slow
def test_view_errors():
    sc = _scene()
    with pytest.raises(FitError, match=r"target is 10x24 pixels but the scene's viewport is 24x24"):
        fit.View(sc, np.zeros((24, 10, 3)))
    with pytest.raises(FitError, match=r"mask has dtype"):
        fit.View(sc, np.zeros((24, 24, 3)), mask=np.ones((24, 24)))
    bad = np.zeros((24, 24, 3))
    bad[3, 4, 1] = np.nan
    with pytest.raises(FitError, match=r"1 pixels with NaN or infinite values inside the mask"):
        fit.View(sc, bad, name="photo")
    mask = np.ones((24, 24), bool)
    mask[3, 4] = False
    view = fit.View(sc, bad, mask=mask)  # a NaN outside the mask is fine ...
    problem = fit.Problem(view, fit.free(sc.state, ["front.diffuse"]))
    assert problem.num_residuals == 3 * (24 * 24 - 1)  # ... it is left out ...
    r = np.asarray(jax.jit(problem.residuals)(jnp.asarray(problem.u0), problem.args()))
    assert np.all(np.isfinite(r)) and np.abs(r).max() > 0  # ... and never reaches the residuals
    with pytest.raises(FitError, match="NaN"):
        fit.View(sc, np.full((24, 24, 3), np.nan))


@pytest.mark.slow
def test_saturated_pixels_are_left_out():
    sc = _scene()
    t = np.full((24, 24, 4), 0.5, np.float32)
    t[:2, :, 1] = 1.0
    t[..., 3] = 1.0  # alpha 1 is not saturation
    spec = fit.free(sc.state, ["front.diffuse"])
    p = fit.Problem(fit.View(sc, t), spec)
    assert p.num_residuals == 3 * (24 * 24 - 48)
    assert any("48 saturated" in n for n in p.notes)
    assert fit.Problem(fit.View(sc, t), spec, exclude_saturated=False).num_residuals == 3 * 24 * 24


@pytest.mark.slow
def test_all_pixels_saturated_ends_with_a_message_and_no_nan():
    """A photograph clipped white everywhere says only "at least 1": every pixel is left out
    and the fit ends at once with a message; kept in (exclude_saturated=False), the fit
    pushes the colour to its bound and every value stays finite."""
    sc = _scene()
    white = np.ones((24, 24, 3), np.float32)
    spec = fit.free(sc.state, ["front.diffuse"])
    problem = fit.Problem(fit.View(sc, white), spec)
    assert problem.num_residuals == 0 and any("saturated" in n for n in problem.notes)
    r = fit.solve(problem, progress=False)
    assert r.code == "no_residuals" and r.steps == 0
    assert np.all(np.isfinite(np.asarray(r.state.front.diffuse)))
    kept = fit.solve(fit.Problem(fit.View(sc, white), spec, exclude_saturated=False), max_steps=30, progress=False)
    assert np.all(np.isfinite(kept.values["front.diffuse"])) and not np.any(np.isnan(kept.stderr["front.diffuse"]))
    assert np.all(kept.values["front.diffuse"] > 0.8) and np.isfinite(kept.rmse)


def test_all_masked_ends_with_a_message_and_the_initial_state():
    sc = _scene()
    spec = fit.free(sc.state, ["front.diffuse"])
    r = fit.solve(fit.Problem(fit.View(sc, np.zeros((24, 24, 3)), mask=np.zeros((24, 24), bool)), spec),
                  progress=False)
    assert r.code == "no_residuals" and "no pixel" in r.message and r.steps == 0
    assert np.allclose(r.values["front.diffuse"], 0.8) and np.all(np.isinf(r.stderr["front.diffuse"]))
    assert np.all(np.isfinite(np.asarray(r.state.front.diffuse)))


# ---------------------------------------------------------------------- standard errors (NumPy)


def test_standard_errors_match_linear_regression():
    rng = np.random.default_rng(0)
    m, p = 200, 3
    J = rng.normal(size=(m, p))
    r = rng.normal(0, 0.1, m)  # residuals at the least-squares solution: orthogonal to J
    r -= J @ np.linalg.lstsq(J, r, rcond=None)[0]
    T = np.diag([2.0, 1.0, 0.5])  # natural = T raw
    se, warns = standard_errors(J, float(r @ r), m, T, [0, 1, 2], [0, 1, 2], ["a", "b", "c"])
    ref = np.sqrt(np.diag(T @ np.linalg.inv(J.T @ J) @ T.T) * (r @ r) / (m - p))
    assert not warns
    assert np.allclose([se["a"], se["b"], se["c"]], ref, rtol=1e-10)
    # a column of zeros (no effect) and two collinear columns: inf, never NaN, and named
    J2 = np.column_stack([J[:, 0], np.zeros(m), J[:, 2], 3 * J[:, 2]])
    se2, warns2 = standard_errors(J2, float(r @ r), m, np.eye(4), [0, 1, 2, 3], [0, 1, 2, 3], ["a", "b", "c", "d"])
    assert np.isfinite(se2["a"]) and all(np.isinf(se2[k]) for k in "bcd")
    assert any("b has no effect" in w for w in warns2) and any("c and d are not identifiable" in w for w in warns2)
    # a stays determined: its variance is the same for any generalised inverse of J^T J, so it
    # is the regression on a and one of the collinear pair (c) with m - 4 degrees of freedom
    X = np.column_stack([J[:, 0], J[:, 2]])
    ref_a = np.sqrt((r @ r) / (m - 4) * np.linalg.inv(X.T @ X)[0, 0])
    assert np.isclose(se2["a"], ref_a, rtol=1e-10), (se2["a"], ref_a)


# ------------------------------------------------------------------------------- the solvers


@pytest.fixture(scope="module")
def near_problem(material_problem):
    """The same problem started near the truth (undamped Gauss-Newton needs that)."""
    view = material_problem.views[0]
    init = {"front.diffuse": [0.6, 0.3, 0.3], "front.specular": [0.45, 0.5, 0.35], "front.shininess": 15.0}
    return fit.Problem([view], fit.free(view.scene.state, NAMES, init=init))


@pytest.mark.slow
@pytest.mark.parametrize("solver, kwargs, tol, near", [
    ("lm", {}, 1e-4, False),
    ("lm", {"linear_solver": "lsmr"}, 1e-4, False),
    ("gn", {}, 1e-4, True),
    ("dogleg", {}, 1e-4, True),
    ("bfgs", {}, 1e-3, True),
])
def test_solvers_recover_the_material(material_problem, near_problem, solver, kwargs, tol, near):
    problem = near_problem if near else material_problem
    r = fit.solve(problem, solver=solver, max_steps=200, progress=False, **kwargs)
    assert r.code in ("successful", "stalled"), r.message
    _check_recovered(r, tol)
    assert r.rmse < 1e-4 and r.steps == len(r.history) and r.compile_time > 0 and r.wall_time > 0
    losses = [h[1] for h in r.history]
    assert losses[-1] < 1e-3 * losses[0]


@pytest.mark.slow
def test_adam_decreases_the_loss_and_the_callback_stops_it(material_problem):
    seen = []
    r = fit.solve(material_problem, solver="adam", learning_rate=0.05, max_steps=300, progress=False,
                  callback=lambda step, loss, values: seen.append(loss) or step >= 150)
    assert r.code == "callback" and r.steps == 150 and len(r.history) == 150 and len(seen) == 150
    assert r.history[-1][1] < 0.1 * r.history[0][1]  # a first-order method: slow, but going down
    t = [h[0] for h in r.history]
    assert all(b >= a for a, b in zip(t, t[1:]))
    assert set(r.history[0][2]) == set(NAMES)


@pytest.mark.slow
def test_result_state_scenes_and_table(material_problem, tmp_path, capsys):
    r = fit.solve(material_problem, progress=True)
    err = capsys.readouterr().err
    assert "fit [lm]" in err and "loss=" in err  # the tqdm bar, with the loss
    assert np.allclose(np.asarray(r.state.front.diffuse)[:3], r.values["front.diffuse"])
    assert float(r.state.front.diffuse[3]) == 1.0
    path = tmp_path / "fitted.json"
    jl.save_scene(r.scenes[0], path)
    back = jl.load_scene(path)
    assert np.allclose(np.asarray(back.state.front.specular)[:3], r.values["front.specular"], rtol=1e-6)
    table = r.table()
    assert "front.shininess" in table and "stderr" in table and "rmse" in table
    assert r.psnr > 60 and np.isfinite(r.stderr["front.shininess"])


# ---------------------------------------------------------------------- degenerate set-ups


@pytest.mark.slow
def test_parameter_without_effect_warns_and_stays_finite():
    # light 0 has no specular colour: the material's specular cannot show
    lights = [{"enabled": True, "position": [1.5, 1.5, 0.0, 1.0], "specular": [0, 0, 0, 1]}]
    target = _target(_scene({"diffuse": [0.5, 0.4, 0.3, 1]}, lights))
    start = _scene(None, lights)
    spec = fit.free(start.state, ["front.diffuse", "front.specular"])
    r = fit.solve(fit.Problem(fit.View(start, target), spec), progress=False)
    assert np.all(np.isfinite(np.asarray(r.state.front.specular)))
    assert np.allclose(r.values["front.diffuse"], [0.5, 0.4, 0.3], rtol=1e-4), r.message
    assert np.all(np.isinf(r.stderr["front.specular"])) and np.all(np.isfinite(r.stderr["front.diffuse"]))
    assert any("front.specular has no effect" in w for w in r.warnings), r.warnings


@pytest.mark.slow
def test_ambient_and_emission_together_are_not_identifiable():
    # no light ambient: the material's ambient only meets the constant global ambient, so
    # a_cm * a_cs and e_cm move every pixel alike
    lights = [{"enabled": True, "position": [1.5, 1.5, 0.0, 1.0]}]
    target = _target(_scene({"emission": [0.1, 0.1, 0.1, 1]}, lights))
    start = _scene(None, lights)
    spec = fit.free(start.state, ["front.ambient", "front.emission", "front.diffuse"])
    r = fit.solve(fit.Problem(fit.View(start, target), spec), progress=False)
    assert any("front.ambient and front.emission are not identifiable" in w for w in r.warnings), r.warnings
    assert np.all(np.isinf(r.stderr["front.ambient"])) and np.all(np.isinf(r.stderr["front.emission"]))
    assert np.all(np.isfinite(r.stderr["front.diffuse"]))
    for k in ("ambient", "emission", "diffuse"):
        assert np.all(np.isfinite(np.asarray(getattr(r.state.front, k))))
    assert r.rmse < 1e-4  # the image is still reproduced


# -------------------------------------------------------------------------------- robust loss


def test_robust_weights_give_the_robust_objective():
    from fit.problem import _robust

    r = np.linspace(-0.3, 0.3, 121)
    d = 0.05
    huber = np.where(np.abs(r) <= d, 0.5 * r**2, d * np.abs(r) - 0.5 * d**2)
    cauchy = 0.5 * d**2 * np.log1p((r / d) ** 2)
    with jax.enable_x64(True):
        for loss, rho in (("huber", huber), ("cauchy", cauchy), ("l2", 0.5 * r**2)):
            rt = np.asarray(jax.jit(lambda x: _robust(x, loss, d))(jnp.asarray(r)))
            assert np.allclose(0.5 * rt**2, rho, rtol=1e-12, atol=1e-15), loss
            g = np.asarray(jax.jit(jax.vmap(jax.grad(lambda x: _robust(x, loss, d))))(jnp.asarray(r)))
            assert np.all(np.isfinite(g)) and np.all(g >= 0)  # monotone, finite at r = 0 too
        assert g[60] == 1.0 and r[60] == 0.0  # slope 1 at r = 0


@pytest.mark.slow
def test_cauchy_loss_ignores_outliers():
    clean = _target(_scene(TRUE))
    rng = np.random.default_rng(1)
    target = clean.copy()
    bad = rng.random(clean.shape[:2]) < 0.08
    target[bad] = rng.random((int(bad.sum()), 3)) * 0.9
    start = _scene()
    spec = fit.free(start.state, NAMES)
    r = fit.solve(fit.Problem(fit.View(start, target), spec, loss="cauchy", loss_scale=0.01), progress=False)
    assert r.code in ("successful", "stalled"), r.message
    _check_recovered(r, 2e-3)


# ----------------------------------------------------------------------------- many views


@pytest.mark.slow
def test_many_views_shared_material_per_view_light_and_gain():
    # two photographs from two cameras, each under its own light, with its own exposure
    lights_v = [[1.5, 1.5, 0.0, 1.0], [-1.5, 0.5, 0.5, 1.0]]
    gains = [1.0, 0.8]
    eyes = [(0.0, 0.0, 3.2), (1.0, 0.5, 3.0)]
    views = []
    for k, (pos, g, eye) in enumerate(zip(lights_v, gains, eyes)):
        light = [{"enabled": True, "position": pos, "ambient": [0.2, 0.2, 0.2, 1]}]
        target = g * _target(_scene(TRUE, light, eye=eye))
        start_light = [{"enabled": True, "position": list(np.asarray(pos) + [0.3, -0.2, 0.2, 0]),
                        "ambient": [0.2, 0.2, 0.2, 1]}]
        views.append(fit.View(_scene(None, start_light, eye=eye), target, name=f"v{k}"))
    spec = fit.free(views[0].scene.state, NAMES + ["lights[0].position"])
    p = fit.Problem(views, spec, per_view=["lights[0].position"], gain=True)
    assert len(p.groups) == 1 and p.groups[0].batched  # same shapes: one vmap
    r = fit.solve(p, progress=False, max_steps=300)
    assert r.code in ("successful", "stalled"), r.message
    _check_recovered(r, 1e-3)
    for k, (pos, g) in enumerate(zip(lights_v, gains)):
        assert np.allclose(r.values[f"v{k}:lights[0].position"], pos[:3], atol=2e-3), r.table()
        assert np.isclose(r.values[f"v{k}:gain"], g, rtol=1e-3)
        assert np.allclose(np.asarray(r.states[k].lights[0].position)[:3], pos[:3], atol=2e-3)
    assert len(r.scenes) == 2 and list(r.stderr) == p.names


@pytest.mark.slow
def test_views_of_different_shapes_are_summed():
    """A view with another viewport is evaluated on its own; the residual vector is the
    views' own residual vectors, concatenated."""
    views = [fit.View(_scene(), _target(_scene(TRUE)), name="a"),
             fit.View(_scene(viewport=(20, 24)), _target(_scene(TRUE, viewport=(20, 24))), name="b")]
    spec = fit.free(views[0].scene.state, NAMES)
    both = fit.Problem(views, spec)
    assert len(both.groups) == 2 and not any(g.batched for g in both.groups)
    u = jnp.asarray(both.u0)
    r = np.asarray(jax.jit(both.residuals)(u, both.args())) / both.scale
    alone = [fit.Problem([v], spec) for v in views]
    parts = [np.asarray(jax.jit(a.residuals)(u, a.args())) / a.scale for a in alone]
    # equal up to the float32 rounding of the two problems' different 1/sqrt(m) scales
    assert r.shape == (3 * 24 * (24 + 20),)
    assert np.allclose(r, np.concatenate(parts), rtol=1e-6, atol=1e-9)
    assert np.abs(r).max() > 0.01  # the start differs from the target: a real comparison


def test_solver_choice_and_matrix_free_above_the_threshold():
    import lineax as lx
    import optimistix as optx

    from fit.solver import MATRIX_FREE_ABOVE, LevenbergMarquardt, MarquardtTrustRegion, make_solver

    lm, ls = make_solver("lm", 1e-8, 1e-8, "auto", MATRIX_FREE_ABOVE, jnp.float32, 1e-2)
    assert isinstance(lm, LevenbergMarquardt) and ls and isinstance(lm.descent.linear_solver, lx.QR)
    assert isinstance(lm.descent, optx.DampedNewtonDescent) and isinstance(lm.search, MarquardtTrustRegion)
    lm, _ = make_solver("lm", 1e-8, 1e-8, "auto", MATRIX_FREE_ABOVE + 1, jnp.float32, 1e-2)
    assert isinstance(lm.descent.linear_solver, lx.LSMR)
    lm, _ = make_solver("lm", 1e-8, 1e-8, "normal_cg", 3, jnp.float32, 1e-2)
    assert isinstance(lm.descent.linear_solver, lx.Normal)
    adam, ls = make_solver("adam", 1e-8, 1e-8, "auto", 3, jnp.float32, 1e-2)
    assert isinstance(adam, optx.OptaxMinimiser) and not ls
    with pytest.raises(ValueError, match="solver = 'newton'; allowed"):
        make_solver("newton", 1e-8, 1e-8, "auto", 3, jnp.float32, 1e-2)
    with pytest.raises(ValueError, match="linear_solver = 'lu'; allowed"):
        make_solver("lm", 1e-8, 1e-8, "lu", 3, jnp.float32, 1e-2)


@pytest.mark.slow
@pytest.mark.parametrize("linear_solver", [None, "lsmr"])
def test_levenberg_marquardt_starts_its_damping_at_the_curvature_along_the_gradient(linear_solver):
    """r(y) = A y - b: after optimistix's first step (the evaluation of the start) the step
    size is 1 / lambda_0 with lambda_0 = tau |A g|^2 / |g|^2, g = A^T r (float64 NumPy), and
    the next iterate is the damped Newton step with that lambda; at the solution itself
    (g = 0) the step size stays optimistix's 1 and nothing is NaN."""
    import lineax as lx
    import optimistix as optx

    from fit.solver import LevenbergMarquardt

    rng = np.random.default_rng(3)
    A = rng.normal(size=(40, 3)) * np.array([0.02, 0.05, 0.03])  # small curvature, as in RMS units
    b = rng.normal(size=40) * 0.03
    y0 = np.array([0.3, -0.2, 0.5])
    Aj, bj = jnp.asarray(A, jnp.float32), jnp.asarray(b, jnp.float32)
    fn = lambda y, args: (Aj @ y - bj, None)  # noqa: E731
    ls = lx.LSMR(rtol=1e-7, atol=1e-7) if linear_solver == "lsmr" else lx.QR()
    for tau in (1.0, 0.1):
        solver = LevenbergMarquardt(1e-8, 1e-8, linear_solver=ls, tau=tau)
        y = jnp.asarray(y0, jnp.float32)
        state = solver.init(fn, y, None, {}, jax.ShapeDtypeStruct((40,), jnp.float32), None, frozenset())
        y1, state, _ = solver.step(fn, y, None, {}, state, frozenset())
        r = A @ y0 - b
        g = A.T @ r
        lam = tau * np.sum((A @ g) ** 2) / np.sum(g * g)
        assert np.isclose(float(state.search_state.step_size), 1 / lam, rtol=1e-4)
        expected = y0 - np.linalg.solve(A.T @ A + lam * np.eye(3), g)
        assert np.allclose(np.asarray(state.y_eval), expected, rtol=2e-3, atol=1e-6)
        # optimistix's own solver would take a much shorter first step (lambda = 1)
        own = optx.LevenbergMarquardt(1e-8, 1e-8, linear_solver=ls)
        st = own.init(fn, y, None, {}, jax.ShapeDtypeStruct((40,), jnp.float32), None, frozenset())
        _, st, _ = own.step(fn, y, None, {}, st, frozenset())
        assert np.linalg.norm(np.asarray(st.y_eval) - y0) < 0.5 * np.linalg.norm(expected - y0)
    y_star = np.linalg.lstsq(A, b, rcond=None)[0]
    fn0 = lambda y, args: (jnp.asarray(A) @ y - jnp.asarray(b), None)  # noqa: E731
    with jax.enable_x64(True):
        solver = LevenbergMarquardt(1e-8, 1e-8, linear_solver=ls)
        y = jnp.asarray(y_star, jnp.float64)
        state = solver.init(fn0, y, None, {}, jax.ShapeDtypeStruct((40,), jnp.float64), None, frozenset())
        _, state, _ = solver.step(fn0, y, None, {}, state, frozenset())
        # g = A^T r is zero up to rounding: where it is exactly zero the step size stays 1
        assert np.isfinite(float(state.search_state.step_size))
        assert np.all(np.isfinite(np.asarray(state.y_eval)))


def test_every_optimistix_result_code_and_message_through_its_public_api():
    """fit names optimistix's outcomes through optx.RESULTS's public attributes only: every
    outcome is named (a new one in a later optimistix fails here), each name's flags map
    back to it, in and out of jit, and a code fit has no message of its own for reports
    optimistix's first line."""
    import optimistix as optx

    from fit import solver

    assert len(solver._RESULTS) == len(optx.RESULTS)
    names = list(solver._RESULTS)
    flags = jax.jit(lambda i: jnp.stack([solver._result_flags(item) for item in solver._RESULTS.values()])[i])
    for i, name in enumerate(names):
        item = getattr(optx.RESULTS, name)
        assert solver._result_name(solver._result_flags(item)) == name
        assert solver._result_name(flags(i)) == name
        first = optx.RESULTS[item].split("\n")[0]
        assert solver._message(name) == solver.MESSAGES.get(name, first or name)
    assert solver._message("singular").startswith("A linear solver returned non-finite")
    assert solver._result_name(np.zeros(len(names), bool)) == "unknown_result"
    assert solver._message("unknown_result") == solver.MESSAGES["unknown_result"]
