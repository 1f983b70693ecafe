"""Conformance with real OpenGL: Mesa's fixed-function pipeline (llvmpipe through OSMesa,
read back by jaxlight/mesa/vertex_oracle.py) against jaxlight in float32, on the conformance scenes.

Wherever MESA_NOTES.md says Mesa follows the spec, jaxlight matches Mesa within 4e-6
(2e-5 where shininess or a spot exponent is 64 or more). The scenes where Mesa is documented
to differ are asserted against the spec in tests/test_lighting.py instead; here we only check
that Mesa really does differ there (so the exclusion list stays honest)."""

import numpy as np
import pytest

from jaxlight import mesa
from jaxlight.reference import reference_shade
from tests.mesa_required import require_mesa
from tests.scenes import conformance_scenes, tolerance
from tests.test_lighting import KEYS, jaxlight_shade

pytestmark = pytest.mark.mesa

SCENES = conformance_scenes()
FOLLOWS = [(n, s) for n, s, m in SCENES if m is True]
DIFFERS = [(n, s, m) for n, s, m in SCENES if m is not True]


@pytest.fixture(scope="module")
def mesa_results():
    require_mesa()
    scenes = [s for _, s in FOLLOWS] + [s for _, s, _ in DIFFERS]
    results = mesa.shade_vertices(scenes)
    names = [n for n, _ in FOLLOWS] + [n for n, _, _ in DIFFERS]
    return dict(zip(names, results))


def test_at_least_30_scenes_where_mesa_follows_the_spec():
    assert len(FOLLOWS) >= 30


@pytest.mark.slow
def test_jaxlight_float32_matches_mesa(mesa_results):
    report, failures = [], []
    for name, scene in FOLLOWS:
        mesa = mesa_results[name]
        ours = jaxlight_shade(scene, x64=False)
        tol = tolerance(scene)
        err = 0.0
        for key in KEYS:
            if key in mesa:
                err = max(err, float(np.max(np.abs(ours[key] - mesa[key]))))
        report.append(f"{name:40s} max |jaxlight - Mesa| = {err:.2e} (tolerance {tol:.0e})")
        if not err <= tol:
            failures.append(name)
    print("\n" + "\n".join(report))
    print(f"worst: {max(float(r.split('= ')[1].split()[0]) for r in report):.2e} over {len(report)} scenes")
    assert not failures, f"jaxlight differs from Mesa beyond tolerance on: {failures}"


# pow(0, 0) is left out here: which value llvmpipe gives depends on the code path it takes
# (MESA_NOTES.md: llvmpipe 0, softpipe 1, Mesa's own shortcut 1), so "differs" is not a fact.
@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n, _, _ in DIFFERS if n != "pow_0_0"])
def test_mesa_really_differs_where_documented(mesa_results, name):
    scene = next(s for n, s, _ in DIFFERS if n == name)
    mesa, spec = mesa_results[name], reference_shade(scene)
    diff = max(float(np.nanmax(np.abs(np.nan_to_num(mesa[k], nan=9.0) - spec[k]))) for k in ("front", "back"))
    assert diff > 1e-4, f"{name}: Mesa agrees with the spec here ({diff:.1e}); remove it from the exclusions"
