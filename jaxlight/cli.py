"""The ``jaxlight`` command line: ``jaxlight shade | render | demo | fit | bench``.

Each subcommand is two small functions: ``_add_<name>(subparsers)`` declares its arguments
and ``cmd_<name>(args) -> int`` runs it. Errors the user can fix (a bad scene, a missing
file, a bad option) print one line ``jaxlight: error: <message>`` on stderr and exit with
status 2, without a traceback and without writing any output file. Set the environment
variable ``JAXLIGHT_TRACEBACK=1`` to get the traceback instead.

:func:`main` returns the exit status (``sys.exit(main())`` is what the console script does),
so tests can call it in-process and share JAX's compilation cache.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Callable, Sequence

import numpy as np

PROG = "jaxlight"


class CommandError(Exception):
    """A user error in a subcommand: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors become :class:`CommandError` (one line, status 2)."""

    def error(self, message):
        raise CommandError(f"{message} (see '{self.prog} --help')")


def _error(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 2


def _info(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr)


def _write_npy(arrays: dict[str, np.ndarray]) -> None:
    """Write every ``path -> array`` as a float32 .npy, atomically and all or none."""
    from .scene import atomic_write

    for path in arrays:
        directory = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(directory):
            raise CommandError(f"{path}: the folder {directory!r} does not exist")
    atomic_write(
        {path: (lambda f, a=a: np.save(f, np.asarray(a, np.float32), allow_pickle=False)) for path, a in arrays.items()}
    )


# ---------------------------------------------------------------------------------------------
# shade


def _add_shade(sub) -> None:
    p = sub.add_parser(
        "shade",
        help="lit per-vertex colours of a scene's mesh (.npy, float32 N x 4)",
        description="Light every vertex of the scene's mesh and write the colours as float32 N x 4 "
        ".npy files (after clamping when the scene's clamp_vertex_color is true).",
    )
    p.add_argument("scene", metavar="SCENE.json", help="the scene file")
    p.add_argument("-o", "--output", metavar="COLORS.npy", required=True, help="the front primary colours")
    p.add_argument("--back", metavar="BACK.npy", help="also write the back colours (= front without two_side)")
    p.add_argument(
        "--secondary",
        metavar="SEC.npy",
        help="also write the front secondary (separate specular) colours; the scene must use "
        "light_model.color_control SEPARATE_SPECULAR_COLOR with lighting on",
    )
    p.add_argument("--x64", action="store_true", help="compute in float64 (the files stay float32)")
    p.set_defaults(func=cmd_shade)


def cmd_shade(args) -> int:
    import jax

    outputs = [o for o in (args.output, args.back, args.secondary) if o is not None]
    if len({os.path.abspath(o) for o in outputs}) != len(outputs):
        raise CommandError("-o, --back and --secondary must name different files")

    previous_x64 = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", bool(args.x64) or previous_x64)
    try:
        from .features import features_of
        from .scene import SceneError, load_scene
        from .vertex import shade_vertices

        t0 = time.perf_counter()
        try:
            scene = load_scene(args.scene)
        except SceneError as e:
            raise CommandError(f"{args.scene}: {e}") from None
        features = features_of(scene.state)
        if args.secondary is not None and not features.separate_specular:
            why = (
                "lighting is off"
                if not scene.state.lighting
                else f"light_model.color_control is {scene.state.light_model.color_control}"
            )
            raise CommandError(
                f"--secondary: the scene has no separate specular colour ({why}); allowed only with "
                "lighting on and light_model.color_control SEPARATE_SPECULAR_COLOR"
            )
        mesh = scene.mesh

        def run():
            out = shade_vertices(
                scene.state, mesh.positions, mesh.normals, mesh.colors,
                modelview=scene.camera.modelview, features=features,
            )
            return jax.block_until_ready(out)

        t1 = time.perf_counter()
        shaded = run()
        t2 = time.perf_counter()
        shaded = run()
        t3 = time.perf_counter()
    finally:
        jax.config.update("jax_enable_x64", previous_x64)

    arrays = {args.output: shaded.front}
    if args.back is not None:
        arrays[args.back] = shaded.back
    if args.secondary is not None:
        arrays[args.secondary] = shaded.front_secondary
    _write_npy(arrays)
    _info(
        f"shade: {len(mesh.positions)} vertices, computed in {shaded.front.dtype}; "
        f"load {t1 - t0:.3f} s, first call (compile + run) {t2 - t1:.3f} s, "
        f"second call (run) {t3 - t2:.4f} s"
    )
    return 0


# ---------------------------------------------------------------------------------------------
# Placeholders: each is replaced by its own _add_<name> / cmd_<name> pair.


def _placeholder(name: str, help: str) -> Callable:
    def add(sub) -> None:
        p = sub.add_parser(name, help=f"{help} (not implemented yet)", add_help=True)
        p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
        p.set_defaults(func=lambda args: _error(f"{name}: not implemented yet"))

    return add


def _add_soft_options(p) -> None:
    g = p.add_argument_group("soft rasterizer (--mode soft), SoftRas / PyTorch3D conventions")
    g.add_argument("--sigma", type=float, default=1e-4, help="edge sharpness (default 1e-4)")
    g.add_argument("--gamma", type=float, default=1e-4, help="depth blending temperature (default 1e-4)")
    g.add_argument("--faces-per-pixel", type=int, default=8, help="K candidate faces per pixel (default 8)")
    g.add_argument("--blur-radius", type=float, default=None, help="default: derived from sigma")


def _soft_settings(args):
    from .render import SoftSettings

    for name in ("sigma", "gamma"):
        v = getattr(args, name)
        if not (v > 0 and np.isfinite(v)):
            raise CommandError(f"--{name} = {v}: allowed: a finite number > 0")
    if args.faces_per_pixel < 1:
        raise CommandError(f"--faces-per-pixel = {args.faces_per_pixel}: allowed: an integer >= 1")
    return SoftSettings(sigma=args.sigma, gamma=args.gamma, faces_per_pixel=args.faces_per_pixel,
                        blur_radius=args.blur_radius)


def _render_to(scene, output: str, mode: str, soft, srgb: bool) -> str:
    """Render ``scene`` to ``output`` atomically; return the timing line."""
    import jax

    from .io import WRITE_EXTENSIONS, write_image
    from .render import rasterize_scene, render

    ext = os.path.splitext(output)[1].lower()
    if ext not in WRITE_EXTENSIONS:
        raise CommandError(f"{output}: unknown image extension {ext!r}; allowed: {', '.join(WRITE_EXTENSIONS)}")
    directory = os.path.dirname(os.path.abspath(output))
    if not os.path.isdir(directory):
        raise CommandError(f"{output}: the folder {directory!r} does not exist")
    t0 = time.perf_counter()
    image = jax.block_until_ready(render(scene, mode, soft))
    t1 = time.perf_counter()
    fragments = jax.block_until_ready(rasterize_scene(scene, mode, soft))
    t2 = time.perf_counter()
    image = jax.block_until_ready(render(scene, mode, soft, fragments=fragments))
    t3 = time.perf_counter()
    write_image(output, np.asarray(image, np.float32), srgb=srgb)
    cam = scene.camera
    return (f"{len(scene.mesh.triangles)} triangles at {cam.width}x{cam.height}, {mode} mode: "
            f"first frame (compile + run) {t1 - t0:.2f} s; then rasterize {1e3 * (t2 - t1):.1f} ms "
            f"+ shade and blend {1e3 * (t3 - t2):.1f} ms = {1e3 * (t3 - t1):.1f} ms per frame")


def _add_render(sub) -> None:
    p = sub.add_parser("render", help="render a scene to an image (.npy, .exr, .png)",
                       description="Render the scene's framebuffer (H x W x 4, top row first): .npy and .exr "
                       "float32 linear, .png quantised to 8 bits as glReadPixels gives it.")
    p.add_argument("scene", metavar="SCENE.json")
    p.add_argument("-o", "--output", metavar="IMAGE", required=True, help="IMAGE.npy, IMAGE.exr or IMAGE.png")
    p.add_argument("--mode", choices=("hard", "soft"), default="hard", help="hard: OpenGL's rasterization; soft: SoftRas")
    p.add_argument("--srgb", action="store_true", help="encode the PNG's linear values to sRGB")
    _add_soft_options(p)
    p.set_defaults(func=cmd_render)


def cmd_render(args) -> int:
    from .scene import SceneError, load_scene

    soft = _soft_settings(args)
    try:
        scene = load_scene(args.scene)
    except SceneError as e:
        raise CommandError(f"{args.scene}: {e}") from None
    line = _render_to(scene, args.output, args.mode, soft, args.srgb)
    _info(f"render: wrote {args.output}: {line}")
    return 0


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="render the built-in demo scene to demo.png",
                       description="Render the built-in scene (a directional light, an attenuated point light "
                       "and a spot light on a shiny sphere over a floor) and write it as a PNG.")
    p.add_argument("-o", "--output", default="demo.png", help="where to write it (default demo.png)")
    p.add_argument("--size", type=int, nargs=2, default=(512, 384), metavar=("W", "H"))
    p.add_argument("--mode", choices=("hard", "soft"), default="hard")
    p.add_argument("--no-srgb", dest="srgb", action="store_false", help="write linear values (default: sRGB-encoded)")
    _add_soft_options(p)
    p.set_defaults(func=cmd_demo)


def cmd_demo(args) -> int:
    from .demo import demo_scene

    w, h = args.size
    if not (1 <= w <= 4096 and 1 <= h <= 4096):
        raise CommandError(f"--size = {w} {h}: allowed: integers in [1, 4096]")
    line = _render_to(demo_scene(w, h), args.output, args.mode, _soft_settings(args), args.srgb)
    print(f"jaxlight demo: wrote {os.path.abspath(args.output)}")
    print(f"jaxlight demo: {line}")
    return 0


# PLACEHOLDER fit: `jaxlight fit SCENE.json TARGET ...`
_add_fit = _placeholder("fit", "fit lighting parameters to target images")
# PLACEHOLDER bench: `jaxlight bench`
_add_bench = _placeholder("bench", "time the kernels")

SUBCOMMANDS = (_add_shade, _add_render, _add_demo, _add_fit, _add_bench)


# ---------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="OpenGL's fixed-function lighting as a differentiable JAX kernel.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except (CommandError, ValueError, OSError) as e:
        if os.environ.get("JAXLIGHT_TRACEBACK"):
            raise
        message = str(e) or type(e).__name__
        if isinstance(e, OSError) and e.filename is not None and e.strerror:
            message = f"{e.filename}: {e.strerror}"
        return _error(" ".join(message.split()))


if __name__ == "__main__":
    sys.exit(main())
