"""Radiosity solutions kept on disk: the next process reads a solution back instead of solving,
and a changed option or scene solves again."""

import json

import numpy as np
import pytest

from gi_oracle.reference import radiosity as R
from gi_oracle.reference import radiosity_view as V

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
    monkeypatch.setattr(V, "_SOLUTIONS", type(V._SOLUTIONS)())
    return calls


def new_process():
    """What a new process starts with: nothing solved in memory."""
    V._SOLUTIONS.clear()


def test_the_next_process_reads_the_solution_back_bit_for_bit(solves):
    loaded = load(furnace_box(albedo=0.4, emission=1.0))
    first = V.render_radiosity(loaded, patch_size=0.5, progress=False)
    new_process()
    again = V.render_radiosity(load(furnace_box(albedo=0.4, emission=1.0)), patch_size=0.5, progress=False)
    assert len(solves) == 1
    np.testing.assert_array_equal(again, first)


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
    for path in R.solution_folder().glob("*.npz"):
        path.write_bytes(b"not a solution")
    new_process()
    img = V.render_radiosity(loaded, patch_size=0.5, progress=False)
    assert len(solves) == 2
    np.testing.assert_allclose(img, 1.0 / 0.6, rtol=1e-4)
