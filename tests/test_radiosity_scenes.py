"""Small scenes for the radiosity tests (scene-file dicts, contract §2, read by the loader), and checks
that they are what the tests take them for: every surface facing the inside."""

import numpy as np

from gi_oracle.scenes import scene_from_dict


def box_quads(size):
    """The six faces of an axis-aligned box [0, X]×[0, Y]×[0, Z], CCW seen from inside (normals inward)."""
    X, Y, Z = size
    return [
        [[0, 0, 0], [0, 0, Z], [X, 0, Z], [X, 0, 0]],  # floor, normal +y
        [[0, Y, 0], [X, Y, 0], [X, Y, Z], [0, Y, Z]],  # ceiling, normal −y
        [[0, 0, 0], [0, Y, 0], [0, Y, Z], [0, 0, Z]],  # x = 0, normal +x
        [[X, 0, 0], [X, 0, Z], [X, Y, Z], [X, Y, 0]],  # x = X, normal −x
        [[0, 0, 0], [X, 0, 0], [X, Y, 0], [0, Y, 0]],  # z = 0, normal +z
        [[0, 0, Z], [0, Y, Z], [X, Y, Z], [X, 0, Z]],  # z = Z, normal −z
    ]


def furnace_box(size=(2.0, 1.0, 1.5), albedo=0.7, emission=0.4, width=24, height=16):
    """A closed box whose every wall has the same albedo and emission; the camera inside."""
    X, Y, Z = size
    return {
        "format": "gi-oracle-scene", "version": 1, "name": "furnace_box",
        "camera": {"position": [0.3 * X, 0.55 * Y, 0.15 * Z], "look_at": [0.6 * X, 0.4 * Y, Z], "up": [0, 1, 0],
                   "fov_y_deg": 90, "width": width, "height": height},
        "materials": {"wall": {"albedo": albedo, "emission": emission}},
        "shapes": [{"type": "quad", "vertices": q, "material": "wall"} for q in box_quads(size)],
    }


def small_cornell(width=16, height=16, point_light=False):
    """A 1 m Cornell-like box in RGB: white, red and green walls, a block on the floor, a ceiling light."""
    quads = box_quads((1.0, 1.0, 1.0))
    mats = ["white", "white", "red", "green", "white", "white"]
    shapes = [{"type": "quad", "vertices": q, "material": m} for q, m in zip(quads, mats)]
    # a block 0.3 × 0.4 × 0.3 standing on the floor, faces outward (CCW seen from outside)
    x0, x1, z0, z1, h = 0.2, 0.5, 0.4, 0.7, 0.4
    block = [
        [[x0, h, z0], [x0, h, z1], [x1, h, z1], [x1, h, z0]],  # top, normal +y
        [[x0, 0, z0], [x0, h, z0], [x1, h, z0], [x1, 0, z0]],  # z = z0, normal −z
        [[x0, 0, z1], [x1, 0, z1], [x1, h, z1], [x0, h, z1]],  # z = z1, normal +z
        [[x0, 0, z0], [x0, 0, z1], [x0, h, z1], [x0, h, z0]],  # x = x0, normal −x
        [[x1, 0, z0], [x1, h, z0], [x1, h, z1], [x1, 0, z1]],  # x = x1, normal +x
    ]
    shapes += [{"type": "quad", "vertices": q, "material": "white"} for q in block]
    y = 0.999
    shapes.append({"type": "quad", "material": "light",
                   "vertices": [[0.4, y, 0.4], [0.6, y, 0.4], [0.6, y, 0.6], [0.4, y, 0.6]]})  # faces down
    data = {
        "format": "gi-oracle-scene", "version": 1, "name": "small_cornell",
        "camera": {"position": [0.5, 0.5, 0.02], "look_at": [0.5, 0.5, 1.0], "up": [0, 1, 0],
                   "fov_y_deg": 80, "width": width, "height": height},  # inside: the box is closed
        "materials": {"white": {"albedo": [0.75, 0.75, 0.75]}, "red": {"albedo": [0.65, 0.06, 0.05]},
                      "green": {"albedo": [0.12, 0.45, 0.1]}, "light": {"emission": [8.0, 7.0, 5.0]}},
        "shapes": shapes,
    }
    if point_light:
        data["lights"] = [{"type": "point", "position": [0.5, 0.9, 0.5], "intensity": [1.0, 1.0, 1.0]}]
    return data


def load(data, **kw):
    return scene_from_dict(data, None, **kw)


def solid_angle_of_centred_rectangle(a, b, h):
    """Solid angle of an a × b rectangle seen from a point at height h above its centre."""
    return 4.0 * np.arcsin(a * b / np.sqrt((a * a + 4 * h * h) * (b * b + 4 * h * h)))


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
