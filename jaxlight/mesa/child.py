"""The oracles' child process (started by :mod:`.launch`): ``KIND ARGS...``.

KIND is ``vertex`` (:mod:`.vertex_child`), ``image`` or ``glsl`` (:mod:`.image_child`);
ARGS are ``--probe`` or ``IN.json OUT.npz``. PyOpenGL is imported here, never in the caller.
"""

from __future__ import annotations

import os
import sys

KINDS = ("vertex", "image", "glsl")


def main(argv: list[str]) -> int:
    if os.environ.get("PYOPENGL_PLATFORM") != "osmesa":
        sys.stderr.write("jaxlight.mesa child: run it through the oracles (needs PYOPENGL_PLATFORM=osmesa)\n")
        return 2
    if not argv or argv[0] not in KINDS:
        sys.stderr.write(f"jaxlight.mesa child: the first argument must be one of {KINDS}, got {argv[:1]}\n")
        return 2
    kind, args = argv[0], argv[1:]
    if kind == "vertex":
        from .vertex_child import child_main

        return child_main(args)
    from .image_child import GLSLChild, ImageChild, child_main

    return child_main(args, GLSLChild if kind == "glsl" else ImageChild)
