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
    from .files import atomic_write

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


def _render_to(scene, output: str, mode: str, soft, srgb: bool, shading: str | None = None) -> str:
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


def _add_render(sub) -> None:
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
    _add_soft_options(p)
    p.set_defaults(func=cmd_render)


def cmd_render(args) -> int:
    from .scene import SceneError, load_scene

    soft = _soft_settings(args)
    try:
        scene = load_scene(args.scene)
    except SceneError as e:
        raise CommandError(f"{args.scene}: {e}") from None
    line = _render_to(scene, args.output, args.mode, soft, args.srgb, args.shading)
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


# ---------------------------------------------------------------------------------------------
# fit

FIT_SOLVERS = ("lm", "gn", "dogleg", "bfgs", "adam")


def _add_fit(sub) -> None:
    p = sub.add_parser(
        "fit",
        help="fit materials and lights to target images or photographs (inverse rendering)",
        description="Fit the freed parameters of the scene's lighting state to one or more target images "
        "(EXR linear; PNG 8/16 bit and JPEG sRGB-decoded unless --linear), print the progress and the "
        "result table with standard errors, and write the fitted scene and a side-by-side PNG "
        "(target | fit | scaled |difference|). Several --target options fit several images at once: "
        "each pairs with the scene of the same rank (SCENE.json first, then each --scene), or all "
        "with SCENE.json when no --scene is given; the freed parameters are shared.",
    )
    p.add_argument("scene", metavar="SCENE.json", help="the scene file (the start values and everything fixed)")
    p.add_argument("--target", metavar="IMAGE", action="append", required=True,
                   help="a target image (.exr, .png, .jpg, .npy) of the viewport's size; repeat for several views")
    p.add_argument("--scene", dest="scenes", metavar="SCENE.json", action="append", default=[],
                   help="the scene of the 2nd, 3rd, ... --target (different camera, lights or object)")
    p.add_argument("--free", metavar="NAMES", action="append", required=True,
                   help="comma-separated state paths to fit, e.g. front.diffuse,front.shininess,lights[0].position")
    p.add_argument("--bounds", metavar="NAME=LO:HI", action="append", default=[],
                   help="bounds of a freed parameter (either side may be empty); repeatable")
    p.add_argument("--init", metavar="NAME=V[,V...]", action="append", default=[],
                   help="start value of a freed parameter instead of the scene's; repeatable")
    p.add_argument("--per-view", metavar="NAMES", action="append", default=[],
                   help="comma-separated freed parameters that take their own value in each view (e.g. a "
                   "light that moves between photographs); the others are shared")
    p.add_argument("--loss", choices=("l2", "huber", "cauchy"), default="l2",
                   help="l2 (default), or a robust loss by reweighting (scale --loss-scale)")
    p.add_argument("--loss-scale", type=float, default=0.05, help="Huber / Cauchy scale, linear units (default 0.05)")
    p.add_argument("--solver", choices=FIT_SOLVERS, default="lm",
                   help="lm (Levenberg-Marquardt, default), gn (Gauss-Newton), dogleg, bfgs, adam")
    p.add_argument("--mode", choices=("hard", "soft"), default="hard",
                   help="hard: visibility rasterized once per view (default); soft: SoftRas")
    p.add_argument("--mask", metavar="MASK", action="append", default=[],
                   help="mask image (nonzero = fit the pixel): one for every target, or one per --target")
    curve = p.add_mutually_exclusive_group()
    curve.add_argument("--srgb", dest="srgb", action="store_const", const=True, default=None,
                       help="decode the sRGB curve from every target (default: PNG and JPEG only)")
    curve.add_argument("--linear", dest="srgb", action="store_const", const=False,
                       help="the targets hold linear values (no curve, even for PNG and JPEG)")
    p.add_argument("--keep-saturated", action="store_true",
                   help="fit saturated pixels too (default: left out): at an 8/16-bit file's largest code, "
                   "or >= 1 in any channel of the linear target (what a clamped render cannot exceed)")
    p.add_argument("--gain", action="store_true", help="fit an exposure gain per target image as well")
    p.add_argument("--max-steps", type=int, default=200, metavar="N", help="solver steps at most (default 200)")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.add_argument("-o", "--output", metavar="FITTED.json", required=True,
                   help="the fitted scene (the first view's; with --scene or --per-view the others' go to "
                   "FITTED.view1.json, FITTED.view2.json, ...)")
    p.add_argument("--side-by-side", metavar="PNG", default=None,
                   help="target | fit | |difference| image (default: FITTED_side_by_side.png beside -o)")
    p.add_argument("--no-side-by-side", action="store_true", help="do not write the side-by-side image")
    _add_soft_options(p)
    p.set_defaults(func=cmd_fit)


def _assignments(items: Sequence[str], option: str, parse: Callable[[str, str], object]) -> dict:
    """``["name=value", ...]`` -> ``{name: parse(name, value)}``; CommandError naming the option."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise CommandError(f"{option} {item!r}: allowed: NAME=VALUE, e.g. front.shininess=0:128")
        if name in out:
            raise CommandError(f"{option}: {name!r} is given twice")
        out[name] = parse(name, value)
    return out


def _float(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise CommandError(f"{what} = {text!r}: allowed: a number") from None
    if not np.isfinite(v):
        raise CommandError(f"{what} = {text!r}: allowed: a finite number")
    return v


def _bound(name: str, value: str):
    lo, sep, hi = value.partition(":")
    if not sep:
        raise CommandError(f"--bounds {name}={value!r}: allowed: LO:HI (either side may be empty)")
    lo = None if not lo.strip() else _float(lo, f"--bounds {name} lower bound")
    hi = None if not hi.strip() else _float(hi, f"--bounds {name} upper bound")
    if lo is not None and hi is not None and not lo < hi:
        raise CommandError(f"--bounds {name}={value}: allowed: LO < HI")
    return (lo, hi)


def _init(name: str, value: str):
    parts = [v for v in value.split(",")]
    values = [_float(v, f"--init {name}") for v in parts]
    return values[0] if len(values) == 1 else values


def _fit_outputs(args) -> tuple[str, str | None]:
    out = args.output
    if os.path.splitext(out)[1].lower() != ".json":
        raise CommandError(f"-o {out}: allowed: a .json scene file")
    side = None
    if not args.no_side_by_side:
        side = args.side_by_side or os.path.splitext(out)[0] + "_side_by_side.png"
        if os.path.splitext(side)[1].lower() != ".png":
            raise CommandError(f"--side-by-side {side}: allowed: a .png file")
    elif args.side_by_side:
        raise CommandError("--side-by-side and --no-side-by-side cannot be given together")
    for path in (out, side):
        if path is None:
            continue
        directory = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(directory):
            raise CommandError(f"{path}: the folder {directory!r} does not exist")
    if side is not None and os.path.abspath(side) == os.path.abspath(out):
        raise CommandError("-o and --side-by-side must name different files")
    return out, side


def cmd_fit(args) -> int:
    from .scene import SceneError, load_scene, save_scene

    out, side = _fit_outputs(args)
    soft = _soft_settings(args)
    names = [n.strip() for group in args.free for n in group.split(",") if n.strip()]
    if not names:
        raise CommandError("--free: no parameter named; allowed: comma-separated state paths, e.g. front.diffuse")
    if args.max_steps < 1:
        raise CommandError(f"--max-steps = {args.max_steps}: allowed: an integer >= 1")
    targets = args.target
    if args.scenes and len(args.scenes) != len(targets) - 1:
        raise CommandError(
            f"{len(targets)} --target but {len(args.scenes)} --scene: allowed: no --scene (every target "
            f"pairs with {args.scene}) or one --scene for each --target after the first ({len(targets) - 1})"
        )
    if len(args.mask) not in (0, 1, len(targets)):
        raise CommandError(f"{len(args.mask)} --mask for {len(targets)} --target: allowed: 0, 1 or {len(targets)}")
    bounds = _assignments(args.bounds, "--bounds", _bound)
    init = _assignments(args.init, "--init", _init)

    import fit
    from fit.photo import load_target, side_by_side

    scene_files = [args.scene] + (args.scenes or [args.scene] * (len(targets) - 1))
    loaded: dict[str, object] = {}
    for path in scene_files:
        if path not in loaded:
            try:
                loaded[path] = load_scene(path)
            except SceneError as e:
                raise CommandError(f"{path}: {e}") from None
    scenes = [loaded[p] for p in scene_files]
    masks = args.mask * len(targets) if len(args.mask) == 1 else (args.mask or [None] * len(targets))
    views, loaded_targets = [], []
    for i, (scene, path, mask) in enumerate(zip(scenes, targets, masks)):
        t = load_target(path, scene.camera.width, scene.camera.height, srgb=args.srgb, mask=mask)
        if not t.fit_mask(not args.keep_saturated).any():
            raise CommandError(f"--target {path}: no pixel left to fit (masked out or saturated)")
        loaded_targets.append(t)
        views.append(fit.View(scene, t.image[..., :3], mask=t.fit_mask(not args.keep_saturated),
                              name=os.path.basename(path) if len(targets) == 1 else f"{i}:{os.path.basename(path)}"))
        curve = "sRGB-decoded" if t.srgb else "linear"
        _info(f"fit: target {path}: {t.width}x{t.height}, {curve}, {int(t.mask.sum())} pixels in the mask, "
              f"{int((t.saturated & t.mask).sum())} saturated" + (f", {t.nonfinite} not finite" if t.nonfinite else ""))
    spec = fit.free(scenes[0].state, names, bounds=bounds or None, init=init or None)
    per_view = [n.strip() for group in args.per_view for n in group.split(",") if n.strip()]
    problem = fit.Problem(views, spec, mode=args.mode, per_view=per_view, gain=args.gain, loss=args.loss,
                          loss_scale=args.loss_scale, exclude_saturated=not args.keep_saturated, soft=soft)
    result = fit.solve(problem, solver=args.solver, max_steps=args.max_steps, progress=args.progress)

    print(result.table())
    print(f"solver {args.solver}: {result.code}: {result.message}")
    for w in result.warnings:
        print(f"warning: {w}")

    # everything is computed before anything is written
    fitted_scenes = list(result.scenes)
    writes = [(out, fitted_scenes[0])]
    if len(fitted_scenes) > 1 and (args.scenes or per_view):  # else every view's scene is the first's
        stem, ext = os.path.splitext(out)
        writes += [(f"{stem}.view{i}{ext}", s) for i, s in enumerate(fitted_scenes[1:], start=1)]
    composite = None
    if side is not None:
        from .render import render

        rows, scales = [], []
        for s, t in zip(fitted_scenes, loaded_targets):
            image = np.asarray(render(s, args.mode, soft, keep=spec.keep))
            row, scale = side_by_side(t.image, image, t.fit_mask(not args.keep_saturated))
            rows.append(row)
            scales.append(scale)
        width = max(r.shape[1] for r in rows)
        gap = np.ones((2, width, 4), np.float32)
        padded = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=1.0) for r in rows]
        composite = np.concatenate([x for r in padded for x in (r, gap)][:-1], axis=0)
    for path, s in writes:
        save_scene(s, path)
        _info(f"fit: wrote the fitted scene {path}")
    if composite is not None:
        from .io import write_image

        write_image(side, composite)
        _info(f"fit: wrote {side}: target | fit | |target - fit| x {', '.join(f'{k:.3g}' for k in scales)} "
              "(the target and fit panels sRGB-encoded for display)")
    return 0
def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="run the benchmark suite and write its report (JSON, Markdown, PNG)",
                       description="Run the benchmark suite (the same as `python -m benchmarks`, from a source "
                       "checkout: benchmarks/ beside jaxlight/) and write into --out: every measurement as "
                       "report.json, report.md and PNG plots.")
    p.add_argument("--size", choices=("smoke", "quick", "full"), default=None,
                   help="smoke (seconds), quick (under 5 minutes on 2 cores), full (under an hour; default)")
    p.add_argument("--quick", action="store_true", help="the same as --size quick")
    p.add_argument("--out", default="bench_out", help="the folder to write into (default bench_out)")
    p.add_argument("--only", nargs="+", metavar="SUITE", help="run only these suites")
    p.add_argument("--skip", nargs="+", metavar="SUITE", help="do not run these suites")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    import importlib

    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if not os.path.isfile(os.path.join(repo, "benchmarks", "__main__.py")):
        raise CommandError(f"bench: no benchmarks/ folder beside {os.path.join(repo, 'jaxlight')}; the benchmarks "
                           "run from a source checkout of jaxlight")
    if args.quick and args.size not in (None, "quick"):
        raise CommandError(f"--quick and --size {args.size} contradict each other; give one")
    if repo not in sys.path:
        sys.path.insert(0, repo)
    driver = importlib.import_module("benchmarks.__main__")
    for opt in ("only", "skip"):
        bad = [s for s in getattr(args, opt) or () if s not in driver.SUITES]
        if bad:
            raise CommandError(f"--{opt} {' '.join(bad)}: unknown suite; allowed: {', '.join(driver.SUITES)}")
    out = os.path.abspath(args.out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise CommandError(f"--out {args.out}: exists and is not a folder")
    argv = ["--size", "quick" if args.quick else (args.size or "full"), "--out", out]
    argv += ["--only", *args.only] if args.only else []
    argv += ["--skip", *args.skip] if args.skip else []
    status = driver.main(argv)
    _info(f"bench: wrote {os.path.join(out, 'report.md')}" + ("" if status == 0 else " (a suite failed: see there)"))
    return status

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
