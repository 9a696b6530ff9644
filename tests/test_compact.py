"""reference.execution.compact: a function run only where a mask asks, in gathered blocks, gives at
each such entry what it gives run on every entry, and zeros elsewhere, whatever the block size."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gi_oracle.reference.execution.compact import where_needed


def work(x, y):
    """A pytree-valued function of entries (leading axis) with trailing axes."""
    return {"sum": jnp.sum(x * y[:, None], axis=-1), "pair": jnp.stack([jnp.sin(y), y * y], -1)}


@pytest.mark.parametrize("share", [0.0, 0.03, 0.5, 1.0])
@pytest.mark.parametrize("block", [1, 7, 128])
def test_where_needed_is_the_dense_result_masked(share, block):
    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.normal(size=(37, 9, 4)), jnp.float32)
    y = jnp.asarray(rng.normal(size=(37, 9)), jnp.float32)
    needed = jnp.asarray(rng.uniform(size=(37, 9)) < share)
    got = jax.jit(lambda n, a, b: where_needed(n, work, (a, b), block=block))(needed, x, y)
    dense = jax.vmap(work)(x, y)
    for name in dense:
        want = np.where(np.asarray(needed).reshape(needed.shape + (1,) * (dense[name].ndim - 2)),
                        np.asarray(dense[name]), 0.0)
        np.testing.assert_allclose(np.asarray(got[name]), want, rtol=1e-6, atol=1e-6)
        assert got[name].shape == dense[name].shape
