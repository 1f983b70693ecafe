"""fit: inverse rendering — recover materials and lights from images with optimistix.

Quick start
-----------
::

    import fit, jaxlight as jl

    scene = jl.load_scene("sphere.json")                       # the set-up, with a first guess
    target = fit.load_target("photo.png", 64, 64, srgb=True)   # linear float image + mask
    spec = fit.free(scene.state, ["front.diffuse", "front.shininess", "lights[0].position"],
                    bounds={"front.shininess": (0.0, 128.0)}, init={"front.diffuse": [0.8, 0.8, 0.8, 1.0]})
    problem = fit.Problem([fit.View(scene, target, name="v0")], spec)
    result = fit.solve(problem)                                 # Levenberg-Marquardt
    print(result.table())                                       # values and standard errors
    jl.save_scene(result.scenes[0], "fitted.json")

1. What is free: :func:`free`
-----------------------------
``fit.free(state, names, bounds=None, init=None) -> FreeSet``. Names are the state paths
jaxlight uses everywhere (``features_of(keep=...)``, scene-file errors):
``front.<ambient|diffuse|specular|emission|shininess>``, ``back.<...>``, ``material.<...>``
(front and back tied to one value), ``lights[i].<ambient|diffuse|specular|position|
spot_direction|spot_exponent|spot_cutoff|constant_attenuation|linear_attenuation|
quadratic_attenuation>``, ``light_model.ambient``, ``current_color``. Everything else stays
as in the state. Bounds are kept by reparametrisation (optimistix has no box constraints;
see :mod:`fit.transforms`): material colours in [0, 1] and light colours >= 0 (R, G, B; alpha
stays), shininess and spot exponent in [0, 128], cutoff in [0, 90], attenuation >= 0 (sigmoid
or softplus), a positional light's xyz free, directions (spot direction, a directional
light's position) unit vectors in a 2-parameter chart. ``bounds={name: (lo, hi)}`` narrows
them (None for an open side), ``init={name: value}`` sets the start. An unknown name, a
disabled light, an init outside the bounds: :class:`FitError` naming the parameter, the
value and what is allowed; an init exactly on a bound (GL's default specular, emission and
shininess are 0) starts 1 % inside, noted in ``spec.notes``. ``spec.keep`` are the keep
paths that hold every freed term live in the compiled kernel whatever its value.

2. The problem: :class:`View`, :class:`Problem`
-----------------------------------------------
``fit.View(scene, target, mask=None, name="v0")``: ``target`` (H, W, 3|4) float linear (RGB
is compared) or a :class:`Target`; ``mask`` (H, W) bool. A target that is NaN or infinite
inside the mask is an error, raised here. ``fit.Problem(views, spec, mode="hard",
per_view=(), gain=False, loss="l2", exclude_saturated=True, loss_scale=0.05, devices=None)``:

* residuals ``mask * (gain_v * render(state_v) - target)`` over RGB, flattened, scaled by
  ``1/sqrt(m)`` (RMS units: the minimiser and the standard errors do not change);
* ``mode="hard"``: OpenGL's rasterization, visibility rasterized once per view when the
  problem is built and reused at every step; ``"soft"``: SoftRas blending (fragments also
  computed once: geometry and camera are not free parameters here);
* ``per_view``: names that get a separate value in each view (results are named
  ``"<view>:<name>"``); each view starts from its own scene's value unless ``init`` gave one;
* ``gain=True``: a per-view exposure ``"<view>:gain"`` (> 0, start 1);
* ``loss``: ``"l2"``, ``"huber"`` or ``"cauchy"`` (scale ``loss_scale``) by reweighting,
  ``r -> sqrt(2 rho(r) / r^2) r``;
* ``exclude_saturated``: pixels with a target >= 1 in some RGB channel are left out;
* many views: views with equal shapes and static key are stacked and ``vmap``-ed, others
  summed; with several JAX devices (``devices``, default ``jax.devices()``) each stack is
  sharded over a ``"views"`` mesh axis (``NamedSharding``; padded with weight-0 views).

3. Solving: :func:`solve`
-------------------------
``fit.solve(problem, solver="lm", max_steps=200, rtol=1e-8, atol=1e-8, progress=True, *,
linear_solver="auto", learning_rate=1e-2, callback=None, stall_steps=None)``; solvers
``"lm"`` (``optimistix.LevenbergMarquardt``), ``"gn"``, ``"dogleg"``, ``"bfgs"``,
``"adam"`` (``optimistix.OptaxMinimiser(optax.adam(learning_rate))``); linear solvers
``"qr"``, ``"lsmr"``, ``"normal_cg"`` (matrix-free), ``"auto"`` (QR up to 64 raw
parameters, LSMR above). The loop is optimistix's ``init``/``step``/``terminate`` driven
from Python with one ahead-of-time compiled step: a tqdm bar shows the loss
(``progress=False`` hides it), ``callback(step, loss, values) -> True`` stops early, Ctrl-C
stops and returns the last step, and a fit at its working precision stops as ``"stalled"``.

4. The result: :class:`Result`
------------------------------
``state`` (the first view's fitted LightingState), ``states`` (one per view), ``scenes``
(the views' scenes with them, for ``jaxlight.save_scene``), ``values`` and ``stderr``
(``{name: np.ndarray}`` in natural units; stderr from ``sigma^2 (J^T J)^-1`` at the
solution, ``sigma^2 = RSS / (m - p)``, mapped through the bounds transforms; ``inf``, never
NaN, for a parameter the images do not determine), ``rmse``, ``psnr`` (peak 1), ``steps``,
``wall_time`` (the steps, compile apart), ``compile_time``, ``code`` (optimistix's RESULTS
name, or ``"stalled"``, ``"callback"``, ``"interrupted"``, ``"no_residuals"``),
``message``, ``history`` (``(wall_time_s, loss, {name: value})`` per step, loss =
``0.5 * sum(r^2)`` of the scaled residuals), ``warnings`` (parameters without effect or not
identifiable together, named) and ``table()``. Degenerate set-ups end with a message and
the finite state: no pixel in any mask (``"no_residuals"``), a parameter with no effect or
an unidentifiable pair (stderr inf and a warning), a non-finite step (the last finite
parameters are kept).

5. The spot cutoff: :func:`fit_cutoff` (``fit.cutoff``)
-------------------------------------------------------
Per vertex, the image depends on a spot's cutoff only through which vertices are inside
the cone: a step function, gradient zero almost everywhere (``solve`` warns "has no
effect"). ``fit.fit_cutoff(problem, "lights[0].spot_cutoff", u=None)`` searches it exactly:
one loss per interval between consecutive vertex angles, and returns the best cutoff with
the ``interval`` of cutoffs that give the same image (hold the other parameters at ``u``,
e.g. a smooth fit's ``result.u``).

6. Photographs: :func:`load_target` (``fit.photo``)
---------------------------------------------------
``fit.load_target(path, width, height, srgb=None, mask=None) -> Target``: EXR (linear), PNG
(8/16 bit) and JPEG sRGB-decoded (``srgb=None``: by format, the rule of :mod:`jaxlight.io`;
``True`` / ``False`` to override), masks from alpha or a separate image.

7. Every freed parameter fitted: :func:`solve_all` (``fit.staged``)
-------------------------------------------------------------------
``fit.solve_all(problem, **solve_kwargs)`` is :func:`solve` (what ``jaxlight fit`` runs)
that refuses a parameter whose gradient is zero at the start (naming it, why, and what to
do), fits a per-vertex spot cutoff by a per-fragment antialiased surrogate fit then the
exact interval search alternating with the smooth solve, and never reports a success with
a parameter that could not move (``code = "not_fitted"``).

8. Captures: :mod:`fit.views`, :mod:`fit.capture`
-------------------------------------------------
Many photos with their cameras (``transforms.json`` or a COLMAP model, :mod:`fit.views`)
and per-vertex colours (``"mesh.colors"``) with thousands of unknowns, optionally with a few
globals (a light): :class:`fit.capture.CaptureProblem`, :func:`fit.capture.fit_capture`,
:func:`fit.capture.write_fitted`; ``jaxlight fit SCENE.json --views ...``. Walkthrough:
``docs/fitting.md``, "Fitting a capture".
"""

from .errors import FitError
from .params import ALLOWED_NAMES, FreeSet, Param, free
from .problem import Problem, View
from .result import Result
from .photo import Target, TargetError, load_target
from .cutoff import CutoffResult, fit_cutoff

# the solvers (optimistix, lineax) are imported when first used: a capture fit does not need them
_LAZY = {"solve": ".solver", "solve_all": ".staged", "zero_gradient": ".staged"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["ALLOWED_NAMES", "FitError", "FreeSet", "Param", "Problem", "Result", "View", "free", "solve",
           "Target", "TargetError", "load_target", "CutoffResult", "fit_cutoff", "solve_all", "zero_gradient"]
