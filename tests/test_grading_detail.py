"""benchmarks.detail through benchmarks.grading (issue 31 items 8, 9): what the blocks cannot see.

A correct render rendered at half or a quarter of the scene's width and height and scaled back up
by any common resampler fails as `low_resolution` with its factor, while every correct render
passes: Monte Carlo at 16 spp, and other renderers' pixel filters (a Gaussian of σ = 0.5 px,
Mitsuba 3's default; a tent of radius 1; Cycles' Blackman-Harris of width 1.5). Flat colours, one
per material, score 0 as `not_shaded`, with nothing else said of them.

The synthetic scene of tests/builders.py, as in test_grading.py.
"""

import numpy as np
import pytest
from PIL import Image as PILImage

from builders import (H, W, mc, synthetic_image, synthetic_image_filtered,
                      synthetic_material_ids, synthetic_reference)
from gi_oracle.benchmarks.detail import DETAIL_MIN_GAIN, detail_test
from gi_oracle.benchmarks.grading import GradeOptions, Reference, compare
from gi_oracle.images import read_image, write_image

FAST = GradeOptions(metrics=False)
RESAMPLERS = {"box": (PILImage.BOX, PILImage.BOX), "bilinear": (PILImage.BILINEAR, PILImage.BILINEAR),
              "bicubic": (PILImage.BICUBIC, PILImage.BICUBIC), "lanczos": (PILImage.LANCZOS, PILImage.LANCZOS),
              "box then bilinear": (PILImage.BOX, PILImage.BILINEAR)}


@pytest.fixture(scope="module")
def truth():
    return synthetic_image()


@pytest.fixture(scope="module")
def reference(truth):
    return synthetic_reference(truth)


def down_up(rgb, k, resampler):
    """rgb rendered at 1/k of its width and height (Pillow's resampling of float images) and scaled back up."""
    down, up = RESAMPLERS[resampler]

    def resize(a, size, how):
        return np.stack([np.asarray(PILImage.fromarray(np.ascontiguousarray(a[..., c], np.float32), "F")
                                    .resize(size, how)) for c in range(3)], -1)

    return resize(resize(rgb, (W // k, H // k), down), (W, H), up)


def why(result):
    return result.diagnoses, [(c.name, c.score, c.output) for c in result.checks]


# --- low_resolution ---------------------------------------------------------------------------------

@pytest.mark.parametrize("k", [2, 4])
@pytest.mark.parametrize("resampler", sorted(RESAMPLERS))
def test_a_render_scaled_up_is_low_resolution(truth, reference, k, resampler):
    """A 16-spp render down- and up-sampled by k (the same as a render of 1/k the size at k² × 16
    spp, scaled up) passed the block test with full marks (89 to 100 points before): now the
    resolution check fails and the picture's checks earn about 1/k² of their points."""
    result = compare(down_up(mc(truth, 16, seed=4), k, resampler), reference, options=FAST)
    points = {c.name: c for c in result.checks}
    assert not result.passed and "low_resolution" in result.diagnoses, why(result)
    assert "too_noisy" not in result.diagnoses  # the missing detail is not noise
    assert not points["resolution"].passed and "low_resolution" in points["resolution"].output
    assert points["no_systematic_defect"].score == 0
    factor = result.metrics["low_resolution_factor"]
    assert 0.9 * k <= factor <= 2 * k, factor
    assert result.score <= 10 + 65 / factor ** 2 + 0.01 and result.score <= {2: 30, 4: 16}[k], why(result)
    assert f"{factor:.1f} times smaller" in "\n".join(result.explain())


def test_a_scaled_up_png_is_low_resolution(tmp_path, truth, reference):
    write_image(tmp_path / "half.png", down_up(mc(truth, 16, seed=5), 2, "bicubic"))
    result = compare(read_image(tmp_path / "half.png"), reference, options=FAST)
    assert not result.passed and "low_resolution" in result.diagnoses, why(result)


# --- correct renders keep their points ---------------------------------------------------------------

def _gaussian(o, sigma=0.5):
    return float(np.exp(-o * o / (2 * sigma * sigma))) if abs(o) < 4 * sigma else 0.0


def _blackman_harris(o, width=1.5):
    t = 2 * np.pi * (o / width + 0.5)
    return (0.35875 - 0.48829 * np.cos(t) + 0.14128 * np.cos(2 * t) - 0.01168 * np.cos(3 * t)) if abs(o) < width / 2 \
        else 0.0


FILTERS = {"gaussian 0.5 (Mitsuba 3)": (_gaussian, 2), "tent radius 1": (lambda o: max(0.0, 1 - abs(o)), 1),
           "Blackman-Harris 1.5 (Cycles)": (_blackman_harris, 1)}


@pytest.fixture(scope="module")
def filtered():
    return {name: synthetic_image_filtered(weight, radius) for name, (weight, radius) in FILTERS.items()}


@pytest.mark.parametrize("name", sorted(FILTERS))
def test_other_renderers_pixel_filters_pass_with_full_marks(filtered, reference, name):
    for seed in (6, 7):
        result = compare(mc(filtered[name], 16, seed=seed), reference, options=FAST)
        assert result.passed and result.score == 100, why(result)
        assert result.metrics["detail_gain"] > 2 * DETAIL_MIN_GAIN


@pytest.mark.parametrize("seed", range(20, 30))
def test_correct_renders_at_16_spp_keep_full_marks(truth, reference, seed):
    result = compare(mc(truth, 16, seed=seed), reference, options=FAST)
    assert result.passed and result.score == 100 and "low_resolution" not in result.diagnoses, why(result)


def test_the_detail_gain_and_its_standard_error_are_honest(truth, reference):
    """Over 40 correct 16-spp renders, (g − 1)/se is standard normal: its mean within 4/√40 of 0,
    its variance within [0.4, 2.0] (χ²₃₉ at 10⁻⁴ either side); so the one-sided test at α has
    its level."""
    z = []
    for seed in range(100, 140):
        d = detail_test(mc(truth, 16, seed=seed), reference.rgb, reference.variance)
        assert d.testable and not d.low
        z.append((d.gain - 1.0) / d.se)
    z = np.array(z)
    assert abs(z.mean()) < 4 / np.sqrt(len(z)) and 0.4 < z.var(ddof=1) < 2.0, z


# --- not_shaded -------------------------------------------------------------------------------------

def cartoon(truth, ids, colours="mean"):
    """One colour per material: its mean radiance in the true image, or its brightest."""
    out = np.zeros_like(truth)
    for m in np.unique(ids):
        own = ids == m
        out[own] = truth[own].mean(axis=0) if colours == "mean" else truth[own].max(axis=0)
    return out


@pytest.mark.parametrize("colours", ["mean", "brightest"])
@pytest.mark.parametrize("deterministic", [False, True])
def test_flat_colours_are_not_shaded_and_score_0(truth, reference, colours, deterministic):
    """Scored 34 as `exposure_scale` with score_if_fixed 34 before: no advice, and not true."""
    ref = Reference(truth, None, 1, "whitted") if deterministic else reference
    result = compare(cartoon(truth, synthetic_material_ids(), colours), ref, options=FAST)
    assert not result.passed and result.score == 0 and all(c.score == 0 for c in result.checks), why(result)
    assert result.diagnoses == ["not_shaded"] and result.score_if_fixed is None, why(result)
    words = "\n".join(result.explain())
    assert "flat colours" in words and f"{100 * result.metrics['flat_colour_coverage']:.0f} %" in words
    unbiased = next(c for c in result.checks if c.name == "unbiased")
    assert "not_shaded" in unbiased.output and "8 colours" in unbiased.output


def test_a_flat_png_is_not_shaded(tmp_path, truth, reference):
    write_image(tmp_path / "flat.png", cartoon(truth, synthetic_material_ids()))
    result = compare(read_image(tmp_path / "flat.png"), reference, options=FAST)
    assert result.score == 0 and result.diagnoses == ["not_shaded"], why(result)


def test_a_correct_render_with_flat_regions_is_shaded(truth):
    """The true image has flat regions (the red and green walls, the emitter, the mirror's
    stripes): flat in the reference as well, so it is a render."""
    ref = Reference(truth, None, 1, "whitted")
    result = compare(truth, ref, options=FAST)
    assert result.passed and result.metrics["flat_reference_shading"] < 0.01, why(result)


def test_a_correct_png_with_flat_regions_is_shaded(tmp_path, truth):
    ref = Reference(truth, None, 1, "whitted")
    write_image(tmp_path / "truth.png", truth)
    result = compare(read_image(tmp_path / "truth.png"), ref, options=FAST)
    assert result.passed and "not_shaded" not in result.diagnoses, why(result)
