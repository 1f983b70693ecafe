"""Where a scene's mesh came from, so that :func:`~jaxlight.scene.save_scene` can write it
back as it was given: a ``mesh.file`` reference or a ``mesh.primitive`` spec, not 100k
vertices inlined into the JSON.

A :class:`MeshSource` holds the absolute path of the mesh file (or the primitive's spec as
JSON text) and a digest of the mesh arrays as they were loaded. The writer uses the source
only while the scene's mesh still has that digest: a mesh changed after loading (new
positions, colours from a fit) is written as arrays.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os

import numpy as np

__all__ = ["MeshSource", "mesh_digest", "source_of"]


def mesh_digest(mesh) -> str:
    """SHA-256 of the mesh arrays (dtype, shape and bytes of positions, normals, triangles
    and colours)."""
    h = hashlib.sha256()
    for name in ("positions", "normals", "triangles", "colors"):
        a = getattr(mesh, name)
        if a is None:
            h.update(b"none")
            continue
        a = np.ascontiguousarray(np.asarray(a))
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


@dataclasses.dataclass(frozen=True)
class MeshSource:
    """``kind`` "file" (``value``: the absolute path) or "primitive" (``value``: the spec as
    JSON text), and the ``digest`` (:func:`mesh_digest`) of the mesh it gave."""

    kind: str
    value: str
    digest: str

    def entry(self, mesh, folder: str | None) -> dict | None:
        """The scene file's ``mesh`` object for this source (a file path relative to
        ``folder`` where there is one), or None when ``mesh`` is no longer the one loaded,
        or when the file does not lie in ``folder`` or below it: :func:`load_scene` refuses
        such a reference by default (a scene file may not reach outside its folder), so the
        arrays are written instead and the saved file reads back on its own."""
        if mesh_digest(mesh) != self.digest:
            return None
        if self.kind == "primitive":
            return {"primitive": json.loads(self.value)}
        path = self.value
        if folder is not None:
            real, inside = os.path.realpath(self.value), os.path.realpath(folder)
            try:
                if os.path.commonpath([real, inside]) != inside:
                    return None
                path = os.path.relpath(self.value, folder)
            except ValueError:  # another drive (Windows)
                return None
        return {"file": path.replace(os.sep, "/")}


def source_of(section: dict, base_dir: str, mesh) -> MeshSource | None:
    """The source of a scene file's ``mesh`` section (already read into ``mesh``), or None
    when it gave the arrays themselves."""
    if not isinstance(section, dict):
        return None
    if "file" in section:
        return MeshSource("file", os.path.abspath(os.path.join(base_dir, section["file"])), mesh_digest(mesh))
    if "primitive" in section:
        return MeshSource("primitive", json.dumps(section["primitive"], sort_keys=True), mesh_digest(mesh))
    return None
