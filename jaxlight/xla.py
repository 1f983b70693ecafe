"""The XLA compile options jaxlight's own jitted kernels use.

XLA:CPU vectorises with 256-bit registers by default, also on CPUs with AVX-512 (wide
vectors lower the clock on some older Intel parts). The lighting kernel's elementwise loops
run faster with 512-bit vectors where the CPU has them (``jaxlight bench`` measures both;
the rasterizer, which sorts and gathers, does not change). So where the CPU has AVX-512F,
``compiler_options()`` asks for 512-bit vectors; ``JAXLIGHT_VECTOR_WIDTH=256`` (or any
width LLVM accepts) overrides it, ``0`` asks for XLA's default.

Code that jits jaxlight's traceable functions itself (``jax.jit(lambda s, V, n:
jaxlight.shade(...))``) gets the same code with
``jax.jit(f, compiler_options=jaxlight.compiler_options())``.
"""

from __future__ import annotations

import functools
import os

import jax

__all__ = ["compiler_options", "cpu_has_avx512", "top_level_jit"]


@functools.cache
def cpu_has_avx512() -> bool:
    """Whether the host CPU reports AVX-512F (Linux /proc/cpuinfo; False elsewhere)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return "avx512f" in line.split()
    except OSError:
        pass
    return False


def vector_width() -> int | None:
    """The preferred vector width in bits, or None for XLA's default."""
    env = os.environ.get("JAXLIGHT_VECTOR_WIDTH")
    if env is not None and env.strip():
        try:
            width = int(env)
        except ValueError:
            raise ValueError(f"JAXLIGHT_VECTOR_WIDTH = {env!r}; allowed: an integer number of bits "
                             "(128, 256, 512), or 0 for XLA's default") from None
        if width < 0:
            raise ValueError(f"JAXLIGHT_VECTOR_WIDTH = {env!r}; allowed: 0, 128, 256 or 512")
        return width or None
    return 512 if cpu_has_avx512() else None


def compiler_options() -> dict:
    """Options for ``jax.jit(..., compiler_options=...)`` (XLA DebugOptions; other
    backends than the CPU ignore them)."""
    width = vector_width()
    return {} if width is None else {"xla_cpu_prefer_vector_width": width}


class top_level_jit:
    """``jax.jit`` with :func:`compiler_options` where that is allowed.

    JAX takes compiler options only for a top-level computation; a jitted function called
    inside another ``jax.jit`` (or a transformation) is inlined into it. So a call with
    traced arguments goes to the plain jitted function, a call with concrete arrays to the
    one compiled with the options. ``lower`` lowers the top-level one. Used as a decorator:
    ``@top_level_jit(static_argnums=0)``.
    """

    def __init__(self, fun=None, **jit_kwargs):
        self._kwargs = jit_kwargs
        if fun is not None:
            self._wrap(fun)

    def _wrap(self, fun):
        self.plain = jax.jit(fun, **self._kwargs)
        options = compiler_options()
        self.top = jax.jit(fun, compiler_options=options, **self._kwargs) if options else self.plain
        functools.update_wrapper(self, fun)
        return self

    def __call__(self, *args, **kwargs):
        if not hasattr(self, "plain"):  # used as @top_level_jit(...): this call gets the function
            return self._wrap(args[0])
        traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((args, kwargs)))
        return (self.plain if traced else self.top)(*args, **kwargs)

    def lower(self, *args, **kwargs):
        return self.top.lower(*args, **kwargs)

    def clear_cache(self):
        self.plain.clear_cache()
        if self.top is not self.plain:
            self.top.clear_cache()
