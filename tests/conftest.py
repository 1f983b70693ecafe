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


# The suite runs on two pytest-xdist workers, a module per worker at a time (pyproject.toml:
# ``-n 2 --dist loadfile --no-loadscope-reorder``), modules in this order: the longest first
# (from a ``--junitxml`` run of the whole suite), so that neither worker is left with a long one
# at the end; the rest keep their order.
FIRST = ("test_stability.py", "test_notebooks.py", "test_render.py", "test_render_gradients.py", "test_gradients.py",
         "test_lighting_cpu.py", "test_fit.py", "test_install.py", "test_lighting.py", "test_fit_mesa.py",
         "test_fit_staged.py", "test_raster_binning.py", "test_raster_soft.py", "test_render_mesa.py",
         "test_capture_fit.py", "test_raster.py", "test_per_fragment.py", "test_examples.py")


def pytest_collection_modifyitems(session, config, items):
    """Run tests/test_stability.py first. With the whole suite in one process, jaxlib
    0.10.2's XLA:CPU crashed (SIGSEGV or SIGABRT, in the compiler or in
    ``Executable.serialize``) compiling one of that module's kernels after every other
    module had passed, reproducibly at ``test_light_at_the_vertex[1e-08-float64]``; the
    module passes on its own and after test_raster. Then the longest modules (``FIRST``).
    The sort is stable: everything else keeps its order."""
    def rank(item):
        name = item.nodeid.split("::")[0].rsplit("/", 1)[-1]
        return FIRST.index(name) if name in FIRST else len(FIRST)

    items.sort(key=rank)


import gc as _gc

import pytest as _pytest


@_pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's in-memory compiled programs after each test module (the next module
    reloads what it needs from the persistent cache). In one process the whole suite
    accumulates thousands of executables, and near the end XLA:CPU crashed compiling or
    serializing the next one (at a point that moved with the test order)."""
    yield
    jax.clear_caches()
    from jaxlight import program_cache

    program_cache.clear()
    _gc.collect()
