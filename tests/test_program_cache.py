"""Stored programs (jaxlight.program_cache): a later process reads them back instead of tracing,
gets the same results, and never trusts an entry that is damaged or for other arguments."""

import dataclasses
import hashlib
import json
import os
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental.compilation_cache import compilation_cache as cc

import jaxlight as jl
from jaxlight import cache, program_cache

SCENE = {"viewport": [24, 16], "camera": {"eye": [0, 0, 3], "center": [0, 0, 0], "up": [0, 1, 0], "fovy": 45,
                                          "near": 0.5, "far": 10},
         "lighting": True, "lights": [{"enabled": True, "position": [1, 1, 1, 0]}],
         "material": {"diffuse": [0.8, 0.3, 0.2, 1], "specular": [0.5, 0.5, 0.5, 1], "shininess": 30},
         "mesh": {"primitive": {"type": "sphere", "segments": 8, "rings": 4}}}


def affine(static, x, tree):
    scale, shift = static
    return (x * scale + tree["b"] + shift, jnp.sum(x))


@pytest.fixture
def stored(tmp_path):
    """JAX's compilation cache (and so the program cache) in a fresh folder; restored after."""
    saved = (jax.config.jax_compilation_cache_dir, jax.config.jax_enable_compilation_cache)
    program_cache.clear()
    cache.enable_compilation_cache(tmp_path / "cc")
    yield tmp_path / "cc" / program_cache.SUBFOLDER
    program_cache.clear()
    cc.set_cache_dir(saved[0])
    cc.reset_cache()
    jax.config.update("jax_enable_compilation_cache", saved[1])


def _counts():
    return dict(program_cache.stats)


def _delta(before):
    return {k: program_cache.stats[k] - before[k] for k in before}


def test_a_stored_program_is_read_back_and_gives_the_same_results(stored):
    x, tree = np.arange(5, dtype=np.float32), {"b": np.float32(0.5) * np.ones(5, np.float32)}
    before = _counts()
    first = program_cache.call("affine", affine, (2.0, 1.0), x, tree)
    assert _delta(before) == {"loaded": 0, "exported": 1, "rejected": 0}
    assert len(program_cache.entries(stored)) == 1
    program_cache.clear()  # as a new process: nothing in memory
    before = _counts()
    again = program_cache.call("affine", affine, (2.0, 1.0), x, tree)
    assert _delta(before) == {"loaded": 1, "exported": 0, "rejected": 0}
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(first[0], x * 2 + 1.5)


def test_another_shape_or_static_value_is_another_program(stored):
    tree = {"b": np.zeros(5, np.float32)}
    program_cache.call("affine", affine, (2.0, 1.0), np.ones(5, np.float32), tree)
    program_cache.clear()
    before = _counts()
    out = program_cache.call("affine", affine, (3.0, 1.0), np.ones(5, np.float32), tree)  # another static value
    np.testing.assert_array_equal(out[0], np.full(5, 4.0))
    out = program_cache.call("affine", affine, (2.0, 1.0), np.ones(6, np.float32), {"b": np.zeros(6, np.float32)})
    np.testing.assert_array_equal(out[0], np.full(6, 3.0))
    out = program_cache.call("affine", affine, (2.0, 1.0), np.ones(5, np.int32), {"b": np.zeros(5, np.int32)})
    assert out[1].dtype == jnp.int32  # sum(x) of int32
    assert _delta(before) == {"loaded": 0, "exported": 3, "rejected": 0}
    assert len(program_cache.entries(stored)) == 4


@pytest.mark.parametrize("damage", ["truncated", "one byte changed", "empty", "not a program"])
def test_a_damaged_entry_is_ignored_and_written_anew(stored, damage):
    x, tree = np.arange(4, dtype=np.float32), {"b": np.ones(4, np.float32)}
    want = program_cache.call("affine", affine, (2.0, 0.0), x, tree)
    (path,) = program_cache.entries(stored)
    blob = path.read_bytes()
    bad = {"truncated": blob[:len(blob) // 2], "empty": b"",
           "one byte changed": blob[:-10] + bytes([blob[-10] ^ 1]) + blob[-9:],
           "not a program": program_cache._MAGIC + hashlib.sha256(b"x" * 100).digest() + b"x" * 100}[damage]
    path.write_bytes(bad)
    program_cache.clear()
    before = _counts()
    got = program_cache.call("affine", affine, (2.0, 0.0), x, tree)
    assert _delta(before) == {"loaded": 0, "exported": 1, "rejected": 1}
    for a, b in zip(want, got):
        np.testing.assert_array_equal(a, b)
    program_cache.clear()
    program_cache.call("affine", affine, (2.0, 0.0), x, tree)
    assert _delta(before) == {"loaded": 1, "exported": 1, "rejected": 1}


def test_an_entry_for_other_arguments_is_not_trusted(stored, monkeypatch):
    """Even under the right name, a program that takes other arguments is recomputed."""
    monkeypatch.setattr(program_cache, "_entry_name", lambda name, key: "one" + program_cache.SUFFIX)
    tree = {"b": np.zeros(3, np.float32)}
    program_cache.call("affine", affine, (1.0, 0.0), np.ones(3, np.float32), tree)
    program_cache.clear()
    before = _counts()
    out = program_cache.call("affine", affine, (1.0, 0.0), np.ones(7, np.float32), {"b": np.zeros(7, np.float32)})
    assert out[0].shape == (7,)
    assert _delta(before) == {"loaded": 0, "exported": 1, "rejected": 1}


def test_without_a_compilation_cache_nothing_is_stored(tmp_path):
    saved = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        assert program_cache.programs_dir() is None
        before = _counts()
        out = program_cache.call("affine", affine, (2.0, 0.0), np.ones(2, np.float32), {"b": np.ones(2, np.float32)})
        np.testing.assert_array_equal(out[0], [3.0, 3.0])
        assert _delta(before) == {"loaded": 0, "exported": 0, "rejected": 0}
    finally:
        jax.config.update("jax_enable_compilation_cache", saved)


def test_traced_arguments_are_inlined(stored):
    f = jax.jit(lambda x: program_cache.call("affine", affine, (2.0, 0.0), x, {"b": x})[0])
    before = _counts()
    np.testing.assert_array_equal(f(np.ones(3, np.float32)), np.full(3, 3.0))
    g = jax.grad(lambda x: jnp.sum(program_cache.call("affine", affine, (2.0, 0.0), x, {"b": x})[0]))
    np.testing.assert_array_equal(g(np.ones(3, np.float32)), np.full(3, 3.0))
    assert _delta(before) == {"loaded": 0, "exported": 0, "rejected": 0}


@dataclasses.dataclass(frozen=True)
class _Config:
    name: str
    chart: tuple = dataclasses.field(default=(), compare=False)


def test_canonical_text_of_static_values():
    assert program_cache.canonical(frozenset({"diffuse", "ambient", "specular"})) == \
        program_cache.canonical(frozenset({"specular", "ambient", "diffuse"}))
    # every field counts, also one that equality ignores
    a, b = _Config("x", (np.zeros(3),)), _Config("x", (np.ones(3),))
    assert a == b and program_cache.canonical(a) != program_cache.canonical(b)
    assert program_cache.canonical(0.1) != program_cache.canonical(float(np.nextafter(0.1, 1.0)))
    assert program_cache.canonical((1, "1")) != program_cache.canonical((1, 1))
    with pytest.raises(TypeError, match="no canonical form"):
        program_cache.canonical(object())


@pytest.mark.slow
def test_render_from_stored_programs_equals_the_plain_render(stored):
    scene = jl.scene_from_dict(SCENE)
    program_cache.clear()
    jax.config.update("jax_enable_compilation_cache", False)
    plain = np.asarray(jl.render(scene))
    jax.config.update("jax_enable_compilation_cache", True)
    stored_first = np.asarray(jl.render(scene))
    names = sorted(p.name.split("-")[0] for p in program_cache.entries(stored))
    assert names == ["clip_positions", "rasterize", "render"]
    program_cache.clear()
    before = _counts()
    again = np.asarray(jl.render(scene))
    assert _delta(before) == {"loaded": 3, "exported": 0, "rejected": 0}
    np.testing.assert_array_equal(plain, stored_first)
    np.testing.assert_array_equal(plain, again)


@pytest.mark.slow
def test_a_second_process_reads_the_programs_back(tmp_path):
    """``jaxlight render`` twice: the second process traces nothing and writes the same image."""
    path = tmp_path / "s.json"
    path.write_text(json.dumps(SCENE))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COMPILATION_CACHE", "JAXLIGHT_CACHE"))}
    env["JAXLIGHT_CACHE_DIR"] = str(tmp_path / "cc")
    env["JAX_LOG_COMPILES"] = "1"

    def run(out):
        p = subprocess.run([sys.executable, "-m", "jaxlight.cli", "render", str(path), "-o", str(tmp_path / out)],
                           env=env, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr
        return p.stderr

    def traced(log):
        return sorted(re.findall(r"Finished tracing (\w+) for jit", log))

    assert {"_kernel_program", "_render_program"} <= set(traced(run("a.npy")))
    assert set(traced(run("b.npy"))) == {"call"}  # read back: only the stored programs' calls, nothing of jaxlight
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "b.npy"))
    assert len(program_cache.entries(tmp_path / "cc" / program_cache.SUBFOLDER)) == 3
