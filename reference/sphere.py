"""Ray–sphere intersection.

A ray o + t d with |d| = 1 meets the sphere |p − c| = r where |o + t d − c|² = r², the quadratic
t² − 2 b t + |Δ|² − r² = 0 with Δ = c − o and b = d·Δ, whose roots are

    t = b ± √disc,   disc = b² − |Δ|² + r² = r² − |Δ − b d|²

(Shirley & Marschner, Fundamentals of Computer Graphics §4.4.1). Written as r² − |Δ − b d|² the
discriminant has no cancellation for a distant sphere, and the roots are taken as q = b ± √disc
(the sign of b) and c/q with c = |Δ|² − r², so that neither is a difference of nearly equal
numbers (Press et al., Numerical Recipes §5.6; Haines et al., Ray Tracing Gems ch. 7).
"""

import jax.numpy as jnp


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def intersect_sphere(o, d, center, radius, t_min=0.0):
    """Smallest t > t_min with |o + t d − center| = radius, inf when there is none.

    o, d, center: (..., 3), d unit; radius, t_min: (...); broadcast over the leading axes. A sphere
    of radius 0 (or less) is never hit.
    """
    delta = center - o
    b = _dot(d, delta)
    perp = delta - b[..., None] * d
    disc = radius * radius - _dot(perp, perp)
    c = _dot(delta, delta) - radius * radius
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    q = b + jnp.where(b >= 0, sq, -sq)
    t_a = q
    t_b = jnp.where(q != 0, c / jnp.where(q != 0, q, 1.0), q)
    t0 = jnp.minimum(t_a, t_b)
    t1 = jnp.maximum(t_a, t_b)
    hit = (disc >= 0) & (radius > 0)
    t = jnp.where(t0 > t_min, t0, jnp.where(t1 > t_min, t1, jnp.inf))
    return jnp.where(hit, t, jnp.inf)
