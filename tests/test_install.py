"""The product after a plain ``pip install``: the built wheel installed into a fresh virtual
environment (no extras, not editable, nothing from this checkout on the path), and every
subcommand run once from an empty folder, checking exit codes and outputs.

pip may fetch the dependencies from the machine's package index or its cache (the venv is
clean: ``--system-site-packages`` is not used), so this takes a minute or more: slow.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import venv
from pathlib import Path

import numpy as np
import pytest

import jaxlight

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
CAMERA = {"eye": [0, 0, 3], "center": [0, 0, 0], "up": [0, 1, 0], "fovy": 45, "near": 0.5, "far": 10}
TRUE = {"viewport": [32, 32], "camera": CAMERA, "lighting": True,
        "lights": [{"enabled": True, "position": [1, 1, 2, 0]}],
        "material": {"diffuse": [0.7, 0.35, 0.2, 1]},
        "mesh": {"primitive": {"type": "sphere", "segments": 16, "rings": 8}}}


def _run(argv, cwd, env, timeout=900, ok=True):
    p = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    if ok:
        assert p.returncode == 0, f"{argv}: exit {p.returncode}\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}"
    return p


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(the venv's bin folder, an empty working folder, the environment to run in)."""
    tmp = tmp_path_factory.mktemp("install")
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTHON", "JAX_COMPILATION_CACHE", "JAXLIGHT_", "VIRTUAL_ENV"))}
    env["JAXLIGHT_CACHE_DIR"] = str(tmp / "cache")  # not the user's own cache folder
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    # the wheel, as a user or a package index would build it (build isolation: its own setuptools)
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp / "dist"), str(ROOT)], tmp, env)
    (wheel,) = (tmp / "dist").glob("jaxlight-*.whl")
    venv.create(tmp / "v", with_pip=True, clear=True)
    bin_ = tmp / "v" / ("Scripts" if os.name == "nt" else "bin")
    _run([str(bin_ / "python"), "-m", "pip", "install", "-q", str(wheel)], tmp, env)
    work = tmp / "empty"
    work.mkdir()
    return bin_, work, env


def test_the_package_comes_from_the_venv_with_its_version(installed):
    bin_, work, env = installed
    p = _run([str(bin_ / "python"), "-c", "import jaxlight, fit; print(jaxlight.__version__, jaxlight.__file__, "
              "fit.__file__)"], work, env)
    version, jl_file, fit_file = p.stdout.split()
    assert version == jaxlight.__version__
    assert str(bin_.parent) in jl_file and str(bin_.parent) in fit_file and str(ROOT) not in jl_file
    assert _run([str(bin_ / "jaxlight"), "--version"], work, env).stdout.strip() == f"jaxlight {jaxlight.__version__}"
    extras = _run([str(bin_ / "python"), "-c", "import importlib.util as u; print(u.find_spec('optax'), "
                   "u.find_spec('OpenGL'), u.find_spec('tqdm') is not None)"], work, env).stdout.split()
    assert extras == ["None", "None", "True"]  # a plain install: no optax, no PyOpenGL; tqdm is a dependency


def test_demo_shade_render_fit_cache_from_an_empty_folder(installed):
    bin_, work, env = installed
    jl = str(bin_ / "jaxlight")
    p = _run([jl, "demo", "--size", "64", "48"], work, env)
    assert "wrote" in p.stdout
    from PIL import Image

    with Image.open(work / "demo.png") as im:
        assert im.size == (64, 48) and im.mode == "RGBA"

    (work / "true.json").write_text(json.dumps(TRUE))
    start = {**TRUE, "material": {"diffuse": [0.5, 0.5, 0.5, 1]}}
    (work / "start.json").write_text(json.dumps(start))
    _run([jl, "shade", "true.json", "-o", "colours.npy"], work, env)
    colours = np.load(work / "colours.npy")
    assert colours.shape[1] == 4 and np.isfinite(colours).all() and colours[:, :3].max() > 0.1

    _run([jl, "render", "true.json", "-o", "target.exr"], work, env)
    p = _run([jl, "render", "true.json", "-o", "a.png"], work, env)
    assert "first frame" in p.stderr and "warning" not in p.stderr
    with Image.open(work / "a.png") as im:
        assert im.size == (32, 32)

    p = _run([jl, "fit", "start.json", "--target", "target.exr", "--free", "front.diffuse", "-o", "fitted.json",
              "--max-steps", "30"], work, env)
    assert "front.diffuse" in p.stdout
    fitted = json.loads((work / "fitted.json").read_text())
    np.testing.assert_allclose(fitted["material"]["front"]["diffuse"][:3], [0.7, 0.35, 0.2], rtol=1e-2)
    assert fitted["mesh"] == TRUE["mesh"]  # the primitive is kept, not inlined
    assert (work / "fitted_side_by_side.png").is_file()

    # Adam needs the optional optax: one line that names the extra, nothing written
    p = _run([jl, "fit", "start.json", "--target", "target.exr", "--free", "front.diffuse", "-o", "adam.json",
              "--solver", "adam"], work, env, ok=False)
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2 and err[-1].startswith("jaxlight: error: ") and "jaxlight[adam]" in err[-1], p.stderr
    assert "Traceback" not in p.stderr and not (work / "adam.json").exists()

    p = _run([jl, "cache", "info"], work, env)
    m = re.search(r"(\d+) compiled programs", p.stdout)
    assert env["JAXLIGHT_CACHE_DIR"] in p.stdout and m and int(m.group(1)) > 0


def test_bench_runs_and_skips_the_mesa_comparisons_with_a_reason(installed):
    bin_, work, env = installed
    p = _run([str(bin_ / "jaxlight"), "bench", "--size", "quick", "--only", "accuracy", "--out", "b"], work, env)
    report = (work / "b" / "report.md").read_text()
    assert "PyOpenGL is not installed" in report  # the images against Mesa: skipped, with why
    results = json.loads((work / "b" / "report.json").read_text())
    assert results["suites"]["accuracy"]["status"] == "ok", results["suites"]["accuracy"]
    assert "matplotlib is not installed" in results["plots_not_drawn"]  # no plots, said so
    assert "wrote" in p.stderr
