"""Random scene files (docs/scene_format.md) for cross-checking the oracle against the independent tracer.

Every scene from `random_scene` has the same counts (materials, triangles, spheres, lights,
emitter triangles, max_depth), so the oracle compiles once for all of them; what varies is
every number: positions, sizes, orientations, colours, coefficients, indices of refraction,
light intensities, and the camera (position, look_at or direction, fov_y_deg or focal_length +
film_size). A closed glass box (outward-wound quads) makes total internal reflection common.
"""

import numpy as np

MAX_DEPTH = 5


def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else q * [1, 1, -1]  # a rotation, not a reflection


def _rgb(rng, lo=0.0, hi=1.0):
    return [float(x) for x in rng.uniform(lo, hi, 3)]


def _quad(centre, u, v):
    """Vertices counter-clockwise around u × v (the front side)."""
    c = np.asarray(centre)
    return [list(map(float, c + a * u + b * v)) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]


def glass_box(centre, half, rotation):
    """Six quads of a closed box, each wound counter-clockwise around its outward normal."""
    faces = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = sign * rotation[:, axis]
            u = rotation[:, (axis + 1) % 3] * half[(axis + 1) % 3]
            v = rotation[:, (axis + 2) % 3] * half[(axis + 2) % 3]
            if sign < 0:
                u = -u  # keeps u × v along the outward normal
            faces.append(_quad(np.asarray(centre) + n * half[axis], u, v))
    return faces


def random_scene(seed, width=40, height=30):
    """A scene dict; the same seed gives the same scene."""
    rng = np.random.default_rng(seed)
    materials = {
        "phong": {"ka": _rgb(rng, 0, 0.4), "kd": _rgb(rng, 0.1, 0.9), "ks": float(rng.uniform(0, 0.6)),
                  "ns": float(rng.uniform(2, 80))},
        "matte": {"albedo": _rgb(rng, 0.1, 0.9)},  # whitted reads ka = kd = albedo
        "mirror": {"ka": float(rng.uniform(0, 0.1)), "kd": _rgb(rng, 0, 0.2), "kr": _rgb(rng, 0.5, 0.95)},
        "glass": {"ks": float(rng.uniform(0, 0.5)), "ns": float(rng.uniform(20, 150)),
                  "kr": float(rng.uniform(0.02, 0.2)), "kt": _rgb(rng, 0.6, 0.95),
                  "ior": float(rng.uniform(1.3, 2.0))},
        "crystal": {"kd": _rgb(rng, 0, 0.1), "kr": float(rng.uniform(0, 0.1)), "kt": float(rng.uniform(0.7, 0.95)),
                    "ior": float(rng.uniform(1.2, 1.8))},
        "lamp": {"emission": _rgb(rng, 0.5, 3.0), "albedo": 0.0},
    }
    names = list(materials)
    pick = lambda: str(names[rng.integers(0, len(names) - 1)])  # any but the lamp
    scale = float(rng.uniform(0.5, 20.0))  # units are free; epsilons follow the scene's extent

    def p(*xyz):
        return [float(scale * c) for c in xyz]

    shapes = [{"type": "quad", "vertices": [p(-5, 0, -5), p(-5, 0, 5), p(5, 0, 5), p(5, 0, -5)],
               "material": str(rng.choice(["phong", "matte", "mirror"]))}]
    box_c = rng.uniform([-1.5, 0.6, -1.5], [1.5, 1.5, 1.5])
    for face in glass_box(scale * box_c, scale * rng.uniform(0.3, 0.8, 3), _rotation(rng)):
        shapes.append({"type": "quad", "vertices": face, "material": "glass"})
    for _ in range(3):
        shapes.append({"type": "sphere", "center": p(*rng.uniform([-3, 0.3, -3], [3, 2.5, 3])),
                       "radius": float(scale * rng.uniform(0.2, 1.0)), "material": pick()})
    for _ in range(2):
        v = rng.uniform([-4, 0, -4], [4, 3, 4]) + rng.normal(scale=1.2, size=(3, 3))
        shapes.append({"type": "triangle", "vertices": [p(*x) for x in v], "material": pick()})
    for _ in range(2):
        rot = _rotation(rng)
        c = rng.uniform([-3, 0.5, -3], [3, 3, 3])
        shapes.append({"type": "quad", "vertices": _quad(scale * c, scale * rng.uniform(0.3, 1.2) * rot[:, 0],
                                                          scale * rng.uniform(0.3, 1.2) * rot[:, 1]),
                       "material": pick()})
    rot = _rotation(rng)
    shapes.append({"type": "quad", "vertices": _quad(scale * rng.uniform([-3, 2, -3], [3, 4, 3]),
                                                      scale * 0.6 * rot[:, 0], scale * 0.6 * rot[:, 1]),
                   "material": "lamp"})

    lights = [
        {"type": "point", "position": p(*rng.uniform([-4, 3, -4], [4, 7, 4])),
         "intensity": [float(x) * scale ** 2 for x in rng.uniform(10, 40, 3)], "falloff": "inverse_square"},
        {"type": "point", "position": p(*rng.uniform([-4, 1, -4], [4, 6, 4])),
         "intensity": _rgb(rng, 0.2, 0.8), "falloff": "none"},
    ]

    theta = rng.uniform(0, 2 * np.pi)
    eye = np.array([np.cos(theta), 0, np.sin(theta)]) * rng.uniform(6, 10) + [0, rng.uniform(1, 6), 0]
    target = rng.uniform([-1, 0, -1], [1, 1.5, 1])
    camera = {"position": p(*eye), "up": [float(x) for x in [0, 1, 0] + rng.normal(scale=0.2, size=3)],
              "width": width, "height": height}
    if rng.random() < 0.5:
        camera["look_at"] = p(*target)
    else:
        camera["direction"] = [float(x) for x in rng.uniform(0.5, 3.0) * (target - eye)]
    if rng.random() < 0.5:
        camera["fov_y_deg"] = float(rng.uniform(30, 70))
    else:
        camera["focal_length"] = float(rng.uniform(20, 50))
        camera["film_size"] = ([float(rng.uniform(20, 40)), float(rng.uniform(15, 30))] if rng.random() < 0.5
                               else float(rng.uniform(15, 36)))
    return {"format": "gi-oracle-scene", "version": 1, "name": f"random_{seed}", "camera": camera,
            "background": _rgb(rng, 0, 0.5), "ambient": _rgb(rng, 0, 0.3), "max_depth": MAX_DEPTH,
            "materials": materials, "shapes": shapes, "lights": lights}
