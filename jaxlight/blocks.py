"""Evaluate a per-row function over blocks of rows, with a derivative formed the same way.

:func:`blocked` applies ``fn(params, *columns)`` to consecutive blocks of the rows of (N, k)
arrays, so that the intermediates of one block stay in the CPU's cache while several passes
(one per light) read them, and joins the outputs. It is an evaluation strategy only: the
result equals ``fn`` on all rows at once (``tests/test_lighting_cpu.py``). Used by
:mod:`jaxlight.lighting_cpu`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["blocked", "stack_columns"]


def blocked(fn, n: int, arrays: tuple, block_size: int | None, params=None,
            tangent_block_size: int | None = None):
    """Apply ``fn(params, *blocks)`` to consecutive blocks of ``block_size`` rows of each
    (N, k) array in ``arrays`` (None entries pass through), and join the (rows, ...) outputs
    back to N rows. Each block arrives as a tuple of its k columns, (rows,) each: the kernel
    gets structure-of-arrays. ``block_size=None`` applies ``fn`` to all rows at once.

    The value is a loop over the blocks that reads each straight from the arrays and writes
    its outputs in place (:func:`_loop_blocks`; the last block overlaps the one before it);
    the derivative is a ``lax.scan`` over the arrays' columns padded with zeros to a whole
    number of blocks (:func:`_scan_blocks`; the safe functions keep the padding finite and
    it is cut off again). The loop avoids the scan's padding, zero-filling and cutting of
    the outputs in the forward pass; JAX forms the scan's transpose well.

    ``tangent_block_size``: with ``block_size=None``, the value is still formed in one pass,
    but its derivative (JVP, and so the backward pass) blocks by this many rows: the
    backward pass has many more intermediates per vertex than the forward, and in blocks
    they stay in cache, while one streaming pass is the fastest forward. The rows are split
    evenly: ``ceil(N / blocks)`` per block rounded up to a multiple of 16, so fewer than
    ``16 blocks`` rows of padding."""
    if block_size is None or n <= block_size:
        def whole(params, arrays):
            return fn(params, *(None if x is None else tuple(x[:, c] for c in range(x.shape[1])) for x in arrays))

        if tangent_block_size is None or n <= tangent_block_size:
            return whole(params, arrays)
        return _value_and_derivative(whole, lambda p, a: _scan_blocks(fn, n, a, tangent_block_size, p), params, arrays)
    # The value without padding, in place (_loop_blocks); the derivative by the padded scan,
    # whose transpose JAX forms well (the overlapping loop's own transpose does not).
    return _value_and_derivative(lambda p, a: _loop_blocks(fn, n, a, block_size, p),
                                 lambda p, a: _scan_blocks(fn, n, a, block_size, p), params, arrays)


def _value_and_derivative(value, derivative, params, arrays):
    """``value(params, arrays)``, differentiated as ``derivative(params, arrays)`` (the same
    function computed another way), by a custom JVP."""
    # Only the leaves of params that the kernel reads go through the custom_jvp: jit
    # cannot prune arguments across it, and each unused one costs a buffer per call.
    leaves, treedef = jax.tree_util.tree_flatten(params)
    used = _used_leaves(value, params, arrays)
    kept = [x for x, u in zip(leaves, used) if u]
    shapes = [jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)) for x in leaves]

    def rebuild(kept):
        it = iter(kept)
        return jax.tree_util.tree_unflatten(
            treedef, [next(it) if u else jnp.zeros(sd.shape, sd.dtype) for u, sd in zip(used, shapes)])

    @jax.custom_jvp
    def f(kept, arrays):
        return value(rebuild(kept), arrays)

    @f.defjvp
    def _f_jvp(primals, tangents):
        _, out_dot = jax.jvp(lambda k, a: derivative(rebuild(k), a), primals, tangents)
        return f(*primals), out_dot

    return f(kept, arrays)


def _loop_blocks(fn, n: int, arrays: tuple, block_size: int, params):
    """:func:`_scan_blocks`' value without padding: block i reads rows [s, s + rows) with
    s = min(i rows, N - rows) straight from the (N, k) arrays (the last block overlaps the one
    before, and writes the same colours there again) and writes its colours in place."""
    blocks = -(-n // block_size)
    align = min(16, block_size)
    size = min(-(-(-(-n // blocks)) // align) * align, block_size)

    def block_at(start):
        return tuple(None if x is None else stack_columns(jax.lax.dynamic_slice_in_dim(x, start, size, 0))
                     for x in arrays)

    shapes = jax.eval_shape(lambda: fn(params, *block_at(0)))
    out = jax.tree_util.tree_map(lambda sd: jnp.zeros((n,) + sd.shape[1:], sd.dtype), shapes)

    def body(i, out):
        start = jnp.minimum(i * size, n - size)
        ys = fn(params, *block_at(start))
        return jax.tree_util.tree_map(lambda o, y: jax.lax.dynamic_update_slice_in_dim(o, y, start, 0), out, ys)

    return jax.lax.fori_loop(0, blocks, body, out)


def stack_columns(x: Float[Array, "M k"]) -> tuple:
    """The k columns of x, (M,) each, written into a (k, M) array first: fused into their
    consumers, the strided column reads would not vectorise on XLA:CPU."""
    C = jnp.zeros(x.shape[::-1], x.dtype)
    for c in range(x.shape[1]):
        C = jax.lax.dynamic_update_index_in_dim(C, x[:, c], c, 0)
    return tuple(C[c] for c in range(x.shape[1]))


def _used_leaves(f, *args) -> list[bool]:
    """Which leaves of ``args[0]`` the traced ``f(*args)`` reads (at the top level of its
    jaxpr; a leaf passed into a sub-computation counts as read)."""
    jaxpr = jax.make_jaxpr(f)(*args).jaxpr
    n = len(jax.tree_util.tree_leaves(args[0]))
    read = {id(v) for eqn in jaxpr.eqns for v in eqn.invars} | {id(v) for v in jaxpr.outvars}
    return [id(v) in read for v in jaxpr.invars[:n]]


def _scan_blocks(fn, n: int, arrays: tuple, block_size: int, params):
    blocks = -(-n // block_size)
    # rows per block: N split evenly, rounded up to a multiple of 16 (one 512-bit vector of
    # float32: XLA:CPU's loops over unaligned sizes are much slower)
    align = min(16, block_size)
    size = min(-(-(-(-n // blocks)) // align) * align, block_size)
    pad = blocks * size - n

    def split(x):
        if x is None:
            return None
        return tuple((jnp.pad(x[:, c], (0, pad)) if pad else x[:, c]).reshape(blocks, size)
                     for c in range(x.shape[1]))

    # Rematerialise each block in the backward pass instead of storing every intermediate of
    # every block: the residuals would stream through memory.
    block_fn = jax.checkpoint(fn)

    def step(carry, xs):
        return carry, block_fn(params, *xs)

    _, out = jax.lax.scan(step, None, tuple(split(x) for x in arrays))
    return jax.tree_util.tree_map(lambda y: y.reshape((blocks * size,) + y.shape[2:])[:n], out)

