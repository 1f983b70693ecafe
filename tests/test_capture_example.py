"""The walkthrough of docs/fitting.md ("Fitting a capture"): examples/make_capture.py writes
a capture, and ``jaxlight fit --views`` fits it, through both view formats."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import jaxlight
from jaxlight.cli import main

ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_example_capture_and_command(tmp_path, capsys):
    cap = tmp_path / "capture"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, str(ROOT / "examples" / "make_capture.py"), str(cap)],
                       env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert sorted(os.listdir(cap)) == ["albedo.npy", "images", "scene.json", "sparse", "transforms.json"]
    albedo = np.load(cap / "albedo.npy")
    for views in (cap / "transforms.json", cap / "sparse" / "0"):
        out = tmp_path / f"fitted_{views.name}" / "FITTED.json"
        out.parent.mkdir()
        assert main(["fit", str(cap / "scene.json"), "--views", str(views), "--free", "mesh.colors", "-o", str(out),
                     "--report", str(out.parent / "report"), "--no-progress"]) == 0
        fitted = jaxlight.load_scene(str(out))
        v = np.load(out.parent / "FITTED.vertices.npz")
        well = v["seen"] & (v["pixels"] >= 10)
        err = np.asarray(fitted.mesh.colors)[:, :3] - albedo
        rms = float(np.sqrt(np.mean(err[well] ** 2)))
        print(f"\n{views.name}: albedo RMS {rms:.4f} on {well.sum()} well-seen vertices")
        assert fitted.mesh.colors.shape == (642, 4) and rms < 0.01
        assert len(os.listdir(out.parent / "report")) == 5
    printed = capsys.readouterr()
    assert "vertices are seen by no photo" in printed.out and "wrote" in printed.err
