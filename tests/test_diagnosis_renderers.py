"""What real renderers do wrong, named (issue 33): their view transforms (`tone_mapped`), a field of
view read otherwise (`wrong_camera`), a point light at 1/(4π) of its intensity (`wrong_light`), a
wall's albedo far off (`wrong_material`), a gamma-2.2 file (`gamma_encoded` alone).

Each image is the oracle's own render of a bundled scene, or of the scene with the renderer's
mistake made in its file, then written as that renderer writes it (tests/view_transforms.py)."""

import copy
import json
import math
import re

import numpy as np
import pytest
from PIL import Image as PILImage

from gi_oracle.benchmarks import grading
from gi_oracle.images import write_image
from gi_oracle.reference.render import render
from gi_oracle.scenes import load_scene, resolve_scene_path
from view_transforms import OPERATORS

pytestmark = pytest.mark.slow
FAST = grading.GradeOptions(metrics=False)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("references")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("scenes")


def scene_file(folder, name, change, base="shadows"):
    data = json.loads(resolve_scene_path(base).read_text())
    data = copy.deepcopy(data)
    change(data)
    path = folder / f"{name}.json"
    path.write_text(json.dumps(data))
    return path


def rendered(path, method="whitted", **kw):
    return np.asarray(render(load_scene(path), method=method, progress=False, **kw).rgb, np.float64)


def png(path, display_values):
    PILImage.fromarray(np.round(np.clip(display_values, 0, 1) * 255).astype(np.uint8)).save(path)
    return path


def grade(image, scene, cache, method="whitted"):
    result = grading.grade(image, scene=scene, method=method, cache=cache, options=FAST)
    words = next(c.output for c in result.checks if c.name == "no_systematic_defect")
    return result, words


@pytest.fixture(scope="module")
def shadows(cache):
    return rendered(resolve_scene_path("shadows"))


# --- tone_mapped: four operators of real renderers, and ACES ---------------------------------------

@pytest.mark.parametrize("operator", sorted(OPERATORS))
def test_a_renderer_s_view_transform_is_tone_mapped_and_nothing_else(shadows, cache, tmp_path, operator):
    result, words = grade(png(tmp_path / f"{operator}.png", OPERATORS[operator](shadows)), "shadows", cache)
    assert not result.passed and result.diagnoses == ["tone_mapped"], (result.diagnoses, words)
    assert "write linear radiance" in words
    expected = {"luxcore_default": "automatic exposure", "luxcore_reinhard02": "Reinhard"}.get(operator)
    if expected:
        assert expected in words, words


def test_the_luxcore_default_pipeline_names_its_exposure_and_gamma(shadows, cache, tmp_path):
    _, words = grade(png(tmp_path / "lux.png", OPERATORS["luxcore_default"](shadows)), "shadows", cache)
    y = float((shadows @ [0.2126, 0.7152, 0.0722]).mean())
    factor = float(re.search(r"radiance times ([0-9.]+)", words).group(1))
    assert factor == pytest.approx(1.25 / y * (118 / 255) ** 2.2, rel=0.03)
    assert "gamma of 1/2.2" in words


def test_a_plain_exposure_and_a_plain_gamma_keep_their_names(shadows, cache, tmp_path):
    write_image(tmp_path / "dim.exr", (shadows * 0.6).astype(np.float32))
    dim, _ = grade(tmp_path / "dim.exr", "shadows", cache)
    assert dim.diagnoses == ["exposure_scale"] and dim.score_if_fixed == 100
    write_image(tmp_path / "g.exr", (np.clip(shadows, 0, 1) ** (1 / 2.2)).astype(np.float32))
    gamma, words = grade(tmp_path / "g.exr", "shadows", cache)
    assert gamma.diagnoses == ["gamma_encoded"] and "gamma 2.2" in words


# --- gamma 2.2 where the sRGB curve was due: one name ----------------------------------------------

@pytest.fixture(scope="module")
def small_box(folder):
    def small(d):
        d["camera"]["width"] = d["camera"]["height"] = 64
    return scene_file(folder, "box64", small, base="cornell_box")


@pytest.fixture(scope="module")
def box(small_box):
    return rendered(small_box, method="path", spp=256, seed=5)


def test_a_gamma_2_2_png_is_gamma_encoded_alone(box, small_box, cache, tmp_path):
    result, words = grade(png(tmp_path / "g22.png", np.clip(box, 0, 1) ** (1 / 2.2)), small_box, cache, "path")
    assert not result.passed and result.diagnoses == ["gamma_encoded"], (result.diagnoses, words)
    assert "gamma 2.2-encoded instead of the sRGB curve" in words and result.score_if_fixed == 100


# --- wrong_material: a wall far off, and a mild one ------------------------------------------------

@pytest.mark.parametrize("albedo, worst", [([0.8, 0.1, 0.1], None), ("mild", "R")])
def test_a_wall_s_albedo_is_wrong_material_named(folder, small_box, cache, tmp_path, albedo, worst):
    reference_albedo = np.asarray(load_scene(small_box).scene.materials.albedo)[1]  # red
    value = list(0.8 * reference_albedo) if albedo == "mild" else albedo

    def wall(d):
        d["camera"]["width"] = d["camera"]["height"] = 64
        d["materials"]["red"]["albedo"] = value
    img = rendered(scene_file(folder, f"red_{albedo}", wall, base="cornell_box"), method="path", spp=256, seed=6)
    write_image(tmp_path / "red.exr", img.astype(np.float32))
    result, words = grade(tmp_path / "red.exr", small_box, cache, "path")
    assert not result.passed and result.diagnoses == ["wrong_material"], (result.diagnoses, words)
    assert words.startswith("A systematic defect explains the error: red (left_wall) is"), words
    ratios = [float(v) for v in re.search(r"R, G, B: ([0-9.]+), ([0-9.]+), ([0-9.]+)\)", words).groups()]
    if albedo == "mild":
        assert all(abs(r - 0.8) < 0.04 for r in ratios), ratios
    else:  # about the albedos' ratio (1.6, 2.0, 2.0), more where the wall's light comes back to it
        assert all(1.5 < r < 2.4 for r in ratios), ratios


# --- wrong_camera: the field of view ---------------------------------------------------------------

@pytest.mark.parametrize("fov", [52.0, 39.0])
def test_another_field_of_view_is_wrong_camera_with_its_angle(folder, cache, tmp_path, fov):
    def camera(d):
        d["camera"]["fov_y_deg"] = fov
    write_image(tmp_path / "fov.exr", rendered(scene_file(folder, f"fov{fov:g}", camera)).astype(np.float32))
    result, words = grade(tmp_path / "fov.exr", "shadows", cache)
    assert not result.passed and result.diagnoses == ["wrong_camera"], (result.diagnoses, words)
    fitted = float(re.search(r"about ([0-9.]+)° where the scene's camera has 45.0°", words).group(1))
    assert fitted == pytest.approx(fov, abs=0.5)
    assert ("wider" if fov > 45 else "narrower") in words and result.score_if_fixed is None


# --- wrong_light: a point light at 1/(4π), in a scene with two ------------------------------------

@pytest.mark.parametrize("which, fmt", [(0, "exr"), (1, "png")])
def test_a_point_light_at_a_4_pi_th_is_wrong_light_named(folder, cache, tmp_path, which, fmt):
    def light(d):
        d["lights"][which]["intensity"] = [v / (4 * math.pi) for v in d["lights"][which]["intensity"]]
    img = rendered(scene_file(folder, f"light{which}", light))
    write_image(tmp_path / f"light.{fmt}", img.astype(np.float32))
    result, words = grade(tmp_path / f"light.{fmt}", "shadows", cache)
    assert not result.passed and result.diagnoses == ["wrong_light"], (result.diagnoses, words)
    position = ["(2, 6, -2)", "(-4, 3, -1)"][which]
    assert f"point light {which} at {position} is 0.0" in words and "1/(4π)" in words, words


def test_one_light_scenes_look_for_no_light(cache):
    variants = grading.scene_variants("cornell_box", "path", cache=cache)
    assert variants("light_names") is None and variants("only_light_0") is None


# --- the correct render still passes, with every new hypothesis there ------------------------------

def test_the_correct_renders_pass(shadows, box, small_box, cache, tmp_path):
    for name, img, scene, method in (("s", shadows, "shadows", "whitted"), ("b", box, small_box, "path")):
        for fmt in ("exr", "png"):
            write_image(tmp_path / f"{name}.{fmt}", img.astype(np.float32))
            result, words = grade(tmp_path / f"{name}.{fmt}", scene, cache, method)
            assert result.passed and result.diagnoses == [], (name, fmt, result.diagnoses, words)


def test_a_flipped_render_is_a_flip_and_no_smaller_render(folder, cache, tmp_path):
    """The replication test looked at the flipped pixels beside the reference's edges, where a flipped
    picture has flat regions: every flip of a 64×48 Whitted render was also `low_resolution`."""
    def small(d):
        d["camera"]["width"], d["camera"]["height"] = 64, 48
    scene = scene_file(folder, "shadows64", small)
    img = rendered(scene)
    for name, flipped in (("v", img[::-1]), ("h", img[:, ::-1])):
        write_image(tmp_path / f"{name}.exr", flipped.astype(np.float32))
        result, words = grade(tmp_path / f"{name}.exr", scene, cache)
        assert result.diagnoses == [{"v": "vertical_flip", "h": "horizontal_flip"}[name]], (result.diagnoses, words)


def test_undoing_an_exact_srgb_encoding_is_worth_100_and_a_clipped_one_says_why_not(box, small_box, cache, tmp_path):
    """Issue 33: score_if_fixed exact for an invertible fix. The sRGB curve continued above 1 is
    undone exactly; encoded after clipping at 1, the light's radiance is lost, and the line says so."""
    encoded = np.where(box <= 0.0031308, 12.92 * box, 1.055 * np.maximum(box, 0) ** (1 / 2.4) - 0.055)
    write_image(tmp_path / "ext.exr", encoded.astype(np.float32))
    exact, _ = grade(tmp_path / "ext.exr", small_box, cache, "path")
    assert exact.diagnoses == ["gamma_encoded"] and exact.score_if_fixed == 100
    assert exact.explain()[-1] == "score_if_fixed: fix gamma_encoded and you get 100/100."
    write_image(tmp_path / "clip.exr", np.minimum(encoded, 1.0).astype(np.float32))
    clipped, _ = grade(tmp_path / "clip.exr", small_box, cache, "path")
    assert clipped.diagnoses == ["gamma_encoded"] and clipped.score_if_fixed < 100
    assert "stay clipped after the fix: write the radiance unclipped" in clipped.explain()[-1]
