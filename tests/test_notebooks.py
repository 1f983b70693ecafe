"""The teaching notebooks (``notebooks/*.ipynb``): stored clean, and each one runs from a clean
kernel without an error.

Every notebook asserts, in its own cells, facts it teaches against closed-form numbers or a
NumPy evaluation of the formula (the ``assert`` statements inside), so executing it is a test.
The kernel runs with the working directory ``notebooks/``, the repository on ``PYTHONPATH``
(so the notebooks import this checkout's ``jaxlight`` and ``fit``) and JAX's persistent
compilation cache in the same folder as ``tests/conftest.py`` uses, so reruns are fast.
"""

import os
import pathlib
import re

import nbformat
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
NOTEBOOKS = ROOT / "notebooks"
PATHS = sorted(NOTEBOOKS.glob("*.ipynb"))
CACHE = pathlib.Path(os.environ.get("JAXLIGHT_TEST_CACHE", ROOT / ".jax_cache"))
CELL_TIMEOUT_S = 300
# Files outside the repository that the notebooks once cited: the repository must stand alone.
OUTSIDE = re.compile(r"\.\./shared|shared/|seed/|SPEC\.md|MESA_NOTES|SCENE_FORMAT|PERF_NOTES|DESIGN\.md")
LINK = re.compile(r"\]\(([^)\s]+)\)")
DIFFERS = "../docs/lighting-model.md#where-the-lecture-differs-from-opengl"


def _ids(paths):
    return [p.stem for p in paths]


def test_there_are_notebooks():
    assert len(PATHS) >= 6, f"expected the teaching notebooks in {NOTEBOOKS}, found {[p.name for p in PATHS]}"


@pytest.mark.parametrize("path", PATHS, ids=_ids(PATHS))
def test_notebook_is_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name}: cell {i} is stored with outputs; clear them"
            assert cell.execution_count is None, f"{path.name}: cell {i} is stored with an execution count"
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert "\nassert " in "\n" + code or "\n    assert " in code, f"{path.name}: asserts nothing it teaches"
    text = "\n".join(c.source for c in nb.cells if c.cell_type == "markdown")
    assert "differs from OpenGL" in text, f"{path.name}: does not name where the lecture differs from OpenGL"


def _anchor(heading):
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces -> '-'."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _broken_links(markdown, folder):
    """The relative links of ``markdown`` (in ``folder``) whose file or heading does not exist."""
    broken = []
    for target in LINK.findall(markdown):
        if re.match(r"[a-z]+://", target):
            continue
        file, _, anchor = target.partition("#")
        resolved = (folder / file).resolve() if file else None
        if resolved is None or not resolved.is_file() or ROOT not in resolved.parents:
            broken.append(target)
        elif anchor:
            headings = re.findall(r"^#+ (.+)$", resolved.read_text(encoding="utf-8"), re.M)
            if anchor not in {_anchor(h) for h in headings}:
                broken.append(target)
    return broken


@pytest.mark.parametrize("path", PATHS, ids=_ids(PATHS))
def test_notebook_reads_as_a_lesson(path):
    """Opens with what it teaches and the lecture's part it follows, ends with where the lecture
    differs from OpenGL, shows rendered images sRGB-encoded, and cites only files that exist in
    the repository."""
    nb = nbformat.read(path, as_version=4)
    text = "\n".join(c.source for c in nb.cells)
    assert not OUTSIDE.findall(text), f"{path.name}: cites files outside the repository: {OUTSIDE.findall(text)}"
    markdown = "\n".join(c.source for c in nb.cells if c.cell_type == "markdown")
    assert not _broken_links(markdown, NOTEBOOKS), f"{path.name}: broken links {_broken_links(markdown, NOTEBOOKS)}"

    opening = nb.cells[0]
    assert opening.cell_type == "markdown" and opening.source.startswith("# "), f"{path.name}: no title cell"
    assert "This notebook teaches" in opening.source, f"{path.name}: the first cell does not say what it teaches"
    assert "Luminarea obiectelor" in opening.source, f"{path.name}: the first cell does not name the lecture"

    sections = [c for c in nb.cells if c.cell_type == "markdown" and c.source.startswith("## ")]
    last = sections[-1]
    assert last.source.startswith("## Where the lecture differs from OpenGL"), (
        f"{path.name}: the last section is {last.source.splitlines()[0]!r}")
    assert DIFFERS in last.source, f"{path.name}: the last section does not link to {DIFFERS}"

    # A rendered (linear) image is shown sRGB-encoded; only colour-mapped numbers are not.
    for cell in nb.cells:
        if cell.cell_type == "code":
            for line in cell.source.splitlines():
                if "imshow(" in line:
                    assert "for_display(" in line or "cmap=" in line, f"{path.name}: {line.strip()}"


def test_the_table_of_contents():
    readme = NOTEBOOKS / "README.md"
    text = readme.read_text(encoding="utf-8")
    assert not OUTSIDE.findall(text), f"README.md cites files outside the repository: {OUTSIDE.findall(text)}"
    assert not _broken_links(text, NOTEBOOKS), f"README.md: broken links {_broken_links(text, NOTEBOOKS)}"
    listed = {t for t in LINK.findall(text) if t.endswith(".ipynb")}
    assert listed == {p.name for p in PATHS}, f"README.md lists {sorted(listed)}"


@pytest.mark.slow
@pytest.mark.parametrize("path", PATHS, ids=_ids(PATHS))
def test_notebook_runs_from_a_clean_kernel(path, monkeypatch):
    from nbclient import NotebookClient

    pythonpath = os.environ.get("PYTHONPATH", "")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(ROOT), pythonpath) if p))
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(CACHE))
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    # (The rasterizers check their capacities on the host when called eagerly, so their
    # compiled kernels hold no host callback and do go to the persistent cache.)
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                            resources={"metadata": {"path": str(NOTEBOOKS)}})
    client.execute()  # raises CellExecutionError (with the cell and traceback) on any error
    images = sum(1 for c in nb.cells if c.cell_type == "code" for o in c.outputs
                 if "image/png" in o.get("data", {}))
    assert images >= 1, f"{path.name}: drew no figure"
