"""Write a small synthetic capture: photos with their cameras, for ``jaxlight fit --views``.

    python examples/make_capture.py capture/            # 4 views of 128x128 of a 642-vertex sphere
    jaxlight fit capture/scene.json --views capture/transforms.json --free mesh.colors \\
        -o capture/FITTED.json --report capture/report

The folder gets what a capture tool leaves: ``images/view_K.png`` (8-bit sRGB, RGBA: the
alpha is the object's coverage), ``transforms.json`` (nerfstudio's camera file),
``sparse/0`` (the same cameras as a COLMAP model, when pycolmap is installed),
``scene.json`` (the mesh with grey start colours, one point light in world coordinates,
colour material, per-fragment shading) and ``albedo.npy``, the true per-vertex albedo, to
compare with. The photos are rendered by jaxlight's float64 NumPy reference
(:mod:`jaxlight.reference.supersample`: 4x4 subsamples per pixel, lighting per subsample),
not by the renderer that the fit uses, with camera-like noise.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from fit.capture.synthetic import albedo_pattern, icosphere, lit_scene, orbit_views, torus, write_capture


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("folder", help="where to write the capture (created)")
    p.add_argument("--views", type=int, default=4, help="number of photos (default 4)")
    p.add_argument("--size", type=int, default=128, help="width = height of the photos in pixels (default 128)")
    p.add_argument("--mesh", choices=("sphere", "torus"), default="sphere")
    p.add_argument("--subdivisions", type=int, default=3, help="icosphere subdivisions (3: 642 vertices)")
    p.add_argument("--noise", type=float, default=0.006, help="noise on the sRGB values (default 0.006)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.views < 1 or args.size < 8:
        p.error("--views >= 1 and --size >= 8")
    P, N, T = icosphere(args.subdivisions) if args.mesh == "sphere" else torus()
    albedo = albedo_pattern(P)
    views = orbit_views(args.views, args.size, args.size, distance=3.6 if args.mesh == "sphere" else 3.8,
                        seed=args.seed)
    try:
        import pycolmap  # noqa: F401
        colmap = True
    except ImportError:
        colmap = False
    os.makedirs(args.folder, exist_ok=True)
    write_capture(args.folder, lit_scene((2.4, 2.2, 2.6)), P, N, T, albedo, views, args.size, args.size,
                  noise=args.noise, seed=args.seed, colmap=colmap, scene_extra={"shading": "PER_FRAGMENT"})
    np.save(os.path.join(args.folder, "albedo.npy"), albedo)
    print(f"wrote {args.folder}: {args.views} photos of {args.size}x{args.size}, {len(P)} vertices, "
          f"transforms.json{', sparse/0' if colmap else ''}, scene.json, albedo.npy")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
