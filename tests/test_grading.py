"""benchmarks.grading: correct renders pass, each planted defect fails with its diagnosis.

The scene here is synthetic and analytic (no renderer needed): walls, a checkered floor, a bright
emitter, a diffuse ball with its shadow, a mirror ball and a glass ball, each of the last three
with a variant without that feature, rendered at any sub-pixel offset. Monte Carlo noise is
Gaussian with a known per-sample variance s², so a render at n spp is μ + N(0, s²/n).
"""

import numpy as np
import pytest

from builders import H, REF_SPP, W, mc, synthetic_image
from builders import synthetic_reference
from gi_oracle.benchmarks.grading import POINTS, GradeOptions, Reference, compare
from gi_oracle.images import Image, read_image, srgb_encode, write_image


@pytest.fixture(scope="module")
def truth():
    return synthetic_image()


@pytest.fixture(scope="module")
def reference(truth):
    return synthetic_reference(truth)


@pytest.fixture(scope="module")
def variants():
    full = ("shadows", "reflection", "refraction")
    return {f"no_{f}": synthetic_image(features=tuple(g for g in full if g != f)) for f in full}


FAST = GradeOptions(metrics=False)


def grade_array(rgb, reference, variants=None, options=FAST):
    return compare(np.asarray(rgb, np.float32), reference, variants=variants, options=options)


# --- Correct renders pass -----------------------------------------------------------------------

def test_correct_render_at_16_spp_passes(truth, reference, variants):
    result = compare(mc(truth, 16, seed=2), reference, variants=variants)  # with all metrics
    assert result.passed, (result.diagnoses, [c.output for c in result.checks])
    assert result.score == 100 and result.diagnoses == []
    assert 8 < result.metrics["equivalent_spp"] < 32  # 16, measured from the noise
    assert 0 <= result.metrics["flip"] < 1 and result.metrics["ssim"] > 0.3
    assert result.metrics["mean_delta_e2000"] >= 0 and result.metrics["relmse"] > 0


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_correct_renders_pass_for_other_seeds(truth, reference, variants, seed):
    result = grade_array(mc(truth, 16, seed=seed), reference, variants)
    assert result.passed, (result.diagnoses, [c.output for c in result.checks])


def test_another_renderer_with_its_own_sampling_passes(truth, reference, variants):
    """A different pixel filter (a Gaussian of σ = 0.5 px, as pbrt's), heavy-tailed noise of
    another variance profile (fireflies), 32 spp."""
    from scipy import ndimage

    rng = np.random.default_rng(11)
    blurred = ndimage.gaussian_filter(truth, sigma=(0.5, 0.5, 0))
    # Mean-one lognormal noise per sample, averaged over 32 samples: positive, skewed.
    sigma = 0.9
    samples = rng.lognormal(-sigma ** 2 / 2, sigma, size=(32,) + truth.shape[:2] + (1,))
    img = blurred * samples.mean(axis=0)
    result = grade_array(img, reference, variants)
    assert result.passed, (result.diagnoses, [c.output for c in result.checks])


def test_8_bit_png_of_a_correct_render_passes(tmp_path, truth, reference, variants):
    write_image(tmp_path / "student.png", mc(truth, 16, seed=6))
    result = compare(read_image(tmp_path / "student.png"), reference, variants=variants, options=FAST)
    assert result.passed, (result.diagnoses, [c.output for c in result.checks])


def test_deterministic_reference_and_png(tmp_path, truth, variants):
    """Whitted-like: the reference has no variance; float round-off and 8-bit rounding pass."""
    ref = Reference(truth, None, 1, "whitted")
    wobble = truth * (1 + 1e-6 * np.random.default_rng(0).standard_normal(truth.shape))
    result = grade_array(wobble, ref, variants)
    assert result.passed, (result.diagnoses, [c.output for c in result.checks])
    assert result.metrics["equivalent_spp"] is None
    write_image(tmp_path / "w.png", truth)
    result = compare(read_image(tmp_path / "w.png"), ref, variants=variants, options=FAST)
    assert result.passed, (result.diagnoses, [c.output for c in result.checks])


# --- Each planted defect fails with its diagnosis -----------------------------------------------

def _defects(truth, variants):
    noisy = mc(truth, 16, seed=7)
    nan = noisy.copy()
    nan[[5, 20, 40], [7, 50, 90], :] = np.nan
    nan[30, 30, 1] = np.inf
    floor = np.zeros(truth.shape[:2], bool)
    floor[int(H * 0.62):] = True
    return {
        "vertical_flip": noisy[::-1],
        "horizontal_flip": noisy[:, ::-1],
        "channel_order_bgr": noisy[..., ::-1],
        "gamma_encoded": srgb_encode(noisy).astype(np.float32),
        "exposure_scale": noisy * 1.5,
        "misaligned": mc(synthetic_image(shift=(0.5, 0.5)), 16, seed=8),
        "missing_shadows": mc(variants["no_shadows"], 16, seed=9),
        "missing_reflection": mc(variants["no_reflection"], 16, seed=10),
        "missing_refraction": mc(variants["no_refraction"], 16, seed=12),
        "too_noisy": mc(truth, 1, seed=13),
        "biased": np.where(floor[..., None], noisy * 0.8, noisy),
        "nan_or_inf": nan,
        "wrong_resolution": noisy[:-2],
    }


DEFECTS = ["vertical_flip", "horizontal_flip", "channel_order_bgr", "gamma_encoded", "exposure_scale",
           "misaligned", "missing_shadows", "missing_reflection", "missing_refraction", "too_noisy",
           "biased", "nan_or_inf", "wrong_resolution"]


@pytest.mark.parametrize("defect", DEFECTS)
def test_planted_defect_fails_with_its_diagnosis(truth, reference, variants, defect):
    img = _defects(truth, variants)[defect]
    result = grade_array(img, reference, variants)
    assert not result.passed
    assert result.score < 100
    assert defect in result.diagnoses, (result.diagnoses, [c.output for c in result.checks])


def test_exposure_factor_and_shift_are_measured(truth, reference, variants):
    result = grade_array(mc(truth, 16, seed=14) * 0.6, reference, variants)
    assert result.diagnoses == ["exposure_scale"]
    assert result.metrics["exposure_factor"] == pytest.approx(0.6, rel=0.03)
    result = grade_array(mc(synthetic_image(shift=(1.0, 0.0)), 16, seed=15), reference, variants)
    assert "misaligned" in result.diagnoses
    assert abs(result.metrics["shift_pixels_x"]) == 1.0 and result.metrics["shift_pixels_y"] == 0.0


def test_a_whole_pixel_shift_is_told_which_way_and_why(reference, variants):
    """Issue 33: "−0 px horizontally, +1 px vertically" and a half-pixel hint for a whole-row shift."""
    result = grade_array(mc(synthetic_image(shift=(0.0, 1.0)), 16, seed=15), reference, variants)
    told = " ".join([c.output for c in result.checks] + result.explain())
    assert "misaligned" in result.diagnoses and "shifted 1 px up against the reference's pixels" in told, told
    assert "whole pixels" in told and "i + 0.5" not in told and "-0 px" not in told and "+0" not in told
    half = grade_array(mc(synthetic_image(shift=(0.5, 0.5)), 16, seed=8), reference, variants)
    told = " ".join([c.output for c in half.checks] + half.explain())
    assert "misaligned" in half.diagnoses and "0.5 px left" in told and "(i + 0.5, j + 0.5)" in told, told


def test_two_defects_at_once(truth, reference, variants):
    result = grade_array(mc(truth, 16, seed=16)[::-1, ..., ::-1], reference, variants)
    assert {"vertical_flip", "channel_order_bgr"} <= set(result.diagnoses)


def test_linear_values_in_a_png(tmp_path, truth, reference, variants):
    from PIL import Image as PILImage

    code = np.rint(np.clip(mc(truth, 16, seed=17), 0, 1) * 255).astype(np.uint8)  # no sRGB encoding
    PILImage.fromarray(code, "RGB").save(tmp_path / "linear.png")
    result = compare(read_image(tmp_path / "linear.png"), reference, variants=variants, options=FAST)
    assert not result.passed and "not_gamma_encoded" in result.diagnoses


def test_json_follows_the_contract(truth, reference, variants):
    import json

    out = grade_array(_defects(truth, variants)["nan_or_inf"], reference, variants).to_json()
    assert set(out) == {"passed", "score", "metrics", "diagnoses", "checks"}
    assert isinstance(out["passed"], bool) and 0 <= out["score"] <= 100
    assert all(isinstance(v, (int, float)) or v is None for v in out["metrics"].values())
    assert {c["name"] for c in out["checks"]} == {"resolution", "finite", "unbiased", "no_systematic_defect", "noise"}
    json.dumps(out, allow_nan=False)


def _bimodal_render(mu, spp, seed, p=0.15):
    """Heavy-tailed Monte Carlo: each sample is μ/p with probability p, else 0. Returns the mean and
    the variance of the mean estimated from the samples, as a renderer would."""
    hits = np.random.default_rng(seed).binomial(spp, p, size=mu.shape[:2] + (1,))
    mean = mu * hits / (spp * p)
    second = (mu / p) ** 2 * hits / spp
    sample_var = np.maximum(second - mean ** 2, 0) * spp / max(spp - 1, 1)
    return mean.astype(np.float32), (sample_var / spp).astype(np.float32)


def test_heavy_tailed_noise_16_spp_passes_and_1_spp_is_too_noisy(truth, variants):
    rgb, var = _bimodal_render(truth, REF_SPP, seed=20)
    ref = Reference(rgb, var, REF_SPP, "path")
    good = grade_array(_bimodal_render(truth, 16, seed=21)[0], ref, variants)
    assert good.passed, (good.diagnoses, [c.output for c in good.checks])
    assert 8 < good.metrics["equivalent_spp"] < 32
    bad = grade_array(_bimodal_render(truth, 1, seed=22)[0], ref, variants)
    assert not bad.passed and "too_noisy" in bad.diagnoses


# --- Points mean work -------------------------------------------------------------------------------

def _empty_images(truth):
    noisy = mc(truth, 16, seed=30)
    half = noisy.copy()
    half[:, : W // 2] = np.nan
    return {"black": np.zeros_like(truth), "constant": np.full_like(truth, 0.4),
            "mean_colour": np.broadcast_to(truth.mean(axis=(0, 1)), truth.shape).copy(),
            "all_nan": np.full_like(truth, np.nan), "all_inf": np.full_like(truth, np.inf), "half_nan": half,
            "one_nan": np.where(np.arange(W)[None, :, None] == 7, np.nan, noisy)}


@pytest.mark.parametrize("kind", ["black", "constant", "mean_colour", "all_nan", "all_inf", "half_nan", "one_nan"])
@pytest.mark.parametrize("deterministic", [False, True])
def test_images_without_the_work_score_0(truth, reference, variants, kind, deterministic):
    ref = Reference(truth, None, 1, "whitted") if deterministic else reference
    result = grade_array(_empty_images(truth)[kind], ref, variants)
    assert not result.passed and result.score == 0, [(c.name, c.score) for c in result.checks]
    assert all(c.score == 0 for c in result.checks)
    assert ("nan_or_inf" if "nan" in kind or "inf" in kind else "blank_image") in result.diagnoses


def test_not_testable_earns_nothing(truth):
    """An 8-bit file of a reference just above 1 everywhere: every pixel is near the clipping point
    (left out of the bias test), so no block is tested, and that earns no points."""
    ref = Reference(1.0 + 0.05 * truth / truth.max(), None, 1, "whitted")
    noisy = np.clip(ref.rgb + 0.2 * np.random.default_rng(32).standard_normal(truth.shape), 0, 1)
    result = compare(Image(rgb=noisy.astype(np.float32), variance=None, encoding="srgb", bits=8, format="png",
                           has_alpha=False, channels=("R", "G", "B")), ref, options=FAST)
    unbiased = next(c for c in result.checks if c.name == "unbiased")
    assert not unbiased.passed and unbiased.score == 0 and "Not testable" in unbiased.output
    assert not result.passed and "blank_image" not in result.diagnoses


def test_a_reference_of_one_value_is_refused_naming_the_methods_the_scene_needs(truth):
    from gi_oracle.benchmarks.grading import GradingError, require_information

    black = np.zeros_like(truth)
    black[:2, : W // 10] = 8.0  # the emitter, seen; nothing shaded (no point light)
    ref = Reference(black, None, 1, "whitted", "cornell_box (whitted, 1 spp)")
    with pytest.raises(GradingError, match="one value"):
        compare(np.zeros_like(truth), ref)
    with pytest.raises(GradingError, match="--method path, radiosity or distribution"):
        require_information(ref, "cornell_box")
    require_information(Reference(truth, None, 1, "whitted"), "cornell_box")  # a picture: graded


def test_grade_refuses_a_file_of_another_size_before_decoding(tmp_path, truth, reference):
    from gi_oracle.benchmarks.grading import grade
    from gi_oracle.images import ImageError

    write_image(tmp_path / "small.pfm", truth[:, :-1])
    with pytest.raises(ImageError, match=f"{W - 1}×{H} pixels, the scene asks for {W}×{H}"):
        grade(tmp_path / "small.pfm", reference=reference)
    write_image(tmp_path / "right.pfm", mc(truth, 16, seed=31))
    assert grade(tmp_path / "right.pfm", reference=reference, options=FAST).passed


def test_noise_in_place_of_a_picture_earns_no_unbiased_points(truth, reference, variants):
    """Uniform random values pass many blocks' t-tests for want of power (57 % here); such blocks are
    no evidence, so the unbiased check's partial points and those scaled by it stay near 0."""
    noise = np.random.default_rng(33).random(truth.shape).astype(np.float32)
    result = grade_array(noise, reference, variants)
    points = {c.name: c.score for c in result.checks}
    assert not result.passed and points["unbiased"] < 0.1 * POINTS["unbiased"]
    assert points["no_systematic_defect"] + points["noise"] < 3 and result.score < 30
    flipped = grade_array(mc(truth, 16, seed=34)[:, ::-1], reference, variants)  # the work, mirrored
    assert {c.name: c.score for c in flipped.checks}["unbiased"] > points["unbiased"]



def test_delta_e2000_is_colour_sciences():
    """metrics.mean_delta_e2000 (written out in NumPy so that a grade does not import colour-science,
    which loads matplotlib) gives colour-science's CIEDE2000 of the clipped linear sRGB images; and
    Sharma, Wu and Dalal's (2005) published test pairs."""
    colour = pytest.importorskip("colour")
    from gi_oracle.benchmarks import metrics

    rng = np.random.default_rng(3)
    x = rng.uniform(-0.2, 1.3, (37, 29, 3)).astype(np.float32)
    ref = np.clip(x + rng.normal(0, 0.05, x.shape), -0.1, 1.2).astype(np.float32)
    ref[0, :4] = x[0, :4]  # equal pixels: ΔE = 0
    ref[1, :4] = 0.0  # black: a' = b' = 0, the hue's special cases
    space = colour.RGB_COLOURSPACES["sRGB"]
    to_xyz = np.asarray(space.matrix_RGB_to_XYZ)
    np.testing.assert_array_equal(to_xyz, metrics.SRGB_TO_XYZ)
    lab = [colour.XYZ_to_Lab(np.clip(a, 0, 1) @ to_xyz.T, space.whitepoint) for a in (x, ref)]
    np.testing.assert_allclose(metrics.lab_of_linear_srgb(x), lab[0], rtol=1e-13, atol=1e-12)
    theirs = colour.delta_E(lab[0], lab[1], method="CIE 2000")
    np.testing.assert_allclose(metrics.delta_e2000(lab[0], lab[1]), theirs, rtol=1e-13, atol=1e-12)
    assert metrics.mean_delta_e2000(x, ref) == pytest.approx(float(np.mean(theirs)), rel=1e-13)
    # Sharma, Wu and Dalal (2005), table 1: pairs 1, 7, 17 and 25
    pairs = np.array([[[50.0, 2.6772, -79.7751], [50.0, 0.0, -82.7485]], [[50.0, 0.0, 0.0], [50.0, -1.0, 2.0]],
                      [[50.0, 2.5, 0.0], [73.0, 25.0, -18.0]], [[60.2574, -34.0099, 36.2677],
                                                              [60.4626, -34.1751, 39.4387]]])
    np.testing.assert_allclose(metrics.delta_e2000(pairs[:, 0], pairs[:, 1]), [2.0425, 2.3669, 27.1492, 1.2644],
                               atol=5e-5)


def test_a_factor_that_leaves_the_image_failing_is_not_called_a_right_picture(truth, reference, variants):
    """Issue 33: a wrong field of view came out 'exposure_scale: the picture is right but uniformly too
    bright', then 'fix exposure_scale and you get 25/100'."""
    import dataclasses

    dim = grade_array(mc(truth, 16, seed=14) * 0.6, reference, variants)
    assert dim.diagnoses == ["exposure_scale"] and dim.score_if_fixed == 100
    assert "The picture is right" in dim.explain()[0] and "The factor is 0.6" in dim.explain()[0]
    still_failing = dataclasses.replace(dim, score_if_fixed=25.0)  # what a wrong camera's factor leaves
    told = still_failing.explain()[0]
    assert "The picture is right" not in told and "still scores 25/100" in told and "field of view" in told
