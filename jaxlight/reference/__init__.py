"""Independent NumPy implementations of SPEC.md's lighting equation, the references the JAX
kernel is tested and benchmarked against. None imports anything of jaxlight's own.

* :func:`reference_shade` and its pieces (:mod:`.equation`, with the scene reading of
  :mod:`.scene_input`): float64, written for readability, every edge case decided as
  MESA_NOTES.md's jaxlight column; the oracle of the conformance tests.
* :func:`numpy_shade` (:mod:`.numpy_float32`): vectorised float32, what a competent NumPy
  programmer would write; the baseline of ``jaxlight bench``'s lighting suite.
* :func:`supersample.supersample` (:mod:`.supersample`): a float64 supersampling
  rasterizer of meshes lit by :func:`reference_shade` (antialiased edges, alpha = coverage),
  the "other renderer" of the capture-fit tests, benchmark and example.
"""

from .equation import reference_attenuation_spot, reference_eye_space, reference_shade, spot_cos_cutoff
from .numpy_float32 import numpy_shade

__all__ = ["reference_shade", "reference_eye_space", "reference_attenuation_spot", "spot_cos_cutoff", "numpy_shade"]
