"""An image's pixels in tiles: one call of a program per tile, the tiles shared by the processes.

Several processes (`jax.distributed`) share the tiles: tile t on process t mod P, the tiles
gathered into every process (`processes`), so every process holds the whole image.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np

from . import processes


def run_tiles(fn, n_pixels, tile, progress=True, desc="render", across_processes=True):
    """Call fn(pixel_indices) over the image in tiles of `tile` pixels (the last one padded by
    repeating the last pixel); returns the concatenated (n_pixels, ...) NumPy result. In a
    distributed run (and `across_processes`) each process calls fn on its share of the tiles only
    and the result is gathered into every process; the processes must agree on `tile`."""
    from gi_oracle.progress import progress as progress_bar

    n_tiles = math.ceil(n_pixels / tile)
    shared = across_processes and processes.count() > 1
    mine = processes.share(n_tiles) if shared else range(n_tiles)
    out = []
    bar = progress_bar(total=sum(min(tile, n_pixels - t * tile) for t in mine), desc=desc, unit="px",
                       unit_scale=True, enabled=progress and len(mine) > 1 and (not shared or processes.is_root()))
    for t in mine:
        idx = np.arange(t * tile, (t + 1) * tile, dtype=np.int32)
        idx = np.minimum(idx, n_pixels - 1)
        res = jax.device_get(fn(jnp.asarray(idx)))
        out.append(jax.tree_util.tree_map(lambda x: np.asarray(x), res))
        bar.update(min(tile, n_pixels - t * tile))
    bar.close()
    if shared:
        return _gather_tiles(out, n_tiles, n_pixels, tile)
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs)[:n_pixels], *out)


def _gather_tiles(out, n_tiles, n_pixels, tile):
    """The tiles of every process in tile order (tile t was computed by process t mod P)."""
    leaves = [jax.tree_util.tree_leaves(r) for r in out]
    tree = jax.tree_util.tree_structure(out[0]) if out else None
    every = processes.allgather_arrays([np.asarray([tile], np.int64)] + [np.stack(x) for x in zip(*leaves)])
    if len({int(e[0][0]) for e in every}) > 1:
        raise processes.ProcessesError("the processes cut the image into tiles of different sizes "
                                       "(give every process the same --devices)")
    owner = next(e for e in every if len(e) > 1)  # process 0 has a tile whenever there is one
    whole = []
    for k in range(1, len(owner)):
        parts = np.empty((n_tiles,) + owner[k].shape[1:], owner[k].dtype)
        for p, e in enumerate(every):
            if len(e) > 1:  # a process with no tile sent its tile size alone
                parts[p::len(every)] = e[k]
        whole.append(parts.reshape((n_tiles * tile,) + parts.shape[2:])[:n_pixels])
    if tree is None:  # this process traced no tile: the result's structure is the leaves'
        return whole[0] if len(whole) == 1 else tuple(whole)
    return jax.tree_util.tree_unflatten(tree, whole)
