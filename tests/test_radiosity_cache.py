"""Radiosity solutions and their views kept on disk: the next process reads a solution (and an
image rendered before) back instead of solving (tracing) again, and a changed option or scene
solves again, a changed camera views again."""

import json

import numpy as np
import pytest

from gi_oracle.reference import radiosity as R
from gi_oracle.reference import radiosity_view as V
from gi_oracle.reference.execution import kept
from gi_oracle.runtime import solutions

from builders import furnace_box, load


@pytest.fixture
def solves(monkeypatch, tmp_path):
    """A fresh cache folder, and the list of solve_scene calls made (each a solve)."""
    monkeypatch.setenv("GI_ORACLE_CACHE", str(tmp_path / "cache"))
    calls = []
    solve = R.solve_scene

    def counted(*args, **kwargs):
        calls.append(1)
        return solve(*args, **kwargs)

    monkeypatch.setattr(R, "solve_scene", counted)
    monkeypatch.setattr(kept, "_SOLUTIONS", type(kept._SOLUTIONS)())
    return calls


@pytest.fixture
def views(monkeypatch):
    """The list of view_solution calls made (each an image traced)."""
    calls = []
    view = V.view_solution

    def counted(*args, **kwargs):
        calls.append(1)
        return view(*args, **kwargs)

    monkeypatch.setattr(V, "view_solution", counted)
    return calls


def new_process():
    """What a new process starts with: nothing solved in memory."""
    kept._SOLUTIONS.clear()


def test_the_next_process_reads_the_image_back_bit_for_bit(solves, views):
    loaded = load(furnace_box(albedo=0.4, emission=1.0))
    first = V.render_radiosity(loaded, patch_size=0.5, progress=False)
    new_process()
    again = V.render_radiosity(load(furnace_box(albedo=0.4, emission=1.0)), patch_size=0.5, progress=False)
    assert len(solves) == 1 and len(views) == 1
    np.testing.assert_array_equal(again, first)


def test_another_camera_views_the_stored_solution(solves, views):
    data = furnace_box(albedo=0.4, emission=1.0)
    first = V.render_radiosity(load(data), patch_size=0.5, progress=False)
    new_process()
    data["camera"]["position"] = [1.2, 0.5, 1.0]
    moved = V.render_radiosity(load(data), patch_size=0.5, progress=False)
    new_process()
    wider = V.render_radiosity(load(data), width=12, height=8, patch_size=0.5, progress=False)
    assert len(solves) == 1 and len(views) == 3
    assert wider.shape == (8, 12, 3) and first.shape == (16, 24, 3)
    np.testing.assert_allclose(moved, 1.0 / 0.6, rtol=1e-4)  # a closed furnace: Le/(1 − ρ) everywhere


def test_a_changed_option_or_scene_solves_again(solves):
    loaded = load(furnace_box(albedo=0.4, emission=1.0))
    V.render_radiosity(loaded, patch_size=0.5, progress=False)
    new_process()
    V.render_radiosity(loaded, patch_size=0.4, progress=False)
    new_process()
    V.render_radiosity(loaded, patch_size=0.5, solver="jacobi", progress=False)
    new_process()
    brighter = V.render_radiosity(load(furnace_box(albedo=0.4, emission=2.0)), patch_size=0.5, progress=False)
    assert len(solves) == 4
    np.testing.assert_allclose(brighter, 2.0 / 0.6, rtol=1e-4)  # data/analytic.md: Le/(1 − ρ)


def test_grading_after_render_solves_once(solves, tmp_path):
    # `render --method radiosity` then `grade --method radiosity`: the grade's reference is a render
    from gi_oracle.benchmarks.references import reference_provider

    scene = tmp_path / "furnace.json"
    scene.write_text(json.dumps(furnace_box(albedo=0.3, emission=1.0)))
    rendered = V.render_radiosity(load(furnace_box(albedo=0.3, emission=1.0)), progress=False)
    new_process()
    reference = reference_provider(scene, "radiosity", cache=tmp_path / "references")
    assert len(solves) == 1
    np.testing.assert_array_equal(reference.rgb, rendered)


def test_a_damaged_file_solves_again(solves):
    loaded = load(furnace_box(albedo=0.4, emission=1.0))
    V.render_radiosity(loaded, patch_size=0.5, progress=False)
    for path in solutions.solution_folder().glob("*.npz"):
        path.write_bytes(b"not a solution")
    new_process()
    img = V.render_radiosity(loaded, patch_size=0.5, progress=False)
    assert len(solves) == 2
    np.testing.assert_allclose(img, 1.0 / 0.6, rtol=1e-4)
