"""Shared test set-up: JAX's persistent compilation cache, so repeated runs (and the
subprocess tests) reuse compiled kernels instead of recompiling them."""

import os
import pathlib

import jax

_CACHE = pathlib.Path(os.environ.get("JAXLIGHT_TEST_CACHE", pathlib.Path(__file__).parent.parent / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

# Under CI the property tests are derandomised (the same examples every run), so a landing
# never depends on luck; locally they explore new examples each run.
from hypothesis import settings as _hypothesis_settings

_hypothesis_settings.register_profile("ci", derandomize=True)
if os.environ.get("CI", "").strip().lower() in ("true", "1"):
    _hypothesis_settings.load_profile("ci")
