"""Geometric optics of a single interface: mirror reflection, Snell refraction, Fresnel.

Directions follow the lecture: O is the ray's direction (towards the surface) and N the unit
normal on the side the ray comes from (O·N < 0). All functions work on the last axis, so they
broadcast over batches of rays.
"""

import jax.numpy as jnp


def dot(a, b):
    """Dot product over the last axis, keeping it (shape (..., 1))."""
    return jnp.sum(a * b, axis=-1, keepdims=True)


def normalize(v):
    """v / |v|, with a zero vector mapped to zero rather than NaN."""
    n = jnp.sqrt(dot(v, v))
    return v / jnp.where(n > 0, n, 1)


def reflect(o, n):
    """Mirror reflection R = O − 2 (O·N) N (Whitted 1980; |R| = |O|, R·N = −O·N)."""
    return o - 2.0 * dot(o, n) * n


def refract(o, n, n1, n2):
    """Snell refraction T = η O − (cos θt − η cos θi) N, η = n1/n2.

    cos θi = −O·N, cos θt = √(1 − η² (1 − cos² θi)); N on the side O comes from.
    Returns (T, valid): valid is False under total internal reflection, where T is zero.
    (The lecture slide misprints the first term as N; this is the correct form.)
    """
    n1 = jnp.asarray(n1)[..., None] if jnp.ndim(n1) == jnp.ndim(o) - 1 else n1
    n2 = jnp.asarray(n2)[..., None] if jnp.ndim(n2) == jnp.ndim(o) - 1 else n2
    eta = n1 / n2
    cos_i = -dot(o, n)
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    valid = k >= 0.0
    cos_t = jnp.sqrt(jnp.where(valid, k, 0.0))
    t = eta * o - (cos_t - eta * cos_i) * n
    return jnp.where(valid, t, 0.0), valid[..., 0]


def fresnel_dielectric(cos_i, n1, n2):
    """Unpolarised Fresnel reflectance R = (Rs + Rp)/2 of a smooth dielectric interface.

    cos_i = cos θi ≥ 0 on the incident side (index n1). Rs = ((n1 cos i − n2 cos t)/(n1 cos i + n2 cos t))²,
    Rp = ((n1 cos t − n2 cos i)/(n1 cos t + n2 cos i))² (Born & Wolf); R = 1 under total internal reflection.
    """
    cos_i = jnp.clip(jnp.abs(cos_i), 0.0, 1.0)
    eta = n1 / n2
    sin2_t = eta * eta * (1.0 - cos_i * cos_i)
    tir = sin2_t >= 1.0
    cos_t = jnp.sqrt(jnp.clip(1.0 - sin2_t, 0.0, 1.0))
    rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)
    rp = (n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)
    r = 0.5 * (rs * rs + rp * rp)
    return jnp.where(tir, 1.0, r)
