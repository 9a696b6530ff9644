"""reference.cone_coverage: the closed forms of a cone's covered fraction, against their textbook
formulas in float64 (the lens of two circles; a circle's segment) and against a direct count of
points of the disc.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from gi_oracle.reference.cone_coverage import covered, disc_disc, polygon_coverage, segment_area, sphere_coverage, \
    triangle_coverage, triangle_part, triangle_side


def lens_area(r, b, delta):
    """The textbook area of two overlapping discs of radii r, b, centres delta apart (float64)."""
    if delta >= r + b:
        return 0.0
    if delta <= abs(r - b):
        return math.pi * min(r, b) ** 2
    a1 = r * r * math.acos((delta * delta + r * r - b * b) / (2 * delta * r))
    a2 = b * b * math.acos((delta * delta + b * b - r * r) / (2 * delta * b))
    return a1 + a2 - 0.5 * math.sqrt((-delta + r + b) * (delta + r - b) * (delta - r + b) * (delta + r + b))


def half_plane_fraction(g):
    """The fraction of the unit disc beyond a line at distance g from its centre, g in [−1, 1]."""
    return (math.acos(g) - g * math.sqrt(1 - g * g)) / math.pi


@pytest.mark.parametrize("b, g", [(0.5, 0.2), (3.0, -0.5), (0.3, 0.1), (2.0, -2.5), (0.8, 0.95), (1.0, 0.0),
                                  (0.2, -0.6), (40.0, 0.3)])
def test_disc_against_disc_is_the_lens(b, g):
    frac, _ = disc_disc(jnp.float32(b), jnp.float32(g))
    assert float(frac) == pytest.approx(lens_area(1.0, b, g + b) / math.pi, abs=2e-6)


@pytest.mark.parametrize("g", [-0.9, -0.4, 0.0, 0.35, 0.8, 0.99])
def test_disc_against_a_half_plane(g):
    """A disc of radius 1e5 is a half-plane at the cone's scale; and a triangle far larger than the
    cone, one edge at distance g, is one too: both give the segment formula, and the centroid of the
    covered part, at (2/3)(1 − g²)^{3/2}/area from the centre (the segment's moment)."""
    covered = 1.0 - half_plane_fraction(g)  # the side of the centre
    frac, offset = disc_disc(jnp.float32(1e5), jnp.float32(g))
    assert float(frac) == pytest.approx(half_plane_fraction(g), abs=2e-6)
    moment = 2.0 / 3.0 * (1 - g * g) ** 1.5
    assert float(offset) == pytest.approx(moment / (math.pi * half_plane_fraction(g)), rel=1e-4)

    big = np.array([[g, -1e3], [g, 1e3], [-1e3, 0.0]])  # the unit disc left of x = g
    cov = polygon_coverage(jnp.asarray(np.stack([big, np.roll(big, -1, 0)], 1), jnp.float32))
    assert float(cov.fraction) == pytest.approx(covered, abs=2e-6)
    assert float(cov.centroid[0]) == pytest.approx(-moment / (math.pi * covered), rel=1e-4, abs=1e-6)


def test_segment_area_small_and_large():
    for r, h in [(1.0, 1e-4), (1.0, 0.3), (1.0, 1.7), (1e4, 1e-3), (2.0, 4.0)]:
        phi = math.acos(1 - h / r)
        exact = r * r * (phi - math.sin(phi) * math.cos(phi))
        assert float(segment_area(jnp.float32(r), jnp.float32(h))) == pytest.approx(exact, rel=1e-5, abs=1e-12)


def _disc_points(n, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1, 1, (2 * n, 2))
    return p[(p ** 2).sum(1) < 1][:n]


def test_triangle_against_counted_points():
    """A triangle with a corner inside the disc (two edges and their corner): the closed form
    against the fraction of 400,000 points of the disc inside it (binomial sd 7e-4)."""
    p = _disc_points(400_000)
    tri = np.array([[-0.3, -2.0], [2.0, 0.4], [-0.5, 1.5]])
    cross = lambda a, b: a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    side = [cross(tri[(k + 1) % 3] - tri[k], p - tri[k]) for k in range(3)]
    inside = np.all(np.array(side) > 0, axis=0)
    cov = polygon_coverage(jnp.asarray(np.stack([tri, np.roll(tri, -1, 0)], 1), jnp.float32))
    assert abs(float(cov.fraction) - inside.mean()) < 4 * 7e-4
    assert np.allclose(np.asarray(cov.centroid), p[inside].mean(0), atol=4e-3)


AXIS = jnp.asarray([0.0, 0.0, 1.0]), jnp.asarray([1.0, 0.0, 0.0]), jnp.asarray([0.0, 1.0, 0.0])


@pytest.mark.parametrize("r0, s, depth", [(0.0, 0.01, 2.0), (0.02, 0.0, 5.0), (0.03, -0.01, 4.0)])
def test_triangle_across_the_cone_in_3d(r0, s, depth):
    """A triangle at `depth` with an edge at lateral distance x0: the cone's disc there has radius
    |r0 + s·depth|, so the edge cuts it at g = x0/|ρ| (a focusing cone, s < 0, beyond its apex too).
    One vertex lies behind the cone's origin: the near-plane clipping must not change the answer."""
    d, e1, e2 = AXIS
    rho = abs(r0 + s * depth)
    x0 = 0.4 * rho
    tri = jnp.asarray([[x0, -50.0, depth], [x0, 50.0, depth], [-50.0, 0.0, -3.0]], jnp.float32)
    cov = triangle_coverage(tri[0], tri[1], tri[2], jnp.zeros(3), d, e1, e2, r0, s, 1e-4)
    # the third vertex is behind, so the triangle's part in front is near x ≤ x0 ... up to where it
    # comes back in front: far outside the disc; the cone sees x < x0 at `depth`
    assert float(cov.fraction) == pytest.approx(1 - half_plane_fraction(0.4), abs=3e-6)


@pytest.mark.parametrize("D, R, off", [(5.0, 1.0, 0.5), (3.0, 2.0, -0.7), (20.0, 0.5, 0.0), (8.0, 1.0, 1.5)])
def test_sphere_silhouette_from_the_eye(D, R, off):
    """A sphere seen from a cone's apex, its silhouette's edge `off` cone radii from the axis, far off
    the sphere's own axis: the closed form against the fraction of 200,000 of the cone's rays that hit
    the sphere (float64; binomial sd ≤ 1.1e-3). Its edge is where the tangent lines from the apex
    graze the sphere, asin(R/D) from the direction to its centre."""
    d, e1, e2 = AXIS
    s = 1e-3
    beta = math.asin(R / D)
    theta = beta + math.atan(off * s)
    centre = D * np.array([math.sin(theta), 0.0, math.cos(theta)])
    cov, depth, inside = sphere_coverage(jnp.asarray(centre, jnp.float32), jnp.float32(R), jnp.zeros(3), d, e1,
                                         e2, 0.0, s)
    u = _disc_points(200_000)
    rays = np.column_stack([s * u, np.ones(len(u))])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    b = rays @ centre
    hits = b * b - (centre @ centre - R * R) > 0
    assert abs(float(cov.fraction) - hits.mean()) < 4 * 1.1e-3
    assert not bool(inside)
    # the depth the surfaces are sorted by: where the axis enters the sphere, else how far its silhouette is
    b0, c0 = centre[2], centre @ centre - R * R
    entry = b0 - math.sqrt(b0 * b0 - c0) if b0 * b0 > c0 else math.sqrt(c0)
    assert float(depth) == pytest.approx(entry, rel=1e-5)


def test_the_plain_sides_agree_with_the_closed_form():
    """triangle_side against the clipped closed form (float64) on 20,000 random cones and triangles,
    some partly behind the cone, some focusing cones: where it says inside, the closed form covers
    the whole disc; where it says outside, none of it. Most decided pairs are decided by it."""
    import jax

    with jax.enable_x64(True):
        rng = np.random.default_rng(7)
        n = 20_000
        d, e1, e2 = (jnp.broadcast_to(jnp.asarray(a, jnp.float64), (n, 3)) for a in
                     ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
        r0 = jnp.asarray(rng.uniform(0, 0.05, n))
        s = jnp.asarray(rng.choice([1.0, -1.0], n, p=[0.8, 0.2]) * rng.uniform(0.001, 0.02, n))
        centre = np.stack([rng.normal(0, 0.05, n), rng.normal(0, 0.05, n), rng.uniform(-1, 6, n)], -1)
        size = rng.choice([0.02, 0.2, 5.0], n)[:, None]
        v0, v1, v2 = (jnp.asarray(centre + size * rng.normal(0, 1, (n, 3))) for _ in range(3))
        o = jnp.zeros((n, 3))
        side = triangle_side(v0, v1, v2, o, d, e1, e2, r0, s, 1e-4)
        cov = triangle_coverage(v0, v1, v2, o, d, e1, e2, r0, s, 1e-4)
        inside, outside, fraction = (np.asarray(x) for x in (side.inside, side.outside, cov.fraction))
    assert inside.sum() > 500 and outside.sum() > 5000
    assert not (inside & outside).any()
    assert fraction[inside].min() > 1 - 1e-9
    assert fraction[outside].max() < 1e-9


def test_the_plain_sides_beyond_a_focus_and_behind_the_origin():
    """triangle_side where the triangle is not wholly before the cone: focusing cones (their focus at
    depth 1 to 3) against triangles before, across and beyond the focus, and widening cones against
    triangles reaching behind their origin; against the clipped closed form (float64) on 20,000
    pairs of each. Each answer stands for many of the pairs it is new for: beyond an edge for
    triangles beyond the focus or partly behind, inside for triangles wholly beyond the focus and
    for triangles partly behind a widening cone that meets them in front."""
    import jax

    with jax.enable_x64(True):
        rng = np.random.default_rng(11)
        n = 20_000
        d, e1, e2 = (jnp.broadcast_to(jnp.asarray(a, jnp.float64), (n, 3)) for a in
                     ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
        o = jnp.zeros((n, 3))
        r0 = rng.uniform(0.005, 0.05, n)
        focusing = jnp.asarray(-r0 / rng.uniform(1.0, 3.0, n))  # s = −r0 / (the focus's depth)
        widening = jnp.asarray(rng.uniform(0.001, 0.02, n))
        for s, depths in ((focusing, (0.2, 6.0)), (widening, (-3.0, 4.0))):
            centre = np.stack([rng.normal(0, 0.03, n), rng.normal(0, 0.03, n), rng.uniform(*depths, n)], -1)
            size = rng.choice([0.01, 0.1, 2.0], n)[:, None]
            v0, v1, v2 = (jnp.asarray(centre + size * rng.normal(0, 1, (n, 3))) for _ in range(3))
            args = (v0, v1, v2, o, d, e1, e2, jnp.asarray(r0), s, 1e-4)
            side, cov = triangle_side(*args), triangle_coverage(*args)
            inside, outside, fraction = (np.asarray(x) for x in (side.inside, side.outside, cov.fraction))
            z = np.stack([np.asarray(v)[:, 2] for v in (v0, v1, v2)], -1)
            w = np.asarray(r0)[:, None] + np.asarray(s)[:, None] * z
            new = ~(np.all(z >= 1e-4, -1) & np.all(w > 0, -1))  # triangle_side decided none of these before
            assert not (inside & outside).any()
            assert fraction[inside].min() > 1 - 1e-9 and fraction[outside].max() < 1e-9
            assert (outside & new).sum() > 4000
            assert (inside & new).sum() > (400 if s is focusing else 100)


def test_the_parts_a_triangle_reaches_add_up_to_its_coverage():
    """The closed form as the cone tracer runs it: the part before a focusing cone's focus where
    the triangle has a vertex there (Side.near), the part beyond where it has one beyond
    (Side.far), and nothing else, is triangle_coverage (float64, 20,000 focusing cones against
    triangles before, across and beyond their focus): a part the triangle does not reach is empty
    but for round-off."""
    import jax

    with jax.enable_x64(True):
        rng = np.random.default_rng(5)
        n = 20_000
        d, e1, e2 = (jnp.broadcast_to(jnp.asarray(a, jnp.float64), (n, 3)) for a in
                     ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
        r0 = rng.uniform(0.005, 0.05, n)
        s = jnp.asarray(-r0 / rng.uniform(1.0, 3.0, n))
        centre = np.stack([rng.normal(0, 0.03, n), rng.normal(0, 0.03, n), rng.uniform(0.2, 6.0, n)], -1)
        size = rng.choice([0.01, 0.1, 2.0], n)[:, None]
        v0, v1, v2 = (jnp.asarray(centre + size * rng.normal(0, 1, (n, 3))) for _ in range(3))
        args = (v0, v1, v2, jnp.zeros((n, 3)), d, e1, e2, jnp.asarray(r0), s, 1e-4)
        side = triangle_side(*args)
        (a_near, m_near), (a_far, m_far) = (triangle_part(*args, beyond=b) for b in (False, True))
        kept = covered(jnp.where(side.near, a_near, 0.0) + jnp.where(side.far, a_far, 0.0),
                       jnp.where(side.near[:, None], m_near, 0.0) + jnp.where(side.far[:, None], m_far, 0.0))
        whole = triangle_coverage(*args)
        near, far = np.asarray(side.near), np.asarray(side.far)
    assert (near & far).sum() > 2000 and (~near).sum() > 2000 and (~far).sum() > 2000
    fraction = np.asarray(whole.fraction)
    assert np.allclose(np.asarray(kept.fraction), fraction, rtol=0, atol=1e-12)
    seen = fraction > 1e-9  # below, the empty part's round-off (1e-17) is all there is, its centroid anywhere
    assert seen.sum() > 2000
    assert np.allclose(np.asarray(kept.centroid)[seen], np.asarray(whole.centroid)[seen], atol=1e-9)
