"""Shared test set-up: JAX's persistent compilation cache, so repeated runs (and the
subprocess tests) reuse compiled kernels instead of recompiling them."""

import os
import pathlib

import jax

_CACHE = pathlib.Path(os.environ.get("JAXLIGHT_TEST_CACHE", pathlib.Path(__file__).parent.parent / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
