"""The limits on what jaxlight reads, in one place (``docs/limits.md`` lists them too).

Every input is checked against them before anything of its size is allocated: a file's size
and kind before it is read, a mesh's vertex and triangle counts before its arrays are built
(from a primitive's parameters, a mesh file's header, the arrays of a scene file), an image's
pixel count before it is decoded. A value over a limit is an error naming the field or the
file, the value and the limit; nothing is truncated.

=========================  ===============  ====================================================
limit                      value            what it bounds
=========================  ===============  ====================================================
``SCENE_FILE_BYTES``       256 MiB          a scene file (JSON)
``JSON_DEPTH``             32               nesting of arrays and objects (a scene needs 4)
``JSON_CONTAINERS``        2^24             arrays and objects in one scene file
``INTEGER_DIGITS``         308              digits of an integer literal (float64's range)
``MESH_FILE_BYTES``        512 MiB          a mesh file (OBJ, PLY, STL, GLB, OFF)
``MESH_VERTICES``          2^24             vertices of a mesh (file, primitive or arrays)
``MESH_TRIANGLES``         2^25             triangles of a mesh
``IMAGE_FILE_BYTES``       512 MiB          an image file (target, mask: PNG, JPEG, EXR, npy)
``VIEWPORT_SIDE``          32768            the viewport's width and height, each
``VIEWPORT_PIXELS``        2^25             width x height (8192 x 4096)
``FACES_PER_PIXEL``        64               K of the soft rasterizer
``SOFT_FRAGMENTS``         2^26             width x height x K of the soft rasterizer
``LIGHTS``                 1024             ``max_lights`` (GL_MAX_LIGHTS is at least 8)
``EYE_DISTANCE``           2^60 (1.2e18)    eye-space distance of a positional light or a vertex
=========================  ===============  ====================================================

A parsed JSON scene takes up to about 10 times its file size in memory, so the file cap
keeps a hostile file (``[[],[],...]``) within a few GiB; the container cap bounds the same
for files of many tiny arrays. A scene written by :func:`jaxlight.save_scene` stores its
mesh inline, about 200 bytes per vertex: meshes of more than about a million vertices belong
in a mesh file.
"""

from __future__ import annotations

__all__ = [
    "EYE_DISTANCE",
    "FACES_PER_PIXEL",
    "IMAGE_FILE_BYTES",
    "INTEGER_DIGITS",
    "JSON_CONTAINERS",
    "JSON_DEPTH",
    "LIGHTS",
    "MESH_FILE_BYTES",
    "MESH_TRIANGLES",
    "MESH_VERTICES",
    "MiB",
    "TooLongNumber",
    "SCENE_FILE_BYTES",
    "SOFT_FRAGMENTS",
    "VIEWPORT_PIXELS",
    "VIEWPORT_SIDE",
    "mesh_budget_problem",
    "show_bytes",
]

MiB = 1 << 20

SCENE_FILE_BYTES = 256 * MiB
JSON_DEPTH = 32
JSON_CONTAINERS = 1 << 24
INTEGER_DIGITS = 308

MESH_FILE_BYTES = 512 * MiB
MESH_VERTICES = 1 << 24
MESH_TRIANGLES = 1 << 25

IMAGE_FILE_BYTES = 512 * MiB
VIEWPORT_SIDE = 32768
VIEWPORT_PIXELS = 1 << 25
FACES_PER_PIXEL = 64
SOFT_FRAGMENTS = 1 << 26

LIGHTS = 1024
EYE_DISTANCE = 2.0**60  # squared distances between such points stay finite in float32


def show_bytes(n: int) -> str:
    """``n`` bytes for a message: ``"300000000 bytes (286 MiB)"``."""
    return f"{n} bytes ({n / MiB:.0f} MiB)" if n >= MiB else f"{n} bytes"


def mesh_budget_problem(vertices: int, triangles: int) -> str | None:
    """Why a mesh of ``vertices`` and ``triangles`` is over the budget, or None when it fits."""
    over = []
    if vertices > MESH_VERTICES:
        over.append(f"{vertices} vertices")
    if triangles > MESH_TRIANGLES:
        over.append(f"{triangles} triangles")
    if not over:
        return None
    return (f"{' and '.join(over)}; allowed: at most {MESH_VERTICES} vertices and {MESH_TRIANGLES} "
            "triangles (jaxlight.limits)")


class TooLongNumber:
    """What a JSON integer literal of more than :data:`INTEGER_DIGITS` digits parses to: the
    readers report it as "number too long" at its field, where Python's ``int`` would raise
    (beyond 4300 digits) or ``float(int)`` overflow."""

    __slots__ = ("digits",)

    def __init__(self, digits: int):
        self.digits = digits

    def __repr__(self) -> str:
        return f"<a {self.digits}-digit integer>"

    def problem(self) -> str:
        return f"number too long ({self.digits} digits; allowed: at most {INTEGER_DIGITS})"
