"""form_factor(polygon_from, polygon_to) against Howell's closed forms and the laws of form factors."""

import numpy as np
import pytest

from gi_oracle.reference import radiosity as R
from gi_oracle.validators import radiosity_properties as props


def test_closed_forms_reproduce_the_catalogue():
    # data/analytic.md: the published values of Howell's two cases
    assert props.howell_parallel(1, 1, 1) == pytest.approx(0.199825, abs=1e-6)
    assert props.howell_parallel(2, 1, 1) == pytest.approx(0.285875, abs=1e-6)
    assert props.howell_parallel(1, 1, 2) == pytest.approx(0.068590, abs=1e-6)
    assert props.howell_perpendicular(1, 1, 1) == pytest.approx(0.200044, abs=1e-6)
    assert props.howell_perpendicular(2, 1, 1) == pytest.approx(0.232853, abs=1e-6)
    assert props.howell_perpendicular(1, 2, 1) == pytest.approx(0.116426, abs=1e-6)


@pytest.mark.parametrize("a, b, c", [(1, 1, 1), (2, 1, 1), (1, 1, 2)])
def test_parallel_catalogue_values(a, b, c):
    assert props.check_howell_parallel(R.form_factor, a, b, c, rtol=1e-6) < 1e-6


@pytest.mark.parametrize("l, w, h", [(1, 1, 1), (1, 1, 2), (1, 2, 1)])
def test_perpendicular_catalogue_values(l, w, h):
    # the shared edge makes the integrand non-smooth: adaptive refinement still reaches 1e-6
    assert props.check_howell_perpendicular(R.form_factor, l, w, h, rtol=1e-6) < 1e-6


def test_parallel_rectangles_of_random_proportions():
    rng = np.random.default_rng(11)
    for a, b, c in np.exp(rng.uniform(-2.5, 2.5, (12, 3))):  # aspect ratios up to e⁵ ≈ 150
        props.check_howell_parallel(R.form_factor, a, b, c, rtol=1e-5)


def test_perpendicular_rectangles_of_random_proportions():
    rng = np.random.default_rng(12)
    for l, w, h in np.exp(rng.uniform(-2.5, 2.5, (12, 3))):
        props.check_howell_perpendicular(R.form_factor, l, w, h, rtol=1e-5)


def test_vertex_order_and_placement_do_not_matter():
    lower, upper = props.parallel_rectangles(2.0, 0.5, 0.7, origin=(3.0, -1.0, 5.0))
    expected = props.howell_parallel(2.0, 0.5, 0.7)
    for p, q in [(lower, upper), (lower[::-1], upper), (lower, upper[::-1]), (np.roll(lower, 1, 0), upper)]:
        assert R.form_factor(p, q) == pytest.approx(expected, rel=1e-6)


def test_reciprocity_of_general_polygons():
    rng = np.random.default_rng(3)
    for _ in range(4):
        tri = rng.normal(size=(3, 3))
        quad_base = np.array([[0, 0, 0], [1.3, 0, 0], [1.1, 0.9, 0], [-0.2, 0.7, 0]]) + [0, 0, 2.0]
        rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        quad = quad_base @ rot.T * 0.8
        if R.form_factor(tri, quad) < 1e-4:
            continue
        props.check_reciprocity_pair(R.form_factor, tri, quad, rtol=1e-5)


def test_closed_cube_sums_to_one():
    assert props.check_cube(R.form_factor, rtol=1e-6) < 1e-6
    faces = props.unit_cube_faces()
    assert R.form_factor(faces[0], faces[0]) == 0.0  # a planar polygon does not see itself


def test_polygon_partly_behind_the_source_plane_against_monte_carlo():
    # a target that straddles the source's plane is seen only above the horizon (clipping);
    # judged against a plain Monte Carlo estimate of the double integral, within 4 standard errors
    src = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    dst = np.array([[0.2, 1.5, -0.5], [0.2, 1.5, 0.8], [1.1, 1.2, 0.8], [1.1, 1.2, -0.5]], float)
    # make dst face the source: its normal must point towards negative y (towards the source)
    n_dst, _ = R.polygon_normal_area(dst)
    if n_dst[1] > 0:
        dst = dst[::-1]
        n_dst = -n_dst
    rng = np.random.default_rng(5)
    n = 400_000
    x = np.c_[rng.random((n, 2)), np.zeros(n)]
    s, t = rng.random(n), rng.random(n)
    y = (1 - s)[:, None] * ((1 - t)[:, None] * dst[0] + t[:, None] * dst[1]) + \
        s[:, None] * ((1 - t)[:, None] * dst[3] + t[:, None] * dst[2])
    area_dst = R.polygon_normal_area(dst)[1]
    r = y - x
    d2 = np.sum(r * r, axis=1)
    cos_x = np.maximum(r[:, 2], 0) / np.sqrt(d2)
    cos_y = np.maximum(-(r @ n_dst), 0) / np.sqrt(d2)
    g = cos_x * cos_y / (np.pi * d2) * area_dst
    mc, se = g.mean(), g.std() / np.sqrt(n)
    assert abs(R.form_factor(src, dst) - mc) < 4 * se


def test_coplanar_and_facing_away():
    a = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    assert R.form_factor(a, a + [2, 0, 0]) == 0.0
    with pytest.raises(ValueError):
        R.form_factor(a[:2], a)
    with pytest.raises(ValueError):
        R.form_factor(a, [[0, 0, 0], [1, 0, 0], [2, 0, 0]])  # zero area


def test_jax_contour_formula_matches_float64():
    rng = np.random.default_rng(8)
    poly = np.array([[0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1]], float)  # CCW seen from below
    x = np.c_[rng.uniform(-1, 2, (64, 2)), rng.uniform(-0.5, 0.5, 64)]
    n = np.tile([0.0, 0.0, 1.0], (64, 1))
    expected = R.point_form_factor(x, n[0], poly)
    got = np.asarray(R._lambert(x.astype(np.float32), n.astype(np.float32), poly[None].astype(np.float32)))
    np.testing.assert_allclose(got, expected, atol=2e-6)
    # a point below the centre of a parallel square: four corner rectangles of Howell's case B-3,
    # F = 4/(2π) · 2 A/√(1+A²) · atan(A/√(1+A²)), A = half side / height
    A = 0.5
    expected = 4 / np.pi * A / np.sqrt(1 + A * A) * np.arctan(A / np.sqrt(1 + A * A))
    assert R.point_form_factor([[0.5, 0.5, 0.0]], [0, 0, 1], poly)[0] == pytest.approx(expected, rel=1e-12)
