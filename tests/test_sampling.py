"""The samplers of reference/sampling.py: each warp against its pdf by a chi-square test (α = 0.01,
Šidák over all the runs here), Monte Carlo estimates against closed forms by a t-test, frames, and
the (seed, pixel, sample) keys that make images independent of batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gi_oracle.reference import sampling as S
from gi_oracle.validators import statistics as T

ALPHA = 0.01
TILTED = np.array([0.3, -0.5, 0.8124038404635961])
TILTED /= np.linalg.norm(TILTED)
V0, V1, V2 = np.array([0.1, 0.2, 0.3]), np.array([1.2, -0.3, 0.5]), np.array([0.4, 0.9, -0.2])
# a planar quad that is not a parallelogram: z = 1 plane, vertices counter-clockwise seen from +z
QUAD = np.array([[0.0, 0.0, 1.0], [2.0, 0.2, 1.0], [1.6, 1.5, 1.0], [0.3, 1.1, 1.0]])
LENS_RADIUS = 0.7


def _in_triangle_pdf(v0, v1, v2):
    """1/A inside the triangle, 0 outside, by barycentric coordinates (independent of the warp)."""
    e1, e2 = v1 - v0, v2 - v0
    area = 0.5 * np.linalg.norm(np.cross(e1, e2))
    gram = np.array([[e1 @ e1, e1 @ e2], [e1 @ e2, e2 @ e2]])

    def pdf(x):
        q = np.asarray(x, np.float64) - v0
        b = np.linalg.solve(gram, np.stack([q @ e1, q @ e2], -1).T).T
        tol = 1e-6  # float32 samples on an edge
        inside = (b[:, 0] >= -tol) & (b[:, 1] >= -tol) & (b.sum(1) <= 1 + tol)
        return np.where(inside, 1.0 / area, 0.0)
    return pdf, area


def _quad_pdf(x):
    pdf1, a1 = _in_triangle_pdf(QUAD[0], QUAD[1], QUAD[2])
    pdf2, a2 = _in_triangle_pdf(QUAD[0], QUAD[2], QUAD[3])
    inside = (pdf1(x) > 0) | (pdf2(x) > 0)
    return np.where(inside, 1.0 / (a1 + a2), 0.0)


def _first(fn):
    """The point of a sampler that returns (point, pdf)."""
    return jax.jit(lambda u: fn(u)[0])


def _cases():
    n_tilted, minus_z = jnp.asarray(TILTED), jnp.array([0.0, 0.0, -1.0])
    tri_pdf, _ = _in_triangle_pdf(V0, V1, V2)
    cases = {
        "cosine_hemisphere_z": (jax.jit(S.square_to_cosine_hemisphere), S.cosine_hemisphere_pdf,
                                T.hemisphere_chart()),
        "cosine_hemisphere_tilted": (_first(lambda u: S.sample_cosine_hemisphere(u, n_tilted)),
                                     lambda w: S.cosine_hemisphere_pdf(w, n_tilted), T.SphericalChart()),
        "cosine_hemisphere_minus_z": (_first(lambda u: S.sample_cosine_hemisphere(u, minus_z)),
                                      lambda w: S.cosine_hemisphere_pdf(w, minus_z),
                                      T.SphericalChart()),
        "uniform_hemisphere_tilted": (_first(lambda u: S.sample_uniform_hemisphere(u, n_tilted)),
                                      lambda w: S.uniform_hemisphere_pdf(w, n_tilted),
                                      T.hemisphere_chart(TILTED)),
        "uniform_sphere": (jax.jit(S.square_to_uniform_sphere), S.uniform_sphere_pdf,
                           T.SphericalChart()),
        "triangle": (_first(lambda u: S.sample_triangle(u, V0, V1, V2)), tri_pdf,
                     T.triangle_chart(V0, V1, V2)),
        "quad": (_first(lambda u: S.sample_quad(u, *QUAD)), _quad_pdf,
                 T.PlanarChart((-0.1, -0.1, 1.0), (2.2, 0.0, 0.0), (0.0, 1.7, 0.0))),
        "parallelogram": (_first(lambda u: S.sample_parallelogram(u, V0, V1 - V0, V2 - V0)),
                          lambda x: np.full(len(x), 1.0 / np.linalg.norm(np.cross(V1 - V0, V2 - V0))),
                          T.PlanarChart(tuple(V0), tuple(V1 - V0), tuple(V2 - V0))),
        "lens_disk": (_first(lambda u: S.sample_disk(u, LENS_RADIUS)),
                      lambda p: np.where(np.sum(np.asarray(p) ** 2, -1) <= LENS_RADIUS ** 2 * (1 + 1e-6),
                                         1.0 / (np.pi * LENS_RADIUS ** 2), 0.0),
                      T.disk_chart(LENS_RADIUS)),
        "pixel_jitter_4x4": (jax.jit(lambda u: S.jittered_offset(u, jnp.arange(u.shape[0]) % 16, 4)),
                             lambda p: np.ones(len(p)), T.unit_square_chart()),
    }
    for exponent in (1.0, 10.0, 100.0):
        sample = _first(lambda u, e=exponent: S.sample_phong_lobe(u, n_tilted, e))
        pdf = (lambda w, e=exponent: S.phong_lobe_pdf(w, n_tilted, e))
        cases[f"phong_lobe_n{exponent:g}"] = (sample, pdf, T.SphericalChart())
    # a narrow lobe through a chart zoomed on it: cos θ ≥ 0.95 holds 99.4 % of it, the rest is one cell
    sample, pdf = cases["phong_lobe_n100"][:2]
    cases["phong_lobe_n100_zoomed"] = (sample, pdf, T.SphericalChart(tuple(TILTED), (0.95, 1.0)))
    return cases


CASES = _cases()
RUNS = len(CASES)  # Šidák over every chi-square run of this file
# ∫pdf over the chart, in closed form: 1 where the chart covers the support; the zoomed chart holds
# the lobe's cos α ≥ 0.95, of mass 1 − 0.95^(n+1) for the lobe (n+1)/(2π) cos^n α
CHART_MASS = {"phong_lobe_n100_zoomed": 1.0 - 0.95 ** 101}
MASS_TOLERANCE = 1e-4  # the quadrature's error is under 2e-5 on every chart here


def _mass_error(name, result):
    """|∫pdf over the chart − its closed form|: the pdf's normalisation, the mass outside included."""
    return abs(result.pdf_integral - CHART_MASS.get(name, 1.0))


@pytest.mark.parametrize("name", sorted(CASES))
def test_sampler_matches_its_pdf_chi2(name):
    sample, pdf, chart = CASES[name]
    result = T.chi2_test(sample, pdf, chart, n_samples=300_000, resolution=(24, 48), seed=7,
                         alpha=ALPHA, runs=RUNS)
    assert result.passed, f"{name}: {result.message}"
    assert _mass_error(name, result) < MASS_TOLERANCE, f"{name}: ∫pdf = {result.pdf_integral}"


@pytest.mark.parametrize("name,scale", [("phong_lobe_n100_zoomed", 0.999), ("lens_disk", 0.999),
                                        ("triangle", 1.001)])
def test_normalisation_check_catches_a_pdf_off_by_a_thousandth(name, scale):
    """The check above can fail: a pdf a thousandth short (mass the chart does not hold) or long
    is ten times its tolerance, on a chart that covers the support and on the zoomed one."""
    sample, pdf, chart = CASES[name]
    result = T.chi2_test(sample, lambda x: scale * np.asarray(pdf(x)), chart, n_samples=20_000,
                         resolution=(24, 48), seed=7)
    assert _mass_error(name, result) > 5 * MASS_TOLERANCE


@jax.jit
def _samples_and_pdfs(u):
    """Every sampler's (point, returned pdf, pdf function at the point), in one compiled call."""
    n = jnp.asarray(TILTED, jnp.float32)
    w_cos, pdf_cos = S.sample_cosine_hemisphere(u, n)
    w_phong, pdf_phong = S.sample_phong_lobe(u, n, 20.0)
    w_uni, pdf_uni = S.sample_uniform_hemisphere(u, n)
    return {
        "cosine": (w_cos, pdf_cos, S.cosine_hemisphere_pdf(w_cos, n)),
        "phong": (w_phong, pdf_phong, S.phong_lobe_pdf(w_phong, n, 20.0)),
        "uniform": (w_uni, pdf_uni, S.uniform_hemisphere_pdf(w_uni, n)),
        "triangle": S.sample_triangle(u, V0, V1, V2),
        "quad": S.sample_quad(u, *QUAD),
    }


def test_returned_pdfs_equal_the_pdf_functions():
    out = _samples_and_pdfs(np.random.default_rng(1).random((1000, 2), dtype=np.float32))
    n = TILTED
    for name, rtol in (("cosine", 1e-4), ("phong", 2e-3), ("uniform", 1e-6)):
        w, returned, evaluated = (np.asarray(a) for a in out[name])
        np.testing.assert_allclose(returned, evaluated, rtol=rtol, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(np.linalg.norm(w, axis=-1), 1.0, atol=1e-6, err_msg=name)
    assert np.all(np.asarray(out["uniform"][0]) @ n >= -1e-6)
    assert np.all(np.asarray(out["cosine"][0]) @ n >= -1e-6)
    np.testing.assert_allclose(out["triangle"][1], 2.0 / np.linalg.norm(np.cross(V1 - V0, V2 - V0)),
                               rtol=1e-6)
    area = sum(_in_triangle_pdf(QUAD[0], QUAD[k], QUAD[k + 1])[1] for k in (1, 2))
    np.testing.assert_allclose(out["quad"][1], 1.0 / area, rtol=1e-6)


# --- frames -----------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [(0, 0, 1), (0, 0, -1), (1, 0, -0.0), (1e-7, 0, -1), (0, 1e-4, -1),
                               (1, 0, 0), tuple(TILTED)])
def test_orthonormal_basis_is_right_handed_and_orthonormal(n):
    n = jnp.asarray(n, jnp.float32)
    n = n / jnp.linalg.norm(n)
    t, b = S.orthonormal_basis(n)
    frame = np.stack([t, b, n])
    np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=2e-6)
    np.testing.assert_allclose(np.cross(t, b), n, atol=2e-6)


def test_orthonormal_basis_broadcasts():
    u = np.random.default_rng(2).random((4, 5, 2), dtype=np.float32)
    @jax.jit
    def frames(u):
        n = S.square_to_uniform_sphere(u)
        return (n,) + S.orthonormal_basis(n)
    n, t, b = frames(u)
    assert t.shape == b.shape == (4, 5, 3)
    np.testing.assert_allclose(jnp.sum(t * n, -1), 0.0, atol=2e-6)
    np.testing.assert_allclose(jnp.sum(b * n, -1), 0.0, atol=2e-6)
    np.testing.assert_allclose(jnp.sum(t * b, -1), 0.0, atol=2e-6)


# --- estimators against closed forms (t-test) -------------------------------------------------

T_RUNS = 4


def test_integral_of_cosine_over_hemisphere_is_pi():
    u = jax.random.uniform(jax.random.key(11), (200_000, 2))
    w, pdf = S.sample_uniform_hemisphere(u, jnp.asarray(TILTED))
    estimates = (w @ jnp.asarray(TILTED)) / pdf
    result = T.t_test(estimates, np.pi, alpha=ALPHA, runs=T_RUNS)
    assert result.passed, result.message


def test_form_factor_to_coaxial_disk_through_the_area_light_helper():
    """dA at the origin facing +z, a disk of radius r at height h facing −z: F = r²/(h² + r²).
    With Le = 1 the point-light sample gives E = I·cos θx/d², and F = E/π."""
    r, h = 0.8, 1.3
    u = jax.random.uniform(jax.random.key(12), (200_000, 2))
    p, pdf = S.sample_disk(u, r)
    y = jnp.concatenate([p, jnp.full(p.shape[:-1] + (1,), h)], axis=-1)
    light = S.area_light_as_point_light(jnp.zeros(3), y, jnp.array([0.0, 0.0, -1.0]),
                                        jnp.ones(1), 1.0 / pdf)
    estimates = light.intensity[:, 0] * light.direction[:, 2] / light.distance ** 2 / np.pi
    result = T.t_test(estimates, r * r / (h * h + r * r), alpha=ALPHA, runs=T_RUNS)
    assert result.passed, result.message


def _lambert_contour(x, n, polygon):
    """Point-to-polygon form factor F = 1/(2π) Σ n·Γ_k (Lambert; data/analytic.md)."""
    total = 0.0
    for k in range(len(polygon)):
        a, b = polygon[k] - x, polygon[(k + 1) % len(polygon)] - x
        c = np.cross(a, b)
        angle = np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1))
        total += n @ (c / np.linalg.norm(c)) * angle
    return abs(total) / (2 * np.pi)


def test_triangle_light_irradiance_matches_lamberts_contour_formula():
    x, n = np.array([0.2, 0.1, -1.0]), np.array([0.0, 0.28, 0.96])
    v0, v1, v2 = jnp.array([0.0, 0.0, 1.0]), jnp.array([0.0, 1.0, 1.2]), jnp.array([1.0, 0.0, 0.9])
    u = jax.random.uniform(jax.random.key(13), (200_000, 2))
    light = S.sample_triangle_light(u, jnp.asarray(x), v0, v1, v2, jnp.ones(1))
    assert float(jnp.cross(v1 - v0, v2 - v0)[2]) < 0  # the front faces x, below
    cos_x = jnp.maximum(light.direction @ jnp.asarray(n, jnp.float32), 0.0)
    estimates = light.intensity[:, 0] * cos_x / light.distance ** 2 / np.pi
    expected = _lambert_contour(x, n, np.asarray([v0, v1, v2], np.float64))
    result = T.t_test(estimates, expected, alpha=ALPHA, runs=T_RUNS)
    assert result.passed, result.message


def test_quad_light_irradiance_matches_lamberts_contour_formula():
    x, n = np.array([0.5, 0.4, 0.0]), np.array([0.0, 0.0, 1.0])
    quad = jnp.asarray(QUAD, jnp.float32)
    u = jax.random.uniform(jax.random.key(14), (200_000, 2))
    y, pdf = S.sample_quad(u, *quad)
    light = S.area_light_as_point_light(jnp.asarray(x, jnp.float32), y, jnp.array([0.0, 0.0, -1.0]),
                                        jnp.ones(1), 1.0 / pdf)
    estimates = light.intensity[:, 0] * light.direction[:, 2] / light.distance ** 2 / np.pi
    result = T.t_test(estimates, _lambert_contour(x, n, QUAD), alpha=ALPHA, runs=T_RUNS)
    assert result.passed, result.message


def test_area_light_emits_from_its_front_side_only():
    x = jnp.zeros(3)
    y = jnp.array([0.0, 0.0, 2.0])
    facing = S.area_light_as_point_light(x, y, jnp.array([0.0, 0.0, -1.0]), jnp.array([1.0, 2.0, 3.0]), 0.5)
    away = S.area_light_as_point_light(x, y, jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 2.0, 3.0]), 0.5)
    np.testing.assert_allclose(facing.intensity, [0.5, 1.0, 1.5])
    np.testing.assert_allclose(facing.direction, [0.0, 0.0, 1.0])
    assert float(facing.distance) == 2.0
    np.testing.assert_array_equal(away.intensity, 0.0)


# --- pixel sub-samples ------------------------------------------------------------------------

def test_grid_offsets_are_the_centres_of_the_sub_grid():
    np.testing.assert_array_equal(S.grid_offsets(1), [[0.5, 0.5]])
    np.testing.assert_allclose(S.grid_offsets(2), [[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]])


def test_jittered_offsets_fill_every_stratum_once():
    n = 5
    s = jnp.arange(n * n)
    u = np.random.default_rng(3).random((n * n, 2), dtype=np.float32)
    jittered = jax.jit(S.jittered_offset, static_argnums=2)
    p = np.asarray(jittered(u, s, n))
    cells = np.floor(p * n).astype(int)
    np.testing.assert_array_equal(cells[:, 0], np.asarray(s) % n)
    np.testing.assert_array_equal(cells[:, 1], np.asarray(s) // n)
    edge = jittered(np.full((n * n, 2), 1.0 - 2.0 ** -24, np.float32), s, n)  # u at its largest
    assert np.all(np.asarray(edge) < 1.0)


# --- keys -------------------------------------------------------------------------------------

@jax.jit
def _uniforms(seed, pixels, samples, dimension):
    return S.uniform_2d(S.dimension_key(S.pixel_key(seed, pixels, samples), dimension))


HEIGHT, WIDTH, SPP = 4, 6, 3
PIXELS = jnp.arange(HEIGHT * WIDTH)[:, None]
SAMPLES = jnp.arange(SPP)[None, :]


def test_same_seed_pixel_sample_gives_the_same_numbers_whatever_the_batch():
    whole = np.asarray(_uniforms(42, PIXELS, SAMPLES, 0))                     # (24, 3, 2)
    image = np.asarray(_uniforms(42, PIXELS.reshape(HEIGHT, WIDTH, 1), SAMPLES[None], 0))
    np.testing.assert_array_equal(image.reshape(whole.shape), whole)
    # tiles of 2 × 3 pixels, one sample at a time
    for j0 in range(0, HEIGHT, 2):
        for i0 in range(0, WIDTH, 3):
            tile = jnp.arange(j0, j0 + 2)[:, None] * WIDTH + jnp.arange(i0, i0 + 3)[None, :]
            for s in range(SPP):
                np.testing.assert_array_equal(_uniforms(42, tile, s, 0), whole[np.asarray(tile), s])


def test_other_seed_sample_or_dimension_gives_other_numbers():
    base = np.asarray(_uniforms(42, PIXELS, SAMPLES, 0))
    assert base.dtype == np.float32 and base.min() >= 0.0 and base.max() < 1.0
    assert len(np.unique(base[..., 0])) == base[..., 0].size  # every (pixel, sample) its own
    for other in (_uniforms(43, PIXELS, SAMPLES, 0), _uniforms(42, PIXELS, SAMPLES + SPP, 0),
                  _uniforms(42, PIXELS, SAMPLES, 1)):
        assert not np.any(np.all(np.asarray(other) == base, axis=-1))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_unrolled_threefry_draws_what_jax_random_draws(dtype):
    """sampling's threefry (written out, one kernel) against jax.random's own, bit for bit: the key of
    a seed, fold_in of a pixel, a sample and a dimension, and uniform numbers in both precisions, on
    indices up to 2³² − 1 (JAX's default counters, threefry_partitionable)."""
    rng = np.random.default_rng(5)
    seed, pixel, sample, dimension = (rng.integers(0, 2 ** 32, 500, dtype=np.uint64).astype(np.uint32)
                                      for _ in range(4))
    pixel[:3] = [0, 1, 2 ** 32 - 1]

    def theirs(s, p, k, d):
        key = jax.random.fold_in(jax.random.fold_in(jax.random.key(s, impl=S.PRNG_IMPL), p), k)
        key = jax.random.fold_in(key, d)
        return jax.random.key_data(key), jax.random.uniform(key, (2,), jnp.dtype(dtype))

    with jax.enable_x64(dtype == "float64"), jax.threefry_partitionable(True):
        words, u = jax.jit(jax.vmap(theirs))(seed, pixel, sample, dimension)
        key = S.dimension_key(S.pixel_key(seed, pixel, sample), dimension)
        mine = S.uniform_2d(key, jnp.dtype(dtype))
        np.testing.assert_array_equal(np.asarray(jax.random.key_data(key)), np.asarray(words))
        assert mine.dtype == jnp.dtype(dtype)
        np.testing.assert_array_equal(np.asarray(mine), np.asarray(u))
    assert len(np.unique(np.asarray(u)[:, 0])) == len(seed)


@pytest.mark.parametrize("entries", [1, 3, S.CDF_COMPARE_ALL, S.CDF_COMPARE_ALL + 1, 1000])
def test_pick_from_cdf_is_searchsorted_on_short_and_long_tables(entries):
    """Both ways of picking (whole-table comparison, binary search) give searchsorted's index,
    ties on a cdf value (u = cdf[k] picks k + 1) and the last entry included."""
    rng = np.random.default_rng(entries)
    pmf = rng.uniform(0.0, 1.0, entries)
    pmf[rng.uniform(size=entries) < 0.2] = 0.0  # empty entries repeat a cdf value
    pmf[-1] += 0.1
    cdf = np.cumsum(pmf) / pmf.sum()
    u = np.concatenate([rng.uniform(size=2000), cdf[:-1], [0.0, np.nextafter(1.0, 0.0)]]).astype(np.float32)
    got = np.asarray(S.pick_from_cdf(jnp.asarray(cdf, jnp.float32), jnp.asarray(u)))
    want = np.clip(np.searchsorted(cdf.astype(np.float32), u, side="right"), 0, entries - 1)
    np.testing.assert_array_equal(got, want)


def test_host_fold_in_is_jax_random_fold_in():
    """The NumPy threefry (radiosity's chunk keys, made without a compiled program) against jax.random."""
    data = np.array([0, 1, 7, 2 ** 31, 2 ** 32 - 1], np.uint32)
    for seed in (0, 5, 2 ** 31 - 1):
        key = jax.random.PRNGKey(seed)
        np.testing.assert_array_equal(S.host_prng_key(seed), np.asarray(key))
        want = np.stack([np.asarray(jax.random.fold_in(key, int(d))) for d in data])
        np.testing.assert_array_equal(S.host_fold_in(S.host_prng_key(seed), data), want)
    with jax.enable_x64(True):
        np.testing.assert_array_equal(S.host_prng_key(2 ** 40 + 3), np.asarray(jax.random.PRNGKey(2 ** 40 + 3)))
    with pytest.raises(ValueError, match="seed"):
        S.host_prng_key(-1)
