"""Ray trees of an image traced in tiles, with room for their nodes.

A tile's trees are traced into a fixed number of node slots (one compiled shape per capacity); a
tile whose trees need more (`overflow`) is traced again with more room, and the larger capacity is
kept for the rest of the image. Past the node budget a tile is traced in halves (programs of
another shape: the same values up to float rounding); a single pixel's tree past it is refused.

Whitted's trees (and Amanatides' cone trees) go over the local devices: a tile of devices × tile_size pixels is split into one
share per device, traced at once by one program mapped over them (`pmap` of the single-device
program: compiled once, not once per device). A share that overflowed is traced again on its own
device. A pixel's value does not depend on the device or the tile that traced it, within one
program shape: an image of at least devices × TILE_PIXELS pixels is traced in tiles of TILE_PIXELS
on any number of devices, the same bit for bit. A smaller image is cut into one share per device,
programs of other shapes whose code XLA rounds otherwise: one device and two differ in the last
bits there (154 of cornell_spheres' 2,700 pixels at 60×45, by at most 2.5e-6).
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import SingleDeviceSharding

from . import jit, pmap
from .devices import replicate
from .tiles import run_tiles

NODE_BUDGET = 1 << 25  # node slots traced at once in the whole process (~72 bytes each for an image)
TILE_PIXELS = 1 << 15  # pixels a device traces per call: fixed per scene shape, so any image size compiles once
CAPACITY_PER_PIXEL = 16  # node slots per pixel a tile starts with (glass needs ~11), grown when a tile needs more
MIN_CAPACITY = 1 << 13  # ... and at least this many: a small image's deep tree compiles once


class DepthError(ValueError):
    """Whitted's tree needs a finite max_depth (−1, no limit, is for path and distribution)."""


def too_deep(what, budget, max_depth):
    return DepthError(f"max_depth: {max_depth}: {what} has more than {budget} rays (the node budget "
                      f"of one trace); lower max_depth")


def grown_capacity(tree_needed, depth, max_depth, capacity, budget=NODE_BUDGET):
    """The next capacity after an overflow: room for what was needed, extrapolated to max_depth
    levels at the same rate, and at least twice the last (a power of two, so few sizes compile),
    but no more than `budget` (a capacity above it means: trace fewer pixels at once)."""
    per_level = tree_needed / max(int(depth), 1)
    target = max(2 * capacity, int(tree_needed), int(per_level * min(int(max_depth), 1 << 20)))
    target = min(target, 64 * max(int(tree_needed), capacity))
    target = 1 << math.ceil(math.log2(target))
    return target if target <= budget or capacity >= budget else budget


def tile_size(n_pixels, n_devices=1, tile_pixels=None):
    """Pixels per device and call."""
    return max(1, min(-(-n_pixels // n_devices), TILE_PIXELS if tile_pixels is None else tile_pixels))


@functools.lru_cache(maxsize=None)
def _program(name, trace, max_depth, features, capacity):
    """The tile program for one depth, feature set and capacity: compiled once per scene shape and
    tile, whatever the image size (width and height are arguments)."""
    return jit(name, functools.partial(trace, max_depth=max_depth, features=features, capacity=capacity),
               (max_depth, features, capacity))


@functools.lru_cache(maxsize=None)
def _mapped_program(name, trace, max_depth, features, capacity):
    """The same tile program on every local device at once (one compilation for all of them); the
    scene (`replicate`) and the pixels with a leading axis of one entry per device."""
    return pmap(name, functools.partial(trace, max_depth=max_depth, features=features, capacity=capacity),
                (max_depth, features, capacity), mapped=(0, 1))


def _tile(scene, pixels, width, height, max_depth, features, capacity, name, trace):
    return _program(name, trace, int(max_depth), features, int(capacity))(scene, pixels, jnp.int32(width),
                                                                          jnp.int32(height))


def trace_image(name, trace, scene, width, height, max_depth, features, progress=True, *,
                tile_pixels=None, capacity_per_pixel=None, budget=None):
    """Pixel values (width·height, C) by trace(scene, pixels, width, height, *, max_depth, features,
    capacity) -> (values, overflow, needed, depth), over the local devices in tiles (see above) of at
    most `tile_pixels` per device, starting with `capacity_per_pixel` node slots per pixel, within
    `budget` node slots for the whole process (None: this module's TILE_PIXELS, CAPACITY_PER_PIXEL
    and NODE_BUDGET)."""
    tile_pixels = TILE_PIXELS if tile_pixels is None else tile_pixels
    capacity_per_pixel = CAPACITY_PER_PIXEL if capacity_per_pixel is None else capacity_per_pixel
    budget = NODE_BUDGET if budget is None else budget
    n = width * height
    devices = jax.local_devices()
    tile = tile_size(n, len(devices), tile_pixels)
    # the mapped program's copies, placed once; a device's own copy only when a share is traced
    # there alone (one device, or a share that overflowed)
    replicated = replicate(scene) if len(devices) > 1 else None
    on_device = functools.cache(lambda k: jax.device_put(scene, SingleDeviceSharding(devices[k])))
    budget = max(budget // len(devices), MIN_CAPACITY)
    capacity = [min(1 << math.ceil(math.log2(max(capacity_per_pixel * tile, MIN_CAPACITY))), budget)]

    def share(k, px):
        """Pixel values of the share px on device k: traced again with more capacity while the
        trees overflow, in halves when a tile's trees need more than the node budget."""
        on_k = jax.device_put(px, SingleDeviceSharding(devices[k]))
        while True:
            cap = capacity[0]
            rgb, overflow, needed, depth = _tile(on_device(k), on_k, width, height, max_depth, features, cap,
                                                 name, trace)
            if not bool(overflow):
                return np.asarray(rgb)
            grown = grown_capacity(int(needed), int(depth), max_depth, cap, budget)
            if grown > budget:
                if len(px) == 1:
                    raise too_deep(f"the ray tree of pixel {int(px[0]) % width}, {int(px[0]) // width}", budget,
                                   max_depth)
                half = -(-len(px) // 2)
                second = np.concatenate([px[half:], np.repeat(px[-1:], 2 * half - len(px))])
                return np.concatenate([share(k, px[:half]), share(k, second)[: len(px) - half]])
            capacity[0] = max(capacity[0], grown)

    def fn(px):
        shares = np.asarray(px).reshape(len(devices), tile)
        if len(devices) == 1:
            return share(0, shares[0])
        program = _mapped_program(name, trace, int(max_depth), features, int(capacity[0]))
        rgb, overflow, needed, depth = (np.asarray(a) for a in program(replicated, shares, jnp.int32(width),
                                                                          jnp.int32(height)))
        # a share that overflowed is traced again on its own device, with room for what it needed
        for k in np.flatnonzero(overflow):
            capacity[0] = max(capacity[0], min(grown_capacity(int(needed[k]), int(depth[k]), max_depth,
                                                               capacity[0], budget), budget))
        return np.concatenate([share(k, shares[k]) if overflow[k] else rgb[k] for k in range(len(devices))])

    return run_tiles(fn, n, tile * len(devices), progress, desc=name)
