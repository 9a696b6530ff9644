"""The oracle's whitted images against an independent tracer written from the contract alone.

tests/independent/whitted_numpy.py shares no code with reference/ (plain recursive NumPy,
float64, Möller–Trumbore, its own camera and scene parsing). Both render the bundled scenes and
random scenes (random_scenes.py: spheres, triangles, quads, a closed glass box with total internal
reflection, an emitter, Phong, albedo-only, mirror and glass materials, inverse-square and
constant lights, random cameras of both kinds). The oracle must agree pixel for pixel within 1e-3
relative (max over channels, relative to max(|ref|, 1e-3)) on ≥ 98 % of the pixels in float32 and
≥ 99.9 % in float64; what may differ is only a pixel whose ray grazes an edge or a silhouette.

The independent tracer is first checked itself against closed forms (fast tests below).
"""

import functools
import math

import numpy as np
import pytest

from independent import random_scenes, whitted_numpy
from scene_references import SIZE, fraction_close, oracle_render, relative_error

BUNDLED = ("cornell_spheres", "whitted_1980", "shadows", "reflection", "refraction")
SEEDS = tuple(range(6))
RANDOM_SIZE = (40, 30)
MIN_FRACTION = {"float32": 0.98, "float64": 0.999}

@functools.lru_cache(maxsize=None)
def independent_bundled(name):
    return whitted_numpy.render(name, *SIZE)


@functools.lru_cache(maxsize=None)
def independent_random(seed):
    scene = whitted_numpy.load(random_scenes.random_scene(seed, *RANDOM_SIZE))
    return scene.render(), dict(scene.events)


@functools.lru_cache(maxsize=None)
def oracle_random(seed, precision):
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import scene_from_dict

    loaded = scene_from_dict(random_scenes.random_scene(seed, *RANDOM_SIZE))
    return render(loaded, "whitted", progress=False, precision=precision).rgb


def _report(name, img, ref):
    err = relative_error(img, ref)
    worst = np.unravel_index(np.argmax(err), err.shape)
    j, i = worst
    return (f"{name}: {fraction_close(img, ref):.3%} of pixels within 1e-3; worst pixel (i={i}, j={j}): "
            f"oracle {img[j, i]}, independent {ref[j, i]}")


# -- the independent tracer against closed forms --------------------------------------------------

def _plane_scene(material, lights, max_depth=1, camera=None):
    return {"format": "gi-oracle-scene", "version": 1,
            "camera": camera or {"position": [0, 0, -4], "look_at": [0, 0, 0], "up": [0, 1, 0],
                                 "fov_y_deg": 40, "width": 3, "height": 3},
            "background": [0.1, 0.2, 0.3], "ambient": [0.5, 0.5, 0.5], "max_depth": max_depth,
            "materials": {"m": material},
            # facing the camera: counter-clockwise seen from −z
            "shapes": [{"type": "quad", "vertices": [[-2, -2, 0], [-2, 2, 0], [2, 2, 0], [2, -2, 0]],
                        "material": "m"}],
            "lights": lights}


def test_independent_camera_follows_contract():
    cam = {"position": [1, 2, 3], "direction": [0, 0, 2], "up": [0, 1, 0], "focal_length": 35.0,
           "film_size": [36.0, 24.0], "width": 4, "height": 2}
    s = whitted_numpy.load(_plane_scene({"kd": 1}, [], camera=cam))
    tan_y = 12.0 / 35.0  # film height counts vertically
    o, d = s.primary_ray(0, 0)
    expected = np.array([0, 0, 1]) + (2 * 0.5 / 4 - 1) * (4 / 2 * tan_y) * np.array([-1, 0, 0]) \
        + (1 - 2 * 0.5 / 2) * tan_y * np.array([0, 1, 0])  # right = f × up = −x
    np.testing.assert_allclose(o, [1, 2, 3])
    np.testing.assert_allclose(d, expected / np.linalg.norm(expected), rtol=1e-12)


@pytest.mark.parametrize("falloff", ["none", "inverse_square"])
def test_independent_local_model_closed_form(falloff):
    light = [0.0, 3.0, -4.0]
    material = {"ka": [0.2, 0.3, 0.4], "kd": [0.5, 0.6, 0.7], "ks": 0.3, "ns": 10.0}
    s = whitted_numpy.load(_plane_scene(material, [{"type": "point", "position": light,
                                                    "intensity": [2, 2, 2], "falloff": falloff}]))
    value = s.pixel(1, 1)  # the centre pixel sees the plane's centre along +z
    L = np.array(light) / 5.0
    O = np.array([0, 0, 1.0])
    N = np.array([0, 0, -1.0])  # the front faces the camera
    H = (L - O) / np.linalg.norm(L - O)
    I = 2.0 / (25.0 if falloff == "inverse_square" else 1.0)
    expected = np.array(material["ka"]) * 0.5 + I * (np.array(material["kd"]) * (N @ L) + 0.3 * (N @ H) ** 10)
    np.testing.assert_allclose(value, expected, rtol=1e-9)


def test_independent_mirror_and_depth():
    # a mirror facing the camera reflects the ray straight back into the background
    mat = {"ka": 0.0, "kr": [0.5, 0.25, 1.0]}
    np.testing.assert_allclose(whitted_numpy.load(_plane_scene(mat, [], max_depth=2)).pixel(1, 1),
                               np.multiply([0.5, 0.25, 1.0], [0.1, 0.2, 0.3]), rtol=1e-12)
    # max_depth 1: the primary ray only, no reflected child
    np.testing.assert_allclose(whitted_numpy.load(_plane_scene(mat, [], max_depth=1)).pixel(1, 1), 0.0)


def test_independent_total_internal_reflection_past_critical_angle():
    # a ray inside the glass (ior 1.5, on the +z side, behind the quad's front) leaving at angle a
    for angle, tir in ((41.5, False), (42.0, True)):  # critical angle asin(1/1.5) = 41.81°
        a = math.radians(angle)
        s = whitted_numpy.load(_plane_scene({"kt": 1.0, "ior": 1.5}, [], max_depth=2))
        s.trace(np.array([0, 0, 0.5]), np.array([0, math.sin(a), -math.cos(a)]))
        assert (s.events["tir"] == 1) == tir and (s.events["leaving"] == 1) != tir


def test_random_scenes_are_valid_and_share_one_shape():
    from gi_oracle.scenes import scene_from_dict

    shapes = set()
    for seed in SEEDS:
        loaded = scene_from_dict(random_scenes.random_scene(seed, *RANDOM_SIZE))
        shapes.add(tuple((k, np.shape(v)) for k, v in zip(
            ("t", "s", "m", "l", "e"), (loaded.scene.tri_v0, loaded.scene.sphere_center,
                                        loaded.scene.materials.kd, loaded.scene.lights.position,
                                        loaded.scene.emitters.triangle))))
    assert len(shapes) == 1, "random scenes of different sizes would compile the oracle once each"


# -- the oracle against the independent tracer ----------------------------------------------------

@pytest.mark.slow
def test_random_scenes_exercise_every_effect():
    events = {}
    for seed in SEEDS:
        for k, v in independent_random(seed)[1].items():
            events[k] = events.get(k, 0) + v
    for effect in ("tir", "entering", "leaving", "blocked", "emitter"):
        assert events.get(effect, 0) > 0, f"no random scene shows {effect}: {events}"


@pytest.mark.slow
@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_scene_float32(name):
    img, ref = oracle_render(name), independent_bundled(name)
    assert fraction_close(img, ref) >= MIN_FRACTION["float32"], _report(name, img, ref)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_random_scene_float32(seed):
    img, ref = oracle_random(seed, "float32"), independent_random(seed)[0]
    assert fraction_close(img, ref) >= MIN_FRACTION["float32"], _report(f"random_{seed}", img, ref)


@pytest.mark.slow
def test_shadow_ray_is_aimed_at_the_light_from_its_origin():
    """A light at 45° over a floor point p; a blocker's edge passes between the ray aimed at the
    light from p + εN (which clears it) and the ray along normalize(light − p) from p + εN."""
    from gi_oracle.reference.render import render
    from gi_oracle.scenes import scene_from_dict

    eps = 1e-4 * math.sqrt(40 ** 2 + 12 ** 2 + 40 ** 2)  # the shapes' bounding box
    bottom = 9 + 0.55 * eps  # at x = 9 the aimed ray is at 9 + 0.1ε, the other at 9 + ε
    scene = {"format": "gi-oracle-scene", "version": 1,
             "camera": {"position": [0, 3, -3], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 30,
                        "width": 1, "height": 1},
             "ambient": [0, 0, 0], "background": [0, 0, 0], "max_depth": 1,
             "materials": {"floor": {"kd": 1.0}, "black": {"kd": 0.0}},
             "shapes": [{"type": "quad", "material": "floor",
                         "vertices": [[-20, 0, -20], [-20, 0, 20], [20, 0, 20], [20, 0, -20]]},
                        {"type": "quad", "material": "black",
                         "vertices": [[9, bottom, -1], [9, 12, -1], [9, 12, 1], [9, bottom, 1]]}],
             "lights": [{"type": "point", "position": [10, 10, 0], "intensity": [1, 1, 1], "falloff": "none"}]}
    independent = whitted_numpy.load(scene)
    np.testing.assert_allclose(independent.pixel(0, 0), math.sqrt(0.5), rtol=1e-9)  # lit: N·L = cos 45°
    oracle = render(scene_from_dict(scene), "whitted", progress=False).rgb[0, 0]
    np.testing.assert_allclose(oracle, math.sqrt(0.5), rtol=1e-5)


# float64 last: it switches on jax_enable_x64 for the rest of the process
@pytest.mark.slow
@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_scene_float64(name):
    img, ref = oracle_render(name, "float64"), independent_bundled(name)
    assert fraction_close(img, ref) >= MIN_FRACTION["float64"], _report(name, img, ref)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_random_scene_float64(seed):
    img, ref = oracle_random(seed, "float64"), independent_random(seed)[0]
    assert fraction_close(img, ref) >= MIN_FRACTION["float64"], _report(f"random_{seed}", img, ref)
