"""Real OpenGL as an oracle: Mesa's pipeline through OSMesa, for jaxlight's conformance tests
and benchmarks. It imports nothing of jaxlight's own: scenes go in as plain dicts in the JSON
scene format, and all GL work happens in a child process (:mod:`.launch`), so importing this
package needs neither PyOpenGL nor libOSMesa.

* :func:`shade_vertices` (:mod:`.vertex_oracle`): Mesa's lit colour of every vertex.
* :func:`render_images`, :func:`render_images_timed` (:mod:`.image_oracle`): the framebuffer
  Mesa's fixed-function pipeline draws, and its time per frame.
* :func:`render_images_glsl`, :func:`render_images_glsl_timed` (:mod:`.glsl_oracle`): the
  same, lit per fragment by a GLSL program written from SPEC.md (:func:`program_source`).
* :func:`unavailable_reason` (:mod:`.available`): whether Mesa can run one of these here,
  and why not, in one line.
"""

from .available import NEEDS, unavailable_reason
from .glsl_oracle import render_images_glsl, render_images_glsl_timed
from .glsl_program import program_source
from .image_oracle import image_info, render_images, render_images_timed
from .image_plan import DEPTH_FORMATS, MesaImageError, look_at, perspective
from .launch import DRIVERS
from .vertex_oracle import shade_vertices
from .vertex_plan import MesaOracleError

__all__ = [
    "DEPTH_FORMATS",
    "DRIVERS",
    "NEEDS",
    "MesaImageError",
    "MesaOracleError",
    "image_info",
    "look_at",
    "perspective",
    "program_source",
    "render_images",
    "render_images_glsl",
    "render_images_glsl_timed",
    "render_images_timed",
    "shade_vertices",
    "unavailable_reason",
]
