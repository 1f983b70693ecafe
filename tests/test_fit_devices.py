"""Views sharded across devices give the single-device fit.

The check runs in a subprocess with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``
(two CPU devices; the flag must be set before JAX starts, so not in this process). There,
three views (shared material, one light position per view) are fitted twice: on one device
(the views stacked and vmapped) and sharded over a two-device ``"views"`` mesh (padded to
four views; the padding view has weight 0). The residuals at the start must agree to float
rounding, the sharded residual vector must really be split over both devices, and both fits
must reach the same parameters within their standard errors (and the true ones).
"""

from __future__ import annotations

import pytest
import json
import os
import pathlib
import subprocess
import sys
import textwrap

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent

SCRIPT = textwrap.dedent(r"""
    import json, sys
    import numpy as np
    import tests.conftest  # the persistent compilation cache
    import jax, jax.numpy as jnp
    import fit, jaxlight as jl
    from tests.test_fit import _scene, _target, TRUE, NAMES

    assert len(jax.devices()) == 2, jax.devices()
    positions = [[1.5, 1.5, 0.0, 1.0], [-1.5, 0.5, 0.5, 1.0], [0.0, -1.5, 1.0, 1.0]]
    views = []
    for k, pos in enumerate(positions):
        light = lambda p: [{"enabled": True, "position": p, "ambient": [0.2, 0.2, 0.2, 1]}]
        target = _target(_scene(TRUE, light(pos)))
        start = list(np.asarray(pos) + [0.3, -0.2, 0.2, 0])
        views.append(fit.View(_scene(None, light(start)), target, name=f"v{k}"))
    spec = fit.free(views[0].scene.state, NAMES + ["lights[0].position"])
    out = {}
    problems = {n: fit.Problem(views, spec, per_view=["lights[0].position"], devices=d)
                for n, d in (("one", jax.devices()[:1]), ("two", jax.devices()))}
    u0 = jnp.asarray(problems["one"].u0)
    res = {n: jax.jit(p.residuals)(u0, p.args()) for n, p in problems.items()}
    g = problems["two"].groups[0]
    out["padded_views"] = len(g.views)
    out["data_devices"] = len(g.data[2].sharding.device_set)
    out["residual_devices"] = len(res["two"].sharding.device_set)
    out["residual_replicated"] = bool(res["two"].sharding.is_fully_replicated)
    n1 = res["one"].size
    out["residual_diff"] = float(jnp.max(jnp.abs(res["one"] - res["two"][:n1])))
    out["padding_residual"] = float(jnp.max(jnp.abs(res["two"][n1:])))
    out["sizes"] = [int(res["one"].size), int(res["two"].size)]
    for n, p in problems.items():
        r = fit.solve(p, progress=False)
        out[n] = {"code": r.code, "steps": r.steps, "rmse": r.rmse,
                  "values": {k: np.asarray(v).tolist() for k, v in r.values.items()},
                  "stderr": {k: np.asarray(v).tolist() for k, v in r.stderr.items()}}
    out["truth"] = {"front.diffuse": TRUE["diffuse"][:3], "front.specular": TRUE["specular"][:3],
                    "front.shininess": TRUE["shininess"],
                    **{f"v{k}:lights[0].position": pos[:3] for k, pos in enumerate(positions)}}
    print("RESULT " + json.dumps(out))
""")


@pytest.mark.slow
def test_sharded_views_match_single_device():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=600)
    line = next((l for l in proc.stdout.splitlines() if l.startswith("RESULT ")), None)
    assert proc.returncode == 0 and line, proc.stderr[-4000:]
    out = json.loads(line[len("RESULT "):])
    print(f"\nresidual diff {out['residual_diff']:.3g}; one device: {out['one']['code']} {out['one']['steps']} steps "
          f"rmse {out['one']['rmse']:.3g}; two devices: {out['two']['code']} {out['two']['steps']} steps "
          f"rmse {out['two']['rmse']:.3g}")
    assert out["padded_views"] == 4  # 3 views padded to a multiple of 2 devices
    assert out["data_devices"] == 2 and out["residual_devices"] == 2 and not out["residual_replicated"]
    # the padding view's residuals are zero; the real ones equal the single-device ones
    assert out["sizes"][1] == out["sizes"][0] * 4 // 3
    assert out["residual_diff"] <= 1e-6 and out["padding_residual"] == 0.0, out
    for n in ("one", "two"):
        assert out[n]["code"] in ("successful", "stalled"), out[n]
    for k, true in out["truth"].items():
        one, two = np.asarray(out["one"]["values"][k]), np.asarray(out["two"]["values"][k])
        # both fits end at float32's working precision ("stalled": fit's stall test stops
        # once the parameters move by at most 100 eps (1 + |u|) over 10 steps), where the
        # sharded sums round differently and the two paths part: they must agree within
        # that convergence precision, or within their own standard errors where larger
        se = np.asarray(out["one"]["stderr"][k]) + np.asarray(out["two"]["stderr"][k])
        tol = 3 * se + 100 * np.finfo(np.float32).eps * (1 + np.abs(one))
        print(f"{k}: max |two - one| = {np.abs(two - one).max():.3g} (allowed {tol.min():.3g}), "
              f"max |one - true| = {np.abs(one - true).max():.3g}")
        assert np.all(np.abs(two - one) <= tol), (k, one, two, tol)
        assert np.allclose(one, true, rtol=1e-3, atol=1e-4), (k, one, true)

