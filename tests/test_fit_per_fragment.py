"""A spot cutoff that per-vertex shading cannot recover from an image and per-fragment can.

A floor of 4 x 4 quads (32 triangles) under a world-fixed spot light. The target is the
exact per-fragment image (GL's step at the cone edge, evaluated per pixel) for a cutoff
``θ*`` chosen in the middle of the widest gap between the floor vertices' angles from the
spot axis, so no vertex lies within 2 % of it.

* Per vertex (Gouraud), the image depends on the cutoff only through the vertices' inside/
  outside tests: it is *bit for bit the same* for every cutoff within ±2 % of ``θ*`` — no
  method can recover the cutoff from it to 1e-2 — and its gradient with respect to the
  cutoff is exactly 0, so Levenberg-Marquardt started at 1.2 ``θ*`` does not move it.
* Per fragment with ``spot_antialias=True`` (the cone edge box-filtered over one pixel, so
  the image is differentiable in the cutoff; ``jaxlight.per_fragment``), Levenberg-Marquardt
  from the same start recovers ``θ*`` (and the spot exponent, freed too) within 1e-2
  relative.

The first tests run optimistix's Levenberg-Marquardt on the image residuals directly; the
last does the same through the ``fit`` package (``fit.Problem(..., spot_antialias=True)``).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

from jaxlight import mesh as jm
from jaxlight.features import features_of
from jaxlight.pipeline import rasterize_scene, render
from jaxlight.scene import scene_from_dict
from jaxlight.mesa import look_at

W = H = 64
EYE, CENTER = (0.0, -2.2, 3.4), (0.0, 0.1, 0.0)
LIGHT_POS = np.array([0.25, 0.15, 2.2])
LIGHT_AIM = np.array([-0.05, 0.05, 0.0])
EXPONENT = 2.0
KEEP = ("lights[0].spot_cutoff", "lights[0].spot_exponent")


def floor():
    return jm.plane(3.0, 3.0, 4, 4)


def true_cutoff():
    """The middle of the widest gap between the floor vertices' angles from the spot axis
    (degrees) in [12, 40]: a cutoff there has no vertex within 2 % of it."""
    p = np.asarray(floor().positions, np.float64)
    axis = (LIGHT_AIM - LIGHT_POS) / np.linalg.norm(LIGHT_AIM - LIGHT_POS)
    v = p - LIGHT_POS
    angles = np.sort(np.degrees(np.arccos(v @ axis / np.linalg.norm(v, axis=1))))
    angles = angles[(angles > 12) & (angles < 40)]
    k = int(np.argmax(np.diff(angles)))
    lo, hi = angles[k], angles[k + 1]
    theta = 0.5 * (lo + hi)
    assert lo < theta * 0.98 and hi > theta * 1.02, (lo, theta, hi)
    return float(theta)


def scene(shading, cutoff, exponent=EXPONENT):
    m = floor()
    view = look_at(EYE, CENTER, (0, 0, 1))
    d = {
        "viewport": [W, H], "camera": {"eye": list(EYE), "center": list(CENTER), "up": [0, 0, 1], "fovy": 50.0},
        "light_modelview": view.tolist(),
        "mesh": {"positions": np.asarray(m.positions, np.float32), "normals": np.asarray(m.normals, np.float32),
                 "triangles": np.asarray(m.triangles, np.int32)},
        "lighting": True, "shading": shading,
        "lights": [{"enabled": True, "position": [*LIGHT_POS, 1.0], "spot_direction": list(LIGHT_AIM - LIGHT_POS),
                    "spot_cutoff": cutoff, "spot_exponent": exponent, "diffuse": [1.0, 0.9, 0.8, 1.0],
                    "specular": [0.0, 0.0, 0.0, 1.0]}],
        "material": {"diffuse": [0.8, 0.8, 0.8, 1.0], "ambient": [0.2, 0.2, 0.2, 1.0]},
        "light_model": {"ambient": [0.1, 0.1, 0.1, 1.0]},
    }
    return scene_from_dict(d)


@pytest.fixture(scope="module")
def setup():
    theta = true_cutoff()
    target_scene = scene("PER_FRAGMENT", theta)
    frags = rasterize_scene(target_scene)
    target = render(target_scene, fragments=frags)  # exact cone: GL's step per pixel
    return theta, frags, np.asarray(target)


def _with(sc, y):
    return eqx.tree_at(lambda s: (s.state.lights[0].spot_cutoff, s.state.lights[0].spot_exponent), sc,
                       (y[0], y[1]))


def _fit(sc, frags, target, y0, gradient=False, **render_kw):
    features = features_of(sc.state, KEEP)
    target = jnp.asarray(target[..., :3])

    def residuals(y, _):
        return (render(_with(sc, y), fragments=frags, features=features, **render_kw)[..., :3] - target).reshape(-1)

    sol = optx.least_squares(residuals, optx.LevenbergMarquardt(rtol=1e-7, atol=1e-7), jnp.asarray(y0),
                             max_steps=100, throw=False)
    g = jax.jacfwd(lambda y: 0.5 * jnp.sum(residuals(y, None) ** 2))(jnp.asarray(y0)) if gradient else None
    return np.asarray(sol.value), g, int(sol.stats["num_steps"])


@pytest.mark.slow
def test_per_vertex_image_does_not_determine_the_cutoff(setup):
    theta, frags, _ = setup
    images = [np.asarray(render(scene("PER_VERTEX", theta * f), fragments=frags)) for f in (0.98, 1.0, 1.02)]
    for img in images[1:]:
        np.testing.assert_array_equal(img, images[0])
    fragment_images = [np.asarray(render(scene("PER_FRAGMENT", theta * f), fragments=frags)) for f in (0.98, 1.02)]
    assert np.abs(fragment_images[0] - fragment_images[1]).max() > 0.1  # per fragment it does


@pytest.mark.slow
def test_per_vertex_fit_cannot_recover_the_cutoff(setup):
    theta, frags, target = setup
    y0 = [1.2 * theta, 1.0]
    y, g, _ = _fit(scene("PER_VERTEX", theta), frags, target, y0, gradient=True)
    assert g[0] == 0.0  # no information about the cutoff in the Gouraud image's gradient
    assert abs(y[0] - theta) / theta > 0.1, (y, theta)


@pytest.mark.slow
def test_per_fragment_fit_recovers_the_cutoff(setup):
    theta, frags, target = setup
    y0 = [1.2 * theta, 1.0]
    y, _, steps = _fit(scene("PER_FRAGMENT", theta), frags, target, y0, spot_antialias=True)
    assert abs(y[0] - theta) / theta < 1e-2, (y, theta, steps)
    assert abs(y[1] - EXPONENT) / EXPONENT < 5e-2, (y, steps)


@pytest.mark.slow
def test_fit_package_recovers_the_cutoff_per_fragment(setup):
    """The same recovery through the ``fit`` package: ``Problem(spot_antialias=True)``."""
    import fit

    theta, _, target = setup
    start = scene("PER_FRAGMENT", 1.2 * theta, exponent=1.0)
    spec = fit.free(start.state, list(KEEP))
    problem = fit.Problem(fit.View(start, target), spec, spot_antialias=True)
    result = fit.solve(problem, max_steps=100, progress=False)
    cutoff, exponent = (float(np.ravel(result.values[k])[0]) for k in KEEP)
    assert abs(cutoff - theta) / theta < 1e-2, (cutoff, theta, result.message)
    assert abs(exponent - EXPONENT) / EXPONENT < 5e-2, (exponent, result.message)
    assert np.isfinite(result.stderr[KEEP[0]]).all()
    with pytest.raises(fit.FitError, match="spot_antialias"):
        fit.Problem(fit.View(scene("PER_VERTEX", theta), target), spec, spot_antialias=True)
