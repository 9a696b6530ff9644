"""The scene as a pytree of arrays: what the pure-JAX oracle reads.

Built on the host by `gi_oracle.scenes.load_scene` from a scene file; every array has a fixed
shape, so one compiled renderer serves every scene of the same sizes. Counts are padded to at
least one entry with an element that nothing can hit (a degenerate triangle, a sphere of radius
−1, a light of intensity 0), so that no reduction runs over an empty axis. A loaded scene is NumPy arrays until a method places it
(`astype`): these types import no JAX, so reading a scene (a cached grade) does not start it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Camera(NamedTuple):
    """Pinhole or thin-lens camera (docs/conventions.md §Camera).

    forward f = normalize(look_at − position), right = normalize(f × up), up = right × f;
    tan_half_fov = (tan(fov_x/2), tan(fov_y/2)) with tan(fov_x/2) = (W/H)·tan(fov_y/2).
    """

    position: jax.Array  # (3,)
    forward: jax.Array  # (3,)
    right: jax.Array  # (3,)
    up: jax.Array  # (3,)
    tan_half_fov: jax.Array  # (2,): x, y
    aperture_radius: jax.Array  # () 0 for a pinhole
    focus_distance: jax.Array  # () distance along forward to the plane in focus
    shutter: jax.Array  # (2,) open, close


class Materials(NamedTuple):
    """Per-material coefficients, (M, ...) arrays, already resolved for each method (docs/scene_format.md §Materials).

    The lecture's coefficients (`ka` … `ior`) are what `whitted` and `distribution` read: a
    material given only an `albedo` has ka = kd = albedo. The physical ones are what `path` and
    `radiosity` read: `albedo` (kd when no albedo is given), `mirror` (kr when there is no kt),
    `dielectric` (kt with ior: a smooth Fresnel interface), `emission` radiance (front side only).
    """

    ka: jax.Array  # (M, 3)
    kd: jax.Array  # (M, 3)
    ks: jax.Array  # (M, 3)
    ns: jax.Array  # (M,)
    kr: jax.Array  # (M, 3)
    kt: jax.Array  # (M, 3)
    ior: jax.Array  # (M,)
    glossiness: jax.Array  # (M,) 0 = perfect mirror/refraction (distribution ray tracing lobe width)
    albedo: jax.Array  # (M, 3) Lambertian reflectance for path / radiosity
    mirror: jax.Array  # (M, 3) specular reflectance for path (0 when none)
    dielectric: jax.Array  # (M,) bool: smooth dielectric with Fresnel weights
    emission: jax.Array  # (M, 3) emitted radiance, front side only


class PointLights(NamedTuple):
    position: jax.Array  # (L, 3)
    intensity: jax.Array  # (L, 3)
    inverse_square: jax.Array  # (L,) bool: divide by d² when True
    count: jax.Array  # () number of real lights (padding has intensity 0)


class Emitters(NamedTuple):
    """Triangles whose material emits: what area-light sampling draws from."""

    triangle: jax.Array  # (E,) index into the scene's triangles
    area: jax.Array  # (E,)
    cdf: jax.Array  # (E,) cumulative distribution, by area × luminance of emission
    pmf: jax.Array  # (E,) probability of choosing each emitter triangle
    count: jax.Array  # () number of real emitter triangles


class BVH(NamedTuple):
    """Flattened bounding-volume hierarchy over the triangles (built by reference.bvh.scene_bvh).

    Node k has box [lo, hi]. An inner node (count 0) has its left child at k + 1 and its right
    child at `first`; a leaf holds the triangles `first … first + count − 1` of the scene's
    (reordered) triangle list. hit[s, k] and miss[s, k] are where a ray of direction octant s goes
    after node k when it enters and when it misses k's box (nearer child first; N: done).
    """

    lo: jax.Array  # (N, 3)
    hi: jax.Array  # (N, 3)
    first: jax.Array  # (N,) int32
    count: jax.Array  # (N,) int32
    hit: jax.Array  # (8, N) int32
    miss: jax.Array  # (8, N) int32


class Scene(NamedTuple):
    tri_v0: jax.Array  # (T, 3)
    tri_v1: jax.Array  # (T, 3)
    tri_v2: jax.Array  # (T, 3)
    tri_material: jax.Array  # (T,) int32
    tri_velocity: jax.Array  # (T, 3) scene units per unit shutter time
    sphere_center: jax.Array  # (S, 3)
    sphere_radius: jax.Array  # (S,) −1 for padding
    sphere_material: jax.Array  # (S,) int32
    sphere_velocity: jax.Array  # (S, 3)
    materials: Materials
    lights: PointLights
    emitters: Emitters
    bvh: BVH
    camera: Camera
    background: jax.Array  # (3,)
    ambient: jax.Array  # (3,)
    epsilon: jax.Array  # () 1e-4 × diagonal of the scene's bounding box


def astype(scene: Scene, dtype) -> Scene:
    """The same scene with every floating-point array cast to `dtype` (float32 or float64).

    Host (NumPy) arrays are cast on the host and the whole tree is placed in one transfer."""
    import jax
    import jax.numpy as jnp

    def cast(x):
        if isinstance(x, jax.Array):
            return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x
        x = np.asarray(x)
        return x.astype(np.dtype(dtype)) if np.issubdtype(x.dtype, np.floating) else x

    return jax.device_put(jax.tree_util.tree_map(cast, scene))
