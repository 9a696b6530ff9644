"""Small scenes for the radiosity tests (scene-file dicts, docs/scene_format.md, read by the loader), and checks
that they are what the tests take them for: every surface facing the inside."""

import numpy as np

from builders import box_quads, furnace_box, load, small_cornell, solid_angle_of_centred_rectangle  # noqa: F401


def _normal(v):
    v = np.asarray(v, float)
    n = np.cross(v[1] - v[0], v[2] - v[0])
    return n / np.linalg.norm(n)


def test_box_walls_face_inwards():
    for q in box_quads((2.0, 1.0, 1.5)):
        centre = np.mean(q, axis=0)
        assert np.dot(_normal(q), np.array([1.0, 0.5, 0.75]) - centre) > 0


def test_small_cornell_block_faces_outwards_and_light_down():
    loaded = load(small_cornell())
    block = loaded.polygons[6:11]
    block_centre = np.array([0.35, 0.2, 0.55])
    for p in block:
        assert np.dot(_normal(p.vertices), np.mean(p.vertices, axis=0) - block_centre) > 0
    assert _normal(loaded.polygons[11].vertices)[1] == -1.0
