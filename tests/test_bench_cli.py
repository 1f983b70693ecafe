"""``jaxlight bench`` / ``python -m jaxlight.bench``: a smoke run at the smallest sizes writes a
well-formed report (JSON of every measurement, Markdown, PNG plots); the report's pieces on
their own; the command's errors."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from PIL import Image

from jaxlight import cli

MACHINE_KEYS = ("cpu", "cores", "jax", "backend", "devices")


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    rc = cli.main(["bench", "--size", "smoke", "--only", "lighting", "accuracy", "--out", str(out)])
    return rc, out


@pytest.mark.slow
def test_smoke_run_succeeds_and_writes_the_report(smoke):
    rc, out = smoke
    assert rc == 0, (out / "report.md").read_text() if (out / "report.md").exists() else "no report"
    for name in ("report.json", "report.md", "lighting.json", "lighting.md", "accuracy.json", "accuracy.md",
                 "lighting.png", "accuracy_kernel.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name


@pytest.mark.slow
def test_report_json_records_every_measurement_with_machine_spread_compile_and_memory(smoke):
    _, out = smoke
    report = json.loads((out / "report.json").read_text())
    assert report["size"] == "smoke"
    assert {n: s["status"] for n, s in report["suites"].items()} == {"lighting": "ok", "accuracy": "ok"}
    ms = report["measurements"]
    suites = {m["suite"] for m in ms}
    assert suites == {"lighting", "accuracy"}
    # lighting: forward, backward and NumPy of one case, and forward and backward of every
    # evaluation side by side; accuracy: f32 and f64
    from jaxlight.bench.bench_lighting import VARIANTS

    assert sum(m["suite"] == "lighting" for m in ms) == 3 + 2 * len(VARIANTS)
    assert sum(m["suite"] == "accuracy" for m in ms) == 2
    for m in ms:
        assert all(m["machine"].get(k) for k in MACHINE_KEYS), m["machine"]
        assert 0 < m["min_ms"] <= m["median_ms"] <= m["max_ms"], m
        assert m["repeats"] >= 3
        assert m["peak_rss_mib"] > 50  # a Python process with JAX: tens of MiB at least
    compiled = [m for m in ms if m["path"].endswith(("forward", "backward")) or m["suite"] == "accuracy"]
    assert compiled and all(m["compile_s"] > 0 for m in compiled)
    assert all(m["compile_s"] is None for m in ms if m["path"].endswith("numpy"))
    # the suites' own numbers are in there, and they are real: float64 beats float32
    kernel = report["suites"]["accuracy"]["results"]["kernel"]["points"]
    err = {p["dtype"]: p["max_abs"] for p in kernel}
    assert 0 <= err["float64"] < 1e-12 < err["float32"] < 1e-4


@pytest.mark.slow
def test_report_markdown_links_existing_plots_and_embeds_the_suites(smoke):
    _, out = smoke
    md = (out / "report.md").read_text()
    assert "## Per-vertex lighting" in md and "## Error against run time" in md
    assert "backend **cpu**" in md or "backend **" in md
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert "lighting.png" in links and "accuracy_kernel.png" in links
    for link in links:
        with Image.open(out / link) as im:
            im.verify()
        with Image.open(out / link) as im:
            assert im.format == "PNG" and im.size[0] >= 300 and im.size[1] >= 200
            # not a blank canvas
            assert np.asarray(im.convert("L")).std() > 5


def test_pareto_front():
    from jaxlight.bench.report import pareto_front

    pts = [(1.0, 5.0), (2.0, 3.0), (3.0, 4.0), (0.5, 10.0), (4.0, 0.0)]
    assert pareto_front(pts) == [3, 0, 1, 4]  # (3, 4) is beaten by (2, 3)


def test_image_pareto_plot_and_flattening(tmp_path):
    """The image plot (not drawn at size smoke) and the flattening of nested timings."""
    from jaxlight.bench import report

    t = lambda ms: {"median_ms": ms, "min_ms": ms * 0.9, "max_ms": ms * 1.2, "repeats": 5}
    res = {"machine": {"cpu": "x", "cores": 2, "jax": "0", "backend": "cpu", "devices": ["cpu:0"]},
           "images": {"title": "t", "points": [
               {"mode": "hard", "label": "hard", "time": t(2.0), "compile_s": 1.0, "peak_rss_mib": 300.0,
                "max_abs": 2e-6, "mean_abs": 1e-7, "share_differ": 0.0},
               {"mode": "soft", "label": "soft a", "time": t(5.0), "compile_s": 2.0, "peak_rss_mib": 310.0,
                "max_abs": 1.0, "mean_abs": 1e-2, "share_differ": 0.02, "sigma": 1e-5}]}}
    assert report.plot_accuracy_images(res, tmp_path / "a.png")
    with Image.open(tmp_path / "a.png") as im:
        assert im.format == "PNG"
        drawn = np.asarray(im.convert("L"), np.float64)
    # the points are drawn: moving one changes the picture (axes and titles alone would not)
    moved = {**res, "images": {**res["images"], "points": [res["images"]["points"][0],
                                                            {**res["images"]["points"][1], "time": t(9.0)}]}}
    assert report.plot_accuracy_images(moved, tmp_path / "b.png")
    with Image.open(tmp_path / "b.png") as im:
        other = np.asarray(im.convert("L"), np.float64)
    assert other.shape != drawn.shape or np.abs(other - drawn).sum() > 0
    ms = report.measurements("accuracy", res)
    assert [m["path"] for m in ms] == ["images.points[0].time", "images.points[1].time"]
    assert [m["compile_s"] for m in ms] == [1.0, 2.0] and [m["peak_rss_mib"] for m in ms] == [300.0, 310.0]
    assert ms[1]["context"]["sigma"] == 1e-5 and ms[1]["context"]["mode"] == "soft"


@pytest.mark.parametrize("argv, message", [
    (["bench", "--only", "nope"], "--only nope: unknown suite; allowed: lighting"),
    (["bench", "--quick", "--size", "full"], "contradict"),
    (["bench", "--size", "huge"], "invalid choice"),
])
def test_bench_errors_name_the_option(argv, message, capsys, tmp_path):
    assert cli.main(argv + ["--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxlight: error:") and message in err
    assert not (tmp_path / "o").exists()


def test_absent_suites_are_skipped_with_a_note(tmp_path, monkeypatch):
    from jaxlight.bench import driver

    # every suite's module exists in this tree: take one away to see the note
    assert driver._module_exists("fit")
    real = driver._module_exists
    monkeypatch.setattr(driver, "_module_exists", lambda name: name != "fit" and real(name))
    st = driver.run_suite("fit", "smoke", tmp_path, tmp_path)
    assert st["status"] == "skipped" and "does not exist" in st["reason"]
    assert f"{driver.MODULES['fit']}.py" in st["reason"]
    monkeypatch.setattr(driver, "_module_exists", real)
    st = driver.run_suite("render", "smoke", tmp_path, tmp_path)
    assert st["status"] == "skipped" and "smoke" in st["reason"]
