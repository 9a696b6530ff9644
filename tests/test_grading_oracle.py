"""Grading against the oracle's own renders of a bundled scene (the JAX renderer; slow on CPU)."""

import numpy as np
import pytest

from gi_oracle.benchmarks import grading
from gi_oracle.images import read_image, write_image
from gi_oracle.reference import render as render_module  # the oracle itself: broken is an error, not a skip

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def oracle(cache):
    ref = grading.reference_provider("shadows", "whitted", cache=cache)
    return ref, grading.scene_variants("shadows", "whitted", cache=cache)


def test_reference_is_cached(oracle, cache, monkeypatch):
    ref, _ = oracle
    assert ref.rgb.shape[2] == 3 and ref.variance is None and ref.spp == 1
    monkeypatch.setattr(render_module, "render", lambda *a, **k: pytest.fail("rendered again"))
    again = grading.reference_provider("shadows", "whitted", cache=cache)
    np.testing.assert_array_equal(again.rgb, ref.rgb)
    assert len(list(cache.glob("shadows-whitted-1spp-0-full-*.npz"))) == 1


def test_oracle_float64_and_png_pass(oracle, tmp_path):
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import load_scene

    ref, variants = oracle
    alt = render(load_scene("shadows"), method="whitted", precision="float64", progress=False).rgb
    assert grading.compare(alt, ref, variants=variants).passed
    write_image(tmp_path / "s.png", alt)
    assert grading.compare(read_image(tmp_path / "s.png"), ref, variants=variants).passed


def test_missing_shadows_found_by_rendering_without_them(oracle):
    ref, variants = oracle
    result = grading.compare(variants("no_shadows"), ref, variants=variants)
    assert not result.passed and "missing_shadows" in result.diagnoses
    assert variants("no_refraction") is None  # the scene has nothing transparent


def test_planted_defects_on_a_real_render(oracle):
    ref, variants = oracle
    x = ref.rgb
    cases = {"vertical_flip": x[::-1], "channel_order_bgr": x[..., ::-1], "exposure_scale": x * 0.8,
             "misaligned": np.roll(x, 1, axis=1)}
    for defect, img in cases.items():
        result = grading.compare(img, ref, variants=variants, options=grading.GradeOptions(metrics=False))
        assert not result.passed and defect in result.diagnoses, (defect, result.diagnoses)


def test_cornell_box_by_whitted_is_refused_and_by_path_graded():
    """Whitted's method shades by point lights only; the Cornell box has none, so its reference is
    the emitter on black (99 %): refused, naming the methods that light it."""
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import load_scene

    small = load_scene("cornell_box", width=24, height=24)
    black = render(small, method="whitted", progress=False)
    with pytest.raises(grading.GradingError, match="--method path, radiosity or distribution"):
        grading.require_information(grading.Reference(np.asarray(black.rgb), None, 1, "whitted", "cornell_box"),
                                    "cornell_box")
    lit = render(small, method="path", spp=4, progress=False)
    grading.require_information(grading.Reference(np.asarray(lit.rgb), None, 4, "path", "cornell_box"), "cornell_box")


def test_the_oracles_render_scaled_up_is_low_resolution(oracle):
    """Issue 31 item 8 on the oracle's own image (deterministic, point-sampled): half and a quarter
    of its size, scaled up by bilinear or nearest-neighbour resampling."""
    from PIL import Image as PILImage

    ref, variants = oracle
    h, w = ref.rgb.shape[:2]

    def down_up(k, how):
        return np.stack([np.asarray(PILImage.fromarray(np.ascontiguousarray(ref.rgb[..., c], np.float32), "F")
                                    .resize((w // k, h // k), how).resize((w, h), how)) for c in range(3)], -1)

    for k in (2, 4):
        for how in (PILImage.BILINEAR, PILImage.BOX):
            result = grading.compare(down_up(k, how), ref, variants=variants,
                                     options=grading.GradeOptions(metrics=False))
            assert not result.passed and "low_resolution" in result.diagnoses, (k, how, result.diagnoses)
            assert result.score <= {2: 30, 4: 16}[k], (k, how, result.score)


def test_flat_colours_of_the_oracles_materials_score_0(oracle):
    """Issue 31 item 9: one colour per material (its mean in the oracle's image), by the oracle's
    material-index buffer."""
    ref, variants = oracle
    ids = np.asarray(variants("material_ids"))[..., 0].astype(int)
    flat = np.zeros_like(ref.rgb)
    for m in np.unique(ids):
        flat[ids == m] = ref.rgb[ids == m].mean(axis=0)
    result = grading.compare(flat, ref, variants=variants, options=grading.GradeOptions(metrics=False))
    assert result.score == 0 and result.diagnoses == ["not_shaded"] and result.score_if_fixed is None
