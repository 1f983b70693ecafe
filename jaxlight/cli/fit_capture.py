"""``jaxlight fit SCENE.json --views transforms.json|sparse/0 --free mesh.colors ... -o FITTED.json``:
the capture form of the fit subcommand (its options here, its work in :mod:`fit.capture.command`,
imported only when it runs)."""

from __future__ import annotations

from .shared import CommandError

__all__ = ["add_arguments", "run"]


def add_arguments(p) -> None:
    """The capture options of ``jaxlight fit``."""
    g = p.add_argument_group("a capture: many photos with their cameras (lights in world coordinates; "
                             "the scene's camera, modelview, projection and viewport are ignored)")
    g.add_argument("--views", metavar="VIEWS", default=None,
                   help="transforms.json (NeRF / instant-ngp / nerfstudio) or a COLMAP model folder (sparse/0, "
                   "needs pycolmap: pip install 'jaxlight[capture]'): the photos and their cameras; --free may then "
                   "name mesh.colors, the per-vertex RGB that colour material feeds")
    g.add_argument("--images", metavar="DIR", default=None,
                   help="the photos' folder (default: the transforms.json's folder, or the COLMAP workspace's images)")
    g.add_argument("--masks", metavar="DIR", default=None, help="mask images named like the photos (nonzero = fit)")
    g.add_argument("--report", metavar="DIR", default=None,
                   help="write photo | fit | error x10 per view (PNG) and the loss history (JSON) into DIR")


def check_unused(args) -> None:
    """A CommandError for a capture option given without --views."""
    for opt in ("images", "masks", "report"):
        if getattr(args, opt, None) is not None:
            raise CommandError(f"--{opt} needs --views (a capture)")


def run(args, names: list[str], bounds: dict, init: dict) -> int:
    from fit.capture.command import run as run_capture

    def fail(message: str):
        raise CommandError(message)

    return run_capture(args, names=names, bounds=bounds, init=init, error=fail)
