"""validators.image_tests.compare_renders: renders that differ only by seed pass, a light 5 % too
bright fails every time (where the per-pixel z-test alone misses it), and mis-specified variances
are flagged. Synthetic Monte Carlo renders of a lit scene, and the path tracer on a small Cornell box."""

import copy
import warnings

import numpy as np
import pytest
from scipy import stats

from gi_oracle.validators.image_tests import (VarianceWarning, compare_renders, pixel_z_test,
                                              pooled_bias_test)
from gi_oracle.validators.statistics import StatisticsInputError

H, W = 48, 64
ALBEDO = np.array([0.8, 0.6, 0.4])


def _lit_scene():
    """A floor lit by an area light above the image: each sample reaches the light with chance p
    (lower down the image, and 0 in a shadow) and then carries c/p; six pixels see the light itself."""
    y, x = np.mgrid[0:H, 0:W] + 0.5
    c = 0.3 / (1 + ((x - 32) ** 2 + (y + 10) ** 2) / 900)
    p = np.clip(0.15 + 0.5 * (1 - y / H), 0.05, 0.9)
    p = np.where((x > 40) & (x < 56) & (y > 30) & (y < 44), 0.0, p)
    light = (y < 3) & (np.abs(x - 32) < 1.5)
    return c, p, light


def render(rng, spp, radiance=10.0):
    """A render at `spp` and its variance of the pixel mean, estimated from its samples as
    Mitsuba's `moment` integrator gives it: (m₂ − m₁²)/(spp − 1)."""
    c, p, light = _lit_scene()
    hits = rng.binomial(spp, p)
    value = np.where(p > 0, radiance * c / np.where(p > 0, p, 1.0), 0.0)
    m1, m2 = value * hits / spp, value ** 2 * hits / spp
    image = m1[..., None] * ALBEDO
    variance = ((m2 - m1 ** 2) / (spp - 1))[..., None] * ALBEDO ** 2
    image = np.where(light[..., None], radiance, image)  # the light's own pixels are noise-free
    return image, np.where(light[..., None], 0.0, variance)


SEEDS = range(10)


def _pair(seed, radiance=10.0, spp=64, spp_reference=1024):
    rng = np.random.default_rng(seed)
    reference, var_reference = render(rng, spp_reference)
    image, var_image = render(rng, spp, radiance)
    return image, reference, var_image, var_reference


def test_renders_that_differ_only_by_seed_pass():
    for seed in SEEDS:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # and no variance warning
            result = compare_renders(*_pair(seed))
        assert result.passed, result.message
        assert 0.8 < result.mean_z2 < 1.2 and result.variance_warning is None


def test_renders_at_low_spp_pass_though_some_pixels_saw_no_light():
    """At 16 spp a pixel whose samples all missed the light reads variance 0 (1 % of them here):
    alone the z-test fails the image; compare_renders borrows the neighbours' variance."""
    for seed in SEEDS:
        image, reference, var_image, var_reference = _pair(seed, spp=16, spp_reference=256)
        assert not pixel_z_test(image, reference, var_image, var_reference).passed
        assert compare_renders(image, reference, var_image, var_reference).passed


def test_a_light_five_percent_too_bright_fails_every_time():
    missed_by_pixels = 0
    for seed in SEEDS:
        image, reference, var_image, var_reference = _pair(seed, radiance=10.5)
        result = compare_renders(image, reference, var_image, var_reference)
        assert not result.passed, result.message
        assert not result.pooled.passed and result.pooled.relative_bias.min() > 0.04
        assert result.pooled.z.min() > 10  # far past the critical |Z| = 3.3
        missed_by_pixels += pixel_z_test(image, reference, var_image, var_reference).passed
    # why the three: only the light's 6 pixels fail the per-pixel test, under its 0.25 % allowance
    assert missed_by_pixels >= 8


def test_compare_renders_keeps_its_family_wise_level():
    """Gaussian noise of known variance: the three tests together fail at most α of the time."""
    rng = np.random.default_rng(4)
    mu = np.linspace(0.1, 2.0, 32 * 32 * 3).reshape(32, 32, 3)
    var, var_ref = 0.01 * mu, 0.001 * mu
    trials, alpha = 100, 0.05
    fails = 0
    for _ in range(trials):
        reference = mu + np.sqrt(var_ref) * rng.standard_normal(mu.shape)
        image = mu + np.sqrt(var) * rng.standard_normal(mu.shape)
        fails += not compare_renders(image, reference, var, var_ref, alpha=alpha, warn=False).passed
    assert fails <= stats.binom.ppf(1 - 1e-3, trials, alpha)


@pytest.mark.parametrize("wrong,factor,way", [("per-sample variance", 64.0, "too large"),
                                              ("divided by spp twice", 1 / 64, "too small")])
def test_a_mis_specified_variance_is_flagged(wrong, factor, way):
    image, reference, var_image, var_reference = _pair(0)
    with pytest.warns(VarianceWarning, match=way):
        result = compare_renders(image, reference, factor * var_image, factor * var_reference)
    assert way in result.variance_warning and way in result.message


def test_a_standard_deviation_for_a_variance_is_flagged():
    image, reference, var_image, var_reference = _pair(1)
    with pytest.warns(VarianceWarning):
        result = compare_renders(image, reference, np.sqrt(var_image), np.sqrt(var_reference), warn=True)
    assert result.mean_z2 < 0.25
    silent = compare_renders(image, reference, np.sqrt(var_image), np.sqrt(var_reference), warn=False)
    assert silent.variance_warning == result.variance_warning


def test_pooled_bias_test_keeps_its_level_and_finds_a_small_bias():
    rng = np.random.default_rng(3)
    mu = np.ones((32, 32, 3))
    var = 0.04 * np.ones_like(mu)
    trials, alpha = 200, 0.05
    fails = sum(not pooled_bias_test(mu + 0.2 * rng.standard_normal(mu.shape), mu, var, alpha=alpha).passed
                for _ in range(trials))
    assert fails <= stats.binom.ppf(1 - 1e-3, trials, alpha)
    # a bias of 0.16σ per value, invisible in any pixel, adds up to Z = 0.16·√1024 ≈ 5 per channel
    biased = mu + 0.2 * rng.standard_normal(mu.shape) + 0.2 * 0.16
    result = pooled_bias_test(biased, mu, var)
    assert not result.passed and result.z.min() > 3.5, result.message


BAD = {
    "variance of another shape": (lambda i, r, vi, vr: (i, r, vi[:, :10], vr), "var_image has shape"),
    "negative variance": (lambda i, r, vi, vr: (i, r, -vi, vr), "negative"),
    "NaN in the image": (lambda i, r, vi, vr: (np.where(i > 0.5, np.nan, i), r, vi, vr), "not finite"),
    "a row, not an image": (lambda i, r, vi, vr: (i[0, :, 0], r[0, :, 0], vi[0, :, 0], vr[0, :, 0]),
                            "pass an image"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_unusable_input_is_one_line_saying_what_to_pass(name):
    change, words = BAD[name]
    with pytest.raises(StatisticsInputError, match=words) as caught:
        compare_renders(*change(*_pair(0)))
    assert "\n" not in str(caught.value)


@pytest.mark.slow
def test_path_traced_cornell_box_by_seed_passes_and_with_a_brighter_light_fails():
    """The oracle's path tracer, 40×40 pixels: 32 spp against a 128-spp reference of another seed
    passes; the light's emission 5 % higher fails, by the block and the pooled tests."""
    from gi_oracle.reference.render import render as render_scene
    from gi_oracle.scenes import load_scene, scene_from_dict

    size = 40
    loaded = load_scene("cornell_box", size, size)
    raw = copy.deepcopy(loaded.raw)
    emission = raw["materials"]["light"]["emission"]
    emission["values"] = [1.05 * v for v in emission["values"]]
    brighter = scene_from_dict(raw, loaded.path, width=size, height=size)
    reference = render_scene(loaded, "path", spp=128, seed=1, progress=False)
    same = render_scene(loaded, "path", spp=32, seed=2, progress=False)
    bright = render_scene(brighter, "path", spp=32, seed=2, progress=False)
    agree = compare_renders(same.rgb, reference.rgb, same.variance, reference.variance)
    assert agree.passed, agree.message
    differ = compare_renders(bright.rgb, reference.rgb, bright.variance, reference.variance)
    assert not differ.passed and not differ.pooled.passed, differ.message
