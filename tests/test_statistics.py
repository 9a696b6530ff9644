"""The statistical validators themselves: their false-alarm rate under H₀, their power against
deliberately wrong samplers, estimators and BSDFs, and the quadrature behind the chi-square test."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from gi_oracle.reference import sampling as S
from gi_oracle.validators import statistics as T

ALPHA = 0.01


# --- Šidák, pooling, quadrature ---------------------------------------------------------------

def test_sidak_keeps_the_family_wise_rate():
    assert T.sidak_alpha(0.01, 1) == pytest.approx(0.01)
    for runs in (2, 10, 1000):
        a = T.sidak_alpha(0.01, runs)
        assert 1.0 - (1.0 - a) ** runs == pytest.approx(0.01, rel=1e-10)
        assert 0.01 / runs < a < 0.01


def test_pooling_merges_cells_under_five_expected():
    observed = [0, 2, 1, 3, 0, 12, 7]
    expected = [1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 10.0]
    statistic, dof = T.pool_and_chi2(observed, expected)
    # the five cells of 1 pool into one of 5 (observed 6): three cells in all
    assert dof == 2
    assert statistic == pytest.approx((6 - 5) ** 2 / 5 + (12 - 10) ** 2 / 10 + (7 - 10) ** 2 / 10)


def test_pooling_puts_a_left_over_pool_into_the_smallest_cell():
    statistic, dof = T.pool_and_chi2([1, 1, 9, 20], [1.0, 2.0, 8.0, 20.0])
    assert dof == 1  # (1+2 → 3 < 5, joins the 8) and 20
    assert statistic == pytest.approx((11 - 11) ** 2 / 11 + 0.0)


def _cells(res, lo=(0.0, 0.0), hi=(1.0, 1.0)):
    ex = np.linspace(lo[0], hi[0], res[0] + 1)
    ey = np.linspace(lo[1], hi[1], res[1] + 1)
    gx, gy = np.meshgrid(np.arange(res[0]), np.arange(res[1]), indexing="ij")
    a = np.stack([ex[gx.ravel()], ey[gy.ravel()]], -1)
    b = np.stack([ex[gx.ravel() + 1], ey[gy.ravel() + 1]], -1)
    return a, b


def test_quadrature_is_exact_for_a_polynomial():
    lo, hi = _cells((3, 5))
    values, _ = T.integrate_cells(lambda p: p[:, 0] ** 3 * p[:, 1] ** 2, lo, hi, 1e-12)
    exact = (hi[:, 0] ** 4 - lo[:, 0] ** 4) / 4 * (hi[:, 1] ** 3 - lo[:, 1] ** 3) / 3
    np.testing.assert_allclose(values, exact, rtol=1e-12, atol=1e-15)


def test_quadrature_finds_an_edge_that_runs_along_a_row_of_cells():
    """A step at 0.48 of a cell's height sits, relative to their nodes, where the order-4 rule on
    the whole and on its quarters agree (both read ½): the second rule must see it."""
    lo, hi = _cells((4, 4))
    step = 0.25 * 0.48
    values, _ = T.integrate_cells(lambda p: (p[:, 1] >= step).astype(float), lo, hi, 1e-6)
    assert values.sum() == pytest.approx(1.0 - step, abs=1e-5)


def test_quadrature_of_a_disk_is_its_area():
    lo, hi = _cells((16, 16), (-1.0, -1.0), (1.0, 1.0))
    values, _ = T.integrate_cells(lambda p: (np.sum(p * p, -1) <= 1.0).astype(float), lo, hi, 1e-5,
                                  max_depth=8)
    assert values.sum() == pytest.approx(np.pi, rel=1e-4)


# --- chi-square: false alarms under H₀ --------------------------------------------------------

def _malley(u):
    """Cosine-weighted hemisphere in NumPy (an implementation other than the oracle's)."""
    r, phi = np.sqrt(u[:, 0]), 2 * np.pi * u[:, 1]
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(1 - u[:, 0], 0))], -1)


def _cosine_pdf(w):
    return np.maximum(np.asarray(w)[:, 2], 0.0) / np.pi


def test_chi2_p_values_are_uniform_for_a_correct_sampler():
    """Under H₀ the p-value is uniform: 40 small runs, their p-values against U(0, 1) (KS)."""
    p = [T.chi2_test(_malley, _cosine_pdf, T.hemisphere_chart(), n_samples=5_000,
                     resolution=(6, 12), seed=s).p_value for s in range(40)]
    assert stats.kstest(p, "uniform").pvalue > 1e-3
    assert sum(q < 0.05 for q in p) <= 8  # Binomial(40, 0.05): P(≥ 9) < 1e-3


def test_chi2_accepts_a_stratified_sampler():
    """Stratified samples are more even than independent ones: X² is small, H₀ is not rejected."""
    sample = jax.jit(lambda u: S.jittered_offset(u, jnp.arange(u.shape[0]) % 64, 8))
    result = T.chi2_test(sample, lambda p: np.ones(len(p)), T.unit_square_chart(),
                         n_samples=64_000, resolution=(16, 16))
    assert result.passed and result.statistic < result.dof, result.message


# --- chi-square: power against wrong samplers -------------------------------------------------

def _in_disk(radius):
    return lambda p: np.where(np.sum(np.asarray(p) ** 2, -1) <= radius ** 2, 1 / (np.pi * radius ** 2), 0.0)


V0, V1, V2 = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.2, 0.1]), np.array([0.3, 0.9, -0.2])
AREA = 0.5 * np.linalg.norm(np.cross(V1 - V0, V2 - V0))


def _in_triangle(x):
    e1, e2 = V1 - V0, V2 - V0
    gram = np.array([[e1 @ e1, e1 @ e2], [e1 @ e2, e2 @ e2]])
    q = np.asarray(x, np.float64) - V0
    b = np.linalg.solve(gram, np.stack([q @ e1, q @ e2], -1).T).T
    inside = (b[:, 0] >= -1e-6) & (b[:, 1] >= -1e-6) & (b.sum(1) <= 1 + 1e-6)
    return np.where(inside, 1.0 / AREA, 0.0)


def _triangle_without_sqrt(u):
    """The classic mistake: b₀ = 1 − u₀, b₁ = u₁ u₀ crowds the samples into the corner v0."""
    b0, b1 = 1.0 - u[:, 0], u[:, 1] * u[:, 0]
    return b0[:, None] * V0 + b1[:, None] * V1 + (1 - b0 - b1)[:, None] * V2


def _naive_polar_disk(u):
    """r = u₀ instead of √u₀: too many samples near the centre."""
    r, phi = u[:, 0], 2 * np.pi * u[:, 1]
    return np.stack([r * np.cos(phi), r * np.sin(phi)], -1)


WRONG = {
    "uniform_hemisphere_labelled_cosine": (jax.jit(S.square_to_uniform_hemisphere),
                                           S.cosine_hemisphere_pdf, T.hemisphere_chart()),
    "cosine_hemisphere_labelled_uniform": (jax.jit(S.square_to_cosine_hemisphere),
                                           S.uniform_hemisphere_pdf, T.hemisphere_chart()),
    "phong_n10_labelled_n12": (jax.jit(lambda u: S.square_to_phong_lobe(u, 10.0)),
                               lambda w: S.phong_lobe_pdf(w, jnp.array([0.0, 0.0, 1.0]), 12.0),
                               T.SphericalChart()),
    "triangle_without_sqrt": (_triangle_without_sqrt, _in_triangle, T.triangle_chart(V0, V1, V2)),
    "naive_polar_disk": (_naive_polar_disk, _in_disk(1.0), T.disk_chart(1.0)),
    "cosine_pdf_missing_a_tenth": (_malley, lambda w: _cosine_pdf(w) / 1.1, T.hemisphere_chart()),
    "cosine_pdf_a_tenth_too_much": (_malley, lambda w: _cosine_pdf(w) * 1.1, T.hemisphere_chart()),
    "disk_leaving_its_support": (jax.jit(lambda u: S.sample_disk(u, 1.05)[0]), _in_disk(1.0),
                                 T.disk_chart(1.05)),
    "jitter_out_of_its_strata": (jax.jit(lambda u: S.jittered_offset(0.5 * u, jnp.arange(len(u)) % 16, 4)),
                                 lambda p: np.ones(len(p)), T.unit_square_chart()),
    "not_finite": (lambda u: np.where(u[:, :1] < 1e-3, np.nan, _malley(u)), _cosine_pdf,
                   T.hemisphere_chart()),
}


@pytest.mark.parametrize("name", sorted(WRONG))
def test_chi2_rejects_a_wrong_sampler(name):
    sample, pdf, chart = WRONG[name]
    result = T.chi2_test(sample, pdf, chart, n_samples=200_000, resolution=(16, 32), seed=3,
                         alpha=ALPHA, runs=len(WRONG))
    assert not result.passed, f"{name} was accepted: {result.message}"
    assert result.p_value < 1e-6, result.message


def test_chi2_rejects_a_sampler_that_is_only_slightly_off():
    """Cosine-weighted hemisphere mixed with 3 % of uniform directions, at a million samples."""
    def mixed(u):
        w = _malley(u)
        pick = np.random.default_rng(9).random(len(u)) < 0.03
        z = u[:, 0]
        r = np.sqrt(1 - z * z)
        w[pick] = np.stack([r * np.cos(2 * np.pi * u[:, 1]), r * np.sin(2 * np.pi * u[:, 1]), z], -1)[pick]
        return w
    result = T.chi2_test(mixed, _cosine_pdf, T.hemisphere_chart(), n_samples=1_000_000,
                         resolution=(16, 32), alpha=ALPHA)
    assert not result.passed, result.message


# --- Student's t-test -------------------------------------------------------------------------

def test_t_test_p_values_are_uniform_for_an_unbiased_estimator():
    rng = np.random.default_rng(5)
    p = []
    for _ in range(40):
        w = _malley(rng.random((2_000, 2)))
        # ∫ cos² θ dω = 2π/3 by cosine-weighted sampling: cos² θ / (cos θ/π) = π cos θ
        p.append(T.t_test(np.pi * w[:, 2], 2 * np.pi / 3).p_value)
    assert stats.kstest(p, "uniform").pvalue > 1e-3


def test_t_test_accepts_the_right_mean_and_rejects_a_biased_one():
    w = _malley(np.random.default_rng(6).random((200_000, 2)))
    right = T.t_test(np.pi * w[:, 2], 2 * np.pi / 3, alpha=ALPHA, runs=2)
    assert right.passed, right.message
    assert right.standard_error == pytest.approx(np.std(np.pi * w[:, 2], ddof=1) / np.sqrt(len(w)))
    biased = T.t_test(1.01 * np.pi * w[:, 2], 2 * np.pi / 3, alpha=ALPHA, runs=2)
    assert not biased.passed, biased.message


def test_t_test_of_an_area_light_estimate_that_forgets_the_lights_cosine():
    """The disk form factor r²/(h² + r²) without cos θ_y: the t-test must reject it."""
    r, h = 0.8, 1.3
    u = jax.random.uniform(jax.random.key(12), (200_000, 2))
    p, pdf = S.sample_disk(u, r)
    d2 = jnp.sum(p * p, -1) + h * h
    cos_x = h / jnp.sqrt(d2)
    estimate = cos_x / d2 / pdf / np.pi  # missing the factor cos θ_y = cos θ_x
    result = T.t_test(estimate, r * r / (h * h + r * r), alpha=ALPHA)
    assert not result.passed, result.message


def test_t_test_zero_variance_and_not_finite():
    assert T.t_test(np.full(10, 0.5), 0.5).passed
    assert not T.t_test(np.full(10, 0.5), 0.6).passed
    assert not T.t_test(np.array([1.0, np.nan, 2.0]), 1.5).passed
    with pytest.raises(ValueError):
        T.t_test([1.0], 1.0)


# --- energy and reciprocity -------------------------------------------------------------------

def _lambert(rho):
    return lambda wi, wo: np.where((wi[:, 2] > 0) & (wo[:, 2] > 0), rho / np.pi, 0.0)


def _modified_phong(exponent, normalisation):
    """Lafortune & Willems' modified Phong, f = c/(2π) max(0, r(ωo)·ωi)^n, r the mirror of ωo;
    energy-conserving for c = n + 2."""
    def f(wi, wo):
        mirror = wo * np.array([-1.0, -1.0, 1.0])
        cos_alpha = np.maximum(np.sum(mirror * wi, -1), 0.0)
        lit = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        return np.where(lit, normalisation / (2 * np.pi) * cos_alpha ** exponent, 0.0)
    return f


def _phong_lobe_sampler(exponent):
    """Importance sampling of the lobe around the normal (ωo = +z), for the albedo at normal incidence."""
    def sample(u):
        w, pdf = S.sample_phong_lobe(jnp.asarray(u, jnp.float32), jnp.array([0.0, 0.0, 1.0]), exponent + 1)
        return np.asarray(w, np.float64), np.asarray(pdf, np.float64)
    return sample


def test_lambertian_albedo_is_its_reflectance_exactly():
    est = T.directional_albedo(_lambert(0.8), np.array([0.3, 0.0, np.sqrt(0.91)]), n_samples=10_000)
    assert est.albedo == pytest.approx(0.8, rel=1e-12) and est.standard_error < 1e-12


def test_energy_conservation_accepts_lossless_and_lossy_bsdfs():
    for f in (_lambert(1.0), _lambert(0.5), _modified_phong(20, 22.0)):
        result = T.energy_conservation_test(f, n_samples=50_000, alpha=ALPHA, runs=5)
        assert result.passed, result.message
    normal = T.energy_conservation_test(_modified_phong(20, 22.0), np.array([0.0, 0.0, 1.0]),
                                        sample=_phong_lobe_sampler(20), alpha=ALPHA, runs=5)
    assert normal.passed and normal.albedo[0] == pytest.approx(1.0, abs=3e-3), normal.message


def test_energy_conservation_rejects_bsdfs_that_create_energy():
    for f, sample in ((_lambert(1.03), None), (_modified_phong(20, 25.0), _phong_lobe_sampler(20))):
        wos = np.array([[0.0, 0.0, 1.0]]) if sample else None
        result = T.energy_conservation_test(f, wos, sample=sample, n_samples=50_000, alpha=ALPHA, runs=5)
        assert not result.passed, result.message


def test_energy_conservation_counts_transmission():
    def translucent(rho_r, rho_t):
        return lambda wi, wo: np.where(wi[:, 2] * wo[:, 2] > 0, rho_r, rho_t) / np.pi
    ok = T.energy_conservation_test(translucent(0.5, 0.4), transmission=True, n_samples=100_000,
                                    alpha=ALPHA, runs=5)
    assert ok.passed and np.allclose(ok.albedo, 0.9, atol=0.02), ok.message
    bad = T.energy_conservation_test(translucent(0.6, 0.6), transmission=True, n_samples=100_000,
                                     alpha=ALPHA, runs=5)
    assert not bad.passed, bad.message


def test_reciprocity_holds_for_phong_and_lambert_and_fails_otherwise():
    assert T.reciprocity_test(_modified_phong(20, 22.0)).passed
    assert T.reciprocity_test(_lambert(0.7)).passed

    def one_sided(wi, wo):  # brighter towards normal incidence of ωi only
        return 0.7 / np.pi * (1 + 0.5 * np.abs(wi[:, 2]))
    result = T.reciprocity_test(one_sided)
    assert not result.passed and result.max_relative_error > 0.01, result.message


# --- samplers as renderers write them: a third number, lost samples, one-line input errors ----

WO = np.array([np.sqrt(0.75), 0.0, 0.5])  # 60° from the normal
MIRROR = WO * np.array([-1.0, -1.0, 1.0])
EXPONENT = 8.0


def _frame(n):
    t = np.cross(n, [0.0, 1.0, 0.0])
    t /= np.linalg.norm(t)
    return t, np.cross(n, t)


def _phong_about_mirror(u):
    cos_a = u[:, 0] ** (1.0 / (EXPONENT + 1.0))
    sin_a, phi = np.sqrt(np.maximum(1.0 - cos_a ** 2, 0.0)), 2 * np.pi * u[:, 1]
    t, b = _frame(MIRROR)
    return ((sin_a * np.cos(phi))[:, None] * t + (sin_a * np.sin(phi))[:, None] * b
            + cos_a[:, None] * MIRROR)


def _plastic_like(lose_below=True, specular=0.5):
    """A two-lobe BSDF sampler as a renderer writes one: u[:, 2] picks the Phong lobe about the
    mirror direction (weight `specular`) or the cosine lobe; a glossy direction below the horizon
    is lost (weight 0): a row of NaN, or, with lose_below=False, the direction itself."""
    def sample(u):
        u = np.asarray(u, np.float64)
        w = np.where((u[:, 2] < specular)[:, None], _phong_about_mirror(u), _malley(u))
        below = w[:, 2] <= 0.0
        return np.where(below[:, None], np.nan, w) if lose_below else w
    return sample


def _plastic_like_pdf(specular=0.5):
    def pdf(w):
        w = np.asarray(w, np.float64)
        lobe = (EXPONENT + 1) / (2 * np.pi) * np.maximum(w @ MIRROR, 0.0) ** EXPONENT
        return np.where(w[:, 2] > 0, specular * lobe + (1 - specular) * w[:, 2] / np.pi, 0.0)
    return pdf


PLASTIC_RUNS = 3


def test_chi2_accepts_a_lobe_choosing_sampler_that_loses_samples():
    result = T.chi2_test(_plastic_like(), _plastic_like_pdf(), T.SphericalChart(), n_samples=200_000,
                         resolution=(16, 32), sample_dim=3, alpha=ALPHA, runs=PLASTIC_RUNS)
    assert result.passed, result.message
    # the glossy lobe loses a share of its samples below the horizon: ∫pdf < 1 by as much
    assert 0.02 < 1 - result.pdf_integral < 0.3
    assert result.lost == result.observed_outside
    assert abs(result.lost - result.expected_outside) < 5 * np.sqrt(result.expected_outside)


def test_chi2_rejects_lost_samples_not_marked_or_not_accounted():
    unmarked = T.chi2_test(_plastic_like(lose_below=False), _plastic_like_pdf(), T.SphericalChart(),
                           n_samples=200_000, resolution=(16, 32), sample_dim=3)
    assert not unmarked.passed and "row of NaN" in unmarked.message, unmarked.message
    # a sampler that loses a tenth of its samples, against a pdf that claims to lose none
    losing = T.chi2_test(lambda u: np.where(u[:, 2:] < 0.1, np.nan, _malley(u)), _cosine_pdf,
                         T.hemisphere_chart(), n_samples=200_000, resolution=(16, 32), sample_dim=3,
                         alpha=ALPHA, runs=PLASTIC_RUNS)
    assert not losing.passed and losing.p_value < 1e-6, losing.message
    # the wrong lobe weights: 0.6 of glossy sampled, 0.5 claimed
    weights = T.chi2_test(_plastic_like(specular=0.6), _plastic_like_pdf(0.5), T.SphericalChart(),
                          n_samples=200_000, resolution=(16, 32), sample_dim=3, alpha=ALPHA,
                          runs=PLASTIC_RUNS)
    assert not weights.passed and weights.p_value < 1e-6, weights.message


def _minus_z_cosine(u):
    return _malley(u) * np.array([1.0, 1.0, -1.0])


BAD_INPUT = {
    "returns (points, pdf)": (lambda u: (_malley(u), _cosine_pdf(_malley(u))), _cosine_pdf,
                              "return the points alone"),
    "2-D points for directions": (lambda u: _malley(u)[:, :2], _cosine_pdf, "the chart takes 3"),
    "transposed points": (lambda u: _malley(u).T, _cosine_pdf, "transpose"),
    "too few points": (lambda u: _malley(u)[::2], _cosine_pdf, "one point per row"),
    "scalar pdf": (_malley, lambda w: 1 / (2 * np.pi), "scalar"),
    "RGB pdf": (_malley, lambda w: np.stack([_cosine_pdf(w)] * 3, -1), "one density per point"),
    "chart the samples miss": (_minus_z_cosine, _cosine_pdf, "outside the chart"),
}


@pytest.mark.parametrize("name", sorted(BAD_INPUT))
def test_chi2_says_what_to_pass_on_unusable_input(name):
    sample, pdf, words = BAD_INPUT[name]
    with pytest.raises(T.StatisticsInputError, match=words) as caught:
        T.chi2_test(sample, pdf, T.hemisphere_chart(), n_samples=2_000, resolution=(4, 8))
    assert isinstance(caught.value, ValueError) and "\n" not in str(caught.value)


def test_partly_nan_rows_are_not_lost_samples():
    def half_nan(u):
        w = _malley(u)
        w[u[:, 0] < 0.01, 0] = np.nan
        return w
    result = T.chi2_test(half_nan, _cosine_pdf, T.hemisphere_chart(), n_samples=20_000, resolution=(4, 8))
    assert not result.passed and "whole row of NaN" in result.message


def test_albedo_counts_lost_samples_as_zero_and_takes_a_third_number():
    """Lambert ρ = 0.8 by a sampler that loses a tenth of its samples (u[:, 2] < 0.1): the found
    ones have pdf 0.9 cos θ/π, each estimate is 0.8/0.9 or 0, and the mean is ρ."""
    def losing(u):
        w, pdf = _malley(np.asarray(u, np.float64)), 0.9 * _cosine_pdf(_malley(np.asarray(u, np.float64)))
        return np.where(u[:, 2:] < 0.1, np.nan, w), pdf
    est = T.directional_albedo(_lambert(0.8), WO, n_samples=100_000, sample=losing, sample_dim=3)
    assert est.standard_error == pytest.approx(0.8 / 0.9 * np.sqrt(0.09 / 100_000), rel=0.05)
    assert abs(est.albedo - 0.8) < 4 * est.standard_error
    with pytest.raises(T.StatisticsInputError, match="must return"):
        T.directional_albedo(_lambert(0.8), WO, sample=_malley)


def test_the_tails_without_scipy_stats_are_scipy_stats_own_bit_for_bit():
    """normal_sf, normal_isf and student_t_sf (scipy.special, so that grading does not load
    scipy.stats) give what scipy.stats.norm.sf, norm.isf and t.sf give, bit for bit, infinities,
    NaN and the far tails included."""
    from scipy import stats

    rng = np.random.default_rng(7)
    z = np.concatenate([rng.normal(0, 3, 2000), rng.uniform(-40, 40, 500),
                        [0.0, -0.0, 1e-300, 8.0, 38.0, 40.0, -40.0, np.inf, -np.inf, np.nan]])
    np.testing.assert_array_equal(T.normal_sf(z), stats.norm.sf(z))
    np.testing.assert_array_equal(T.normal_sf(np.abs(z)), stats.norm.sf(np.abs(z)))
    q = np.concatenate([rng.uniform(0, 1, 2000), 10.0 ** -rng.uniform(0, 300, 500), [0.0, 1.0, 0.5, np.nan]])
    np.testing.assert_array_equal(T.normal_isf(q), stats.norm.isf(q))
    dof = rng.integers(1, 300, z.size).astype(np.float64)
    np.testing.assert_array_equal(T.student_t_sf(z, dof), stats.t.sf(z, dof))
    np.testing.assert_array_equal(T.student_t_sf(z, 1.0), stats.t.sf(z, 1.0))
    assert float(T.normal_sf(1.959963984540054)) == pytest.approx(0.025, rel=1e-12)
    assert float(T.student_t_sf(12.706204736174703, 1)) == pytest.approx(0.025, rel=1e-12)
