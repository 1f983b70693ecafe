"""``jaxlight render``: a scene's framebuffer to an image (.npy, .exr, .png); and
:func:`render_to`, which ``jaxlight demo`` shares."""

from __future__ import annotations

import os
import time

from .shared import CommandError, add_soft_options, check_folder, info, soft_settings


def add(sub) -> None:
    p = sub.add_parser("render", help="render a scene to an image (.npy, .exr, .png)",
                       description="Render the scene's framebuffer (H x W x 4, top row first): .npy and .exr "
                       "float32 linear, .png quantised to 8 bits as glReadPixels gives it.")
    p.add_argument("scene", metavar="SCENE.json")
    p.add_argument("-o", "--output", metavar="IMAGE", required=True, help="IMAGE.npy, IMAGE.exr or IMAGE.png")
    p.add_argument("--mode", choices=("hard", "soft"), default="hard", help="hard: OpenGL's rasterization; soft: SoftRas")
    p.add_argument("--shading", choices=("per_vertex", "per_fragment"), default=None,
                   help="per_vertex: OpenGL's Gouraud shading; per_fragment: the same equation per pixel "
                   "(default: the scene file's \"shading\", else per_vertex)")
    p.add_argument("--srgb", action="store_true", help="encode the PNG's linear values to sRGB")
    add_soft_options(p)
    p.set_defaults(func=run)


def render_to(scene, output: str, mode: str, soft, srgb: bool, shading: str | None = None) -> str:
    """Render ``scene`` to ``output`` atomically; return the timing line."""
    import jax
    import numpy as np

    from ..io import WRITE_EXTENSIONS, write_image
    from ..pipeline import rasterize_scene, render

    ext = os.path.splitext(output)[1].lower()
    if ext not in WRITE_EXTENSIONS:
        raise CommandError(f"{output}: unknown image extension {ext!r}; allowed: {', '.join(WRITE_EXTENSIONS)}")
    check_folder(output)
    t0 = time.perf_counter()
    image = jax.block_until_ready(render(scene, mode, soft, shading=shading))
    t1 = time.perf_counter()
    fragments = jax.block_until_ready(rasterize_scene(scene, mode, soft, compact=True))
    t2 = time.perf_counter()
    image = jax.block_until_ready(render(scene, mode, soft, fragments=fragments, shading=shading))
    t3 = time.perf_counter()
    write_image(output, np.asarray(image, np.float32), srgb=srgb)
    cam = scene.camera
    shading = (shading or scene.settings.shading).lower()
    return (f"{len(scene.mesh.triangles)} triangles at {cam.width}x{cam.height}, {mode} mode, {shading} shading: "
            f"first frame (compile + run) {t1 - t0:.2f} s; then rasterize {1e3 * (t2 - t1):.1f} ms "
            f"+ shade and blend {1e3 * (t3 - t2):.1f} ms = {1e3 * (t3 - t1):.1f} ms per frame")


def run(args) -> int:
    from ..scene import SceneError, load_scene

    soft = soft_settings(args)
    try:
        scene = load_scene(args.scene)
    except SceneError as e:
        raise CommandError(f"{args.scene}: {e}") from None
    line = render_to(scene, args.output, args.mode, soft, args.srgb, args.shading)
    info(f"render: wrote {args.output}: {line}")
    return 0
