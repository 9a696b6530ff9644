"""Point lights: their direct irradiance on patches, the patches' initial radiosity.

If the scene has point lights, each adds its direct irradiance to each patch as initial radiosity:
E_i += ρ_i · mean over its quadrature points of I·cos θ / d² (I·cos θ for falloff "none"), times a
shadow ray's verdict.
"""

import jax.numpy as jnp
import numpy as np

from .shadows import cast_shadow_rays, occluder_scene


def point_lights_irradiance(points, normals, weights, scene, dtype=jnp.float32, lift=None):
    """Mean over each set of points (N, Q, 3) of the point lights' irradiance I·cos θ/d² (or I·cos θ
    without falloff) with a shadow ray to each light: (N, 3)."""
    lights = scene.lights
    count = int(np.asarray(lights.count))
    n, q = points.shape[:2]
    if count == 0:
        return np.zeros((n, 3))
    shadow, has_occluders = occluder_scene(scene, dtype)
    eps = float(np.asarray(scene.epsilon))
    total = np.zeros((n, 3))
    for k in range(count):
        pos = np.asarray(lights.position)[k]
        intensity = np.asarray(lights.intensity)[k]
        to_light = pos - points
        dist = np.linalg.norm(to_light, axis=-1)
        d = to_light / np.where(dist > 0, dist, 1.0)[..., None]
        cos = np.maximum(np.sum(d * normals[:, None, :], axis=-1), 0.0)
        falloff = 1.0 / np.maximum(dist, 1e-30) ** 2 if bool(np.asarray(lights.inverse_square)[k]) else 1.0
        lit = cos > 0
        if has_occluders:  # the shadow ray starts ε off the surface (docs/conventions.md §Epsilon)
            o = points + eps * normals[:, None, :]
            ray = pos - o
            length = np.linalg.norm(ray, axis=-1)
            blocked = cast_shadow_rays(shadow, o.reshape(-1, 3), (ray / np.maximum(length, 1e-300)[..., None]).reshape(-1, 3),
                                       np.maximum(length - eps, 0.0).reshape(-1))
            lit &= ~blocked.reshape(lit.shape)
        e = np.where(lit, cos * falloff, 0.0)
        total += np.sum(e * weights, axis=1)[:, None] * intensity[None, :]
    return total
