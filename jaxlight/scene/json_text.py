"""A scene file's bytes to JSON values, strictly and within :mod:`jaxlight.limits`.

* The bytes must be UTF-8 (``scene.json: not UTF-8 text``, with the offset of the first bad
  byte).
* Nesting is measured before parsing, without recursion: strings are blanked out (a C-level
  regular expression), the brackets left are counted and their running depth taken with
  numpy. More than :data:`~jaxlight.limits.JSON_DEPTH` levels is ``not valid JSON: nested
  too deeply`` (a scene needs 4: ``{"mesh": {"positions": [[...]]}}``); more than
  :data:`~jaxlight.limits.JSON_CONTAINERS` arrays and objects is refused too (each costs
  memory when parsed). ``json``'s own ``RecursionError`` is caught as a safety net.
* Integer literals of more than :data:`~jaxlight.limits.INTEGER_DIGITS` digits parse to a
  :class:`~jaxlight.limits.TooLongNumber`, which the readers report at its field
  (``material.shininess: number too long``); ``NaN``, ``Infinity`` and duplicate keys are
  refused.
"""

from __future__ import annotations

import json
import re

import numpy as np

from ..limits import INTEGER_DIGITS, JSON_CONTAINERS, JSON_DEPTH, TooLongNumber
from .readers import SceneError

__all__ = ["parse_json_bytes", "strict_loads"]

_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.S)
_NOT_BRACKET = bytes(b for b in range(256) if b not in b"[]{}")
_OPEN = np.zeros(256, np.int32)
_OPEN[list(b"[{")] = 1
_OPEN[list(b"]}")] = -1


def _depth_problem(text: str) -> str | None:
    """Why ``text`` is nested too deeply or holds too many containers, or None."""
    skeleton = _STRING.sub('""', text).encode("utf-8", "surrogatepass").translate(None, _NOT_BRACKET)
    opened = skeleton.count(b"[") + skeleton.count(b"{")
    if opened > JSON_CONTAINERS:
        return (f"not valid JSON for a scene: {opened} arrays and objects; allowed: at most {JSON_CONTAINERS} "
                "(jaxlight.limits; put large meshes in a mesh file)")
    if not opened or len(skeleton) > 2 * JSON_CONTAINERS:  # more closing than opening: json says where
        return None
    depth = int(np.cumsum(_OPEN[np.frombuffer(skeleton, np.uint8)]).max())
    if depth > JSON_DEPTH:
        return (f"not valid JSON: nested too deeply ({depth} levels of arrays and objects; allowed: at most "
                f"{JSON_DEPTH}, and a scene needs 4)")
    return None


def strict_loads(text: str, name: str, error: type[Exception] = SceneError, what: str = "a scene file",
                 parse_int=None):
    """``json.loads`` without NaN/Infinity literals or a field given twice in one object;
    every problem an ``error`` whose message starts with ``name`` (``what`` names the kind
    of file in the message)."""
    def reject_constant(constant: str):
        raise error(f"{constant} is not allowed in {what}; allowed: finite numbers")

    def unique_keys(pairs):
        out = {}
        for key, value in pairs:
            if key in out:
                raise error(f"{key}: the field is given twice in one object; allowed: each field once")
            out[key] = value
        return out

    try:
        return json.loads(text, parse_constant=reject_constant, object_pairs_hook=unique_keys, parse_int=parse_int)
    except json.JSONDecodeError as e:
        raise error(f"{name}: not valid JSON: {e}") from None
    except RecursionError:
        raise error(f"{name}: not valid JSON: nested too deeply") from None
    except error as e:
        raise error(f"{name}: {e}") from None


def _integer(text: str):
    digits = len(text) - text.startswith("-")
    return TooLongNumber(digits) if digits > INTEGER_DIGITS else int(text)


def parse_json_bytes(data: bytes, name: str):
    """The JSON value in ``data`` (a scene file's bytes); SceneError starting with ``name``."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(f"{name}: not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); allowed: "
                         "a JSON scene file in UTF-8") from None
    problem = _depth_problem(text)
    if problem:
        raise SceneError(f"{name}: {problem}")
    return strict_loads(text, name, parse_int=_integer)
