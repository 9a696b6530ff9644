"""Rendering an image: pixels in tiles of fixed size, each tile one call of a jit-compiled function.

The tile size is fixed per (method, scene shape), so a whole image compiles once, whatever its
resolution; the last tile is padded. `render` is the library entry point the command line uses.
"""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .camera import pixel_coordinates, primary_rays
from .scene import astype
from .whitted import Features, num_nodes, whitted_radiance

METHODS = ("whitted", "distribution", "path", "radiosity")
NODE_RAYS_PER_TILE = 1 << 19  # Whitted: pixels per tile × tree nodes, bounds a tile's memory
MAX_TILE_PIXELS = 1 << 14


class RenderResult(NamedTuple):
    rgb: np.ndarray  # (H, W, 3) float32 linear radiance
    variance: np.ndarray | None  # (H, W, 3) variance of the pixel estimate (Monte Carlo methods)
    method: str
    spp: int


def _dtype(precision):
    if precision in ("float64", jnp.float64, np.float64):
        if not jax.config.jax_enable_x64:
            jax.config.update("jax_enable_x64", True)
        return jnp.float64
    return jnp.float32


@functools.partial(jax.jit, static_argnames=("width", "height", "max_depth", "features"))
def _whitted_tile(scene, pixels, width, height, max_depth, features):
    i, j = pixel_coordinates(pixels, width)
    o, d = primary_rays(scene.camera, i, j, width, height)
    return whitted_radiance(scene, o, d, max_depth, features)


def tile_size_whitted(max_depth, n_pixels):
    return max(1, min(n_pixels, MAX_TILE_PIXELS, NODE_RAYS_PER_TILE // num_nodes(max_depth)))


def run_tiles(fn, n_pixels, tile, progress=True, desc="render"):
    """Call fn(pixel_indices) over the image in tiles; returns the concatenated (n_pixels, ...) NumPy result."""
    n_tiles = math.ceil(n_pixels / tile)
    out = []
    from gi_oracle.progress import progress as progress_bar

    bar = progress_bar(total=n_pixels, desc=desc, unit="px", unit_scale=True, enabled=progress and n_tiles > 1)
    for t in range(n_tiles):
        idx = np.arange(t * tile, (t + 1) * tile, dtype=np.int32)
        idx = np.minimum(idx, n_pixels - 1)  # padding repeats the last pixel
        res = jax.device_get(fn(jnp.asarray(idx)))
        out.append(jax.tree_util.tree_map(lambda x: np.asarray(x), res))
        bar.update(min(tile, n_pixels - t * tile))
    bar.close()
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs)[:n_pixels], *out)


def render(loaded, method="whitted", *, spp=None, seed=0, width=None, height=None, precision="float32",
           features=Features(), sampler=None, progress=True, **options) -> RenderResult:
    """Render a LoadedScene by `method`; returns linear radiance (H, W, 3) and its variance if stochastic."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    width = int(width or loaded.width)
    height = int(height or loaded.height)
    if (width, height) != (loaded.width, loaded.height):
        from gi_oracle.scenes import scene_from_dict

        loaded = scene_from_dict(loaded.raw, loaded.path, width=width, height=height)
    dtype = _dtype(precision)
    scene = astype(loaded.scene, dtype)
    n = width * height
    if method == "whitted":
        tile = tile_size_whitted(loaded.max_depth, n)
        fn = lambda px: _whitted_tile(scene, px, width, height, loaded.max_depth, features)
        rgb = run_tiles(fn, n, tile, progress, desc="whitted")
        return RenderResult(_image(rgb, height, width), None, method, 1)
    if method == "radiosity":
        from .radiosity_view import render_radiosity

        rgb = render_radiosity(loaded, width=width, height=height, dtype=dtype, progress=progress, **options)
        return RenderResult(np.asarray(rgb, np.float32), None, method, 1)
    if method == "distribution":
        from .distribution import render_distribution

        return render_distribution(loaded, scene, spp=spp, seed=seed, width=width, height=height,
                                   features=features, sampler=sampler, progress=progress, **options)
    from .path import render_path

    return render_path(loaded, scene, spp=spp, seed=seed, width=width, height=height, sampler=sampler,
                       progress=progress, **options)


def _image(flat, height, width):
    img = np.asarray(flat, np.float32).reshape(height, width, 3)
    # no NaN ever reaches an image: a NaN here is a bug, made visible rather than hidden
    if not np.all(np.isfinite(img)):
        raise FloatingPointError(f"{np.count_nonzero(~np.isfinite(img))} non-finite pixel values")
    return img
