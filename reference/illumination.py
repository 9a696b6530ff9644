"""The lecture's local illumination model (Phong's terms with Blinn's halfway vector).

    I_local = ka·Ia + Σ_lights visible · I_l · (kd·max(0, N·L) + ks·max(0, N·H)^ns),  H = normalize(L + V)

with V = −O the direction to the viewer; I_l is divided by d² for an inverse-square light.
"""

import jax.numpy as jnp

from .optics import dot, normalize


def shade_phong(n, l, v, ka, kd, ks, ns, ambient, light):
    """Local colour for one unoccluded light: ka·ambient + light·(kd·max(0, n·l) + ks·max(0, n·h)^ns).

    n the unit normal, l and v unit vectors from the surface to the light and to the viewer,
    h = normalize(l + v). A light behind the surface (n·l ≤ 0) adds nothing, specular included.
    """
    n_dot_l = dot(n, l)[..., 0]
    h = normalize(l + v)
    n_dot_h = jnp.maximum(dot(n, h)[..., 0], 0.0)
    lit = n_dot_l > 0
    diffuse = jnp.maximum(n_dot_l, 0.0)[..., None] * kd
    # 0^0 = 1 would light a surface with ns = 0 from behind its highlight; guard the base
    specular = jnp.where(lit, jnp.power(n_dot_h, jnp.asarray(ns)), 0.0)[..., None] * ks
    return ka * ambient + jnp.where(lit[..., None], light * (diffuse + specular), 0.0)


def light_term(n, l, v, kd, ks, ns, radiance):
    """The light's part of the local model, I_l·(kd·max(0, N·L) + ks·max(0, N·H)^ns), zero when N·L ≤ 0."""
    zero = jnp.zeros_like(kd)
    return shade_phong(n, l, v, zero, kd, ks, ns, zero, radiance)
