"""``jaxlight render``: a scene's framebuffer to an image (.npy, .exr, .png); and
:func:`render_to`, which ``jaxlight demo`` shares."""

from __future__ import annotations

import os
import time

from .shared import (
    CommandError,
    add_allow_outside,
    add_soft_options,
    check_outputs,
    float32_output,
    info,
    load_scene_arg,
    soft_settings,
)


def add(sub) -> None:
    p = sub.add_parser("render", help="render a scene to an image (.png, .jpg, .exr, .npy)",
                       description="Render the scene's framebuffer (H x W x 4, top row first): .png and .jpg "
                       "sRGB-encoded and quantised to 8 bits, .exr and .npy float32 linear (--linear / --srgb "
                       "override the curve). Prints one warning line for a scene OpenGL renders without a word "
                       "but probably not as meant (lights while lighting is off, a light that lights nothing, a "
                       "camera that sees nothing).")
    p.add_argument("scene", metavar="SCENE.json")
    p.add_argument("-o", "--output", metavar="IMAGE", required=True,
                   help="IMAGE.png, IMAGE.jpg, IMAGE.exr or IMAGE.npy")
    p.add_argument("--mode", choices=("hard", "soft"), default="hard", help="hard: OpenGL's rasterization; soft: SoftRas")
    p.add_argument("--shading", choices=("per_vertex", "per_fragment"), default=None,
                   help="per_vertex: OpenGL's Gouraud shading; per_fragment: the same equation per pixel "
                   "(default: the scene file's \"shading\", else per_vertex)")
    add_curve_options(p)
    p.add_argument("--timing", action="store_true",
                   help="after the first frame, time a second one (rasterize, then shade and blend)")
    add_allow_outside(p)
    add_soft_options(p)
    p.set_defaults(func=run)


def add_curve_options(p) -> None:
    """``--srgb`` / ``--linear``: the transfer curve of the written image (default by format)."""
    curve = p.add_mutually_exclusive_group()
    curve.add_argument("--srgb", dest="srgb", action="store_const", const=True, default=None,
                       help="sRGB-encode the image whatever the format (default: .png and .jpg only)")
    curve.add_argument("--linear", "--no-srgb", dest="srgb", action="store_const", const=False,
                       help="write linear values, even into a .png (its codes are then round(255 x), as "
                       "glReadPixels into an 8-bit buffer gives them)")


def check_image_output(output: str, inputs=()) -> None:
    """CommandError unless ``output`` is a writable image path with a known extension that
    names none of ``inputs``."""
    from ..io import WRITE_EXTENSIONS

    check_outputs([("-o", output)], inputs)
    ext = os.path.splitext(output)[1].lower()
    if ext not in WRITE_EXTENSIONS:
        raise CommandError(f"-o {output}: unknown image extension {ext or '(none)'!r}; allowed: "
                           f"{', '.join(WRITE_EXTENSIONS)}")


def render_to(scene, output: str, mode: str, soft, srgb: bool | None, shading: str | None = None,
              timing: bool = False) -> str:
    """Render ``scene`` once to ``output`` atomically (the sRGB curve by format unless
    ``srgb`` says), warning first where :mod:`jaxlight.diagnostics` finds the scene odd; return
    the timing line."""
    import jax
    import numpy as np

    from ..diagnostics import coverage_message, warn_scene
    from ..io import write_image
    from ..limits import SOFT_FRAGMENTS
    from ..pipeline import plan_scene, rasterize_scene, render

    check_image_output(output)
    cam = scene.camera
    if mode == "soft" and cam.width * cam.height * soft.faces_per_pixel > SOFT_FRAGMENTS:
        raise CommandError(f"--faces-per-pixel {soft.faces_per_pixel} at {cam.width}x{cam.height}: "
                           f"{cam.width * cam.height * soft.faces_per_pixel} fragments; allowed: at most "
                           f"{SOFT_FRAGMENTS} (jaxlight.limits.SOFT_FRAGMENTS)")
    told = warn_scene(scene)
    t0 = time.perf_counter()
    # one frame: the rasterizer's tiles in one class, one tile kernel to compile (--timing
    # measures the frames after the first, with the measured plan's classes)
    plan = plan_scene(scene).single_class() if mode == "hard" and not timing else None
    fragments = jax.block_until_ready(rasterize_scene(scene, mode, soft, plan=plan, compact=True))
    image = jax.block_until_ready(render(scene, mode, soft, fragments=fragments, shading=shading))
    t1 = time.perf_counter()
    if not any(line.startswith("the camera sees nothing") for line in told):
        blind = coverage_message(fragments)
        if blind:
            import warnings

            from ..diagnostics import SceneWarning

            warnings.warn(blind, SceneWarning, stacklevel=2)
    ext = os.path.splitext(output)[1].lower()
    image = float32_output(image, output) if ext in (".npy", ".exr") else np.asarray(image, np.float32)
    write_image(output, image, srgb=srgb)
    shading = (shading or scene.settings.shading).lower()
    line = (f"{len(scene.mesh.triangles)} triangles at {cam.width}x{cam.height}, {mode} mode, {shading} shading: "
            f"first frame (compile + run) {t1 - t0:.2f} s")
    if timing:
        t1 = time.perf_counter()
        fragments = jax.block_until_ready(rasterize_scene(scene, mode, soft, compact=True))
        t2 = time.perf_counter()
        jax.block_until_ready(render(scene, mode, soft, fragments=fragments, shading=shading))
        t3 = time.perf_counter()
        line += (f"; then rasterize {1e3 * (t2 - t1):.1f} ms + shade and blend {1e3 * (t3 - t2):.1f} ms "
                 f"= {1e3 * (t3 - t1):.1f} ms per frame")
    return line


def run(args) -> int:
    soft = soft_settings(args)
    check_image_output(args.output, [args.scene])
    read: list[str] = []
    scene = load_scene_arg(args.scene, args.allow_outside, read)
    check_image_output(args.output, read)  # and the mesh file
    if len(scene.mesh.triangles) == 0:
        raise CommandError(f"{args.scene}: mesh.triangles: the mesh has no triangles; allowed: at least one to render "
                           "(jaxlight shade lights the vertices of a mesh without any)")
    line = render_to(scene, args.output, args.mode, soft, args.srgb, args.shading, args.timing)
    info(f"render: wrote {args.output}: {line}")
    return 0
