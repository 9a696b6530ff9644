"""Monte Carlo pixel estimates over the local devices and the processes of a run.

Devices: a tile of lanes × devices pixels is dealt into one share of `lanes` pixels per local
device (pixel i of the tile to device i mod devices, so that the shares cost alike); the devices
trace their shares at once, by one program mapped over them (`pmap` of the single-device program:
compiled once for all the devices). Nothing is communicated.

Processes (hosts, `jax.distributed`): the pixels are cut into blocks of `lanes`, block b estimated
by process b mod P over its local devices, and the blocks' statistics gathered into every process
(`processes`): the same one-device program on the same pixels, so the same image, bit for bit, on
any number of processes (tests/test_distributed.py, 2 against 1).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..pixel_statistics import Estimate, combine
from . import jit, pmap, processes
from .devices import deal, replicate, undeal
from .tiles import run_tiles


@functools.lru_cache(maxsize=None)
def _program(pixel_estimates, integrator, static, mapped):
    """pixel_estimates for a fixed integrator as one single-device program (compiled once per
    shape), or that program run by every local device on its own share of the pixels (the second
    argument, one row per device; the scene, the first, `replicate`d)."""
    fn = functools.partial(pixel_estimates, integrator)
    return pmap("estimator", fn, static, mapped=(0, 1)) if mapped else jit("estimator", fn, static)


def estimate(pixel_estimates, integrator, static, scene, pixels, seed, calls, common, *, lanes, progress, desc,
             local=False) -> Estimate:
    """The statistics of `pixels` from pixel_estimates(integrator, scene, pixels, seed, first, count,
    stratum, *common) called once per (first, count, stratum) of `calls` and pooled in order, in
    tiles of `lanes` pixels per device; shared by the processes of a distributed run unless `local`."""
    pixels = np.asarray(pixels, np.int32)
    n_px = len(pixels)
    count = sum(size for _, size, _ in calls)
    if n_px == 0:
        return Estimate(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64))
    if not local and processes.count() > 1:
        return _shared(pixel_estimates, integrator, static, scene, pixels, seed, calls, common, lanes=lanes,
                       progress=progress, desc=desc)
    n_dev = jax.local_device_count()
    fn = _program(pixel_estimates, integrator, static, n_dev > 1)
    scene = jax.device_put(scene) if n_dev == 1 else replicate(scene)  # one copy on each device, placed once

    def tile(idx):
        chunks = deal(np.asarray(pixels)[np.asarray(idx)], n_dev)  # pixel i to device i mod n_dev
        share = chunks[0] if n_dev == 1 else chunks  # one device's pixels, or every device's at once
        total = None
        for first, size, stratum in calls:
            mean, m2 = fn(scene, share, seed, jnp.int32(first), jnp.int32(size), jnp.int32(stratum), *common)
            mean, m2 = (undeal(np.asarray(a, np.float64).reshape(-1, 3), n_dev) for a in (mean, m2))
            part = Estimate(mean, m2, np.full(len(mean), size, np.int64))
            total = part if total is None else combine(total, part)
        return total.mean, total.m2

    # lanes per device is the compiled shape: the same for every image, tiling and device count
    mean, m2 = run_tiles(tile, n_px, lanes * n_dev, progress, desc=desc, across_processes=False)
    return Estimate(np.asarray(mean, np.float64), np.asarray(m2, np.float64), np.full(n_px, count, np.int64))


def _shared(pixel_estimates, integrator, static, scene, pixels, seed, calls, common, *, lanes, progress, desc):
    """`estimate` over the processes of a distributed run: blocks of `lanes` pixels, block b on
    process b mod P, the blocks' statistics gathered into every process."""
    n_px, block = len(pixels), lanes
    n_blocks = -(-n_px // block)
    mine = processes.share(n_blocks)
    padded = np.concatenate([pixels, np.repeat(pixels[-1:], n_blocks * block - n_px)]).reshape(n_blocks, block)
    if len(mine):
        own = estimate(pixel_estimates, integrator, static, scene, padded[mine].reshape(-1), seed, calls, common,
                       lanes=lanes, progress=progress and processes.is_root(), desc=desc, local=True)
        mean, m2 = own.mean.reshape(len(mine), block, 3), own.m2.reshape(len(mine), block, 3)
    else:  # more processes than blocks
        mean = m2 = np.zeros((0, block, 3))
    mean, m2 = processes.gather_units(n_blocks, [mean, m2])
    count = sum(size for _, size, _ in calls)
    return Estimate(mean.reshape(-1, 3)[:n_px], m2.reshape(-1, 3)[:n_px], np.full(n_px, count, np.int64))
