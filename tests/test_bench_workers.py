"""The benchmark's image programs at a tiny size: what ``jaxlight bench`` times for whole
frames (hard and soft, forward and forward+backward) and for per-fragment shading runs and
gives a finite, lit image. The smoke run of tests/test_bench_cli.py has no images, so a
measurement that fails inside a suite (recorded as an error, the suite still "ok") would
otherwise be seen only in a full benchmark run."""

from __future__ import annotations

import numpy as np
import pytest

from jaxlight.bench import bench_per_fragment, render_workers
from jaxlight.bench.sphere_scene import scene_dict


def _errors(x, path=""):
    if isinstance(x, dict):
        return [f"{path}/{k}: {v}" for k, v in x.items() if k == "error"] + [
            e for k, v in x.items() if k != "error" for e in _errors(v, f"{path}/{k}")]
    if isinstance(x, list):
        return [e for i, v in enumerate(x) for e in _errors(v, f"{path}[{i}]")]
    return []


@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_frame_programs_run(mode):
    spec = {"res": 32, "mode": mode, "segments": 8, "sigma": 1e-4, "gamma": 1e-2, "faces_per_pixel": 4,
            "target_s": 0.01, "min_repeats": 2, "max_repeats": 2}
    out = render_workers.worker_jax(spec)
    assert not _errors(out), _errors(out)
    for name in ("forward", "forward_backward"):
        r = out[name]
        assert r["compile_s"] > 0 and r["time"]["median_ms"] > 0, r


def test_per_fragment_programs_run():
    out, face_id = bench_per_fragment.bench_jax(scene_dict(8, 32))
    assert not _errors(out), _errors(out)
    covered = np.asarray(face_id) >= 0
    assert covered.any() and not covered.all()
    for shading in ("PER_VERTEX", "PER_FRAGMENT"):
        image = out[shading]["image"]
        assert np.all(np.isfinite(image)) and float(image[covered][:, :3].max()) > 0.1, shading
