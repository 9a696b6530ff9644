"""Deep Whitted trees: memory follows the rays spawned, max_depth has no cap, −1 is refused by whitted.

A mirror hall (two parallel mirrors facing each other, the camera between them) makes every pixel
a chain of max_depth nodes: 40 levels are 40 nodes per pixel, not the 2^40 − 1 of a complete binary
tree. The oracle's image must match the independent NumPy tracer (tests/independent/whitted_numpy.py),
and its tree must fit in exactly the slots of the rays spawned.
"""

import functools
import json

import jax
import numpy as np
import pytest

from gi_oracle.cli import main
from independent import whitted_numpy
from scene_references import fraction_close

DEPTH = 40
SIZE = (8, 6)


def mirror_hall(max_depth=DEPTH, width=SIZE[0], height=SIZE[1]):
    """Mirrors at z = −1 and z = +1, fronts facing in, a light and the camera between them."""
    return {
        "format": "gi-oracle-scene", "version": 1, "name": "mirror_hall",
        "camera": {"position": [0, 0, 0], "look_at": [0.05, 0.02, 1], "up": [0, 1, 0], "fov_y_deg": 8,
                   "width": width, "height": height},
        "background": [0.2, 0.3, 0.4], "ambient": [0.05, 0.05, 0.05], "max_depth": max_depth,
        "materials": {"mirror": {"ka": 0.5, "kd": [0.05, 0.04, 0.03], "ks": 0.1, "ns": 20,
                                 "kr": [0.95, 0.9, 0.85]}},
        "shapes": [
            {"type": "quad", "material": "mirror",  # z = −1, front towards +z
             "vertices": [[-100, -100, -1], [100, -100, -1], [100, 100, -1], [-100, 100, -1]]},
            {"type": "quad", "material": "mirror",  # z = +1, front towards −z
             "vertices": [[-100, -100, 1], [-100, 100, 1], [100, 100, 1], [100, -100, 1]]},
        ],
        "lights": [{"type": "point", "position": [0.3, 0.2, 0.0], "intensity": [1, 1, 1], "falloff": "none"}],
    }


def write(tmp_path, scene, name="hall.json"):
    path = tmp_path / name
    path.write_text(json.dumps(scene))
    return path


def test_the_hall_is_a_chain_of_max_depth_nodes_per_pixel():
    s = whitted_numpy.load(mirror_hall(max_depth=DEPTH))
    s.pixel(0, 0)
    assert s.events["rays"] == 2 * DEPTH  # one ray and one shadow ray per level, none leaves the hall


def test_a_tree_takes_exactly_the_slots_of_its_spawned_rays():
    from gi_oracle.reference.camera import primary_rays
    from gi_oracle.reference.scene import astype
    from gi_oracle.reference.whitted import trace_tree
    from gi_oracle.scenes import scene_from_dict

    loaded = scene_from_dict(mirror_hall())
    scene = astype(loaded.scene, np.float32)
    w, h = SIZE
    i, j = np.meshgrid(np.arange(w), np.arange(h))
    o, d = primary_rays(scene.camera, i.ravel(), j.ravel(), w, h)
    trace = jax.jit(functools.partial(trace_tree, max_depth=DEPTH), static_argnames=("capacity",))
    tree = trace(scene, o, d, capacity=DEPTH * w * h)
    assert int(tree.count) == DEPTH * w * h and int(tree.depth) == DEPTH and not bool(tree.overflow)
    np.testing.assert_array_equal(np.diff(np.asarray(tree.level_start)), w * h)
    short = trace(scene, o, d, capacity=DEPTH * w * h - 1)  # one slot less: the deepest ray is dropped
    assert bool(short.overflow) and int(short.needed) == DEPTH * w * h


@pytest.mark.parametrize("precision, fraction", [("float32", 0.98), ("float64", 0.999)])
def test_a_40_level_mirror_hall_matches_the_independent_tracer(precision, fraction):
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import scene_from_dict

    img = render(scene_from_dict(mirror_hall()), "whitted", progress=False, precision=precision).rgb
    ref = whitted_numpy.render(mirror_hall())
    assert fraction_close(img, ref) >= fraction, np.abs(img - ref).max()
    # what the 40th level adds is still in the image: against the hall cut at 39 levels
    cut = whitted_numpy.render(mirror_hall(max_depth=DEPTH - 1))
    assert fraction_close(img, cut) < 0.02


def test_tree_json_of_a_deep_chain(tmp_path, capsys):
    path = write(tmp_path, mirror_hall(max_depth=100))  # more than the first capacity of a pixel's tree
    js = tmp_path / "tree.json"
    assert main(["tree", str(path), "--pixel", "3", "2", "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    rays = [n for n in doc["nodes"] if n["kind"] != "shadow"]
    assert [n["level"] for n in rays] == list(range(1, 101))
    assert [n["kind"] for n in rays] == ["primary"] + ["reflected"] * 99
    from gi_oracle.reference.tree import accumulate

    np.testing.assert_allclose(accumulate(doc["nodes"]), doc["value"], rtol=1e-5)
    ref = whitted_numpy.load(mirror_hall(max_depth=100)).pixel(3, 2)
    np.testing.assert_allclose(doc["value"], ref, rtol=1e-3)


# -- max_depth: no cap, −1 for no limit, refused by whitted ---------------------------------------

def test_max_depth_has_no_upper_bound_and_minus_one_means_no_limit():
    from gi_oracle.scenes import SceneError, scene_from_dict

    for depth in (1, 17, 64, 1024):
        assert scene_from_dict(mirror_hall(max_depth=depth)).max_depth == depth
    assert scene_from_dict(mirror_hall(max_depth=-1)).max_depth == -1
    for bad in (0, -2, 2.5, "deep"):
        with pytest.raises(SceneError, match="max_depth"):
            scene_from_dict(mirror_hall(max_depth=bad))


@pytest.mark.parametrize("command", [["render", "--method", "whitted", "-o", "{out}/x.exr"],
                                     ["tree", "--pixel", "1", "1", "--json", "{out}/t.json"]])
def test_whitted_refuses_no_limit_by_name(command, tmp_path, capsys):
    path = write(tmp_path, mirror_hall(max_depth=-1), "unbounded.json")
    argv = [command[0], str(path)] + [a.format(out=tmp_path) for a in command[1:]]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "unbounded.json" in err and "max_depth" in err and "whitted" in err


def test_render_whitted_refuses_no_limit():
    from gi_oracle.reference.whitted import DepthError, render_whitted
    from gi_oracle.scenes import scene_from_dict

    with pytest.raises(DepthError, match="max_depth"):
        render_whitted(scene_from_dict(mirror_hall(max_depth=-1)).scene, width=2, height=2, max_depth=-1)


# -- the node budget: a tile whose trees need more is traced in halves; one pixel's tree is refused

@pytest.mark.slow
def test_a_tile_over_the_node_budget_is_traced_in_halves(monkeypatch):
    from gi_oracle.reference.execution import trees
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import scene_from_dict

    loaded = scene_from_dict(mirror_hall())
    whole = render(loaded, "whitted", progress=False).rgb
    # 48 pixels × 40 levels = 1920 rays: over a budget of 512, so traced as 4 shares of 12 pixels
    monkeypatch.setattr(trees, "NODE_BUDGET", 512)
    monkeypatch.setattr(trees, "MIN_CAPACITY", 64)
    calls = []
    tile = trees._tile
    monkeypatch.setattr(trees, "_tile", lambda s, px, *a: calls.append(len(px)) or tile(s, px, *a))
    halves = render(loaded, "whitted", progress=False).rgb
    np.testing.assert_allclose(halves, whole, rtol=1e-5)  # programs of other shapes: float rounding only
    assert min(calls) == 12 and max(calls) == 48


def test_one_pixel_tree_over_the_node_budget_is_refused(tmp_path, monkeypatch, capsys):
    from gi_oracle.reference import tree

    monkeypatch.setattr(tree, "NODE_BUDGET", 64)
    path = write(tmp_path, mirror_hall(max_depth=100))
    assert main(["tree", str(path), "--pixel", "3", "2", "--json", str(tmp_path / "t.json")]) == 2
    err = capsys.readouterr().err
    assert "max_depth: 100: the ray tree of pixel 3, 2 has more than 64 rays" in err and "Traceback" not in err
