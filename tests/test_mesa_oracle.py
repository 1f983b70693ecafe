"""Tests of the Mesa oracle harness itself (jaxlight/mesa/, the vertex oracle) against values
computed by hand, in float64, from the equation in /work/shared/SPEC.md; and its one way of
saying whether Mesa is usable here.

Every test is marked ``mesa``. Without a working OSMesa they skip with the reason, except
when the environment variable ``CI`` is ``true``: then they fail (the project rule is that
the Mesa tests must run in CI, never skip).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from jaxlight import mesa as mo
from tests.mesa_required import require_mesa

pytestmark = pytest.mark.mesa

# float32 rounding of Mesa's arithmetic (MESA_NOTES.md: within about 2e-6).
ATOL = 2e-6
_CI = os.environ.get("CI", "").strip().lower() in ("true", "1")


_require = require_mesa


def _unit(*v: float) -> list[float]:
    a = np.asarray(v, float)
    return (a / np.linalg.norm(a)).tolist()


# --------------------------------------------------------------------------------------
# The scenes, each with its hand-computed expectation
# --------------------------------------------------------------------------------------

# Light 0 defaults: directional along -z of eye space (position (0,0,1,0)), diffuse and
# specular 1, ambient 0. Material defaults: ambient .2, diffuse .8, specular 0.
# Light-model ambient .2. So c = 0.2*0.2 + 0.8 * max(n.L, 0) with L = (0,0,1).
PLANE_NORMALS = [[0, 0, 1], [0.6, 0, 0.8], [0, 0.28, 0.96], [0, 0, -1], [0.6, 0, -0.8]]
PLANE = {
    "mesh": {"positions": [[0, 0, -3], [1, 0, -3], [0, 1, -3], [1, 1, -3], [-1, 0, -3]],
             "normals": PLANE_NORMALS},
    "lighting": True,
    "lights": [{"enabled": True}],
}
PLANE_EXPECTED = [0.04 + 0.8 * max(n[2], 0.0) for n in PLANE_NORMALS]

# The same plane, two-sided, with a distinct back material: a back-facing polygon uses the
# back material and the negated normal.
BACK_MAT = {"ambient": [0.5, 0.0, 0.0, 1.0], "diffuse": [0.0, 0.5, 0.0, 0.25]}
TWO_SIDED = {
    **PLANE,
    "light_model": {"two_side": True},
    "material": {"back": BACK_MAT},
}


def _back_expected(n: list[float]) -> list[float]:
    ndl = max(-n[2], 0.0)  # negated normal . L
    return [0.2 * 0.5 + 0.0 * ndl, 0.0 + 0.5 * ndl, 0.0, 0.25]


# Rotation by +90 degrees about y (row-major, column vectors): x -> -z, z -> x.
ROT_Y90 = [[0, 0, 1, 0], [0, 1, 0, 0], [-1, 0, 0, -4], [0, 0, 0, 1]]
LIGHT_MV = {
    "mesh": {"positions": [[0, 0, 0], [0, 1, 0], [1, 0, 0]],
             "normals": [[0, 0, 1], [1, 0, 0], [0.6, 0, 0.8]]},
    "modelview": ROT_Y90,
    "light_modelview": ROT_Y90,  # the light is given in object/world space: L_eye = R (0,0,1) = (1,0,0)
    "lighting": True,
    "lights": [{"enabled": True, "position": [0, 0, 1, 0]}],
}
# Eye normals R n: (1,0,0), (0,0,-1), (0.8,0,-0.6); n.L = 1, 0, 0.8.
LIGHT_MV_EXPECTED = [0.04 + 0.8 * 1.0, 0.04, 0.04 + 0.8 * 0.8]

# A positional spot light at the eye looking down -z, cutoff 30 deg, exponent 2, linear
# attenuation 0.5, light ambient 0.1. Each vertex's normal points at the light (n.VP = 1).
SPOT_POS = [[0, 0, -2], [1, 0, -2], [2, 0, -2]]
SPOT = {
    "mesh": {"positions": SPOT_POS, "normals": [_unit(*(-np.asarray(p, float))) for p in SPOT_POS]},
    "lighting": True,
    "lights": [{"enabled": True, "position": [0, 0, 0, 1], "spot_direction": [0, 0, -1],
                "spot_cutoff": 30, "spot_exponent": 2, "linear_attenuation": 0.5,
                "ambient": [0.1, 0.1, 0.1, 1]}],
}


def _spot_expected(p: list[float]) -> float:
    p = np.asarray(p, float)
    d = float(np.linalg.norm(p))
    cos_angle = float(-p[2] / d)  # v . s with v = p/|p|, s = (0,0,-1)
    spot = cos_angle ** 2 if cos_angle >= math.cos(math.radians(30)) else 0.0
    att = 1.0 / (1.0 + 0.5 * d)
    return 0.04 + att * spot * (0.2 * 0.1 + 0.8 * 1.0)


# Separate specular: material specular .5 (front), (0,0,1) (back), shininess 10. With a
# non-local viewer and L = (0,0,1) the half vector is (0,0,1): n.h = n_z.
SPEC_NORMALS = [[0, 0, 1], [0.6, 0, 0.8], [0, 0, -1]]
SPECULAR_SCENE = {
    "mesh": {"positions": [[0, 0, -2], [1, 0, -2], [0, 1, -2]], "normals": SPEC_NORMALS},
    "lighting": True,
    "lights": [{"enabled": True}],
    "material": {"shininess": 10, "front": {"specular": [0.5, 0.5, 0.5, 1]},
                 "back": {"specular": [0, 0, 1, 1]}},
    "light_model": {"two_side": True, "color_control": "GL_SEPARATE_SPECULAR_COLOR"},
}


def _spec_front(n: list[float]) -> float:
    return 0.5 * n[2] ** 10 if n[2] > 0 else 0.0


SINGLE_SCENE = {**SPECULAR_SCENE, "light_model": {"color_control": "single_color"}}

# clamp_vertex_color false: light diffuse 2 and emission (-0.5, 0, 0):
# c = 0.04 + 0.8*2*n.L + emission, outside [0, 1] unless clamped.
NOCLAMP_NORMALS = [[0, 0, 1], [0, 0, -1]]
NOCLAMP = {
    "mesh": {"positions": [[0, 0, -2], [1, 0, -2]], "normals": NOCLAMP_NORMALS},
    "lighting": True,
    "lights": [{"enabled": True, "diffuse": [2, 2, 2, 1]}],
    "material": {"emission": [-0.5, 0, 0, 1]},
    "clamp_vertex_color": False,
}
CLAMPED = {**NOCLAMP, "clamp_vertex_color": True}
NOCLAMP_EXPECTED = [[0.04 + 1.6 - 0.5, 0.04 + 1.6, 0.04 + 1.6, 1.0],
                    [0.04 - 0.5, 0.04, 0.04, 1.0]]

# COLOR_MATERIAL (default face/mode AMBIENT_AND_DIFFUSE on both faces): per-vertex colours
# replace ambient and diffuse: c = clamp(col*0.2 + col*n.L), alpha = col alpha.
CM_COLORS = [[0.9, 0.1, 0.2, 0.7], [0.3, 0.6, 0.9, 0.5]]
COLOR_MAT = {
    "mesh": {"positions": [[0, 0, -2], [1, 0, -2]], "normals": [[0, 0, 1], [0.6, 0, 0.8]],
             "colors": CM_COLORS},
    "lighting": True,
    "lights": [{"enabled": True}],
    "material": {"ambient": [0, 0, 0, 1], "diffuse": [0, 0, 0, 1]},
    "color_material": {"enabled": True, "face": "GL_FRONT_AND_BACK", "mode": "Ambient_And_Diffuse"},
}
COLOR_MAT_EXPECTED = [[min(c * (0.2 + ndl), 1.0) for c in col[:3]] + [col[3]]
                      for col, ndl in zip(CM_COLORS, [1.0, 0.8])]

# Lighting disabled: the vertex colour itself (current colour when there are no colours).
UNLIT = {"mesh": {"positions": [[0, 0, -2], [1, 0, -2]]}, "current_color": [0.25, 0.5, 0.75, 0.125]}

# Homogeneous positions (N x 4) and a non-identity modelview with uniform scale and NORMALIZE.
SCALED = {
    "mesh": {"positions": [[0, 0, -2, 1], [2, 0, -4, 2]], "normals": [[0, 0, 3], [0, 0, 3]]},
    "modelview": [[2, 0, 0, 0], [0, 2, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]],
    "normalize": True,
    "lighting": True,
    "lights": [{"enabled": True}],
}

SCENES = {
    "plane": PLANE, "two_sided": TWO_SIDED, "light_mv": LIGHT_MV, "spot": SPOT,
    "specular": SPECULAR_SCENE, "single": SINGLE_SCENE, "noclamp": NOCLAMP, "clamped": CLAMPED,
    "color_mat": COLOR_MAT, "unlit": UNLIT, "scaled": SCALED,
}


@pytest.fixture(scope="module")
def results() -> dict[str, dict[str, np.ndarray]]:
    _require()
    names = list(SCENES)
    out = mo.shade_vertices([SCENES[n] for n in names])
    return dict(zip(names, out))


def _rgba(values) -> np.ndarray:
    return np.asarray(values, float)


def test_shapes_and_dtypes(results):
    for name, res in results.items():
        n = len(SCENES[name]["mesh"]["positions"])
        separate = name == "specular"
        assert set(res) == ({"front", "back", "front_secondary", "back_secondary"} if separate else {"front", "back"})
        for arr in res.values():
            assert arr.dtype == np.float64 and arr.shape == (n, 4)
            assert np.all(np.isfinite(arr))


def test_directional_diffuse_plane(results):
    expected = np.array([[c, c, c, 1.0] for c in PLANE_EXPECTED])
    np.testing.assert_allclose(results["plane"]["front"], expected, rtol=0, atol=ATOL)
    # Without two_side a back-facing polygon gets the front colour (measured, exactly).
    np.testing.assert_array_equal(results["plane"]["back"], results["plane"]["front"])


def test_two_sided_back_colour(results):
    res = results["two_sided"]
    front = np.array([[c, c, c, 1.0] for c in PLANE_EXPECTED])
    np.testing.assert_allclose(res["front"], front, rtol=0, atol=ATOL)
    np.testing.assert_allclose(res["back"], _rgba([_back_expected(n) for n in PLANE_NORMALS]), rtol=0, atol=ATOL)


def test_light_modelview_transforms_the_light(results):
    expected = np.array([[c, c, c, 1.0] for c in LIGHT_MV_EXPECTED])
    np.testing.assert_allclose(results["light_mv"]["front"], expected, rtol=0, atol=ATOL)


def test_spot_cutoff_and_attenuation(results):
    got = results["spot"]["front"]
    expected = np.array([[c, c, c, 1.0] for c in map(_spot_expected, SPOT_POS)])
    np.testing.assert_allclose(got, expected, rtol=0, atol=ATOL)
    assert got[2, 0] == pytest.approx(0.04, abs=ATOL)  # outside the cone: global ambient only


def test_separate_specular(results):
    res = results["specular"]
    prim = np.array([[0.04 + 0.8 * max(n[2], 0), 0.04 + 0.8 * max(n[2], 0), 0.04 + 0.8 * max(n[2], 0), 1.0]
                     for n in SPEC_NORMALS])
    np.testing.assert_allclose(res["front"], prim, rtol=0, atol=ATOL)  # feedback: primary only
    sec = np.array([[_spec_front(n)] * 3 + [0.0] for n in SPEC_NORMALS])
    np.testing.assert_allclose(res["front_secondary"], sec, rtol=0, atol=ATOL)
    # Back: negated normal, back specular (0,0,1): only the vertex whose normal is -z lights.
    back_prim = np.array([[0.04 + 0.8 * max(-n[2], 0)] * 3 + [1.0] for n in SPEC_NORMALS])
    np.testing.assert_allclose(res["back"], back_prim, rtol=0, atol=ATOL)
    back_sec = np.array([[0.0, 0.0, max(-n[2], 0) ** 10 if -n[2] > 0 else 0.0, 0.0] for n in SPEC_NORMALS])
    np.testing.assert_allclose(res["back_secondary"], back_sec, rtol=0, atol=ATOL)


def test_single_color_adds_specular_then_clamps(results):
    expected = [min(0.04 + 0.8 * max(n[2], 0) + _spec_front(n), 1.0) for n in SPEC_NORMALS]
    np.testing.assert_allclose(results["single"]["front"], _rgba([[c, c, c, 1] for c in expected]), rtol=0, atol=ATOL)


def test_clamp_vertex_color(results):
    np.testing.assert_allclose(results["noclamp"]["front"], _rgba(NOCLAMP_EXPECTED), rtol=0, atol=ATOL)
    np.testing.assert_allclose(results["clamped"]["front"], np.clip(_rgba(NOCLAMP_EXPECTED), 0, 1), rtol=0, atol=ATOL)


def test_color_material(results):
    np.testing.assert_allclose(results["color_mat"]["front"], _rgba(COLOR_MAT_EXPECTED), rtol=0, atol=ATOL)


def test_unlit_is_the_vertex_colour(results):
    expected = np.tile(UNLIT["current_color"], (2, 1))
    np.testing.assert_allclose(results["unlit"]["front"], expected, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(results["unlit"]["back"], results["unlit"]["front"])


def test_homogeneous_positions_and_normalize(results):
    # Scale 2 scales normals by 1/2; NORMALIZE restores unit length: n.L = 1 for both.
    np.testing.assert_allclose(results["scaled"]["front"], np.tile([0.84, 0.84, 0.84, 1.0], (2, 1)), rtol=0, atol=ATOL)


def test_gl_errors_are_raised_with_the_field_name():
    _require()
    bad = {"mesh": {"positions": [[0, 0, -1]]}, "lighting": True,
           "lights": [{"enabled": True, "spot_cutoff": 100}]}
    with pytest.raises(mo.MesaOracleError, match=r"lights\[0\]\.spot_cutoff.*GL_INVALID_VALUE"):
        mo.shade_vertices([bad])
    with pytest.raises(mo.MesaOracleError, match="color_control"):
        mo.shade_vertices([{"mesh": {"positions": [[0, 0, -1]]}, "light_model": {"color_control": "BOGUS"}}])


def test_softpipe_agrees():
    _require("softpipe")
    res = mo.shade_vertices([PLANE], driver="softpipe")[0]
    expected = np.array([[c, c, c, 1.0] for c in PLANE_EXPECTED])
    np.testing.assert_allclose(res["front"], expected, rtol=0, atol=ATOL)


def test_gl_never_enters_the_calling_process(tmp_path: Path):
    _require()
    code = textwrap.dedent("""
        import os, sys
        from jaxlight import mesa as mo
        res = mo.shade_vertices([{"mesh": {"positions": [[0, 0, -1]]}, "lighting": True,
                                  "lights": [{"enabled": True}]}])
        assert abs(res[0]["front"][0, 0] - 0.84) < 2e-6, res
        assert "OpenGL" not in sys.modules, "OpenGL was imported in the calling process"
        assert os.environ.get("PYOPENGL_PLATFORM") is None
        print("ok")
    """)
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=str(Path(__file__).resolve().parent.parent),
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr


def test_the_harness_imports_without_pyopengl_and_says_why_it_cannot_run():
    """Importing jaxlight.mesa needs neither PyOpenGL nor libOSMesa; without PyOpenGL every
    oracle is unavailable with a one-line reason that names it (no exception)."""
    code = textwrap.dedent("""
        import sys
        sys.modules["OpenGL"] = None  # as if PyOpenGL were not installed
        from jaxlight import mesa
        for needs in mesa.NEEDS:
            reason = mesa.unavailable_reason(needs=needs)
            assert reason is not None and "PyOpenGL" in reason and "\\n" not in reason, reason
        print("ok")
    """)
    proc = subprocess.run([sys.executable, "-c", code], cwd=str(Path(__file__).resolve().parent.parent),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr


def test_unavailable_reason_answers_in_one_line_and_rejects_bad_arguments():
    for needs in mo.NEEDS:
        reason = mo.unavailable_reason("llvmpipe", needs)
        assert reason is None or (reason.strip() and "\n" not in reason), (needs, reason)
    with pytest.raises(ValueError, match="driver"):
        mo.unavailable_reason("swrast")
    with pytest.raises(ValueError, match="needs"):
        mo.unavailable_reason(needs="everything")
