"""Camera rays by the pixel convention of docs/conventions.md, pinhole or thin lens.

Pixel (i, j) — column i from the left, row j from the top — and a position (sx, sy) ∈ [0, 1)²
inside it (0.5, 0.5 is the centre) map to the image-plane point
    x = (2(i + sx)/W − 1)·tan(fov_x/2),   y = (1 − 2(j + sy)/H)·tan(fov_y/2),
and the pinhole ray has direction normalize(f + x·right + y·up). A thin lens of radius a focused
at distance F moves the origin to a point of the lens disk and aims it at the point
position + F·(f + x·right + y·up) of the plane in focus (Cook, Porter & Carpenter 1984).
"""

import jax.numpy as jnp

from .optics import normalize
from .scene import Camera


def pixel_coordinates(index, width):
    """(i, j) of flattened pixel indices index = j·W + i."""
    return index % width, index // width


def image_plane(camera: Camera, i, j, width, height, sub=None):
    """Image-plane coordinates (x, y) of position `sub` (default the centre) in pixel (i, j)."""
    dtype = camera.position.dtype
    sx = 0.5 if sub is None else sub[..., 0]
    sy = 0.5 if sub is None else sub[..., 1]
    x = (2.0 * (jnp.asarray(i, dtype) + sx) / width - 1.0) * camera.tan_half_fov[0]
    y = (1.0 - 2.0 * (jnp.asarray(j, dtype) + sy) / height) * camera.tan_half_fov[1]
    return x, y


def primary_rays(camera: Camera, i, j, width, height, sub=None, lens=None):
    """Origins and unit directions of the rays through pixels (i, j).

    `sub` (..., 2): positions inside the pixel in [0, 1)² (None: the centre). `lens` (..., 2):
    points of the unit disk (None: the pinhole, or the lens centre), scaled by the aperture radius.
    """
    x, y = image_plane(camera, i, j, width, height, sub)
    through = camera.forward + x[..., None] * camera.right + y[..., None] * camera.up
    origin = jnp.broadcast_to(camera.position, through.shape)
    if lens is None:
        return origin, normalize(through)
    focus_point = camera.position + camera.focus_distance * through
    offset = camera.aperture_radius * (lens[..., 0:1] * camera.right + lens[..., 1:2] * camera.up)
    origin = camera.position + offset
    return origin, normalize(focus_point - origin)
