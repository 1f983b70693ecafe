"""``jaxlight shade``: the lit per-vertex colours of a scene's mesh, as float32 .npy files."""

from __future__ import annotations

import os
import time

from .shared import CommandError, add_allow_outside, check_outputs, info, load_scene_arg, write_npy


def add(sub) -> None:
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
    add_allow_outside(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import jax

    outputs = [(opt, o) for opt, o in (("-o", args.output), ("--back", args.back), ("--secondary", args.secondary))
               if o is not None]
    check_outputs(outputs, [args.scene])
    for opt, o in outputs:
        if os.path.splitext(o)[1].lower() != ".npy":
            raise CommandError(f"{opt} {o}: allowed: a .npy file (float32 N x 4)")

    previous_x64 = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", bool(args.x64) or previous_x64)
    try:
        from ..features import features_of
        from ..vertex import shade_vertices

        t0 = time.perf_counter()
        read: list[str] = []
        scene = load_scene_arg(args.scene, args.allow_outside, read)
        check_outputs(outputs, read)  # and the mesh file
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

        def shade():
            out = shade_vertices(
                scene.state, mesh.positions, mesh.normals, mesh.colors,
                modelview=scene.camera.modelview, features=features,
            )
            return jax.block_until_ready(out)

        t1 = time.perf_counter()
        shaded = shade()
        t2 = time.perf_counter()
        shaded = shade()
        t3 = time.perf_counter()
    finally:
        jax.config.update("jax_enable_x64", previous_x64)

    arrays = {args.output: shaded.front}
    if args.back is not None:
        arrays[args.back] = shaded.back
    if args.secondary is not None:
        arrays[args.secondary] = shaded.front_secondary
    write_npy(arrays)
    info(
        f"shade: {len(mesh.positions)} vertices, computed in {shaded.front.dtype}; "
        f"load {t1 - t0:.3f} s, first call (compile + run) {t2 - t1:.3f} s, "
        f"second call (run) {t3 - t2:.4f} s"
    )
    return 0
