"""Capture fits end to end through ``jaxlight fit --views``, on captures made by another
renderer: the float64 NumPy supersampling rasterizer of :mod:`jaxlight.reference.supersample`
(4x4 subsamples per pixel, the lighting equation per subsample on interpolated attributes,
antialiased edges, alpha = coverage), noise on the sRGB values, 8-bit RGBA PNG files.

* The issue's acceptance capture: a convex diffuse sphere of 642 vertices, 4 views of
  128x128, cameras in transforms.json, one point light in world coordinates, known global
  ambient: albedo RMS <= 0.01 and p95 <= 0.02 on the vertices facing a camera.
* A non-convex torus (self-occlusion), 6 views, cameras from the COLMAP model: RMS <= 0.01
  on the vertices a view sees well.
* Joint light + albedo from the issue's start (light 0.75 world units off, 20 % too dim):
  albedo RMS <= 0.04 (p95 <= 0.10), light within 0.15 units, diffuse within 8 %, the
  light's standard errors reported (finite).
* Per-vertex shading with the light free is refused (the colours absorb it), naming why.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

pytest.importorskip("pycolmap")

import jaxlight
from fit.capture.synthetic import albedo_pattern, icosphere, lit_scene, orbit_views, torus, write_capture
from jaxlight.cli import main

LIGHT = (2.4, 2.2, 2.6)
SHADING = {"shading": "PER_FRAGMENT"}


def _facing(P, N, views) -> np.ndarray:
    """Vertices whose normal faces some camera (n . (eye - p) > 0)."""
    out = np.zeros(len(P), bool)
    for view, *_ in views:
        eye = -view[:3, :3].T @ view[:3, 3]
        out |= np.einsum("nk,nk->n", N, eye - P) > 0
    return out


def _errors(fitted, A, mask):
    e = np.asarray(jaxlight.load_scene(fitted).mesh.colors, np.float64)[:, :3] - A
    e = e[mask]
    return float(np.sqrt(np.mean(e ** 2))), float(np.percentile(np.abs(e), 95))


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("sphere"))
    P, N, T = icosphere(3)
    A = albedo_pattern(P)
    views = orbit_views(4, 128, 128, seed=0)
    info = write_capture(folder, lit_scene(LIGHT), P, N, T, A, views, 128, 128, scene_extra=SHADING)
    return folder, info, P, N, A, views


@pytest.mark.slow
def test_acceptance_capture_albedo(sphere, capsys):
    folder, info, P, N, A, views = sphere
    out = os.path.join(folder, "FITTED.json")
    report = os.path.join(folder, "report")
    assert main([ "fit", info["scene"], "--views", info["transforms"], "--free", "mesh.colors", "-o", out,
                  "--report", report, "--no-progress"]) == 0
    assert len(P) == 642
    facing = _facing(P, N, views)
    rms, p95 = _errors(out, A, facing)
    print(f"\nsphere, 4 views of 128x128, transforms.json: albedo RMS {rms:.4f}, p95 {p95:.4f} on {facing.sum()} "
          "vertices facing a camera")
    assert rms <= 0.01 and p95 <= 0.02
    z = np.load(os.path.join(folder, "FITTED.vertices.npz"))
    colors = np.asarray(jaxlight.load_scene(out).mesh.colors)
    assert colors.shape == (642, 4) and np.all(colors[:, 3] == 1.0)
    seen = z["seen"]
    assert z["stderr"].shape == (642, 3) and np.all(np.isfinite(z["stderr"][seen]))
    assert np.all(np.isinf(z["stderr"][~seen])) and np.all(z["pixels"][~seen] == 0)
    np.testing.assert_array_equal(colors[~seen, :3], 0.5)  # unseen: the start colour
    # the standard errors describe the errors: z-scores of the well-seen vertices near 1
    well = seen & (z["pixels"] >= 20)
    zs = (colors[well, :3] - A[well]) / z["stderr"][well]
    assert 0.5 < np.sqrt(np.mean(zs ** 2)) < 2.0, np.sqrt(np.mean(zs ** 2))
    summary = json.load(open(os.path.join(folder, "FITTED.fit.json")))
    assert summary["unseen"] == int((~seen).sum()) and summary["rmse"] < 0.02
    assert sorted(os.listdir(report)) == ["history.json"] + [f"images_view_{k}_report.png" for k in range(4)]
    printed = capsys.readouterr().out
    assert f"{int((~seen).sum())} of 642 vertices are seen by no photo" in printed or seen.all()


@pytest.mark.slow
def test_gouraud_capture_with_per_vertex_model(tmp_path):
    """Photos shaded per vertex (Gouraud) by the reference, fitted with the scene's default
    per-vertex shading: the same RMS."""
    P, N, T = icosphere(3)
    A = albedo_pattern(P)
    views = orbit_views(4, 128, 128, seed=0)
    info = write_capture(str(tmp_path), lit_scene(LIGHT), P, N, T, A, views, 128, 128, per_pixel=False)
    out = str(tmp_path / "FITTED.json")
    assert main(["fit", info["scene"], "--views", info["transforms"], "--free", "mesh.colors", "-o", out,
                 "--no-progress"]) == 0
    rms, p95 = _errors(out, A, _facing(P, N, views))
    print(f"\nGouraud photos, per-vertex model: albedo RMS {rms:.4f}, p95 {p95:.4f}")
    assert rms <= 0.01 and p95 <= 0.02


@pytest.mark.slow
def test_torus_through_colmap(tmp_path):
    P, N, T = torus()
    A = albedo_pattern(P)
    views = orbit_views(6, 128, 128, distance=3.8, seed=5)
    info = write_capture(str(tmp_path), lit_scene(LIGHT), P, N, T, A, views, 128, 128, scene_extra=SHADING)
    out = str(tmp_path / "FITTED.json")
    assert main(["fit", info["scene"], "--views", info["sparse"], "--images", str(tmp_path / "images"),
                 "--free", "mesh.colors", "-o", out, "--no-progress"]) == 0
    z = np.load(str(tmp_path / "FITTED.vertices.npz"))
    well = z["seen"] & (z["pixels"] >= 20)
    rms, p95 = _errors(out, A, well)
    print(f"\ntorus, 6 views via COLMAP: albedo RMS {rms:.4f}, p95 {p95:.4f} on {well.sum()} well-seen vertices; "
          f"{int((~z['seen']).sum())} unseen")
    assert well.sum() > 0.5 * len(P) and rms <= 0.01


@pytest.mark.slow
def test_joint_light_and_albedo(sphere, tmp_path):
    folder, info, P, N, A, views = sphere
    d = json.load(open(info["scene"]))
    light = d["lights"][0]
    light["position"] = [LIGHT[0] + 0.75, LIGHT[1], LIGHT[2], 1.0]
    true_diffuse = np.asarray(light["diffuse"][:3])
    light["diffuse"] = [*(0.8 * true_diffuse), 1.0]
    start = str(tmp_path / "start.json")
    json.dump(d, open(start, "w"))
    out = str(tmp_path / "FITTED.json")
    assert main(["fit", start, "--views", info["transforms"], "--free",
                 "mesh.colors,lights[0].position,lights[0].diffuse", "-o", out, "--no-progress"]) == 0
    summary = json.load(open(str(tmp_path / "FITTED.fit.json")))
    pos = np.asarray(summary["globals"]["lights[0].position"]["value"])
    dif = np.asarray(summary["globals"]["lights[0].diffuse"]["value"])
    se = summary["globals"]["lights[0].position"]["stderr"] + summary["globals"]["lights[0].diffuse"]["stderr"]
    rms, p95 = _errors(out, A, _facing(P, N, views))
    print(f"\njoint: light {pos.round(4)} (true {LIGHT}, off {np.linalg.norm(pos - LIGHT):.4f}), diffuse {dif.round(4)} "
          f"(true {true_diffuse}), albedo RMS {rms:.4f} p95 {p95:.4f}; stderr {np.round(se, 4)}")
    assert np.linalg.norm(pos - LIGHT) <= 0.15
    assert np.all(np.abs(dif / true_diffuse - 1) <= 0.08)
    assert rms <= 0.04 and p95 <= 0.10
    assert all(s is not None and np.isfinite(s) and s > 0 for s in se)
    # the fitted light is in FITTED.json, in world coordinates (the scene's frame)
    fitted = jaxlight.load_scene(out)
    np.testing.assert_allclose(np.asarray(fitted.state.lights[0].position)[:3], pos, rtol=1e-5)


@pytest.mark.slow
def test_light_with_per_vertex_colours_is_refused(sphere, tmp_path, capsys):
    folder, info, *_ = sphere
    d = json.load(open(info["scene"]))
    d["shading"] = "PER_VERTEX"
    start = str(tmp_path / "start.json")
    json.dump(d, open(start, "w"))
    out = str(tmp_path / "FITTED.json")
    assert main(["fit", start, "--views", info["transforms"], "--free", "mesh.colors,lights[0].position", "-o", out,
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "lights[0].position" in err and "absorbed by the colours" in err and "PER_FRAGMENT" in err
    assert not os.path.exists(out)
