"""The README is for users: every Python snippet and every `jaxlight` command in it runs as
written (in document order, in a fresh folder holding a copy of examples/), every file it
names exists, and it stays under 10 KB."""

import os
import re
import runpy
import sys
import shlex
import shutil
import pathlib

import pytest

ROOT = pathlib.Path(__file__).parent.parent
README = (ROOT / "README.md").read_text()


def snippets():
    """("python", code), ("jaxlight", argv) and ("script", argv) items in document order."""
    items = []
    pattern = r"```python\n(.*?)```|^    (jaxlight [^\n]*)$|^    python (examples/[^\n]*)$"
    for m in re.finditer(pattern, README, re.S | re.M):
        if m.group(1) is not None:
            items.append(("python", m.group(1)))
        elif m.group(2) is not None:
            items.append(("jaxlight", shlex.split(m.group(2))[1:]))
        else:
            items.append(("script", shlex.split(m.group(3))))
    return items


def test_readme_is_short_and_names_only_files_that_exist():
    assert len(README.encode()) <= 10 * 1024
    assert "BENCHMARK_TABLE" not in README
    links = re.findall(r"\]\(([^)#]+)\)", README)
    paths = set(links) | set(re.findall(r"`((?:docs|examples|notebooks|jaxlight|fit|tests)/[^`\s]*)`", README))
    assert links, "the README links into docs/"
    for p in paths:
        assert (ROOT / p).exists(), f"README names {p}, which is not in the repository"


@pytest.mark.slow
def test_readme_snippets_run_as_written(tmp_path, monkeypatch):
    from jaxlight.cli import main

    shutil.copytree(ROOT / "examples", tmp_path / "examples")
    monkeypatch.chdir(tmp_path)
    items = snippets()
    assert sum(kind == "python" for kind, _ in items) >= 5 and any(kind == "jaxlight" for kind, _ in items)
    for kind, item in items:
        if kind == "python":
            exec(compile(item, "README.md", "exec"), {"__name__": "__readme__"})
        elif kind == "script":
            monkeypatch.setattr(sys, "argv", item)
            with pytest.raises(SystemExit) as exit_:
                runpy.run_path(item[0], run_name="__main__")
            assert exit_.value.code in (0, None), item
        else:
            if item[:1] == ["demo"]:
                continue  # the set-up command; tests/test_cli.py runs the demo
            assert main(item + ["--no-progress"] if item[:1] == ["fit"] else item) == 0, item
    for name in ("sphere.png", "sphere.exr", "photo.png", "fitted.json", "capture/FITTED.json"):
        assert os.path.getsize(name) > 0, name
