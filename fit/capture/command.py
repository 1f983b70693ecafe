"""``jaxlight fit SCENE.json --views transforms.json|sparse/0 --free mesh.colors[,...] -o FITTED.json``.

The CLI's ``fit`` subcommand hands a call with ``--views`` to :func:`run` (``fit`` imports
``jaxlight``, never the other way round, except lazily there). Steps: read the scene; read
the views (:mod:`fit.views`); read every photo at its view's size (:mod:`.targets`); build
each view's camera (near/far from the mesh unless the scene's ``camera`` gives them);
rasterize once per view and fit (:func:`.fitter.fit_capture`); print the result; write
FITTED.json and the files beside it atomically (:mod:`.output`), and the report.

The scene's own camera with ``--views``: the model matrix is the identity and each view's
view matrix is its modelview, so the scene's ``camera`` (eye/center/up/fovy),
``modelview``, ``projection`` and ``viewport`` are not used: they are ignored with a
warning, except ``camera.near`` and ``camera.far``, which set every view's clip planes.
Lights are in world coordinates (as loaded: after the scene's ``light_modelview``).
"""

from __future__ import annotations

import os
import sys
import time

__all__ = ["run", "IGNORED_KEYS"]

IGNORED_KEYS = ("camera", "modelview", "projection", "viewport")


def _info(message: str) -> None:
    print(f"jaxlight: fit: {message}", file=sys.stderr)


def _scene_camera(path: str) -> tuple[dict, list[str]]:
    """(the scene's camera.near/far, the ignored keys) from the scene file's JSON (already
    validated by load_scene)."""
    import json

    with open(path, encoding="utf-8") as f:
        data = json.load(f)
    cam = data.get("camera") if isinstance(data.get("camera"), dict) else {}
    planes = {k: float(cam[k]) for k in ("near", "far") if k in cam}
    ignored = [k for k in IGNORED_KEYS if k in data]
    return planes, ignored


def run(args, *, names: list[str], bounds: dict, init: dict, error) -> int:
    """Run the capture fit for parsed CLI ``args``; ``error(message)`` raises the CLI's
    one-line user error."""
    t_start = time.perf_counter()
    import jaxlight
    from jaxlight.cli.shared import CommandError, check_outputs
    from jaxlight.scene import SceneError

    from ..params import FitError
    from ..photo import TargetError
    from ..views import gl_cameras, read_views
    from .fitter import fit_capture
    from .output import outputs_of, report_paths, write_fitted, write_report
    from .problem import CaptureProblem
    from .targets import load_photos

    out = args.output
    if os.path.splitext(out)[1].lower() != ".json":
        error(f"-o {out}: allowed: a .json scene file")
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        error(f"-o {out}: the folder {folder!r} does not exist")
    written = [out, *outputs_of(out)]
    try:  # by inode and real path, symlinks and hard links included (jaxlight.cli.shared)
        check_outputs([("-o", p) for p in written], [p for p in (args.scene, args.views) if p])
    except CommandError as e:
        error(str(e))
    if args.report and os.path.lexists(args.report) and not os.path.isdir(args.report):
        error(f"--report {args.report}: is not a folder; allowed: a folder (made if it does not exist)")
    if args.loss not in ("l2", "huber"):
        error(f"--loss {args.loss}: allowed with --views: l2, huber")
    if args.target:
        error("--target and --views: give the photos through the views file (and --images), not --target")
    unused = {"scenes": "--scene", "per_view": "--per-view", "mask": "--mask (use --masks DIR)", "gain": "--gain",
              "side_by_side": "--side-by-side (use --report DIR)", "no_side_by_side": "--no-side-by-side"}
    for opt, flag in unused.items():
        if getattr(args, opt, None):
            error(f"{flag} is not used with --views")
    if getattr(args, "mode", "hard") != "hard":
        error(f"--mode {args.mode}: a capture fit rasterizes hard (OpenGL's coverage); allowed with --views: hard")
    if getattr(args, "solver", "lm") != "lm":
        error(f"--solver {args.solver}: a capture fit solves the colours by CG and the globals by Nelder-Mead and "
              "Levenberg-Marquardt; allowed with --views: lm (the default)")
    read: list[str] = []
    try:
        scene = jaxlight.load_scene(args.scene, allow_outside=getattr(args, "allow_outside", False), files=read)
        check_outputs([("-o", p) for p in written], read)  # and the mesh file
    except SceneError as e:
        message = str(e)
        error(message if message.startswith(f"{args.scene}:") else f"{args.scene}: {message}")
    except CommandError as e:
        error(str(e))
    if scene.state.lighting and scene.settings.shading == "PER_VERTEX":
        _info(f"note: {args.scene} shades per vertex (Gouraud, OpenGL's default) while photos are shaded per pixel: "
              'with "shading": "PER_FRAGMENT" the fit models them better (and can fit a light)')
    planes, ignored = _scene_camera(args.scene)
    if ignored:
        _info(f"warning: {args.scene}: {', '.join(ignored)} ignored with --views (each view's camera comes from "
              f"{args.views}; the model matrix is the identity)" + (", except camera.near/far" if planes else ""))
    try:
        views, notes = read_views(args.views, args.images)
        views, photos = load_photos(views, args.masks, srgb=args.srgb,
                                    exclude_saturated=not getattr(args, "keep_saturated", False))
        cams = gl_cameras(views, scene.mesh.positions, planes.get("near"), planes.get("far"))
    except (FitError, TargetError) as e:
        error(str(e))
    if args.report:  # a folder, made if missing; its files must not replace a photo or mask read here
        if os.path.isdir(args.report):
            try:
                check_outputs([("--report", p) for p in report_paths(args.report, [v.name for v in views])],
                              [p for v in views for p in (v.image, v.mask) if p])
            except CommandError as e:
                error(str(e))
    for n in notes:
        _info(n)
    for v, ph in zip(views, photos):
        _info(f"view {v.name}: {ph.info}")
    try:
        problem = CaptureProblem(scene, cams, photos, names, bounds=bounds or None, init=init or None,
                                 names=[v.name for v in views])
        result = fit_capture(problem, loss=args.loss, loss_scale=args.loss_scale, progress=args.progress,
                             lm_steps=args.max_steps)
    except FitError as e:
        error(str(e))
    print(result.table())
    for n in result.notes:
        print(f"note: {n}")
    if result.unseen:
        print(f"note: {result.unseen} of {len(result.seen)} vertices are seen by no photo (or determined in no "
              "channel): they keep their start colour and are flagged seen = false")
    paths = write_fitted(out, result, problem)
    for p in paths:
        _info(f"wrote {p}")
    if args.report:
        for p in write_report(args.report, result, problem):
            _info(f"wrote {p}")
    _info(f"{len(views)} views, {problem.num_vertices} vertices: {time.perf_counter() - t_start:.2f} s wall "
          f"({result.compile_time:.2f} s compiling, {result.solve_time:.2f} s solving)")
    return 0
