"""Images of two production renderers nobody here wrote, LuxCoreRender 2.11.2 and Blender Cycles
5.0.1, graded as a teacher would (issue 33): their correct renders pass, and each mistake their
students make gets the right verdict and the right name, every one.

The images are shipped (tests/outside/images, 64×64, made by tests/outside/render_outside.py from
the scenes beside it; the README there says how, and which of each engine's conventions were set);
the engines are no dependency of the tests."""

import json
import re
from pathlib import Path

import pytest

from gi_oracle.cli import main

pytestmark = pytest.mark.slow
HERE = Path(__file__).parent / "outside"
BOX, SPHERES = HERE / "cornell_box_64.json", HERE / "cornell_spheres_64.json"

# image: (scene, the diagnoses, what the words must say)
EXPECTED = {
    "lux_correct.exr": (BOX, [], None),
    "lux_correct.png": (BOX, [], None),
    "cycles_correct.exr": (BOX, [], None),
    "cycles_correct.png": (BOX, [], None),
    "lux_spheres_correct.exr": (SPHERES, [], None),
    "lux_default.png": (BOX, ["tone_mapped"], r"automatic exposure .* then a gamma of 1/2\.2"),
    "lux_reinhard02.png": (BOX, ["tone_mapped"], r"Reinhard's global operator on luminance"),
    "cycles_filmic.png": (BOX, ["tone_mapped"], r"write linear radiance, not a display-referred picture"),
    "cycles_agx.png": (BOX, ["tone_mapped"], r"write linear radiance, not a display-referred picture"),
    "cycles_fov45.exr": (BOX, ["wrong_camera"], r"wider field of view, about 4[4-6]\.[0-9]° where the scene's camera "
                                                r"has 39\.3°"),
    "cycles_red_wall.exr": (BOX, ["wrong_material"], r"red \(left_wall\) is 1\.[6-9][0-9]? of the reference"),
    "lux_red_mild.exr": (BOX, ["wrong_material"], r"red \(left_wall\) is 0\.(7[5-9]|8[0-5]) of the reference in R"),
    "lux_gamma22.exr": (BOX, ["gamma_encoded"], r"gamma 2\.2-encoded instead of linear"),
    # LuxCore's own 4096-entry gamma table rounds its input down: dark values half a step low (the
    # trial's spurious wrong_material on the red wall's blue)
    "lux_gamma22_table.exr": (BOX, ["gamma_encoded"], r"gamma 2\.2-encoded instead of linear"),
    "lux_point_light_4pi.exr": (SPHERES, ["wrong_light"], r"point light 0 at .* is 0\.0[7-9][0-9]* times its "
                                                          r"intensity \(1/\(4π\)"),
}


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("references")


@pytest.mark.parametrize("image", sorted(EXPECTED))
def test_a_production_renderer_s_image_gets_its_verdict_and_its_name(image, cache, tmp_path, capsys):
    scene, diagnoses, words = EXPECTED[image]
    out = tmp_path / "grade.json"
    code = main(["grade", "--image", str(HERE / "images" / image), "--scene", str(scene), "--method", "path",
                 "--no-metrics", "--cache", str(cache), "--json", str(out)])
    result = json.loads(out.read_text())
    told = next(c["output"] for c in result["checks"] if c["name"] == "no_systematic_defect")
    assert result["diagnoses"] == diagnoses, (result["diagnoses"], told)
    assert result["passed"] is (not diagnoses) and code == (0 if not diagnoses else 1)
    if words:
        assert re.search(words, told), told


def test_luxcore_s_film_a_row_low_is_told_which_way_and_why(cache, tmp_path):
    """LuxCore's film without the screen window moved lies a row lower than the contract's camera
    (the first grade of the trial: 30 points lost, and no direction said)."""
    import numpy as np

    from gi_oracle.images import read_image, write_image

    rgb = read_image(HERE / "images" / "lux_correct.exr").rgb
    low = np.concatenate([rgb[:1], rgb[:-1]])  # what the screen window of the contract gives, a row lower
    write_image(tmp_path / "low.exr", low)
    out = tmp_path / "grade.json"
    main(["grade", "--image", str(tmp_path / "low.exr"), "--scene", str(BOX), "--method", "path", "--no-metrics",
          "--cache", str(cache), "--json", str(out)])
    result = json.loads(out.read_text())
    told = next(c["output"] for c in result["checks"] if c["name"] == "no_systematic_defect")
    assert result["diagnoses"] == ["misaligned"] and "shifted 1 px down" in told and "LuxCore's film" in told, told
