"""Recovery of materials and lights from images that **Mesa** drew (the OSMesa harness).

Every target is rendered by Mesa llvmpipe's fixed-function pipeline from a scene dict
(``jaxlight.mesa.render_images``, one subprocess for all of them); jaxlight only fits.
Each fit starts from the GL default material (or, for a light, from a wrong light) and must
recover the true values:

* float targets (Mesa's RGBA32F framebuffer): every parameter within 1e-3 relative
  (shininess and spot exponent within 1e-2 relative), per component;
* 8-bit sRGB PNG targets with noise (Gaussian, sigma 0.01 linear, added to Mesa's image,
  written with ``jaxlight.io.write_image(..., srgb=True)``: sRGB encoded and quantised to 8
  bits as glReadPixels would, read back and decoded with ``fit.load_target``): every true
  value within 3 reported standard errors.

Mask: pixels that both Mesa and jaxlight cover, eroded by one pixel (4-neighbourhood), so a
pixel whose coverage could differ at the silhouette never counts. A UV sphere of 400
triangles at 48x48, one camera and one mesh for every fit (the rasterizer compiles once).
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.mesa_required import require_mesa

pytestmark = pytest.mark.mesa

W = H = 48
REL = 1e-3
REL_EXPONENT = 1e-2
NOISE = 0.01


def _mesh():
    from jaxlight import mesh as jm

    m = jm.sphere(1.0, 20, 11)
    return {"positions": m.positions, "normals": m.normals, "triangles": m.triangles}


def _scene(material: dict, lights: list[dict], mesh: dict) -> dict:
    return {"viewport": [W, H], "lighting": True, "mesh": mesh,
            "camera": {"eye": [0, 0, 3.2], "center": [0, 0, 0], "up": [0, 1, 0], "fovy": 45, "near": 1, "far": 10},
            "material": material, "lights": lights}


# Lights are given in eye space (light_modelview = identity); the sphere's centre is at eye z = -3.2.
KEY = {"enabled": True, "position": [1.5, 1.5, 0.0, 1.0], "ambient": [0.25, 0.25, 0.25, 1.0],
       "quadratic_attenuation": 0.05}
FILL = {"enabled": True, "position": [-1.0, 0.3, 1.0, 0.0], "diffuse": [0.3, 0.3, 0.35, 1.0],
        "specular": [0.0, 0.0, 0.0, 1.0]}
SHINY = {"diffuse": [0.5, 0.45, 0.4, 1.0], "specular": [0.5, 0.5, 0.5, 1.0], "shininess": 20.0}

CASES = {
    # name: (true scene, start scene (material, lights), free names, true values)
    "material": (
        ({"diffuse": [0.55, 0.35, 0.25, 1], "ambient": [0.3, 0.2, 0.1, 1], "specular": [0.6, 0.5, 0.4, 1],
          "shininess": 24.0}, [KEY, FILL]),
        ({}, [KEY, FILL]),
        ["front.diffuse", "front.ambient", "front.specular", "front.shininess"],
    ),
    "emission": (
        ({"diffuse": [0.4, 0.5, 0.3, 1], "emission": [0.15, 0.05, 0.2, 1]}, [KEY, FILL]),
        ({}, [KEY, FILL]),
        ["front.diffuse", "front.emission"],
    ),
    "point_light": (
        (SHINY, [{"enabled": True, "position": [1.2, 0.9, -1.2, 1.0], "diffuse": [0.9, 0.7, 0.5, 1.0],
                  "specular": [0.8, 0.8, 0.6, 1.0]}]),
        (SHINY, [{"enabled": True, "position": [0.5, 0.5, 0.0, 1.0]}]),
        ["lights[0].position", "lights[0].diffuse", "lights[0].specular"],
    ),
    "spot": (
        (SHINY, [{"enabled": True, "position": [0.3, 0.2, 0.5, 1.0], "spot_direction": [0.25, -0.2, -1.0],
                  "spot_exponent": 12.0, "spot_cutoff": 60.0}]),
        # start: the spot aimed at the sphere's centre, GL's default exponent 0
        (SHINY, [{"enabled": True, "position": [0.3, 0.2, 0.5, 1.0], "spot_direction": [-0.3, -0.2, -3.7],
                  "spot_cutoff": 60.0}]),
        ["lights[0].spot_direction", "lights[0].spot_exponent"],
    ),
    "attenuation": (
        ({"diffuse": [0.5, 0.5, 0.5, 1]}, [{"enabled": True, "position": [0.5, 0.5, -2.0, 1.0],
                                             "diffuse": [0.6, 0.6, 0.6, 1.0], "constant_attenuation": 0.5,
                                             "linear_attenuation": 0.3, "quadratic_attenuation": 0.2}]),
        ({"diffuse": [0.5, 0.5, 0.5, 1]}, [{"enabled": True, "position": [0.5, 0.5, -2.0, 1.0],
                                             "diffuse": [0.6, 0.6, 0.6, 1.0]}]),
        ["lights[0].constant_attenuation", "lights[0].linear_attenuation", "lights[0].quadratic_attenuation"],
    ),
}


# The spot cutoff is not smooth per vertex: fitted by fit.cutoff's exact interval search.
SPOT_AT_SPHERE = {"enabled": True, "position": [0.3, 0.2, 0.5, 1.0], "spot_direction": [-0.3, -0.2, -3.7],
                  "spot_exponent": 2.0}
CUTOFF_TRUE = 10.0
CUTOFF_START = 40.0


def _true_value(name: str, scene: dict) -> np.ndarray:
    """The true natural value of a free parameter, read from the true scene dict."""
    from jaxlight.scene import scene_from_dict

    from fit.params import _parse

    state = scene_from_dict(scene).state
    p = _parse(name, state)
    v = p.get(state)
    if p.kind == "direction":
        v = v / np.linalg.norm(v)
    return np.asarray(v, np.float64)


@pytest.fixture(scope="module")
def mesa_targets():
    require_mesa()
    from jaxlight.mesa import render_images

    mesh = _mesh()
    scenes = {name: _scene(*truth, mesh) for name, (truth, _, _) in CASES.items()}
    scenes["cutoff"] = _scene(SHINY, [{**SPOT_AT_SPHERE, "spot_cutoff": CUTOFF_TRUE}], mesh)
    images = render_images(list(scenes.values()))
    return mesh, scenes, dict(zip(scenes, images))


def _erode(m: np.ndarray) -> np.ndarray:
    out = m.copy()
    out[1:] &= m[:-1]
    out[:-1] &= m[1:]
    out[:, 1:] &= m[:, :-1]
    out[:, :-1] &= m[:, 1:]
    return out


def _noisy_8bit(image: np.ndarray, seed: int, path) -> np.ndarray:
    """Mesa's image + Gaussian noise, written as an 8-bit sRGB PNG and read back (linear)."""
    import fit
    from jaxlight.io import write_image

    rng = np.random.default_rng(seed)
    noisy = np.ones(image.shape, np.float32)
    noisy[..., :3] = np.clip(image[..., :3] + rng.normal(0.0, NOISE, image[..., :3].shape), 0, 1)
    write_image(path, noisy, srgb=True)
    return fit.load_target(path, W, H, srgb=True).image[..., :3]


def _fit(name: str, target: np.ndarray, mesa_image: np.ndarray, mesh: dict):
    import fit
    from jaxlight import rasterize_scene
    from jaxlight.scene import scene_from_dict

    _, (material, lights), names = CASES[name]
    start = scene_from_dict(_scene(material, lights, mesh))
    spec = fit.free(start.state, names)
    covered = (mesa_image[..., 3] > 0) & (np.asarray(rasterize_scene(start).face_id) >= 0)
    view = fit.View(start, target, mask=_erode(covered), name=name)
    return fit.solve(fit.Problem([view], spec), max_steps=200, progress=False), covered


@pytest.fixture(scope="module")
def float_fits(mesa_targets):
    mesh, scenes, images = mesa_targets
    return {name: _fit(name, images[name][..., :3].astype(np.float32), images[name], mesh) for name in CASES}


@pytest.fixture(scope="module")
def noisy_fits(mesa_targets, tmp_path_factory):
    mesh, scenes, images = mesa_targets
    folder = tmp_path_factory.mktemp("png_targets")
    return {name: _fit(name, _noisy_8bit(images[name], k, folder / f"{name}.png"), images[name], mesh)
            for k, name in enumerate(CASES)}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_recovers_from_float_mesa_target(float_fits, mesa_targets, case):
    _, scenes, _ = mesa_targets
    result, covered = float_fits[case]
    print(f"\n{case}: {result.message}\n{result.table()}")
    assert covered.sum() > 0.4 * W * H
    assert result.code in ("successful", "stalled"), result.message
    assert result.rmse < 1e-4, f"rmse {result.rmse:.3g}: jaxlight does not reproduce Mesa's image"
    for name in CASES[case][2]:
        true = _true_value(name, scenes[case])
        got = np.asarray(result.values[name], np.float64)
        tol = REL_EXPONENT if name.endswith(("shininess", "spot_exponent")) else REL
        rel = np.abs(got - true) / np.maximum(np.abs(true), 1e-12)
        print(f"  {name}: max relative error {rel.max():.2e}")
        assert np.all(rel <= tol), f"{name}: fitted {got} vs true {true} (relative error {rel.max():.2g} > {tol})"
    assert not result.warnings, result.warnings


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_noisy_8bit_target_within_three_stderr(noisy_fits, mesa_targets, case):
    _, scenes, _ = mesa_targets
    result, _ = noisy_fits[case]
    print(f"\n{case} (8-bit sRGB + noise {NOISE}): {result.message}\n{result.table()}")
    assert result.code in ("successful", "stalled"), result.message
    # the noise level is what the fit sees (the 8-bit steps add a little)
    assert 0.5 * NOISE < result.rmse < 2 * NOISE
    for name in CASES[case][2]:
        true = _true_value(name, scenes[case])
        got = np.asarray(result.values[name], np.float64)
        se = np.asarray(result.stderr[name], np.float64)
        assert np.all(np.isfinite(se)) and np.all(se > 0), f"{name}: stderr {se}"
        z = np.abs(got - true) / se
        print(f"  {name}: max |fit - true| / stderr = {z.max():.2f}")
        assert np.all(z <= 3), f"{name}: fitted {got}, true {true}, stderr {se}: {z.max():.2f} standard errors off"


@pytest.mark.slow
def test_spot_cutoff_interval_contains_the_true_cutoff(mesa_targets):
    import fit
    from fit.cutoff import fit_cutoff
    from jaxlight import rasterize_scene
    from jaxlight.scene import scene_from_dict

    mesh, _, images = mesa_targets
    image = images["cutoff"]
    start = scene_from_dict(_scene(SHINY, [{**SPOT_AT_SPHERE, "spot_cutoff": CUTOFF_START}], mesh))
    covered = (image[..., 3] > 0) & (np.asarray(rasterize_scene(start).face_id) >= 0)
    spec = fit.free(start.state, ["lights[0].spot_cutoff"])
    problem = fit.Problem([fit.View(start, image[..., :3].astype(np.float32), mask=_erode(covered))], spec)
    r = fit_cutoff(problem)
    lo, hi = r.interval
    print(f"\ncutoff: true {CUTOFF_TRUE}, interval [{lo:.4f}, {hi:.4f}), value {r.value:.4f}, rmse {r.rmse:.3g}, "
          f"{r.evaluations} intervals evaluated")
    assert lo <= CUTOFF_TRUE < hi
    assert hi - lo < 2.0  # the vertices of this sphere pin it to a couple of degrees
    assert r.rmse < 1e-4  # at any cutoff of the interval jaxlight draws Mesa's image
    assert r.evaluations > 20 and np.all(r.candidates[:, 2] >= r.loss)
    # the start (40 degrees) is outside: the image really depends on the cutoff
    assert not (lo <= CUTOFF_START < hi)
