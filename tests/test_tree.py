"""gi-oracle tree: one pixel's ray tree, as JSON (docs/command_line.md §tree), VTK and a PNG drawn with pyvista.

The tree's post-order sum value(node) = local + Σ_children weight ⊙ value(child) must equal its
"value", and that must be the pixel `render` gives (the same float32, to 1e-6 relative), on
pixels chosen for what their trees hold: blocked shadow rays, chains of reflections, refraction
with total internal reflection.
"""

import argparse
import json
import sys

import numpy as np
import pytest

from gi_oracle.cli import errors, tree as cmd_tree, tree_view
from scene_references import SIZE, oracle_render

# pixels at SIZE (64×48) chosen with the independent tracer for the trees they hold
PIXELS = {
    "shadows": [(24, 24), (51, 27), (0, 0)],  # two blocked shadow rays; one; the background
    "reflection": [(36, 18), (54, 33), (5, 40)],  # mirror sphere ↔ mirror wall; a blocked shadow
    "refraction": [(24, 24), (51, 24)],  # total internal reflection in the prism; a deep glass tree
}
RTOL = 1e-6


@pytest.fixture(scope="module")
def loaded_scenes():
    from gi_oracle.scenes import load_scene

    return {name: load_scene(name, *SIZE) for name in PIXELS}


def tree(argv):
    """`gi-oracle tree ARGV` through cmd_tree alone (the other commands' modules are not loaded)."""
    parser = argparse.ArgumentParser(prog="gi-oracle tree")
    cmd_tree.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cmd_tree.run(args)
    except Exception as e:
        code = errors.exit_code(e)
        if code is None:
            raise
        print(f"gi-oracle tree: {e}", file=sys.stderr)
        return code


def _close(a, b, rtol=RTOL):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.all(np.abs(a - b) <= rtol * np.maximum(np.abs(b), 1e-30))


# -- fast: the accumulation, the command line's refusals ------------------------------------------

def test_accumulate_is_post_order():
    nodes = [
        {"id": 0, "parent": None, "kind": "primary", "local": [1, 1, 1], "weight": [1, 1, 1]},
        {"id": 1, "parent": 0, "kind": "shadow", "local": [0, 0, 0], "weight": [0, 0, 0]},
        {"id": 2, "parent": 0, "kind": "reflected", "local": [2, 0, 0], "weight": [0.5, 0.5, 0.5]},
        {"id": 3, "parent": 2, "kind": "transmitted", "local": [0, 4, 0], "weight": [0.25, 0.25, 0.25]},
        {"id": 4, "parent": 0, "kind": "transmitted", "local": [0, 0, 8], "weight": [0.1, 0.2, 0.3]},
    ]
    # 1 + 0.5·(2,0,0 + 0.25·(0,4,0)) + (0.1,0.2,0.3)·(0,0,8)
    np.testing.assert_allclose(tree_view.accumulate(nodes), [2.0, 1.5, 3.4])


@pytest.mark.parametrize("argv, message", [
    (["shadows", "--pixel", "200", "10"], "lies outside the 200×150 image"),
    (["shadows", "--pixel", "-1", "10"], "lies outside"),
    (["shadows", "--pixel", "3", "150"], "lies outside"),
    (["no_such_scene", "--pixel", "1", "1"], "no_such_scene"),
    (["shadows", "--pixel", "1", "1", "-o", "tree.jpg"], "must end in .png"),
    (["shadows", "--pixel", "1", "1", "--vtk", "tree.vtp"], "must end in .vtm"),
    (["shadows", "--pixel", "1", "1", "--json", "/no/such/folder/t.json"], "does not exist"),
    (["shadows", "--pixel", "1", "1", "--width", "10"], "--width and --height together"),
])
def test_unusable_input_is_exit_2_with_a_message(argv, message, capsys):
    assert tree(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_gi_oracle_tree_command(capsys):
    from gi_oracle.cli import main

    assert main(["tree", "shadows", "--pixel", "200", "0"]) == 2
    assert "gi-oracle tree: --pixel 200 0 lies outside" in capsys.readouterr().err


# -- slow: traced trees ---------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("name, pixel", [(n, p) for n, ps in PIXELS.items() for p in ps])
def test_tree_sums_to_the_rendered_pixel(name, pixel, loaded_scenes):
    loaded = loaded_scenes[name]
    i, j = pixel
    doc = tree_view.pixel_tree(loaded, i, j)
    json.loads(json.dumps(doc))  # plain JSON values only
    assert doc["pixel"] == [i, j]
    assert _close(doc["value"], oracle_render(name)[j, i]), (doc["value"], oracle_render(name)[j, i])
    assert _close(tree_view.accumulate(doc["nodes"]), doc["value"])

    nodes = doc["nodes"]
    assert [n["id"] for n in nodes] == list(range(len(nodes)))
    assert nodes[0]["kind"] == "primary" and nodes[0]["parent"] is None and nodes[0]["level"] == 1
    for n in nodes:
        assert {"id", "parent", "kind", "level", "origin", "direction", "hit", "local", "weight",
                "blocked"} <= set(n)
        assert n["kind"] in ("primary", "reflected", "transmitted", "shadow")
        assert isinstance(n["blocked"], bool)
        assert abs(np.linalg.norm(n["direction"]) - 1) < 1e-5
        if n["parent"] is None:
            continue
        parent = nodes[n["parent"]]
        assert parent["id"] < n["id"] and parent["kind"] != "shadow" and parent["hit"] is not None
        if n["kind"] == "shadow":
            assert n["local"] == [0, 0, 0] and n["weight"] == [0, 0, 0] and n["level"] == parent["level"]
            assert (n["hit"] is not None) <= n["blocked"]
            # the light's share of the parent's local colour is there only when it is not blocked
            assert not n["blocked"] or not np.any(n["contribution"])
        else:
            assert n["level"] == parent["level"] + 1 <= loaded.max_depth and not n["blocked"]
            # contribution = Π weights from the root ⊙ local
            assert _close(n["contribution"], np.multiply(n["throughput"], n["local"]), 1e-5)
    for k, n in enumerate(nodes):  # at most one reflected and one transmitted child each
        kids = [c["kind"] for c in nodes if c["parent"] == k and c["kind"] != "shadow"]
        assert len(kids) == len(set(kids))


@pytest.mark.slow
def test_tree_shows_blocked_shadows_and_total_internal_reflection(loaded_scenes):
    doc = tree_view.pixel_tree(loaded_scenes["shadows"], 24, 24)
    shadows = [n for n in doc["nodes"] if n["kind"] == "shadow"]
    assert len(shadows) == 2 and all(n["blocked"] and n["hit"] is not None for n in shadows)
    for n in shadows:  # the blocker lies on the way to the light
        reach = np.dot(np.subtract(n["hit"], n["origin"]), n["direction"])
        assert 0 < reach < n["distance"]

    loaded = loaded_scenes["refraction"]
    doc = tree_view.pixel_tree(loaded, 24, 24)
    nodes = doc["nodes"]
    # inside the glass a ray meets the surface past the critical angle: a reflected child only
    tir = [n for n in nodes if n.get("material") == "glass" and n["hit"] is not None and n["level"] < loaded.max_depth
           and [c["kind"] for c in nodes if c["parent"] == n["id"] and c["kind"] != "shadow"] == ["reflected"]]
    assert tir, "no total internal reflection in the prism's tree"


@pytest.mark.slow
def test_cli_writes_png_vtk_and_json(tmp_path, capsys):
    import pyvista as pv
    from PIL import Image

    png, vtm, js = tmp_path / "tree.png", tmp_path / "tree.vtm", tmp_path / "tree.json"
    assert tree(["shadows", "--pixel", "24", "24", "--width", str(SIZE[0]), "--height", str(SIZE[1]),
                 "-o", str(png), "--vtk", str(vtm), "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    assert _close(doc["value"], oracle_render("shadows")[24, 24])

    img = np.asarray(Image.open(png).convert("RGB"), np.float64)
    assert img.shape[0] > 200 and img.shape[1] > 200
    for colour in (tree_view.COLOURS["primary"], tree_view.COLOURS[tree_view.BLOCKED]):
        rgb = np.array([int(colour[k:k + 2], 16) for k in (1, 3, 5)])
        assert np.any(np.abs(img - rgb).max(axis=-1) < 40), f"no {colour} ray drawn"

    blocks = pv.read(vtm)
    assert set(blocks.keys()) >= {"scene", "rays", "hits", "lights"}
    rays = blocks["rays"]
    assert rays.n_cells == len(doc["nodes"])
    kinds = [tree_view.KINDS[k] for k in rays.cell_data["kind"]]
    assert kinds == [n["kind"] for n in doc["nodes"]]
    assert {"level", "contribution", "blocked"} <= set(rays.cell_data.keys())
    assert blocks["scene"].n_cells > 0


@pytest.mark.slow
def test_cli_default_is_tree_png(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert tree(["shadows", "--pixel", "0", "0", "--width", str(SIZE[0]), "--height", str(SIZE[1])]) == 0
    assert (tmp_path / "tree.png").stat().st_size > 1000
