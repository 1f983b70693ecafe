"""Material fitting from a capture: per-vertex colours (and a few globals) from many photos.

    import fit.capture as fc
    scene = jaxlight.load_scene("scene.json")                  # lights in world coordinates
    views, notes = fit.views.read_views("transforms.json")     # or "sparse/0"
    views, photos = fc.load_photos(views)                      # linear RGB + weights (alpha)
    cams = fit.views.gl_cameras(views, scene.mesh.positions)
    problem = fc.CaptureProblem(scene, cams, photos, ["mesh.colors"], names=[v.name for v in views])
    result = fc.fit_capture(problem)                           # CaptureResult
    fc.write_fitted("FITTED.json", result, problem)            # + FITTED.vertices.npz

The pieces: :mod:`.problem` (the residuals, views stacked and sharded, one linearisation
per step), :mod:`.colouring` (the sparse colour Jacobian from K JVPs), :mod:`.linear` (CG
on it), :mod:`.engine` (the compiled programs), :mod:`.albedo` (colours at fixed globals),
:mod:`.varpro` (with globals: variable projection, Nelder-Mead, LM), :mod:`.stats` (who saw
each vertex, standard errors), :mod:`.output` (FITTED.json, the per-vertex file, the report),
:mod:`.targets` (the photos).
"""

from .fitter import CaptureResult, fit_capture
from .output import write_fitted, write_report
from .problem import COLOURS, CaptureProblem, to_eye
from .targets import Photo, load_photos

__all__ = ["CaptureProblem", "CaptureResult", "COLOURS", "Photo", "fit_capture", "load_photos", "to_eye",
           "write_fitted", "write_report"]
