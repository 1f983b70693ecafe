"""Every freed parameter is really fitted (``fit.solve_all``, what ``jaxlight fit`` runs).

The issue's case: ``jaxlight fit start.json --target t.exr --free
lights[0].spot_cutoff,lights[0].spot_exponent,lights[0].spot_direction`` on a per-vertex
(Gouraud) scene, a floor of 64 x 64 quads under a spot light, the target drawn by Mesa's
fixed-function pipeline (the truth: cutoff 30, exponent 8) and the start at cutoff 36,
exponent 5, the spot aimed straight down. A plain Levenberg-Marquardt solve leaves the
cutoff exactly at 36 (its gradient is zero) and the exponent compensates; ``solve_all``
recovers cutoff, exponent and direction to 1e-2 / 1e-2 (relative) / 1e-3. A parameter with
no effect is refused with a message that says why and what to do.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import fit
import jaxlight as jl
from jaxlight import io as jio
from jaxlight import mesh as jm
from jaxlight.cli import main
from tests.mesa_required import require_mesa

W = H = 96
EYE = (0.0, -3.0, 4.0)
NAMES = ["lights[0].spot_cutoff", "lights[0].spot_exponent", "lights[0].spot_direction"]
TRUE_DIRECTION = np.array([0.1, -0.15, -1.0]) / np.linalg.norm([0.1, -0.15, -1.0])


def scene_dict(cutoff, exponent, direction, segments=64) -> dict:
    m = jm.plane(4.0, 4.0, segments, segments)
    view = np.asarray(jl.transform.look_at(EYE, (0, 0, 0), (0, 0, 1)), np.float64)
    return {"viewport": [W, H], "camera": {"eye": list(EYE), "center": [0, 0, 0], "up": [0, 0, 1], "fovy": 50.0},
            "light_modelview": view.tolist(),
            "mesh": {"positions": np.asarray(m.positions).tolist(), "normals": np.asarray(m.normals).tolist(),
                     "triangles": np.asarray(m.triangles).tolist()},
            "lighting": True,
            "lights": [{"enabled": True, "position": [0.2, 0.1, 2.0, 1.0], "spot_direction": list(map(float, direction)),
                        "spot_cutoff": cutoff, "spot_exponent": exponent, "diffuse": [1.0, 0.95, 0.9, 1.0],
                        "specular": [0.0, 0.0, 0.0, 1.0]}],
            "material": {"diffuse": [0.8, 0.8, 0.8, 1.0], "ambient": [0.2, 0.2, 0.2, 1.0]},
            "light_model": {"ambient": [0.1, 0.1, 0.1, 1.0]}}


@pytest.mark.slow
def test_spot_cutoff_exponent_direction_recovered(tmp_path):
    require_mesa()
    from jaxlight.mesa import render_images

    truth = scene_dict(30.0, 8.0, TRUE_DIRECTION)
    target = render_images([truth])[0].astype(np.float32)
    t = str(tmp_path / "t.exr")
    jio.write_image(t, target)
    start = str(tmp_path / "start.json")
    json.dump(scene_dict(36.0, 5.0, (0.0, 0.0, -1.0)), open(start, "w"))

    # the plain solve: the cutoff's gradient is zero, it stays at 36 and the exponent compensates
    scene = jl.load_scene(start)
    problem = fit.Problem(fit.View(scene, fit.load_target(t, W, H)), fit.free(scene.state, NAMES))
    plain = fit.solve(problem, progress=False)
    assert float(plain.values[NAMES[0]]) == 36.0
    assert fit.zero_gradient(problem) == [NAMES[0]]

    out = str(tmp_path / "FITTED.json")
    assert main(["fit", start, "--target", t, "--free", ",".join(NAMES), "-o", out, "--no-progress"]) == 0
    got = jl.load_scene(out).state.lights[0]
    want = jl.scene_from_dict(truth).state.lights[0]
    cutoff, exponent = float(got.spot_cutoff), float(got.spot_exponent)
    d = np.asarray(got.spot_direction, np.float64)
    d_true = np.asarray(want.spot_direction, np.float64)
    d, d_true = d / np.linalg.norm(d), d_true / np.linalg.norm(d_true)
    print(f"\nplain LM: cutoff {float(plain.values[NAMES[0]]):.4f}, exponent {float(plain.values[NAMES[1]]):.4f}; "
          f"solve_all: cutoff {cutoff:.4f} (30), exponent {exponent:.4f} (8), direction error "
          f"{np.abs(d - d_true).max():.2e}")
    assert abs(cutoff - 30.0) / 30.0 <= 1e-2
    assert abs(exponent - 8.0) / 8.0 <= 1e-2
    assert np.abs(d - d_true).max() <= 1e-3


@pytest.mark.slow
def test_parameter_without_effect_is_refused():
    d = scene_dict(180.0, 0.0, (0.0, 0.0, -1.0), segments=4)
    d["lights"][0]["specular"] = [0.5, 0.5, 0.5, 1.0]  # the material's specular is 0: nothing reflects it
    scene = jl.scene_from_dict(d)
    target = np.asarray(jl.render(scene))[..., :3]
    problem = fit.Problem(fit.View(scene, target), fit.free(scene.state, ["lights[0].specular", "front.diffuse"]))
    with pytest.raises(fit.FitError, match=r"lights\[0\]\.specular: changing it does not change the images.*"
                                           r"allowed: parameters that affect the images"):
        fit.solve_all(problem, progress=False)


@pytest.mark.slow
def test_a_parameter_that_did_not_move_is_not_a_success():
    from fit.staged import _checked

    d = scene_dict(180.0, 0.0, (0.0, 0.0, -1.0), segments=4)
    d["lights"][0]["specular"] = [0.5, 0.5, 0.5, 1.0]
    scene = jl.scene_from_dict(d)
    target = np.asarray(jl.render(jl.scene_from_dict({**d, "material": {"diffuse": [0.5, 0.6, 0.7, 1.0]}})))
    problem = fit.Problem(fit.View(scene, target[..., :3]), fit.free(scene.state, ["lights[0].specular",
                                                                                   "front.diffuse"]))
    plain = fit.solve(problem, progress=False)
    assert plain.success  # fit.solve alone calls this a success (with a warning) ...
    checked = _checked(problem, plain, problem.u0)
    assert not checked.success and checked.code == "not_fitted"  # ... the check does not
    assert "lights[0].specular did not move" in checked.message and "front.diffuse" not in checked.message
