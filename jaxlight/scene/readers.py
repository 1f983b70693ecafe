"""Strict readers of scene-file values. Each takes the value and its path and returns the
parsed value or raises :class:`SceneError` naming the path, the value and what is allowed."""

from __future__ import annotations

import difflib
import json
import math
from typing import Callable

import jax
import numpy as np

from ..limits import TooLongNumber


class SceneError(ValueError):
    """An invalid scene: names the field path, the value and what is allowed."""


def _show(value) -> str:
    """The value as the user wrote it (JSON spelling where possible), shortened."""
    if isinstance(value, np.ndarray):
        text = f"array of shape {value.shape}" if value.size > 16 else json.dumps(value.tolist())
    else:
        try:
            text = json.dumps(value, allow_nan=True, default=repr)
        except (TypeError, ValueError):
            text = repr(value)
    return text if len(text) <= 80 else text[:72] + (" ...]" if text.startswith("[") else " ...")


def _kind(value) -> str:
    if isinstance(value, TooLongNumber):
        return f"a number too long to read ({value.digits} digits)"
    if isinstance(value, (bool, np.bool_)):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if value is None:
        return "null"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, (list, tuple, np.ndarray)):
        return "a list"
    if isinstance(value, (int, np.integer)):
        return "an integer"
    if isinstance(value, (float, np.floating)):
        return "a number"
    return f"a {type(value).__name__}"


def _fail(path: str, value, problem: str, allowed: str):
    raise SceneError(f"{path} = {_show(value)} {problem}; allowed: {allowed}")


def _plain(value):
    """A JAX array (in Python input) as numpy, a 0-d array as its scalar; the rest as it is."""
    if isinstance(value, jax.Array):
        value = np.asarray(value)
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    return value


def _is_number(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _too_long(value, path: str, allowed: str):
    if isinstance(value, TooLongNumber):
        raise SceneError(f"{path}: {value.problem()}; allowed: {allowed}")


def _largest() -> float:
    """The largest finite value of the dtype scene values are stored in (float32 unless x64)."""
    return float(np.finfo(np.float64 if jax.config.jax_enable_x64 else np.float32).max)


def _number(value, path: str, allowed: str = "a finite number", check: Callable[[float], bool] | None = None) -> float:
    value = _plain(value)
    _too_long(value, path, allowed)
    if not _is_number(value):
        _fail(path, value, f"is {_kind(value)}", allowed)
    try:
        x = float(value)
    except OverflowError:  # a Python int beyond float64
        _fail(path, value, "is out of range", allowed)
    if not math.isfinite(x):
        _fail(path, value, "is not finite", allowed)
    if abs(x) > _largest():
        _fail(path, value, f"is beyond the range of {_dtype_name()} (|x| <= {_largest():.4g})", allowed)
    if check is not None and not check(x):
        _fail(path, value, "is out of range", allowed)
    return x


def _dtype_name() -> str:
    return "float64" if jax.config.jax_enable_x64 else "float32"


def _integer(value, path: str, lo: int, hi: int) -> int:
    allowed = f"an integer in [{lo}, {hi}]"
    _too_long(value, path, allowed)
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        _fail(path, value, f"is {_kind(value)}", allowed)
    if not lo <= int(value) <= hi:
        _fail(path, value, "is out of range", allowed)
    return int(value)


def _boolean(value, path: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        _fail(path, value, f"is {_kind(value)}", "true or false")
    return bool(value)


def _enum(value, path: str, allowed: tuple[str, ...]) -> str:
    text = ", ".join(f'"{a}"' for a in allowed) + ' (any case, "GL_" prefix optional)'
    if not isinstance(value, str):
        _fail(path, value, f"is {_kind(value)}", text)
    name = value.upper()
    if name.startswith("GL_"):
        name = name[3:]
    if name not in allowed:
        _fail(path, value, "is not one of them", text)
    return name


def _string(value, path: str) -> str:
    if not isinstance(value, str):
        _fail(path, value, f"is {_kind(value)}", "a string")
    return value


def _object(value, path: str, allowed_keys) -> dict:
    if not isinstance(value, dict):
        _fail(path, value, f"is {_kind(value)}", "an object")
    for key in value:
        if key not in allowed_keys:
            where = f"{path}.{key}" if path else str(key)
            close = difflib.get_close_matches(str(key), list(allowed_keys), n=1)
            hint = f' (did you mean "{close[0]}"?)' if close else ""
            raise SceneError(f"{where}: unknown field{hint}; allowed: {', '.join(allowed_keys)}")
    return value


def _vector(value, path: str, n: int, what: str = "finite numbers") -> np.ndarray:
    value = _plain(value)
    allowed = f"a list of {n} {what}"
    if isinstance(value, np.ndarray) and value.ndim == 1:
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        _fail(path, value, f"is {_kind(value)}", allowed)
    if len(value) != n:
        _fail(path, value, f"has {len(value)} components", allowed)
    return np.array([_number(x, f"{path}[{k}]", allowed) for k, x in enumerate(value)])


def _matrix4(value, path: str) -> np.ndarray:
    value = _plain(value)
    allowed = "a 4x4 matrix of finite numbers, row-major (a list of 4 rows of 4)"
    if isinstance(value, np.ndarray) and value.ndim == 2:
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        _fail(path, value, f"is {_kind(value)}", allowed)
    if len(value) != 4:
        _fail(path, value, f"has {len(value)} rows", allowed)
    return np.stack([_vector(row, f"{path}[{i}]", 4) for i, row in enumerate(value)])


_NUMBER_TYPES = (int, float)


def _table(value, path: str, widths: tuple[int, ...], rows: int | None = None) -> np.ndarray:
    """An R x C table of finite numbers (C in ``widths``; R = ``rows`` when given), float64."""
    value = _plain(value)
    width_text = " or ".join(str(w) for w in widths)
    allowed = f"{rows if rows is not None else 'N'} x {width_text} finite numbers"
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf" or value.ndim != 2 or value.shape[1] not in widths or (
            rows is not None and value.shape[0] != rows
        ):
            _fail(path, value, f"is an array of dtype {value.dtype} and shape {value.shape}", allowed)
        a = value.astype(np.float64)
        _check_table_values(a, path, allowed, a)
        return a
    if not isinstance(value, (list, tuple)):
        _fail(path, value, f"is {_kind(value)}", allowed)
    if rows is not None and len(value) != rows:
        _fail(path, value, f"has {len(value)} rows", allowed)
    width = None
    for i, row in enumerate(value):
        if isinstance(row, np.ndarray):
            row = row.tolist()
        if not isinstance(row, (list, tuple)):
            _fail(f"{path}[{i}]", row, f"is {_kind(row)}", f"a list of {width or width_text} numbers")
        if width is None:
            if len(row) not in widths:
                _fail(f"{path}[{i}]", row, f"has {len(row)} components", f"{width_text} numbers per row")
            width = len(row)
        elif len(row) != width:
            _fail(f"{path}[{i}]", row, f"has {len(row)} components", f"{width} numbers, as in {path}[0]")
        if not all(type(x) in _NUMBER_TYPES for x in row):
            for j, x in enumerate(row):
                _number(x, f"{path}[{i}][{j}]", allowed)
    try:
        a = np.array(value, dtype=np.float64).reshape(len(value), width or widths[0])
    except OverflowError:  # a Python int beyond float64: find it
        for i, row in enumerate(value):
            for j, x in enumerate(row):
                _number(x, f"{path}[{i}][{j}]", allowed)
        raise
    _check_table_values(a, path, allowed, value)
    return a


def _check_table_values(a: np.ndarray, path: str, allowed: str, given):
    """SceneError at the first entry of ``a`` that is not finite or beyond the working dtype."""
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        i, j = bad[0]
        _fail(f"{path}[{i}][{j}]", given[i][j], "is not finite", allowed)
    big = np.argwhere(np.abs(a) > _largest())
    if len(big):
        i, j = big[0]
        _fail(f"{path}[{i}][{j}]", given[i][j], f"is beyond the range of {_dtype_name()} (|x| <= {_largest():.4g})",
              allowed)


def _indices(value, path: str, n: int) -> np.ndarray:
    """M x 3 vertex indices, each an integer in [0, n), as int32."""
    value = _plain(value)
    allowed = f"M x 3 integer vertex indices, each in [0, {n})"
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iu" or value.ndim != 2 or value.shape[1] != 3:
            _fail(path, value, f"is an array of dtype {value.dtype} and shape {value.shape}", allowed)
        bad = np.argwhere((value < 0) | (value >= n))
        if len(bad):
            i, j = bad[0]
            _fail(f"{path}[{i}][{j}]", value[i, j].item(), "is out of range", allowed)
        return value.astype(np.int32)
    if not isinstance(value, (list, tuple)):
        _fail(path, value, f"is {_kind(value)}", allowed)
    for i, row in enumerate(value):
        if isinstance(row, np.ndarray):
            row = row.tolist()
        if not isinstance(row, (list, tuple)):
            _fail(f"{path}[{i}]", row, f"is {_kind(row)}", "a list of 3 vertex indices")
        if len(row) != 3:
            _fail(f"{path}[{i}]", row, f"has {len(row)} components", "3 vertex indices (GL_TRIANGLES)")
        for j, x in enumerate(row):
            if type(x) is not int or not 0 <= x < n:
                _too_long(x, f"{path}[{i}][{j}]", allowed)
                if not isinstance(x, (int, np.integer)) or isinstance(x, (bool, np.bool_)):
                    _fail(f"{path}[{i}][{j}]", x, f"is {_kind(x)}", allowed)
                if not 0 <= x < n:
                    _fail(f"{path}[{i}][{j}]", x, "is out of range", allowed)
    return np.array(value, dtype=np.int32).reshape(len(value), 3)


def _get(d: dict, key: str, default):
    return d[key] if key in d else default
