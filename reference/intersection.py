"""Where a ray first meets the scene: the closest hit, shadow rays, and the surface at a hit.

A ray o + t d (|d| = 1) hits the scene at the smallest t in (t_min, t_max) at which it meets a
primitive: a triangle, by the watertight test of Woop, Benthin & Wald 2013 (reference/triangle.py),
or a sphere, by the ray–sphere quadratic (reference/sphere.py). `closest_hit` finds that t and the
primitive for every ray of an array; `occluded` asks only whether there is one (a shadow ray);
`surface_at` gives what shading needs there: the point, the outward normal and the material.
Every method's rays go through these; reference/traversal.py is how the scene's primitives are
searched (tiles of rays, brute force or the BVH).

These are pure functions of arrays, correct under any trace and on one device. Called from Python
(outside a trace) they compile the traversal once per shape (jax.jit); a runtime may take such
calls instead, and those traced in the caller's own jax.jit (reference.execution.install):
gi_oracle.runtime.rays deals them over the devices, with the same hits bit for bit.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import execution, traversal
from .bvh import BRUTE_FORCE_MAX_TRIANGLES  # noqa: F401  (the public entry names it)
from .scene import Scene
from .sphere import intersect_sphere  # noqa: F401  (the public entry names it)
from .triangle import intersect_triangle  # noqa: F401  (the public entry names it)


class Hit(NamedTuple):
    """The closest hit along a ray: t = inf where nothing is hit.

    prim < T is a triangle index, prim ≥ T is sphere prim − T; (u, v) are the triangle's
    barycentrics of v1 and v2 (hit = (1−u−v)·v0 + u·v1 + v·v2).
    """

    t: jax.Array
    prim: jax.Array
    u: jax.Array
    v: jax.Array


def closest_hit(scene: Scene, o, d, t_max=jnp.inf, time=None, t_min=0.0) -> Hit:
    """The nearest surface along each ray o + t d, t_min < t < t_max (o, d: (..., 3), d unit).

    `time` ∈ [0, 1] (per ray or shared) moves every primitive by velocity × time (motion blur).
    """
    return _hits(scene, o, d, t_min, t_max, time, any_hit=False)


def occluded(scene: Scene, o, d, t_max, time=None, t_min=0.0):
    """True where some surface lies along o + t d with t_min < t < t_max (shadow rays)."""
    hit = _hits(scene, o, d, t_min, t_max, time, any_hit=True)
    return hit.t < jnp.asarray(t_max, hit.t.dtype)


_jitted = jax.jit(traversal.hits, static_argnums=(6,))


def _hits(scene, o, d, t_min, t_max, time, any_hit) -> Hit:
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((scene, o, d, t_min, t_max, time))):
        calls = execution.traced_ray_calls()
        if calls is not None:
            return calls(scene, o, d, t_min, t_max, time, any_hit)
        # a scene of NumPy arrays closed over by the caller's program: indexed by traced values, as JAX arrays
        scene = jax.tree_util.tree_map(jnp.asarray, scene)
        return Hit(*traversal.hits(scene, o, d, t_min, t_max, time, any_hit))
    calls = execution.ray_calls()
    if calls is not None:
        return calls(scene, o, d, t_min, t_max, time, any_hit)
    return Hit(*_jitted(scene, o, d, t_min, t_max, time, any_hit))


class SurfacePoint(NamedTuple):
    """What shading needs at a hit: the point, the outward geometric normal, the material."""

    point: jax.Array  # (..., 3)
    normal: jax.Array  # (..., 3) unit, outward (triangle: (v1−v0)×(v2−v0); sphere: away from centre)
    material: jax.Array  # (...,) int32
    is_sphere: jax.Array  # (...,) bool


def surface_at(scene: Scene, o, d, hit: Hit, time=None) -> SurfacePoint:
    """Hit point and outward unit normal of each hit (garbage but finite where t = inf)."""
    n_tri = scene.tri_v0.shape[0]
    is_sphere = hit.prim >= n_tri
    k_tri = jnp.clip(hit.prim, 0, n_tri - 1)
    k_sph = jnp.clip(hit.prim - n_tri, 0, scene.sphere_center.shape[0] - 1)
    t = jnp.where(jnp.isfinite(hit.t), hit.t, 0.0)
    point = o + t[..., None] * d
    v0 = scene.tri_v0[k_tri]
    e1 = scene.tri_v1[k_tri] - v0
    e2 = scene.tri_v2[k_tri] - v0
    n_tri_geo = jnp.cross(e1, e2)
    center = scene.sphere_center[k_sph]
    if time is not None:
        center = center + scene.sphere_velocity[k_sph] * jnp.asarray(time)[..., None]
    n_sph = point - center
    n = jnp.where(is_sphere[..., None], n_sph, n_tri_geo)
    length = jnp.sqrt(jnp.sum(n * n, axis=-1, keepdims=True))
    n = n / jnp.where(length > 0, length, 1.0)
    material = jnp.where(is_sphere, scene.sphere_material[k_sph], scene.tri_material[k_tri])
    return SurfacePoint(point, n, material.astype(jnp.int32), is_sphere)
