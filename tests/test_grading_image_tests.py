"""validators.image_tests: the tests keep their significance on correct images and catch bias."""

import numpy as np
import pytest
from scipy import stats

from gi_oracle.validators.image_tests import block_bias_test, noise_ratio, pixel_z_test

H, W = 48, 64


def _truth():
    y, x = np.mgrid[0:H, 0:W]
    return np.stack([0.2 + x / W, 0.1 + y / H, 0.5 + 0 * x], -1)


def _allowed_failures(trials, alpha, confidence=1e-3):
    """Failures a test of level α may show in `trials` runs, except with probability `confidence`."""
    return int(stats.binom.ppf(1 - confidence, trials, alpha))


def test_pixel_z_test_false_alarm_rate_is_alpha():
    rng = np.random.default_rng(0)
    mu, alpha, trials = _truth(), 0.05, 200
    var_x, var_ref = 0.01 * mu, 0.001 * mu
    fails = 0
    for _ in range(trials):
        ref = mu + rng.standard_normal(mu.shape) * np.sqrt(var_ref)
        x = mu + rng.standard_normal(mu.shape) * np.sqrt(var_x)
        # required_share = 1: the image fails when any value fails, so the family-wise rate is α.
        fails += not pixel_z_test(x, ref, var_x, var_ref, alpha=alpha, required_share=1.0).passed
    assert fails <= _allowed_failures(trials, alpha)


def test_pixel_z_test_catches_a_small_bias():
    rng = np.random.default_rng(1)
    mu = _truth()
    var = 0.0004 * np.ones_like(mu)
    x = mu + rng.standard_normal(mu.shape) * np.sqrt(var)
    x[:, : W // 2] += 0.1  # 5 σ on half the image
    result = pixel_z_test(x, mu, var)
    assert not result.passed and result.share < 0.9
    assert result.alpha_pixel == pytest.approx(1 - (1 - 0.01) ** (1 / mu.size))


def test_block_bias_test_false_alarm_rate_and_power():
    rng = np.random.default_rng(2)
    mu, alpha, trials = _truth(), 0.05, 100
    fails = 0
    for _ in range(trials):
        x = mu + rng.standard_normal(mu.shape) * 0.3 * mu  # unknown to the test
        fails += not block_bias_test(x, mu, block=8, alpha=alpha, required_share=1.0).passed
    assert fails <= _allowed_failures(trials, alpha)
    x = mu * (1 + 0.3 * rng.standard_normal(mu.shape))
    x[:16, :16] *= 1.3
    result = block_bias_test(x, mu, block=8, required_share=1.0)
    assert not result.passed
    assert not result.block_passed[:2, :2].all() and result.block_passed[3:, 3:].all()


def test_block_bias_test_tolerance_and_weights():
    mu = _truth()
    x = mu * 1.02  # noise-free, 2 % too bright
    assert not block_bias_test(x, mu, block=8).passed
    assert block_bias_test(x, mu, block=8, tolerance=0.03 * mu.max()).passed
    bad = np.zeros(mu.shape[:2])
    bad[:, :] = 1
    x = mu.copy()
    x[5, 5] = 100.0
    bad[5, 5] = 0  # the outlier is left out
    assert block_bias_test(x, mu, block=8, weight=bad).passed


@pytest.mark.parametrize("spp", [1, 4, 16, 64])
def test_noise_ratio_measures_samples_per_pixel(spp):
    rng = np.random.default_rng(spp)
    mu = _truth()
    s2 = (0.5 * mu) ** 2
    x = mu + rng.standard_normal(mu.shape) * np.sqrt(s2 / spp)
    assert 1 / noise_ratio(x, mu, s2) == pytest.approx(spp, rel=0.1)


def bimodal(mu, spp, p, rng):
    """Heavy-tailed Monte Carlo: each sample is μ/p with probability p, else 0 (variance μ²(1/p − 1))."""
    hits = rng.binomial(spp, p, size=mu.shape[:2] + (1,))
    return mu * hits / (spp * p)


@pytest.mark.parametrize("spp,p", [(1, 0.1), (1, 0.3), (16, 0.1), (64, 0.05)])
def test_noise_ratio_of_heavy_tailed_noise(spp, p):
    rng = np.random.default_rng(spp)
    mu = _truth()
    s2 = mu ** 2 * (1 / p - 1)
    x = bimodal(mu, spp, p, rng)
    equivalent = 1 / noise_ratio(x, mu, s2)
    if spp == 1:
        assert equivalent < 4  # the cap on fireflies makes it lenient, never 4× wrong
    else:
        assert equivalent == pytest.approx(spp, rel=0.3)
