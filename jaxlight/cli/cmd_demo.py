"""``jaxlight demo``: the built-in demo scene rendered to a PNG (sRGB-encoded, as every PNG
jaxlight writes)."""

from __future__ import annotations

import os

from .cmd_render import add_curve_options
from .shared import CommandError, add_soft_options, soft_settings


def add(sub) -> None:
    p = sub.add_parser("demo", help="render the built-in demo scene to demo.png",
                       description="Render the built-in scene (a directional light, an attenuated point light "
                       "and a spot light on a shiny sphere over a floor) and write it as a PNG.")
    p.add_argument("-o", "--output", default="demo.png",
                   help="where to write it (default demo.png; .jpg, .exr and .npy too)")
    p.add_argument("--size", type=int, nargs=2, default=(512, 384), metavar=("W", "H"))
    p.add_argument("--mode", choices=("hard", "soft"), default="hard")
    add_curve_options(p)
    p.add_argument("--timing", action="store_true", help="after the first frame, time a second one")
    add_soft_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..demo import demo_scene
    from .cmd_render import render_to

    w, h = args.size
    if not (1 <= w <= 4096 and 1 <= h <= 4096):
        raise CommandError(f"--size = {w} {h}: allowed: integers in [1, 4096]")
    line = render_to(demo_scene(w, h), args.output, args.mode, soft_settings(args), args.srgb, timing=args.timing)
    print(f"jaxlight demo: wrote {os.path.abspath(args.output)}")
    print(f"jaxlight demo: {line}")
    return 0
