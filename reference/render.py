"""Rendering an image by a method: the dispatcher the command line and grading call.

Each method renders pixels in tiles of fixed size (reference.film), so an image compiles once per
scene shape, whatever its resolution. Precision is per call (`film.precision_scope`). Radiosity and
Amanatides' cones are imported when asked for: a path-traced render's process does not load them.
"""

import math

import numpy as np

from gi_oracle.methods import METHODS

from .distribution import render_distribution
from .estimator import SamplingError
from .film import RenderResult, dtype_of, precision_scope
from .path import render_path
from .scene import astype
from .whitted import Features, render_whitted

__all__ = ["METHODS", "RenderResult", "render"]


def render(loaded, method="whitted", *, spp=None, seed=0, width=None, height=None, precision="float32",
           features=Features(), sampler=None, progress=True, **options) -> RenderResult:
    """Render a LoadedScene by `method`; returns linear radiance (H, W, 3) and its variance if stochastic."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if sampler == "cone" and method != "whitted":
        raise SamplingError(f"the cone sampler (Amanatides' cones, one per pixel) is for --method whitted, "
                            f"not {method}")
    width = int(width or loaded.width)
    height = int(height or loaded.height)
    if method == "whitted" and (sampler in ("jitter", "adaptive") or sampler != "cone" and (spp or 1) > 1):
        return supersampled_whitted(loaded, spp=spp, sampler=sampler, width=width, height=height,
                                    precision=precision, features=features, progress=progress)
    if (width, height) != (loaded.width, loaded.height):
        from gi_oracle.scenes import scene_from_dict

        loaded = scene_from_dict(loaded.raw, loaded.path, width=width, height=height)
    with precision_scope(precision):
        dtype = dtype_of(precision)
        scene = astype(loaded.scene, dtype)
        if method == "whitted" and sampler == "cone":
            from .cone import render_cones

            return render_cones(scene, width=width, height=height, max_depth=loaded.max_depth,
                                features=features, progress=progress)
        if method == "whitted":
            return render_whitted(scene, width=width, height=height, max_depth=loaded.max_depth,
                                  features=features, progress=progress)
        if method == "radiosity":
            from .radiosity_view import render_radiosity

            rgb = render_radiosity(loaded, width=width, height=height, dtype=dtype, progress=progress, **options)
            return RenderResult(np.asarray(rgb, np.float32), None, method, 1)
        if method == "distribution":
            return render_distribution(loaded, scene, spp=spp, seed=seed, width=width, height=height,
                                       features=features, sampler=sampler, progress=progress, **options)
        return render_path(loaded, scene, spp=spp, seed=seed, width=width, height=height, sampler=sampler,
                           progress=progress, **options)


def supersampled_whitted(loaded, *, spp, sampler, width, height, precision="float32", features=Features(),
                         progress=True) -> RenderResult:
    """Whitted's image supersampled on a grid: the centre rays of the k × k sub-pixels of every pixel
    (spp = k²), box-filtered, that is the image at k·width × k·height with its k × k blocks averaged."""
    if sampler not in (None, "grid"):
        raise SamplingError(f"whitted traces fixed rays: --sampler grid (k × k rays per pixel, --spp k²) or cone, "
                            f"not {sampler}")
    k = math.isqrt(int(spp))
    if k * k != int(spp):
        raise SamplingError(f"--spp {spp}: whitted's grid has k × k rays per pixel, so spp is a square "
                            f"(4, 9, 16, …)")
    fine = render(loaded, "whitted", width=k * width, height=k * height, precision=precision, features=features,
                  progress=progress)
    rgb = fine.rgb.reshape(height, k, width, k, 3).mean(axis=(1, 3), dtype=np.float64)
    return RenderResult(rgb.astype(np.float32), None, "whitted", k * k)
