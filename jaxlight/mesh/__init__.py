"""Triangle meshes as plain numpy data: primitives, area-weighted normals, file loading.

A :class:`Mesh` is a ``NamedTuple`` of numpy arrays: positions, normals, triangles and optional
colours (shapes and dtypes in :mod:`jaxlight.mesh.arrays`).

==============  ==================================================================================
module          job
==============  ==================================================================================
``arrays``      the :class:`Mesh` type and area-weighted :func:`vertex_normals`
``primitives``  sphere, torus, plane, box, cylinder and :func:`primitive_from_spec` (scene files'
                ``mesh.primitive``), with strict parameter checks
``load``        :func:`load_mesh`: OBJ, PLY, STL, GLB, OFF through trimesh
==============  ==================================================================================
"""

from .arrays import Mesh, vertex_normals
from .load import MESH_EXTENSIONS, load_mesh
from .primitives import PRIMITIVES, box, cylinder, plane, primitive_from_spec, sphere, torus

__all__ = [
    "Mesh",
    "sphere",
    "torus",
    "plane",
    "box",
    "cylinder",
    "primitive_from_spec",
    "PRIMITIVES",
    "vertex_normals",
    "load_mesh",
    "MESH_EXTENSIONS",
]
