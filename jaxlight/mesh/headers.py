"""The vertex and face counts a mesh file declares, read before the file is parsed.

trimesh allocates what a file declares (a PLY header's ``element vertex 1000000000``) or
what its lines hold before anything can be checked, so :func:`declared_counts` reads the
counts cheaply first: the header of PLY and OFF, the triangle count of binary STL (checked
against the file size), the number of ``v`` and ``f`` lines of OBJ and of ``vertex`` lines
of ASCII STL (one C-level ``bytes.count`` each), and the accessor counts of a GLB's JSON
chunk. Counts are upper bounds where a file can hold polygons (each face at least one
triangle); :func:`jaxlight.mesh.load_mesh` checks the loaded arrays again.
"""

from __future__ import annotations

import json
import re
import struct

__all__ = ["declared_counts"]

_PLY_ELEMENT = re.compile(rb"^element\s+(\w+)\s+(\d+)\s*$", re.M)


def _ply(data: bytes) -> tuple[int, int] | None:
    end = data.find(b"end_header")
    if end < 0:
        return None
    counts = {m.group(1): int(m.group(2)) for m in _PLY_ELEMENT.finditer(data[:end])}
    return counts.get(b"vertex", 0), counts.get(b"face", 0)


def _off(data: bytes) -> tuple[int, int] | None:
    tokens: list[bytes] = []
    for line in data[:1 << 16].splitlines():
        tokens += line.split(b"#")[0].split()
        if len(tokens) >= 3:
            break
    if not tokens or not tokens[0].upper().endswith(b"OFF"):
        return None
    counts = tokens[1:3]
    if len(counts) == 2 and all(n.isdigit() for n in counts):
        return int(counts[0]), int(counts[1])
    return None


def _stl(data: bytes) -> tuple[int, int] | None:
    if len(data) >= 84:
        (n,) = struct.unpack("<I", data[80:84])
        if 84 + 50 * n == len(data):
            return 3 * n, n
    if data.lstrip()[:5].lower() == b"solid":
        vertices = data.count(b"vertex")
        return vertices, vertices // 3
    return None


def _obj(data: bytes) -> tuple[int, int]:
    starts = lambda tag: data.count(b"\n" + tag) + data.startswith(tag)  # noqa: E731
    return starts(b"v ") + starts(b"v\t"), starts(b"f ") + starts(b"f\t")


def _glb(data: bytes) -> tuple[int, int] | None:
    if len(data) < 20 or data[:4] != b"glTF":
        return None
    length, kind = struct.unpack("<I4s", data[12:20])
    if kind != b"JSON" or 20 + length > len(data):
        return None
    try:
        doc = json.loads(data[20:20 + length])
    except (ValueError, RecursionError):
        return None
    if not isinstance(doc, dict):
        return None
    accessors = doc.get("accessors") if isinstance(doc.get("accessors"), list) else []

    def count(i):
        try:
            return int(accessors[i].get("count", 0))
        except (TypeError, ValueError, IndexError, AttributeError):
            return 0

    vertices = triangles = 0
    meshes = doc.get("meshes") if isinstance(doc.get("meshes"), list) else []
    for mesh in meshes:
        for prim in (mesh.get("primitives") or []) if isinstance(mesh, dict) else []:
            if not isinstance(prim, dict) or not isinstance(prim.get("attributes"), dict):
                continue
            n = count(prim["attributes"].get("POSITION"))
            vertices += n
            triangles += count(prim["indices"]) // 3 if "indices" in prim else n // 3
    return vertices, triangles


def declared_counts(data: bytes, ext: str) -> tuple[int, int] | None:
    """(vertices, triangles) that the mesh file ``data`` (extension ``ext``, lower case with
    the dot) declares or holds at most; None where the format gives no count before parsing."""
    reader = {".ply": _ply, ".off": _off, ".stl": _stl, ".obj": _obj, ".glb": _glb}.get(ext)
    return None if reader is None else reader(data)
