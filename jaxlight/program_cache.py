"""Programs kept between processes: a warm start that neither traces nor lowers.

JAX's persistent compilation cache (:mod:`jaxlight.cache`) skips XLA's compilation in a new
process, but JAX still traces every jitted function and lowers it to StableHLO before it can
look the compiled code up: seconds for a capture fit's linearisation. :func:`call` keeps the
lowered program itself, exported with :func:`jax.export.export`, in ``programs/`` inside the
compilation cache folder; a later process reads it back (:func:`jax.export.deserialize`) and
calls it, and its compilation then hits JAX's cache. Without a compilation cache (JAX's is
off, or has no folder) and where JAX has several devices, :func:`call` is a plain ``jax.jit``.

    out = program_cache.call("render", _render_flat, static, state, mesh)   # fun(static, *args)

* ``fun(static, *args)`` is a pure function: ``static`` its hashable configuration (frozen
  dataclasses, tuples, strings, numbers, NumPy arrays ...), ``args`` pytrees of arrays, the
  only traced inputs (nothing else may be closed over); it returns a tuple, list or dict of
  arrays (a custom pytree would not serialize: callers rebuild theirs from the leaves).
* An entry is named by a SHA-256 of everything that decides the program: ``name``, the
  source of jaxlight and of ``fun``'s top-level package (every ``.py`` file), the JAX and
  jaxlib versions, the backend, the numerics flags (x64, matmul precision, dtype
  promotion), ``static`` (:func:`canonical`), the argument structure and every leaf's shape
  and dtype. A file that cannot be read, whose checksum or header does not match, or whose
  program does not take these arguments is ignored and written anew, never trusted.
* The entries are code, as JAX's own cache entries are: keep the folder private (it is the
  compilation cache's folder). ``jaxlight cache clear`` removes them with the rest.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import hashlib
import importlib.util
import os
import re
import sys
import uuid
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

__all__ = ["Program", "call", "canonical", "clear", "entries", "prepare", "programs_dir", "MEMO_SIZE", "SUBFOLDER",
           "SUFFIX", "stats"]

SUBFOLDER = "programs"
SUFFIX = ".jlxp"
_MAGIC = b"jaxlight-program 1\n"
MEMO_SIZE = 64  # programs held in memory (the least recently used is dropped; it stays on disk)
_memo: collections.OrderedDict = collections.OrderedDict()  # (name, fun, static's text, ...) -> Program
_sources: dict[str, str] = {}
stats = {"loaded": 0, "exported": 0, "rejected": 0}  # this process's entries (for tests and benchmarks)


def programs_dir() -> Path | None:
    """The folder of stored programs: ``programs/`` in JAX's compilation cache folder, or
    None while the persistent compilation cache is off."""
    folder = jax.config.jax_compilation_cache_dir
    if not folder or not jax.config.jax_enable_compilation_cache:
        return None
    return Path(folder) / SUBFOLDER


def entries(folder: Path) -> list[Path]:
    """The stored programs in ``folder`` (a ``programs/`` folder)."""
    try:
        return [p for p in folder.iterdir() if p.is_file() and p.name.endswith(SUFFIX)]
    except (FileNotFoundError, NotADirectoryError):
        return []


def canonical(x) -> str:
    """A text that is equal for equal static values in every process (no ids, no hash
    order): TypeError for a value that is not plain data."""
    if x is None or isinstance(x, (bool, int, str, bytes)):
        return repr(x)
    if isinstance(x, float):
        return repr(x)  # exact: repr round-trips
    if isinstance(x, enum.Enum):
        return f"{type(x).__qualname__}.{x.name}"
    if isinstance(x, (tuple, list)):
        return f"{type(x).__name__}({','.join(canonical(v) for v in x)})"
    if isinstance(x, (set, frozenset)):
        return f"set({','.join(sorted(canonical(v) for v in x))})"
    if isinstance(x, dict):
        items = sorted((canonical(k), canonical(v)) for k, v in x.items())
        return f"dict({','.join(f'{k}:{v}' for k, v in items)})"
    if isinstance(x, (np.ndarray, np.generic, jax.Array)):
        a = np.ascontiguousarray(np.asarray(x))
        return f"array({a.dtype.str},{a.shape},{hashlib.sha256(a.tobytes()).hexdigest()})"
    if dataclasses.is_dataclass(x) and not isinstance(x, type):  # Equinox modules too
        fields = ",".join(f"{f.name}={canonical(getattr(x, f.name))}" for f in dataclasses.fields(x))
        return f"{type(x).__module__}.{type(x).__qualname__}({fields})"
    raise TypeError(f"program_cache: a static value of type {type(x).__name__} ({x!r:.80}) has no canonical form; "
                    "allowed: None, bool, int, float, str, enums, tuples, lists, sets, dicts, arrays, dataclasses")


def _source_hash(package: str) -> str:
    """SHA-256 of the source of the top-level module ``package``: every .py file of a
    package, the one file of a module."""
    if package not in _sources:
        mod = sys.modules.get(package)
        path = getattr(mod, "__file__", None)
        h = hashlib.sha256(package.encode())
        if path:
            root = Path(path).parent
            files = sorted(root.rglob("*.py")) if hasattr(mod, "__path__") else [Path(path)]
            for p in files:
                h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
        _sources[package] = h.hexdigest()
    return _sources[package]


def _flags() -> str:
    """The configuration that changes what a function traces to."""
    c = jax.config
    return (f"x64 {c.jax_enable_x64} precision {c.jax_default_matmul_precision} "
            f"promotion {c.jax_numpy_dtype_promotion}")


def _environment(fun) -> str:
    import jaxlib

    top = (getattr(fun, "__module__", None) or "").split(".")[0]
    packages = sorted({"jaxlight", top} - {""})
    backend = jax.default_backend()
    return "\n".join([
        *(f"source {p} {_source_hash(p)}" for p in packages),
        f"jax {jax.__version__} jaxlib {jaxlib.__version__}",
        f"backend {backend} {jax.devices(backend)[0].device_kind}",
        _flags(),
    ])


def _aval(x) -> tuple[tuple[int, ...], np.dtype]:
    if not isinstance(x, (np.ndarray, np.generic, jax.Array)):
        raise TypeError(f"program_cache: an argument leaf of type {type(x).__name__}; allowed: NumPy or JAX arrays")
    return tuple(x.shape), np.dtype(jax.dtypes.canonicalize_dtype(x.dtype))


def _single_device(leaves) -> bool:
    return all(len(x.sharding.device_set) == 1 for x in leaves if isinstance(x, jax.Array))


def _flat(fun, static, treedef):
    def flat(*leaves):
        return fun(static, *jax.tree_util.tree_unflatten(treedef, leaves))

    flat.__name__ = getattr(fun, "__name__", "program")
    return flat


def _jit(f, compiler_options):
    return jax.jit(f, compiler_options=compiler_options) if compiler_options else jax.jit(f)


def _read(path: Path, avals) -> Any:
    """The Exported in ``path``, or None when it is missing, damaged or for other arguments."""
    try:
        blob = path.read_bytes()
    except OSError:
        return None
    head = len(_MAGIC) + 32
    if len(blob) <= head or not blob.startswith(_MAGIC) or hashlib.sha256(blob[head:]).digest() != blob[len(_MAGIC):head]:
        return None
    try:
        exp = jax.export.deserialize(bytearray(blob[head:]))
    except Exception:  # an entry from another format version: recomputed
        return None
    got = [(tuple(a.shape), np.dtype(a.dtype)) for a in exp.in_avals]
    if got != list(avals) or exp.nr_devices != 1 or jax.default_backend() not in exp.platforms:
        return None
    return exp


def _write(path: Path, exp) -> None:
    payload = bytes(exp.serialize())
    blob = _MAGIC + hashlib.sha256(payload).digest() + payload
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(blob)
        os.replace(tmp, path)
    except OSError:  # a read-only or full cache folder: the program still runs, it is only not kept
        try:
            tmp.unlink()
        except OSError:
            pass


def _entry_name(name: str, key: str) -> str:
    return f"{re.sub(r'[^A-Za-z0-9_.-]+', '_', name)}-{key[:40]}{SUFFIX}"


def _serializable() -> bool:
    """Whether jax.export can serialize here (it needs flatbuffers, a dependency)."""
    return importlib.util.find_spec("flatbuffers") is not None


def _load_or_export(name, fun, static, treedef, avals, folder: Path, compiler_options):
    text = "\n".join([name, _environment(fun), canonical(static), str(treedef),
                      ";".join(f"{s}:{d.str}" for s, d in avals)])
    path = folder / _entry_name(name, hashlib.sha256(text.encode()).hexdigest())
    exp = _read(path, avals)
    if exp is not None:
        stats["loaded"] += 1
    else:
        if path.exists():
            stats["rejected"] += 1
        specs = [jax.ShapeDtypeStruct(s, d) for s, d in avals]
        exp = jax.export.export(jax.jit(_flat(fun, static, treedef)))(*specs)
        _write(path, exp)
        stats["exported"] += 1
    return _jit(exp.call, compiler_options)


class Program:
    """A compiled program of :func:`prepare`: call it with arguments of the structure,
    shapes and dtypes it was prepared for."""

    def __init__(self, fn, treedef):
        self._fn, self._treedef = fn, treedef

    def __call__(self, *args):
        leaves, treedef = jax.tree_util.tree_flatten(args)
        if treedef != self._treedef:
            raise ValueError(f"program_cache: arguments of structure {treedef}; prepared for {self._treedef}")
        return self._fn(*leaves)


def prepare(name: str, fun: Callable, static, *args, compiler_options: dict | None = None) -> Program:
    """``fun(static, *args)`` compiled for arguments like ``args``, from a stored program
    where one is (module docstring): the tracing (or the reading), the lowering and the
    compilation happen here, once per process for each kind of arguments.
    ``compiler_options``: as for ``jax.jit``. Traced ``args`` (inside a transformation) give
    a plain ``jax.jit`` that the caller's program inlines."""
    leaves, treedef = jax.tree_util.tree_flatten(args)
    avals = tuple(_aval(x) for x in leaves)
    traced = any(isinstance(x, jax.core.Tracer) for x in leaves)
    folder = None if traced else programs_dir()
    # an exported program's results are committed to its device: with several devices they
    # would no longer combine with arrays elsewhere, so there the plain jit is kept
    if folder is not None and not (jax.device_count() == 1 and _single_device(leaves) and _serializable()):
        folder = None
    options = tuple(sorted((compiler_options or {}).items()))
    # the static value's canonical text, not the value: dataclass fields with compare=False count too
    key = (name, fun, canonical(static), treedef, avals, folder, options, traced, _flags())
    program = _memo.get(key)
    if program is not None:
        _memo.move_to_end(key)
    else:
        if traced:  # no compiler options inside another program
            fn = jax.jit(_flat(fun, static, treedef))
        else:
            f = (_jit(_flat(fun, static, treedef), compiler_options) if folder is None else
                 _load_or_export(name, fun, static, treedef, avals, folder, compiler_options))
            fn = f.lower(*leaves).compile()
        program = _memo[key] = Program(fn, treedef)
        while len(_memo) > MEMO_SIZE:
            _memo.popitem(last=False)
    return program


def clear() -> None:
    """Forget this process's compiled programs (as ``jax.clear_caches()`` does for JAX's);
    the stored ones stay on disk."""
    _memo.clear()


def call(name: str, fun: Callable, static, *args, compiler_options: dict | None = None):
    """``prepare(name, fun, static, *args, ...)(*args)``."""
    return prepare(name, fun, static, *args, compiler_options=compiler_options)(*args)
