"""benchmarks.grading's verdict: the image must *be* the picture (issue 18).

Noise in place of a picture, negative radiance and values no render of the scene gives fail,
against a Monte Carlo and a deterministic reference alike; a deterministic reference gets a noise
check; a few fireflies in a correct render pass with a note, many spikes fail; an 8-bit PNG marked
linear (gAMA 1.0) is judged with linear code steps.
"""

import struct

import numpy as np
import pytest

from builders import H, REF_SPP, W, mc, per_sample_variance, synthetic_image
from gi_oracle.benchmarks.grading import (GROSS_TOLERANCE, MAX_OUTLIERS, POINTS, GradeOptions, Reference,
                                          compare)
from gi_oracle.images import read_image

FAST = GradeOptions(metrics=False)


@pytest.fixture(scope="module")
def truth():
    return synthetic_image()


@pytest.fixture(scope="module", params=["path", "whitted"])
def reference(request, truth):
    if request.param == "whitted":  # deterministic: no variance
        return Reference(truth, None, 1, "whitted", "synthetic")
    return Reference(mc(truth, REF_SPP, seed=1), (per_sample_variance(truth) / REF_SPP).astype(np.float32),
                     REF_SPP, "path", "synthetic")


def correct(truth, reference, seed=2):
    """A correct render for the reference: 16 spp of Monte Carlo, or the picture itself."""
    return truth.astype(np.float32) if reference.spp == 1 else mc(truth, 16, seed=seed)


def grade(img, reference):
    return compare(np.asarray(img, np.float32), reference, options=FAST)


def why(result):
    return result.diagnoses, [(c.name, c.score, c.output) for c in result.checks]


# --- Noise in place of the picture ------------------------------------------------------------------

def test_pure_noise_of_a_million_fails_with_0(truth, reference):
    noise = np.random.default_rng(40).uniform(-1e6, 1e6, truth.shape)
    result = grade(noise, reference)
    assert not result.passed and result.score == 0, why(result)
    assert "negative_radiance" in result.diagnoses


def test_positive_noise_far_above_the_tolerance_fails_the_unbiased_check(truth, reference):
    """Positive, within the scene's range (no outlier, nothing negative): only the size of the
    error says this is not the picture. The blocks' own spread is huge, so a t-test alone passes
    many of them; an error beyond 10× the tolerance fails them whatever the spread."""
    noise = np.random.default_rng(41).uniform(0, 3 * float(truth.max()), truth.shape)
    result = grade(noise, reference)
    unbiased = next(c for c in result.checks if c.name == "unbiased")
    assert not result.passed and not unbiased.passed and unbiased.score < 0.1 * POINTS["unbiased"], why(result)
    assert result.metrics["gross_error_blocks"] > 0 and f"{GROSS_TOLERANCE:g} times" in unbiased.output
    assert result.score < 30


def test_deterministic_reference_gets_a_noise_check(truth):
    ref = Reference(truth, None, 1, "whitted", "synthetic")
    noisy = np.abs(truth * (1 + 0.3 * np.random.default_rng(42).standard_normal(truth.shape)))
    result = grade(noisy, ref)
    noise = next(c for c in result.checks if c.name == "noise")
    assert not result.passed and not noise.passed and "too_noisy" in result.diagnoses, why(result)
    assert "no noise is expected" in noise.output and result.metrics["noise_sigma_relative"] > 0.2
    clean = grade(truth * (1 + 1e-6 * np.random.default_rng(43).standard_normal(truth.shape)), ref)
    assert clean.passed and clean.metrics["noise_sigma_relative"] < 1e-3, why(clean)


# --- Values that are not radiance ------------------------------------------------------------------

def test_three_huge_spikes_per_block_fail(truth, reference):
    img = correct(truth, reference).copy()
    rng = np.random.default_rng(44)
    for by in range(0, H, 9):
        for bx in range(0, W, 9):
            img[by + rng.integers(0, min(9, H - by), 3), bx + rng.integers(0, min(9, W - bx), 3)] = 1e30
    result = grade(img, reference)
    assert not result.passed and result.score == 0, why(result)
    assert {"impossible_values", "outliers"} <= set(result.diagnoses)


def test_negative_radiance_in_every_seventh_pixel_fails(truth, reference):
    img = correct(truth, reference).copy().reshape(-1, 3)
    img[::7] = -1e3
    result = grade(img.reshape(truth.shape), reference)
    assert not result.passed and result.score == 0 and "negative_radiance" in result.diagnoses, why(result)


def test_one_negative_pixel_fails_but_noise_around_zero_does_not(truth):
    ref = Reference(mc(truth, REF_SPP, seed=1), (per_sample_variance(truth) / REF_SPP).astype(np.float32),
                    REF_SPP, "path", "synthetic")
    img = mc(truth, 16, seed=45)  # Gaussian noise: a little below 0 in the dark, as the noise allows
    assert grade(img, ref).passed
    img = img.copy()
    img[40, 50] = -0.5 * float(truth.max())
    result = grade(img, ref)
    assert not result.passed and "negative_radiance" in result.diagnoses, why(result)


# --- Fireflies --------------------------------------------------------------------------------------

@pytest.mark.parametrize("value", [1e4, 1e6])
def test_a_firefly_in_a_correct_render_passes_with_a_note(truth, reference, value):
    img = correct(truth, reference).copy()
    img[30, 40] = value
    result = grade(img, reference)
    assert result.passed and result.score == 100, why(result)
    assert result.diagnoses == [] and result.metrics["outlier_pixels"] == 1
    finite = next(c for c in result.checks if c.name == "finite")
    assert "firefl" in finite.output and "replaced" in finite.output


def test_a_handful_of_fireflies_pass_and_many_fail(truth, reference):
    rng = np.random.default_rng(46)
    img = correct(truth, reference).copy()
    rows, cols = rng.choice(H, 40), rng.choice(W, 40)
    few = img.copy()
    few[rows[:MAX_OUTLIERS], cols[:MAX_OUTLIERS]] = 1e5
    assert grade(few, reference).passed
    many = img.copy()
    many[rows, cols] = 1e5
    result = grade(many, reference)
    assert not result.passed and result.score == 0 and "outliers" in result.diagnoses, why(result)
    assert "blank_image" not in result.diagnoses and "exposure_scale" not in result.diagnoses


# --- A PNG of linear values, marked so --------------------------------------------------------------

def test_linear_png_marked_gamma_1_passes(tmp_path, truth):
    """gAMA 1.0 (no sRGB chunk): the file's code values are linear; its rounding is 1/255 of
    linear radiance, not an sRGB step (which is smaller in the dark: 81 points before)."""
    from PIL import Image as PILImage, PngImagePlugin

    ref = Reference(mc(truth, REF_SPP, seed=1), (per_sample_variance(truth) / REF_SPP).astype(np.float32),
                    REF_SPP, "path", "synthetic")
    info = PngImagePlugin.PngInfo()
    info.add(b"gAMA", struct.pack(">I", 100000))
    code = np.rint(np.clip(mc(truth, 16, seed=47), 0, 1) * 255).astype(np.uint8)
    PILImage.fromarray(code, "RGB").save(tmp_path / "linear.png", pnginfo=info)
    image = read_image(tmp_path / "linear.png")
    assert image.encoding == "linear" and image.bits == 8
    result = compare(image, ref, options=FAST)
    assert result.passed and result.score == 100, why(result)
    assert "not_gamma_encoded" not in result.diagnoses
