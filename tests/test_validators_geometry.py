"""The property suite of validators/properties.py against the oracle, and the closed forms of
data/analytic.md (optics, Fresnel, ray–sphere) that the properties stand on."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gi_oracle.validators import check
from gi_oracle.validators import properties as P
from gi_oracle.validators import strategies as S


@pytest.fixture(scope="module")
def oracle():
    return P.oracle_implementation()


def v(*xs):
    return np.array(xs, dtype=np.float64)


# -- closed forms (data/analytic.md) -----------------------------------------------------------------

def test_critical_angle_glass_to_air_is_41_8103_degrees(oracle):
    theta_c = math.degrees(math.asin(1.0 / 1.5))
    assert theta_c == pytest.approx(41.8103, abs=5e-5)
    n = v(0, 0, 1)
    t = S.perpendicular(n, v(1, 0, 0))
    before = oracle["refract"](S.at_angle(n, t, math.radians(41.8103 - 1e-4)), n, 1.5, 1.0)
    past = oracle["refract"](S.at_angle(n, t, math.radians(41.8103 + 1e-4)), n, 1.5, 1.0)
    assert before is not None and abs(before[2]) < 0.01  # transmitted, grazing the surface
    assert past is None  # total internal reflection


def test_normal_incidence_reflectance_is_0_04(oracle):
    assert oracle["fresnel_dielectric"](1.0, 1.0, 1.5) == pytest.approx(0.04, abs=1e-12)
    assert oracle["fresnel_dielectric"](1.0, 1.5, 1.0) == pytest.approx(0.04, abs=1e-12)


def test_45_degrees_air_to_glass_is_the_mean_of_rs_and_rp(oracle):
    cos_i, n1, n2 = math.cos(math.pi / 4), 1.0, 1.5
    cos_t = math.sqrt(1 - (n1 / n2) ** 2 * (1 - cos_i ** 2))
    rs = ((n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)) ** 2
    rp = ((n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)) ** 2
    assert rs == pytest.approx(0.092013, abs=5e-7)
    assert rp == pytest.approx(0.008467, abs=1e-6)  # exactly 0.0084664590: analytic.md rounds it up
    assert oracle["fresnel_dielectric"](cos_i, n1, n2) == pytest.approx(0.050240, abs=5e-7)


def test_brewster_angle_reflects_rs_over_two(oracle):
    # at tan θB = n2/n1 the p-polarised reflectance vanishes: R = Rs/2 = ((n2² − n1²)/(n1² + n2²))²/2
    theta_b = math.atan(1.5)
    expected = ((1.5 ** 2 - 1) / (1.5 ** 2 + 1)) ** 2 / 2
    assert oracle["fresnel_dielectric"](math.cos(theta_b), 1.0, 1.5) == pytest.approx(expected, abs=1e-12)


def test_total_internal_reflection_reflects_everything(oracle):
    assert oracle["fresnel_dielectric"](math.cos(math.radians(60)), 1.5, 1.0) == 1.0


def test_mirror_reflection_closed_form(oracle):
    d = S.normalized(v(1, 0, -1))
    r = oracle["reflect"](d, v(0, 0, 1))
    np.testing.assert_allclose(r, S.normalized(v(1, 0, 1)), atol=1e-15)


def test_refraction_closed_form_snell(oracle):
    # 30° from air into n = 1.5: sin θt = 0.5/1.5
    n = v(0, 0, 1)
    d = v(math.sin(math.radians(30)), 0, -math.cos(math.radians(30)))
    t = oracle["refract"](d, n, 1.0, 1.5)
    sin_t = 0.5 / 1.5
    np.testing.assert_allclose(t, v(sin_t, 0, -math.sqrt(1 - sin_t ** 2)), atol=1e-15)


def test_ray_sphere_closed_form(oracle):
    assert oracle["intersect_sphere"](v(0, 0, 5), v(0, 0, -1), v(0, 0, 0), 1.0) == pytest.approx(4.0)
    assert oracle["intersect_sphere"](v(0, 0, 0), v(0, 0, -1), v(0, 0, 0), 1.0) == pytest.approx(1.0)
    assert oracle["intersect_sphere"](v(0, 0, 5), v(0, 0, 1), v(0, 0, 0), 1.0) is None  # behind
    assert oracle["intersect_sphere"](v(0, 2, 5), v(0, 0, -1), v(0, 0, 0), 1.0) is None  # beside
    state, t, _ = P.sphere_roots(v(0, 0.6, 5), v(0, 0, -1), v(0, 0, 0), 1.0)
    assert state == "hit" and t == pytest.approx(4.2)  # s = O·Δ − √((O·Δ)² − |Δ|² + r²) = 5 − 0.8


def test_ray_triangle_closed_form(oracle):
    t, u, w = oracle["intersect_triangle"](v(0.25, 0.5, 2), v(0, 0, -1), *S.UNIT_TRIANGLE)
    assert (t, u, w) == pytest.approx((2.0, 0.25, 0.5))
    back = oracle["intersect_triangle"](v(0.25, 0.5, -2), v(0, 0, 1), *S.UNIT_TRIANGLE)
    assert back == pytest.approx((2.0, 0.25, 0.5))  # the back face is hit too
    case = P.triangle_case(v(0.25, 0.5, 2), v(0, 0, -1), *S.UNIT_TRIANGLE)
    assert case.state == "hit" and (case.t, case.u, case.v) == pytest.approx((2.0, 0.25, 0.5))


# -- the strategies draw what they promise ---------------------------------------------------------------

@settings(max_examples=40, deadline=None, database=None)
@given(S.refract_args())
def test_refract_examples_arrive_at_the_surface(example):
    assert np.dot(example["d"], example["n"]) < 0
    assert abs(S.norm(example["d"]) - 1) < 1e-12 and abs(S.norm(example["n"]) - 1) < 1e-12


@settings(max_examples=30, deadline=None, database=None)
@given(S.ray_inside_sphere_args())
def test_inside_rays_start_inside(example):
    assert S.norm(example["o"] - example["c"]) < example["r"]


@pytest.mark.parametrize("mesh", S.CLOSED_MESHES, ids=lambda m: m.name)
def test_closed_meshes_are_closed_and_face_outwards(mesh):
    edges = {}
    for f in mesh.faces:
        for a in range(3):
            edge = (f[a], f[(a + 1) % 3])
            edges[edge] = edges.get(edge, 0) + 1
    # closed and consistently wound: every directed edge once, its reverse once
    assert all(count == 1 and edges.get((j, i)) == 1 for (i, j), count in edges.items())
    volume = sum(np.dot(v0, np.cross(v1, v2)) for v0, v1, v2 in mesh.triangles()) / 6
    assert volume > 0  # counter-clockwise seen from outside: (v1 − v0) × (v2 − v0) points out


def _winding_number(mesh, p):
    """Σ signed solid angles / 4π (Van Oosterom & Strackee 1983): 1 inside a closed outward mesh, 0 outside."""
    total = 0.0
    for v0, v1, v2 in mesh.triangles():
        a, b, c = v0 - p, v1 - p, v2 - p
        la, lb, lc = np.linalg.norm(a), np.linalg.norm(b), np.linalg.norm(c)
        numerator = np.dot(a, np.cross(b, c))
        denominator = la * lb * lc + np.dot(a, b) * lc + np.dot(a, c) * lb + np.dot(b, c) * la
        total += 2 * math.atan2(numerator, denominator)
    return total / (4 * math.pi)


@pytest.mark.parametrize("mesh", S.SOLIDS, ids=lambda m: m.name)
def test_solids_for_intersect_mesh_are_closed_and_face_outwards(mesh):
    directed = [(f[a], f[(a + 1) % 3]) for f in mesh.faces for a in range(3)]
    assert len(set(directed)) == len(directed) and all((j, i) in set(directed) for i, j in directed)
    volume = sum(np.dot(v0, np.cross(v1, v2)) for v0, v1, v2 in mesh.triangles()) / 6
    assert volume > 0
    assert _winding_number(mesh, mesh.vertices.max(axis=0) * 2 + 1) == pytest.approx(0, abs=1e-9)


@settings(max_examples=30, deadline=None, database=None)
@given(S.mesh_inside_args())
def test_intersect_mesh_rays_start_inside(example):
    assert _winding_number(example["mesh"], example["o"]) == pytest.approx(1, abs=1e-9)
    assert example["faces"].dtype.kind == "i" and example["vertices"].shape[1] == 3


@settings(max_examples=40, deadline=None, database=None)
@given(S.exact_edge_args())
def test_exact_edge_rays_meet_the_boundary_exactly(example):
    case = P.triangle_case(example["o"], example["d"], example["v0"], example["v1"], example["v2"])
    t, u, v = case.t, case.u, case.v
    assert t == int(t) >= 1  # exact: a whole number of unit steps
    assert min(u, v, 1 - u - v) == 0.0  # on an edge (or a vertex), exactly


@settings(max_examples=30, deadline=None, database=None)
@given(S.mesh_ray_args())
def test_mesh_rays_start_strictly_inside(example):
    mesh, o = example["mesh"], example["o"]
    for v0, v1, v2 in mesh.triangles():
        assert np.dot(o - v0, np.cross(v1 - v0, v2 - v0)) < 0  # behind every outward face


def test_same_seed_same_examples():
    prop = P.properties_of("reflect")[0]

    def drawn_with(seed):
        drawn = []

        def reflect(d, n):
            drawn.append((d.tolist(), n.tolist()))
            return d - 2 * np.dot(d, n) * n

        assert check.run_property(prop, P.Subject({"reflect": reflect}), max_examples=15, seed=seed).passed
        return drawn

    first = drawn_with(7)
    assert len(first) == 15 and drawn_with(7) == first
    assert drawn_with(8) != first


# -- every property holds for the oracle --------------------------------------------------------------------

def _oracle_params():
    for prop in P.PROPERTIES:
        yield pytest.param(prop, id=f"{prop.function}: {prop.name}")


def _assert_holds(result):
    assert result.passed, (f"{result.function}: {result.name} fails for the oracle\n"
                           f"counterexample: {result.example_text}\n{result.message}")


@pytest.mark.parametrize("prop", list(_oracle_params()))
def test_oracle_satisfies(prop, oracle):
    _assert_holds(check.run_property(prop, P.Subject(oracle), max_examples=15, seed=0))


@pytest.mark.slow
@pytest.mark.parametrize("prop", list(_oracle_params()))
def test_oracle_satisfies_thoroughly(prop, oracle):
    _assert_holds(check.run_property(prop, P.Subject(oracle), max_examples=200, seed=1))


# -- bugs these properties found in the oracle, kept as regressions -----------------------------------------

def test_oracle_misses_a_degenerate_triangle(oracle):
    d = S.normalized(v(0.5, 0.0, 1.0))
    # collinear vertices (0,0,0), (0,1,1), (0,−1,−1); the ray passes through (0,0,0)
    assert oracle["intersect_triangle"](-d, d, v(0, 0, 0), v(0, 1, 1), v(0, -1, -1)) is None


def test_oracle_is_watertight_under_jit(oracle):
    """A ray through the tetrahedron's edge x = 1, y = z from its centre. Under jax.jit XLA contracts
    a·b − c·d into an FMA; unless both triangles evaluate the shared edge's function on the same
    operands, their values are no longer exact negatives and the ray leaks between them."""
    tetrahedron = S.CLOSED_MESHES[0]
    d = v(0.9045340337332908, 0.30151134457776363, 0.30151134457776363)
    hits = [oracle["intersect_triangle"](v(0, 0, 0), d, *tri) for tri in tetrahedron.triangles()]
    assert any(h is not None for h in hits)


def test_properties_cover_every_function():
    assert {p.function for p in P.PROPERTIES} == set(P.FUNCTIONS)
    assert len({(p.function, p.name) for p in P.PROPERTIES}) == len(P.PROPERTIES)
