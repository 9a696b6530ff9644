"""Images of radiosity solutions: the furnace, the cache, the coloured mesh, the command line,
and the Cornell box against the path tracer."""

import json

import numpy as np
import pytest

from gi_oracle import cli
from gi_oracle.reference import radiosity as R
from gi_oracle.reference import radiosity_view as V

from builders import furnace_box, load, small_cornell

ALBEDO, EMISSION = 0.6, 0.5


@pytest.fixture(scope="module")
def furnace_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("radiosity") / "furnace.json"
    path.write_text(json.dumps(furnace_box(albedo=ALBEDO, emission=EMISSION)))
    return path


def test_furnace_box_sees_emission_over_one_minus_albedo():
    # data/analytic.md: every pixel of a closed box of albedo ρ and radiance Le sees Le/(1 − ρ)
    loaded = load(furnace_box(albedo=ALBEDO, emission=EMISSION))
    expected = EMISSION / (1 - ALBEDO)
    for shading in V.SHADINGS:
        img = V.render_radiosity(loaded, patch_size=0.35, shading=shading, progress=False)
        assert img.shape == (16, 24, 3) and img.dtype == np.float32
        rel = np.abs(img / expected - 1)
        assert rel.mean() < 1e-4 and rel.max() < 1e-3


def test_another_camera_or_size_does_not_solve_again(monkeypatch):
    loaded = load(furnace_box(albedo=0.3, emission=1.0))
    V.render_radiosity(loaded, patch_size=0.5, progress=False)
    calls = []
    monkeypatch.setattr(R, "solve_scene", lambda *a, **k: calls.append(1))
    moved = furnace_box(albedo=0.3, emission=1.0, width=12, height=8)
    moved["camera"]["position"] = [1.0, 0.5, 1.2]
    img = V.render_radiosity(load(moved), patch_size=0.5, progress=False)
    assert not calls and img.shape == (8, 12, 3)
    assert np.allclose(img, 1.0 / 0.7, rtol=1e-4)


def test_back_faces_are_black_and_misses_see_the_background():
    data = furnace_box(albedo=0.5, emission=1.0)
    data["camera"]["position"] = [1.0, 0.5, -2.0]  # outside the box, looking at the back of a wall
    data["camera"]["look_at"] = [1.0, 0.5, 0.0]
    data["camera"]["fov_y_deg"] = 120
    data["background"] = [0.1, 0.2, 0.3]
    img = V.render_radiosity(load(data), patch_size=0.5, progress=False, pixel_grid=1)
    centre = img[8, 12]
    corner = img[0, 0]
    np.testing.assert_allclose(centre, 0.0)
    np.testing.assert_allclose(corner, [0.1, 0.2, 0.3], rtol=1e-6)


def test_solution_mesh_carries_radiosity_and_radiance():
    loaded = load(small_cornell())
    solution = R.solve_scene(loaded, 0.34)
    poly = V.solution_polydata(solution)
    assert poly.n_cells == solution.mesh.num_patches and poly.n_points == solution.mesh.num_vertices
    np.testing.assert_allclose(poly.cell_data["radiance"], solution.radiosity / np.pi, rtol=1e-6)
    np.testing.assert_allclose(poly.point_data["radiosity"], solution.vertex_radiosity, rtol=1e-6)
    # the light is shown as its emission: albedo 0, so B/π = Le
    light = solution.mesh.material == 3
    np.testing.assert_allclose(poly.cell_data["radiance"][light], np.tile([8.0, 7.0, 5.0], (light.sum(), 1)), rtol=1e-6)


def test_gouraud_view_is_smooth_and_agrees_with_flat_on_average():
    loaded = load(small_cornell(width=32, height=32))
    solution = R.solve_scene(loaded, 0.125)
    flat = V.view_solution(solution, shading="flat")
    smooth = V.view_solution(solution, shading="gouraud")
    assert abs(smooth.mean() / flat.mean() - 1) < 0.03
    # Gouraud has no steps between patches: smaller neighbour differences on the back wall
    wall = (slice(6, 20), slice(8, 24))
    step = lambda im: np.abs(np.diff(im[wall].mean(axis=2), axis=1)).mean()
    assert step(smooth) < step(flat)


# --- the command line --------------------------------------------------------------------------

@pytest.mark.parametrize("solver", R.SOLVERS)
def test_cli_each_solver(furnace_file, tmp_path, solver, capsys):
    out, view = tmp_path / "solution.vtp", tmp_path / "view.exr"
    code = cli.main(["radiosity", str(furnace_file), "--patch-size", "0.5", "--solver", solver,
                     "-o", str(out), "--view", str(view), "--no-progress"])
    assert code == 0
    assert "patches" in capsys.readouterr().out
    import pyvista as pv

    from gi_oracle.images import read_image

    mesh = pv.read(str(out))
    np.testing.assert_allclose(mesh.cell_data["radiance"], EMISSION / (1 - ALBEDO), rtol=1e-4)
    np.testing.assert_allclose(read_image(view).rgb, EMISSION / (1 - ALBEDO), rtol=1e-3)


def test_cli_progressive_passes(furnace_file, tmp_path):
    prefix = tmp_path / "pass"
    code = cli.main(["radiosity", str(furnace_file), "--patch-size", "0.5", "--passes-png", str(prefix),
                     "--passes", "3", "--no-progress"])
    assert code == 0
    files = sorted(tmp_path.glob("pass_*.png"))
    assert [f.name for f in files] == ["pass_00.png", "pass_01.png", "pass_02.png", "pass_03.png"]


def test_cli_progressive_passes_as_one_strip(furnace_file, tmp_path):
    """Issue 35: the passes of a progressive solve as one picture, left to right, each the pass's own image."""
    from PIL import Image

    strip, prefix = tmp_path / "strip.png", tmp_path / "pass"
    assert cli.main(["radiosity", str(furnace_file), "--patch-size", "0.5", "--passes-image", str(strip),
                     "--passes-png", str(prefix), "--passes", "3", "--no-progress"]) == 0
    pictures = [np.asarray(Image.open(f).convert("RGB")) for f in sorted(tmp_path.glob("pass_*.png"))]
    whole = np.asarray(Image.open(strip).convert("RGB"))
    h, w = pictures[0].shape[:2]
    from gi_oracle.cli.radiosity import STRIP_GAP

    assert whole.shape == (h, 4 * w + 3 * STRIP_GAP, 3)
    for k, picture in enumerate(pictures):  # the same pictures, in order
        np.testing.assert_array_equal(whole[:, k * (w + STRIP_GAP):k * (w + STRIP_GAP) + w], picture)
    assert cli.main(["radiosity", str(furnace_file), "--passes-image", str(tmp_path / "strip.exr")]) == 2


@pytest.mark.parametrize("args, message", [
    (["no_such_scene"], "no such file"),
    (["{furnace}", "--patch-size", "-1"], "--patch-size"),
    (["{furnace}", "-o", "out.txt"], "format"),
    (["{furnace}", "--view", "/no/such/folder/view.exr"], "does not exist"),
    (["{furnace}", "--width", "10"], "together"),
    (["{furnace}", "--max-shots", "0"], "--max-shots"),
])
def test_cli_unusable_input_exits_2(furnace_file, args, message, capsys):
    args = [a.format(furnace=furnace_file) for a in args]
    assert cli.main(["radiosity", *args]) == 2
    assert message in capsys.readouterr().err


def test_cli_pass_shots_grow_geometrically():
    from gi_oracle.cli.radiosity import pass_shots

    assert pass_shots(4, 1000, 4) == [4, 12, 28, 60]


# --- agreement of two methods: radiosity and the path tracer ---------------------------------------

@pytest.mark.slow
def test_cornell_box_agrees_with_the_path_tracer():
    """The Cornell box (measured spectra, RGB) by radiosity at its default patch size and by `path`:
    8 × 8-pixel blocks agree to 5 % (median), the whole image to 3 %. Figures when written (32 × 32,
    256 spp): median block 0.7 %, mean block 1.2 %, image mean +0.8 %."""
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import load_scene

    loaded = load_scene("cornell_box", width=32, height=32)
    radiosity = render(loaded, "radiosity", progress=False).rgb
    path = render(loaded, "path", spp=256, seed=1, progress=False).rgb
    lum = lambda x: x @ np.array([0.2126, 0.7152, 0.0722])
    blocks = lambda x: lum(x).reshape(4, 8, 4, 8).mean(axis=(1, 3))
    rel = np.abs(blocks(radiosity) / blocks(path) - 1)
    assert np.median(rel) < 0.05
    assert abs(radiosity.mean() / path.mean() - 1) < 0.03


def test_progress_off_a_terminal_is_one_line_per_stage(furnace_file, tmp_path):
    # issue 9.2: `gi-oracle radiosity … 2> log` and `bench radiosity … 2> log` hold no carriage return,
    # and each stage (form factors, visibility, view, vertex gather) writes at most one line
    import subprocess
    import sys

    runs = {"radiosity": ["radiosity", str(furnace_file), "--patch-size", "0.12", "--view", str(tmp_path / "v.exr")],
            "bench": ["bench", "radiosity", "--scene", str(furnace_file), "--patches", "600", "--solvers", "jacobi"]}
    for name, args in runs.items():
        log = tmp_path / f"{name}.log"
        with open(log, "w") as err:
            done = subprocess.run([sys.executable, "-m", "gi_oracle", *args], stderr=err, stdout=subprocess.DEVNULL,
                                  timeout=600)
        assert done.returncode == 0
        text = log.read_text()
        assert "\r" not in text
        stages = [line.split(":")[0] for line in text.splitlines() if line.strip()]
        assert "form factors" in stages
        assert len(stages) == len(set(stages)), text
