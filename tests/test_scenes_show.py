"""gi-oracle scenes show: the values the oracle uses, checked against the published data and the
contract's conventions (issue 21 item 6)."""

import json
import math

import numpy as np
import pytest

from gi_oracle.cli import main


def _show(capsys, *argv):
    assert main(["scenes", "show", *argv]) == 0
    return capsys.readouterr().out


def test_cornell_box_numbers_are_the_published_ones(capsys):
    view = json.loads(_show(capsys, "cornell_box", "--json"))
    cam = view["camera"]
    # scenes/data/cornell_box.md: direction (0, 0, 1), up (0, 1, 0), fov_y = 2·atan(0.0125/0.035)
    assert cam["forward"] == [0.0, 0.0, 1.0] and cam["up"] == [0.0, 1.0, 0.0]
    assert cam["right"] == [-1.0, 0.0, 0.0]  # normalize(f × up): the contract's basis (x runs to −x here)
    assert cam["fov_y_deg"] == pytest.approx(math.degrees(2 * math.atan(0.0125 / 0.035)), abs=1e-9)
    assert cam["fov_x_deg"] == pytest.approx(cam["fov_y_deg"])  # a square film and image
    # the light: a 130 × 105 mm quad whose emission spectrum is 0, 8, 15.6, 18.4 at 400 … 700 nm
    [light] = view["emitters"]
    assert light["material"] == "light" and light["triangles"] == 2
    assert light["area"] == pytest.approx(130.0 * 105.0)
    from gi_oracle.scenes import spectra

    expected = spectra.radiance_to_rgb([400, 500, 600, 700], [0.0, 8.0, 15.6, 18.4])
    np.testing.assert_allclose(light["radiance"], expected, rtol=1e-12)
    assert light["radiance"][0] > light["radiance"][1] > light["radiance"][2] > 0  # a warm light
    red = view["materials"]["red"]
    assert red["whitted/distribution"]["kd"] == red["path/radiosity"]["albedo"]  # albedo only: ka = kd = albedo
    assert red["path/radiosity"]["albedo"][0] > 5 * red["path/radiosity"]["albedo"][1]
    assert view["point_lights"] == [] and view["max_depth"] == 5


def test_basis_follows_the_contract_for_a_tilted_camera(capsys):
    """whitted_1980 looks down: forward = normalize(look_at − position), right = normalize(f × up),
    true up = right × f, computed here from the file's raw numbers."""
    from gi_oracle.scenes import resolve_scene_path

    raw = json.loads(resolve_scene_path("whitted_1980").read_text())
    view = json.loads(_show(capsys, "whitted_1980", "--json"))
    cam = raw["camera"]
    f = np.subtract(cam["look_at"], cam["position"], dtype=float)
    f /= np.linalg.norm(f)
    right = np.cross(f, cam["up"])
    right /= np.linalg.norm(right)
    np.testing.assert_allclose(view["camera"]["forward"], f, atol=1e-15)
    np.testing.assert_allclose(view["camera"]["right"], right, atol=1e-15)
    np.testing.assert_allclose(view["camera"]["up"], np.cross(right, f), atol=1e-15)
    assert view["camera"]["fov_y_deg"] == pytest.approx(cam["fov_y_deg"], abs=1e-12)
    tan_y = math.tan(math.radians(cam["fov_y_deg"]) / 2)
    assert view["camera"]["tan_half_fov"][0] == pytest.approx(cam["width"] / cam["height"] * tan_y, rel=1e-14)
    assert view["max_depth"] == raw["max_depth"]
    [light] = view["point_lights"]
    assert light["position"] == [float(x) for x in raw["lights"][0]["position"]]
    assert view["emitters"] == []
    # ε = 1e-4 × the diagonal of the scene's bounding box (docs/conventions.md §Epsilon): positive, and what the loader made
    from gi_oracle.scenes import load_scene

    assert view["epsilon"] == float(load_scene("whitted_1980").scene.epsilon) > 0


def test_width_and_height_change_the_horizontal_field_of_view(capsys):
    square = json.loads(_show(capsys, "whitted_1980", "--json", "--width", "100", "--height", "100"))
    wide = json.loads(_show(capsys, "whitted_1980", "--json", "--width", "200", "--height", "100"))
    assert square["camera"]["fov_x_deg"] == pytest.approx(square["camera"]["fov_y_deg"])
    assert wide["camera"]["tan_half_fov"][0] == pytest.approx(2 * wide["camera"]["tan_half_fov"][1])
    assert (wide["width"], wide["height"]) == (200, 100)


def test_text_view_names_the_numbers(capsys):
    text = _show(capsys, "cornell_box")
    assert "forward         (0, 0, 1)" in text and "right           (-1, 0, 0)" in text
    assert "fov             x 39.3076°, y 39.3076°" in text
    assert "light: radiance (" in text and "2 triangles, area 13650" in text
    assert "-0," not in text and "-0)" not in text  # no negative zeros to copy
    assert main(["scenes"]) == 0 and "cornell_box" in capsys.readouterr().out  # the list still lists


def test_unknown_scene_is_exit_2(capsys):
    assert main(["scenes", "show", "no_such_scene"]) == 2
    assert "no such file" in capsys.readouterr().err
