"""The hostile-input table (issue 21), in-process: every case of ``cases_json`` and
``cases_files`` through :func:`tests.hostile.harness.run_case`."""

from __future__ import annotations

import collections
import os

import pytest

from . import cases_files, cases_json
from .harness import run_case

CASES = cases_json.CASES + cases_files.CASES


def test_the_table_covers_every_category_with_150_cases():
    counts = collections.Counter(c.category for c in CASES)
    assert len(CASES) >= 150 and len({c.id for c in CASES}) == len(CASES)
    for category in ("malformed JSON", "deep JSON", "encoding", "numbers", "unknown fields", "types", "shapes",
                     "GL ranges", "huge sizes", "empty meshes and bad indices", "bad mesh files", "escaping mesh files",
                     "non-regular files", "homogeneous w, far lights, normals", "cameras and triangles", "fit targets",
                     "-o paths and extensions", "outputs equal to inputs", "CLI misuse", "float32 overflow", "spot cone"):
        assert counts[category] >= 2, category


@pytest.mark.parametrize("c", [pytest.param(c, id=c.id, marks=[pytest.mark.slow] if c.slow else []) for c in CASES])
def test_case(c, tmp_path, capsys, monkeypatch):
    if c.root_skips and os.geteuid() == 0:
        pytest.skip("root is not stopped by file permissions")
    work = tmp_path / "work"
    work.mkdir()
    run_case(c, work, capsys, monkeypatch)
