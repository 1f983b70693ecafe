"""The benchmark's image programs at a tiny size: what ``jaxlight bench`` times for whole
frames (hard and soft, forward and forward+backward) and for per-fragment shading runs and
gives a finite, lit image. The smoke run of tests/test_bench_cli.py has no images, so a
measurement that fails inside a suite (recorded as an error, the suite still "ok") would
otherwise be seen only in a full benchmark run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxlight.bench import bench_per_fragment, render_workers
from jaxlight.bench.driver import failed_measurements
from jaxlight.bench.sphere_scene import scene_dict


def _errors(results, tmp_path):
    path = tmp_path / "results.json"
    path.write_text(json.dumps(results, default=lambda x: None))
    return failed_measurements(path)


def test_a_failed_measurement_is_found(tmp_path):
    """The driver marks a suite whose results hold an error as failed (not "ok")."""
    results = {"configs": [{"hard": {"time": 1.0}}, {"soft": {"error": "TypeError: boom"}}]}
    assert _errors(results, tmp_path) == ["/configs[1]/soft: TypeError: boom"]
    assert _errors({"configs": [{"hard": {"time": 1.0}}]}, tmp_path) == []
    assert _errors({"stability": {"error": "max |jaxlight - reference|"}, "f32": {"error": 1e-7}}, tmp_path) == []


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_frame_programs_run(mode, tmp_path):
    spec = {"res": 32, "mode": mode, "segments": 8, "sigma": 1e-4, "gamma": 1e-2, "faces_per_pixel": 4,
            "target_s": 0.01, "min_repeats": 2, "max_repeats": 2}
    out = render_workers.worker_jax(spec)
    assert not _errors(out, tmp_path), _errors(out, tmp_path)
    for name in ("forward", "forward_backward"):
        r = out[name]
        assert r["compile_s"] > 0 and r["time"]["median_ms"] > 0, r


@pytest.mark.slow
def test_per_fragment_programs_run(tmp_path):
    out, face_id = bench_per_fragment.bench_jax(scene_dict(8, 32))
    assert not _errors(out, tmp_path), _errors(out, tmp_path)
    covered = np.asarray(face_id) >= 0
    assert covered.any() and not covered.all()
    for shading in ("PER_VERTEX", "PER_FRAGMENT"):
        image = out[shading]["image"]
        assert np.all(np.isfinite(image)) and float(image[covered][:, :3].max()) > 0.1, shading
