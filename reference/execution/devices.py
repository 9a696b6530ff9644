"""Rows and scenes shared out to the local devices.

Neighbouring rows (pixels, rays) cost alike, so rows are dealt like cards: every device gets its
part of each region of the image and none waits for another.
"""

import numpy as np


def deal(x, k, unit=1, xp=np):
    """Rows x (k·m·unit, ...) dealt to k devices, (k, m·unit, ...): block b of `unit` rows to device
    b mod k. Neighbouring rows (pixels, rays) cost alike, so every device gets its part of each
    region and none waits for another. `xp`: the array module (jax.numpy inside a trace)."""
    x = xp.asarray(x)
    blocks = x.shape[0] // (k * unit)
    dealt = x.reshape((blocks, k, unit) + x.shape[1:]).swapaxes(0, 1)
    dealt = dealt.reshape((k, blocks * unit) + x.shape[1:])
    return np.ascontiguousarray(dealt) if xp is np else dealt


def undeal(rows, k, unit=1, xp=np):
    """Rows of `deal`'s shares one device's after another, (k·m·unit, ...), back in their order."""
    rows = xp.asarray(rows)
    return rows.reshape((k, -1, unit) + rows.shape[1:]).swapaxes(0, 1).reshape(rows.shape)


def replicate(tree):
    """A copy of a pytree on every local device, in the form `pmap`'s mapped arguments take (a
    leading axis of one entry per device): placed once, where an argument given whole is copied to
    the devices again at every call."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devices = jax.local_devices()
    sharding = NamedSharding(Mesh(np.array(devices), ("devices",)), PartitionSpec("devices"))
    return jax.tree_util.tree_map(
        lambda x: jax.device_put(np.broadcast_to(np.asarray(x), (len(devices),) + np.shape(x)), sharding), tree)

