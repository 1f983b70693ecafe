"""The compilation cache (jaxlight.cache): where it lives, the command line's switches, `jaxlight
cache info | clear`, and a second process that compiles nothing."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from jaxlight import cache
from jaxlight.cli import main

SCENE = {"viewport": [24, 16], "camera": {"eye": [0, 0, 3], "center": [0, 0, 0], "up": [0, 1, 0], "fovy": 45,
                                          "near": 0.5, "far": 10},
         "lighting": True, "lights": [{"enabled": True, "position": [1, 1, 1, 0]}],
         "mesh": {"primitive": {"type": "sphere", "segments": 8, "rings": 4}}}


def test_the_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv(cache.ENV_DIR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    if sys.platform.startswith("linux"):
        assert cache.cache_dir() == tmp_path / "xdg" / "jaxlight" / "jax"
        monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")  # the XDG spec: absolute paths only
        assert cache.cache_dir() == Path.home() / ".cache" / "jaxlight" / "jax"
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "mine"))
    assert cache.cache_dir() == tmp_path / "mine"
    for value, off in (("0", True), ("off", True), ("1", False), ("", False)):
        monkeypatch.setenv(cache.ENV_SWITCH, value)
        assert cache.disabled_by_env() is off
    monkeypatch.setenv(cache.ENV_SWITCH, "maybe")
    with pytest.raises(ValueError, match="JAXLIGHT_CACHE = 'maybe'"):
        cache.disabled_by_env()


def test_info_and_clear_touch_only_the_cache_s_files(tmp_path, capsys):
    folder = tmp_path / "c"
    folder.mkdir()
    for name in ("jit_f-abc-cache", "jit_f-abc-atime", "jit_g-def-cache"):
        (folder / name).write_bytes(b"x" * 100)
    (folder / "notes.txt").write_text("mine")
    (folder / "programs").mkdir()
    (folder / "programs" / "render-0123.jlxp").write_bytes(b"z" * 50)  # a stored program (program_cache)
    info = cache.cache_info(folder)
    assert (info.entries, info.programs, info.size_bytes, info.exists) == (2, 1, 350, True)
    assert main(["cache", "info", "--cache-dir", str(folder)]) == 0
    out = capsys.readouterr().out
    assert str(folder) in out and "2 compiled programs and 1 traced programs" in out and "350 bytes" in out
    assert main(["--cache-dir", str(folder), "cache", "clear"]) == 0
    assert "removed 2 compiled programs and 1 traced programs" in capsys.readouterr().out
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]  # someone else's file stays
    (folder / "notes.txt").unlink()
    (folder / "jit_h-1-cache").write_bytes(b"y")
    cache.clear_cache(folder)
    assert not folder.exists()  # emptied: the folder goes too
    assert main(["cache", "info", "--cache-dir", str(folder)]) == 0
    assert "empty (no folder yet)" in capsys.readouterr().out


@pytest.mark.slow
def test_the_command_line_restores_jax_s_settings_in_process(tmp_path, capsys):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(SCENE))
    before = (jax.config.jax_compilation_cache_dir, jax.config.jax_enable_compilation_cache)
    assert main(["render", str(path), "-o", str(tmp_path / "a.npy"), "--cache-dir", str(tmp_path / "cc")]) == 0
    assert cache.cache_info(tmp_path / "cc").entries > 0  # it went there
    assert main(["--no-cache", "render", str(path), "-o", str(tmp_path / "b.npy")]) == 0
    assert (jax.config.jax_compilation_cache_dir, jax.config.jax_enable_compilation_cache) == before
    assert main(["render", str(path), "-o", str(tmp_path / "c.npy"), "--cache-dir", str(path)]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err


@pytest.mark.slow
def test_a_second_process_compiles_nothing_and_no_cache_writes_nothing(tmp_path):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(SCENE))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COMPILATION_CACHE", "JAXLIGHT_CACHE"))}
    env["JAXLIGHT_CACHE_DIR"] = str(tmp_path / "cc")

    def run(*extra):
        p = subprocess.run([sys.executable, "-m", "jaxlight.cli", *extra, "render", str(path), "-o",
                            str(tmp_path / "a.png")], env=env, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr
        return p

    run()
    first = cache.cache_info(tmp_path / "cc")
    assert first.entries >= 3  # the rasterizer, the shading and the small programs around them
    run()
    assert cache.cache_info(tmp_path / "cc").entries == first.entries  # every program found in the cache
    env["JAXLIGHT_CACHE_DIR"] = str(tmp_path / "other")
    run("--no-cache")
    assert not (tmp_path / "other").exists()
