"""Work where it is needed: the entries a mask picks, gathered into dense blocks.

An elementwise function that only some entries of a batch need (the cone's closed-form coverage
where a cheap test left the answer open) is run on those entries alone, packed into blocks of a
fixed size, as many blocks as they fill: every lane of a block does the same work, and the blocks
not needed are not run. Each entry's value is the function's at that entry, whichever block it went in.
"""

import jax
import jax.numpy as jnp

BLOCK = 128  # entries per block: a few hundred lanes of dense work, little padding in the last one


def where_needed(needed, fn, args, block=BLOCK):
    """fn(*args) at the entries where `needed` (a bool array of shape S), zeros elsewhere.

    Each of `args` has shape S + (...); fn maps arrays with one leading axis of entries to a pytree
    of arrays with the same leading axis. The result: that pytree with leading shape S."""
    shape = needed.shape
    m = needed.size
    flat = jax.tree_util.tree_map(lambda a: jnp.reshape(a, (m,) + a.shape[len(shape):]), tuple(args))
    (at,) = jnp.nonzero(needed.reshape(m), size=m, fill_value=m)
    at = jnp.concatenate([at, jnp.full(block, m, at.dtype)])  # the last block's tail: dropped entries
    shapes = jax.eval_shape(fn, *(a[:1] for a in flat))
    out = jax.tree_util.tree_map(lambda x: jnp.zeros((m,) + x.shape[1:], x.dtype), shapes)

    def run_block(b, out):
        idx = jax.lax.dynamic_slice(at, (b * block,), (block,))
        got = fn(*(a[jnp.minimum(idx, m - 1)] for a in flat))
        return jax.tree_util.tree_map(lambda o, g: o.at[idx].set(g, mode="drop"), out, got)

    blocks = (jnp.sum(needed, dtype=jnp.int32) + block - 1) // block
    out = jax.lax.fori_loop(0, blocks, run_block, out)
    return jax.tree_util.tree_map(lambda o: o.reshape(shape + o.shape[1:]), out)
