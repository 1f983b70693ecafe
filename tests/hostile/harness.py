"""The case table's harness: a :class:`Case` is files to create, a command line and what must
come back. :func:`run_case` runs ``jaxlight.cli.main`` in-process in a fresh folder and checks,
for every case: the exit status; no traceback and only ``jaxlight: ...`` lines on stderr (one
``jaxlight: error:`` line for status 2); the fragments (the field or the file named) in the
message; every input byte-identical afterwards; no temporary file; and no new file unless the
command succeeded, when exactly the expected outputs exist and are finite."""

from __future__ import annotations

import dataclasses
import faulthandler
import io
import json
import os
import stat
import sys
from pathlib import Path
from typing import Callable

import numpy as np

from jaxlight.cli import main

TRI = {"positions": [[0, 0, -1], [1, 0, -1], [0, 1, -1]], "triangles": [[0, 1, 2]]}
BASE = {"lighting": True, "lights": [{"enabled": True}], "viewport": [8, 8], "mesh": TRI}
OBJ = "v 0 0 -1\nv 1 0 -1\nv 0 1 -1\nf 1 2 3\n"
HANG_LIMIT_S = 120  # a case that blocks (a FIFO opened for reading) ends the run with a traceback


def scene(**fields) -> dict:
    """BASE with top-level fields replaced (``None`` removes one)."""
    out = {**BASE, **fields}
    return {k: v for k, v in out.items() if v is not None}


def light(**fields) -> dict:
    return scene(lights=[{"enabled": True, **fields}])


def raw(obj, **marks) -> str:
    """``obj`` as JSON with the strings ``"@NAME@"`` replaced by raw text (``marks[NAME]``)."""
    text = json.dumps(obj)
    for name, value in marks.items():
        text = text.replace(f'"@{name}@"', value)
    return text


def npy(a) -> bytes:
    f = io.BytesIO()
    np.save(f, np.asarray(a), allow_pickle=False)
    return f.getvalue()


@dataclasses.dataclass(frozen=True)
class Case:
    id: str
    category: str
    argv: tuple
    code: int
    says: tuple = ()
    files: dict = dataclasses.field(default_factory=dict)
    make: Callable[[Path], None] | None = None
    outputs: tuple = ()
    patch: dict = dataclasses.field(default_factory=dict)
    root_skips: bool = False  # chmod does not stop root
    slow: bool = False  # compiles a program of its own (a render of its own geometry, a fit)


def case(id, category, argv, code, says=(), **kw) -> Case:
    argv = tuple(argv.split()) if isinstance(argv, str) else tuple(argv)
    return Case(id, category, argv, code, (says,) if isinstance(says, str) else tuple(says), **kw)


def _write(d: Path, files: dict) -> None:
    for name, content in files.items():
        p = d / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, (dict, list)):
            p.write_text(json.dumps(content))
        elif isinstance(content, str):
            p.write_text(content)
        else:
            p.write_bytes(content)


def snapshot(d: Path) -> dict:
    """Every entry under ``d``: its bytes (regular files), link target or kind."""
    out = {}
    for root, dirs, files in os.walk(d):
        for name in dirs + files:
            p = Path(root) / name
            st = os.lstat(p)
            rel = str(p.relative_to(d))
            if stat.S_ISREG(st.st_mode):
                out[rel] = p.read_bytes()
            elif stat.S_ISLNK(st.st_mode):
                out[rel] = ("link", os.readlink(p))
            else:
                out[rel] = ("kind", stat.S_IFMT(st.st_mode))
    return out


def _check_output(path: Path) -> None:
    if path.suffix == ".npy":
        a = np.load(path)
        assert a.dtype == np.float32 and np.all(np.isfinite(a)), path
    elif path.suffix == ".json":
        from jaxlight.scene import load_scene

        load_scene(path, allow_outside=True)
    else:
        assert path.stat().st_size > 0, path


def run_case(c: Case, d: Path, capsys, monkeypatch) -> str:
    """Run ``c`` in the empty folder ``d`` (made the current directory); return stderr."""
    monkeypatch.chdir(d)
    _write(d, c.files)
    if c.make is not None:
        c.make(d)
    for target, value in c.patch.items():
        monkeypatch.setattr(target, value)
    before = snapshot(d)
    faulthandler.dump_traceback_later(HANG_LIMIT_S, exit=True, file=sys.__stderr__)
    try:
        code = main(list(c.argv))
    finally:
        faulthandler.cancel_dump_traceback_later()
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == c.code, f"exit {code}, expected {c.code}: {err}"
    assert "Traceback" not in err, err
    assert all(line.startswith("jaxlight: ") for line in lines), err
    if c.code == 2:
        assert sum(line.startswith("jaxlight: error: ") for line in lines) == 1 and lines[-1].startswith(
            "jaxlight: error: "), err
    for fragment in c.says:
        assert fragment in err, f"{fragment!r} not in {err!r}"
    after = snapshot(d)
    for name, content in before.items():
        assert after.get(name) == content, f"input {name} changed"
    assert not [n for n in after if n.endswith(".tmp")], sorted(after)
    new = sorted(set(after) - set(before))
    if c.code == 0:
        assert new == sorted(c.outputs), new
        for name in new:
            _check_output(d / name)
    else:
        assert not new, f"exit {code} but wrote {new}"
    return err
