"""benchmarks.diagnosis for the methods of global illumination (issue 19): tone curves, paths
stopped after k bounces, one material wrong, lobes off; and what fixing a defect is worth.

On the synthetic scene of tests/builders.py (see test_grading.py): the oracle's variants are made
here as the tests need them, each a known change of the picture.
"""

import re

import numpy as np
import pytest

from builders import H, REF_SPP, W, mc, synthetic_image
from builders import synthetic_reference
from builders import synthetic_material_ids as material_ids  # what each pixel centre sees
from gi_oracle.benchmarks.grading import GradeOptions, compare
from gi_oracle.images import read_image, srgb_encode, write_image

FAST = GradeOptions(metrics=False)
NAMES = np.array(["white (back_wall)", "red (left_wall)", "green (right_wall)", "floor", "light", "ball",
                  "mirror", "glass"])


def cut_after(truth, k):
    """The picture with paths stopped after k bounces: the indirect share, large on the floor and
    in the shadow, small on the lit walls, halves with every bounce left out."""
    y = np.mgrid[0:H, 0:W][0] / H
    indirect = 0.15 + 0.45 * (y > 0.62) + 0.2 * y
    return (truth * (1 - indirect * 0.55 ** k)[..., None]).astype(np.float32)


@pytest.fixture(scope="module")
def truth():
    return synthetic_image()


@pytest.fixture(scope="module")
def reference(truth):
    return synthetic_reference(truth)


@pytest.fixture(scope="module")
def variants(truth):
    full = ("shadows", "reflection", "refraction")
    out = {f"no_{f}": synthetic_image(features=tuple(g for g in full if g != f)) for f in full}
    out.update({f"bounces_{k}": cut_after(truth, k) for k in (0, 1, 2)})
    out["material_ids"] = np.repeat(material_ids()[..., None], 3, axis=-1).astype(np.float32)
    out["material_names"] = NAMES
    return out


def grade(img, reference, variants):
    return compare(img, reference, variants=variants, options=FAST)


def why(result):
    return result.diagnoses, [c.output for c in result.checks]


# --- tone_mapped ------------------------------------------------------------------------------------

def reinhard(v):
    return v / (1 + v)


def aces(v):
    """Narkowicz's fit of the ACES filmic curve (2015), clipped to [0, 1]."""
    return np.clip(v * (2.51 * v + 0.03) / (v * (2.43 * v + 0.59) + 0.14), 0, 1)


@pytest.mark.parametrize("curve", [reinhard, aces])
def test_a_tone_curve_is_named_tone_mapped(truth, reference, variants, curve):
    result = grade(curve(mc(truth, 16, seed=60)).astype(np.float32), reference, variants)
    assert not result.passed and "tone_mapped" in result.diagnoses, why(result)
    assert not {"exposure_scale", "gamma_encoded"} & set(result.diagnoses)
    assert "linear radiance" in " ".join(why(result)[1])


def test_a_tone_mapped_png_is_named_tone_mapped(tmp_path, truth, reference, variants):
    write_image(tmp_path / "filmic.png", aces(mc(truth, 16, seed=61)))
    result = grade(read_image(tmp_path / "filmic.png"), reference, variants)
    assert not result.passed and "tone_mapped" in result.diagnoses, why(result)


def test_gamma_and_exposure_stay_what_they_are(truth, reference, variants):
    noisy = mc(truth, 16, seed=62)
    assert "gamma_encoded" in grade(srgb_encode(noisy).astype(np.float32), reference, variants).diagnoses
    exposure = grade(noisy * 1.5, reference, variants)
    assert "exposure_scale" in exposure.diagnoses and "tone_mapped" not in exposure.diagnoses


# --- missing_indirect -------------------------------------------------------------------------------

@pytest.mark.parametrize("k", [0, 1, 2])
def test_paths_cut_after_k_bounces_are_named_with_k(truth, reference, variants, k):
    result = grade(mc(cut_after(truth, k), 16, seed=63 + k), reference, variants)
    assert not result.passed and "missing_indirect" in result.diagnoses, why(result)
    assert not {"exposure_scale", "tone_mapped"} & set(result.diagnoses), why(result)
    words = next(c.output for c in result.checks if c.name == "no_systematic_defect")
    assert f"stop after {k} bounce" in words, words


# --- wrong_material ---------------------------------------------------------------------------------

def test_one_material_scaled_is_named_with_its_factor(truth, reference, variants):
    red = material_ids() == 1
    img = mc(truth, 16, seed=66)
    img[red, 0] *= 0.8
    result = grade(img, reference, variants)
    assert not result.passed and "wrong_material" in result.diagnoses, why(result)
    words = next(c.output for c in result.checks if c.name == "no_systematic_defect")
    assert re.search(r"red \(left_wall\) is 0\.(79|80|81) of the reference in R", words), words
    assert not {"exposure_scale", "tone_mapped", "channel_order_bgr"} & set(result.diagnoses)


def test_without_the_buffer_it_is_only_biased(truth, reference, variants):
    red = material_ids() == 1
    img = mc(truth, 16, seed=66)
    img[red, 0] *= 0.8
    plain = {k: v for k, v in variants.items() if not k.startswith("material")}
    assert "wrong_material" not in grade(img, reference, plain).diagnoses


# --- lobes off, for path ----------------------------------------------------------------------------

@pytest.mark.parametrize("lobe", ["reflection", "refraction"])
def test_a_lobe_off_is_named_for_path(truth, reference, variants, lobe):
    result = grade(mc(variants[f"no_{lobe}"], 16, seed=67), reference, variants)
    assert not result.passed and f"missing_{lobe}" in result.diagnoses, why(result)


# --- correct renders still pass, and say so --------------------------------------------------------

@pytest.mark.parametrize("seed", [70, 71])
def test_correct_render_passes_with_every_variant(truth, reference, variants, seed):
    result = grade(mc(truth, 16, seed=seed), reference, variants)
    assert result.passed and result.score == 100 and result.diagnoses == [], why(result)
    assert result.score_if_fixed is None and "score_if_fixed" not in result.to_json()


# --- What fixing it is worth ------------------------------------------------------------------------

@pytest.mark.parametrize("defect", ["vertical_flip", "channel_order_bgr", "exposure_scale", "misaligned",
                                    "tone_mapped"])
def test_an_undoable_defect_reports_its_score_if_fixed(truth, reference, variants, defect):
    from gi_oracle.benchmarks import reports

    noisy = mc(truth, 16, seed=72)
    img = {"vertical_flip": noisy[::-1], "channel_order_bgr": noisy[..., ::-1], "exposure_scale": noisy * 1.5,
           "misaligned": np.roll(noisy, 2, axis=1), "tone_mapped": reinhard(noisy)}[defect]
    result = grade(img.astype(np.float32), reference, variants)
    assert defect in result.diagnoses and defect in result.fixed, why(result)
    # (a fitted tone curve, inverted on a noisy image, leaves some bias: its fix is worth less)
    least = 60 if defect == "tone_mapped" else 85
    assert result.score < 90 and result.score_if_fixed >= max(least, result.score + 30), \
        (result.score, result.score_if_fixed)
    out = result.to_json()
    assert out["score_if_fixed"] == pytest.approx(result.score_if_fixed, abs=0.01)
    assert f"fix {defect}" in reports.summary_text(result) and "you get" in reports.html_report(result)


def test_what_cannot_be_undone_has_no_score_if_fixed(truth, reference, variants):
    result = grade(mc(variants["no_shadows"], 16, seed=73), reference, variants)
    assert "missing_shadows" in result.diagnoses and result.score_if_fixed is None
    assert "score_if_fixed" not in result.to_json()


# --- The noise check says what it measured ----------------------------------------------------------

def test_a_smooth_image_gets_a_number_not_infinity(truth, reference, variants):
    import json

    result = grade(truth, reference, variants)  # smoother than the 256 spp reference
    eq = result.metrics["equivalent_spp"]
    assert result.passed and np.isfinite(eq) and eq == pytest.approx(REF_SPP), why(result)
    noise = next(c for c in result.checks if c.name == "noise")
    assert "∞" not in noise.output and f"at least {REF_SPP}" in noise.output
    assert json.loads(json.dumps(result.to_json()))["metrics"]["equivalent_spp"] == pytest.approx(REF_SPP)


def test_a_noisy_image_is_called_noisy(truth, reference, variants):
    result = grade(mc(cut_after(truth, 0), 1, seed=74), reference, variants)
    noise = next(c for c in result.checks if c.name == "noise")
    assert np.isfinite(result.metrics["equivalent_spp"]) and result.metrics["noise_sigma_relative"] > 0.3
    assert "σ =" in noise.output and "∞" not in noise.output
