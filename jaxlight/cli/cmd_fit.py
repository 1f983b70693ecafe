"""``jaxlight fit``: fit materials and lights to target images or photographs (inverse
rendering with :mod:`fit`, which is imported only when the command runs)."""

from __future__ import annotations

import math
import os
from typing import Callable, Sequence

from . import fit_capture
from .shared import (
    CommandError,
    add_allow_outside,
    add_soft_options,
    check_outputs,
    info,
    load_scene_arg,
    soft_settings,
)
from .signals import INTERRUPTED

FIT_SOLVERS = ("lm", "gn", "dogleg", "bfgs", "adam")


def add(sub) -> None:
    p = sub.add_parser(
        "fit",
        help="fit materials and lights to target images or photographs (inverse rendering)",
        description="Fit the freed parameters of the scene's lighting state to one or more target images "
        "(EXR linear; PNG 8/16 bit and JPEG sRGB-decoded unless --linear), print the progress and the "
        "result table with standard errors, and write the fitted scene and a side-by-side PNG "
        "(target | fit | scaled |difference|). Several --target options fit several images at once: "
        "each pairs with the scene of the same rank (SCENE.json first, then each --scene), or all "
        "with SCENE.json when no --scene is given; the freed parameters are shared. With --views (a "
        "transforms.json or a COLMAP model) instead of --target: a capture, many photos with their cameras, "
        "and --free mesh.colors fits the per-vertex colours (docs/fitting.md, 'Fitting a capture').",
    )
    p.add_argument("scene", metavar="SCENE.json", help="the scene file (the start values and everything fixed)")
    p.add_argument("--target", metavar="IMAGE", action="append", default=[],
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
    add_allow_outside(p)
    add_soft_options(p)
    fit_capture.add_arguments(p)
    p.set_defaults(func=run)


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
    if not math.isfinite(v):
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


def _per_view_names(args) -> list[str]:
    return [n.strip() for group in args.per_view for n in group.split(",") if n.strip()]


def _fit_outputs(args) -> tuple[str, str | None, list[tuple[str, str]]]:
    """-o, the side-by-side image (or None) and every (option, path) the fit writes."""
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
    outputs = [("-o", out)]
    if len(args.target) > 1 and (args.scenes or _per_view_names(args)):  # a fitted scene per view
        stem, ext = os.path.splitext(out)
        outputs += [(f"-o (view {i})", f"{stem}.view{i}{ext}") for i in range(1, len(args.target))]
    if side is not None:
        outputs.append(("--side-by-side", side))
    return out, side, outputs


def _interrupted_scene(scene, result):
    """The best fit so far, marked in its ``description`` as an interrupted fit."""
    import equinox as eqx

    note = (f"jaxlight fit: INTERRUPTED (Ctrl-C) after {result.steps} solver steps; these are the parameters of the "
            "last completed step, not a converged fit")
    text = f"{note}. {scene.description}" if scene.description else note
    return eqx.tree_at(lambda s: s.description, scene, text)


def run(args) -> int:
    import numpy as np

    names = [n.strip() for group in args.free for n in group.split(",") if n.strip()]
    if not names:
        raise CommandError("--free: no parameter named; allowed: comma-separated state paths, e.g. front.diffuse")
    if args.max_steps < 1:
        raise CommandError(f"--max-steps = {args.max_steps}: allowed: an integer >= 1")
    if args.views is not None:
        return fit_capture.run(args, names, _assignments(args.bounds, "--bounds", _bound),
                               _assignments(args.init, "--init", _init))
    fit_capture.check_unused(args)
    if not args.target:
        raise CommandError("--target: missing; allowed: one or more target images, or --views for a capture")
    out, side, outputs = _fit_outputs(args)
    check_outputs(outputs, [args.scene, *args.scenes, *args.target, *args.mask])
    soft = soft_settings(args)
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
    read: list[str] = []
    for path in scene_files:
        if path not in loaded:
            loaded[path] = load_scene_arg(path, args.allow_outside, read)
    check_outputs(outputs, read)  # and the mesh files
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
        info(f"fit: target {path}: {t.width}x{t.height}, {curve}, {int(t.mask.sum())} pixels in the mask, "
              f"{int((t.saturated & t.mask).sum())} saturated" + (f", {t.nonfinite} not finite" if t.nonfinite else ""))
    spec = fit.free(scenes[0].state, names, bounds=bounds or None, init=init or None)
    per_view = _per_view_names(args)
    # a free cutoff per fragment is smooth with the cone's edge box-filtered (per vertex: fit.solve_all's search)
    antialias = args.mode == "hard" and any(n.endswith("spot_cutoff") for n in names) and all(
        s.settings.shading == "PER_FRAGMENT" for s in scenes)
    if antialias:
        info("fit: a free spot cutoff with per-fragment shading: the cone's edge is box-filtered over a pixel "
             "(spot_antialias) so that the cutoff has a gradient")
    problem = fit.Problem(views, spec, mode=args.mode, per_view=per_view, gain=args.gain, loss=args.loss,
                          loss_scale=args.loss_scale, exclude_saturated=not args.keep_saturated, soft=soft,
                          spot_antialias=antialias)
    result = fit.solve_all(problem, solver=args.solver, max_steps=args.max_steps, progress=args.progress)
    if result.code == "not_fitted":
        raise CommandError(f"fit: {result.message}; nothing written")

    print(result.table())
    print(f"solver {args.solver}: {result.code}: {result.message}")
    for w in result.warnings:
        print(f"warning: {w}")

    # everything is computed before anything is written
    interrupted = result.code == "interrupted"
    fitted_scenes = list(result.scenes)
    if interrupted:
        fitted_scenes = [_interrupted_scene(s, result) for s in fitted_scenes]
    scene_outputs = [path for option, path in outputs if option != "--side-by-side"]
    writes = list(zip(scene_outputs, fitted_scenes))  # one per view, or the first view's only
    composite = None
    if side is not None and not interrupted:  # an interrupted fit writes its scene at once
        from ..pipeline import render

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
    from ..files import atomic_write
    from ..scene.write import scene_text

    texts = {path: scene_text(s, path) for path, s in writes}
    atomic_write({path: (lambda f, t=t: f.write(t)) for path, t in texts.items()}, binary=False)  # all or none
    for path in texts:
        info(f"fit: wrote the {'best-so-far (interrupted) ' if interrupted else ''}fitted scene {path}")
    if interrupted:
        info(f"fit: interrupted after {result.steps} steps" + ("; no side-by-side image" if side else ""))
        return INTERRUPTED
    if composite is not None:
        from ..io import write_image

        write_image(side, composite)
        info(f"fit: wrote {side}: target | fit | |target - fit| x {', '.join(f'{k:.3g}' for k in scales)} "
              "(the target and fit panels sRGB-encoded for display)")
    return 0
