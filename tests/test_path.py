"""The path tracer (reference/path.py): next-event estimation with MIS against BSDF sampling alone,
point lights against their closed form, reproducibility, and the sampler's argument checks.

Closed-form furnaces and the area-light floor are in test_furnace.py.
"""

import os
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from gi_oracle.benchmarks import path_bench
from gi_oracle.reference import estimator, path
from gi_oracle.reference.path import render_path
from gi_oracle.reference.scene import astype
from gi_oracle.scenes import load_scene, scene_from_dict
from gi_oracle.validators.statistics import sidak_alpha
from builders import quad  # one square-builder for the tests' scenes

ALPHA = 0.01
LANES = 256


def box_scene():
    """An open-fronted box with coloured walls, a floor that mixes a Lambertian and a mirror lobe, a
    ceiling light, a mirror, a glass and a small emitting sphere (found by BSDF sampling only)."""
    walls = [quad([0, -1, 0], [0, 1, 0], 2.0, "floor"), quad([0, 1, 0], [0, -1, 0], 2.0, "white"),
             quad([0, 0, 1], [0, 0, -1], 2.0, "white"), quad([-1, 0, 0], [1, 0, 0], 2.0, "red"),
             quad([1, 0, 0], [-1, 0, 0], 2.0, "green"), quad([0, 0.99, 0], [0, -1, 0], 0.6, "light")]
    balls = [{"type": "sphere", "center": [-0.45, -0.62, 0.3], "radius": 0.35, "material": "mirror"},
             {"type": "sphere", "center": [0.45, -0.62, -0.1], "radius": 0.35, "material": "glass"},
             {"type": "sphere", "center": [0.0, 0.3, 0.5], "radius": 0.1, "material": "lamp"}]
    return {"format": "gi-oracle-scene", "version": 1,
            "camera": {"position": [0, 0, -3.2], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 40.0,
                       "width": 16, "height": 16},
            "materials": {"white": {"albedo": 0.7}, "red": {"albedo": [0.6, 0.1, 0.1]},
                          "green": {"albedo": [0.1, 0.6, 0.1]}, "floor": {"albedo": 0.4, "kr": 0.3},
                          "mirror": {"kr": 0.9}, "glass": {"kt": 1.0, "ior": 1.5},
                          "light": {"emission": 4.0}, "lamp": {"emission": [3.0, 2.0, 1.0]}},
            "shapes": walls + balls}


@pytest.fixture(scope="module")
def box():
    loaded = scene_from_dict(box_scene())
    return loaded, astype(loaded.scene, np.float32)


def test_box_scene_is_what_it_claims(box):
    loaded, s = box
    m = dict(zip(loaded.material_names, range(len(loaded.material_names))))
    mats = s.materials
    assert bool(mats.dielectric[m["glass"]]) and float(mats.mirror[m["mirror"], 0]) == pytest.approx(0.9)
    assert float(mats.albedo[m["floor"], 0]) == pytest.approx(0.4) and float(mats.mirror[m["floor"], 0]) == pytest.approx(0.3)
    assert int(s.emitters.count) == 2  # the light quad's triangles; the lamp sphere is not sampled


def block_means(img, var, block):
    h, w, c = img.shape
    shape = (h // block, block, w // block, block, c)
    n = block * block
    return img.reshape(shape).mean(axis=(1, 3)), var.reshape(shape).sum(axis=(1, 3)) / (n * n)


def test_next_event_estimation_with_mis_agrees_with_bsdf_sampling(box):
    """Two independent estimators of one image: NEE + MIS (power heuristic) and BSDF sampling alone
    (emitters found by hitting them). Per 4×4-pixel block and channel, z = Δ/√(σ²₁ + σ²₂) must pass
    at α = 0.01, Šidák over the blocks; and NEE must have the lower variance where light is direct."""
    loaded, s = box
    nee = render_path(loaded, s, spp=64, seed=11, lanes=LANES, progress=False)
    bsdf = render_path(loaded, s, spp=256, seed=12, lanes=LANES, progress=False, next_event=False)
    m1, v1 = block_means(nee.rgb.astype(np.float64), nee.variance.astype(np.float64), 4)
    m2, v2 = block_means(bsdf.rgb.astype(np.float64), bsdf.variance.astype(np.float64), 4)
    z = (m1 - m2) / np.sqrt(v1 + v2)
    p = 2 * stats.norm.sf(np.abs(z))
    a = sidak_alpha(ALPHA, z.size)
    assert np.all(p > a), f"blocks disagree: max |z| = {np.abs(z).max():.2f} (α per block {a:.1e})\n{z[..., 0]}"
    # the whole image too, and next-event estimation is the better estimator per sample
    m1, v1 = block_means(nee.rgb.astype(np.float64), nee.variance.astype(np.float64), 16)
    m2, v2 = block_means(bsdf.rgb.astype(np.float64), bsdf.variance.astype(np.float64), 16)
    assert np.all(np.abs(m1 - m2) < 3.5 * np.sqrt(v1 + v2)), (m1, m2, np.sqrt(v1 + v2))
    assert np.median(nee.variance * 64) < np.median(bsdf.variance * 256)


def test_same_seed_same_image_other_seed_other_image(box):
    loaded, s = box
    a = render_path(loaded, s, spp=2, seed=7, lanes=LANES, progress=False)
    b = render_path(loaded, s, spp=2, seed=7, lanes=LANES, progress=False)
    c = render_path(loaded, s, spp=2, seed=8, lanes=LANES, progress=False)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.variance, b.variance)
    assert np.mean(a.rgb != c.rgb) > 0.5
    assert a.method == "path" and a.spp == 2


def test_point_lights_by_next_event_estimation():
    """A Lambertian floor (albedo ρ) under two point lights, nothing else to see: the radiance is
    ρ/π · (I₁ cos θ₁/d₁² + I₂ cos θ₂), the second light without falloff (docs/scene_format.md §Lights)."""
    rho = 0.5
    lights = [{"type": "point", "position": [0.3, 1.2, 0.4], "intensity": [2.0, 1.0, 0.5], "falloff": "inverse_square"},
              {"type": "point", "position": [-2.0, 3.0, 1.0], "intensity": 0.2, "falloff": "none"}]
    data = {"format": "gi-oracle-scene", "version": 1,
            "camera": {"position": [0, 1.5, -2.0], "look_at": [0, 0, 0.5], "up": [0, 1, 0], "fov_y_deg": 30.0,
                       "width": 16, "height": 16},
            "materials": {"floor": {"albedo": rho}}, "shapes": [quad([0, 0, 0], [0, 1, 0], 20.0, "floor")],
            "lights": lights}
    loaded = scene_from_dict(data)
    r = render_path(loaded, astype(loaded.scene, np.float32), spp=16, seed=1, lanes=LANES, progress=False,
                    sampler="grid")
    cam = loaded.scene.camera
    sub = (np.stack(np.meshgrid(np.arange(4), np.arange(4)), -1).reshape(-1, 2) + 0.5) / 4  # the grid's samples
    expected = np.zeros((16, 16, 3))
    for j in range(16):
        for i in range(16):
            x = (2 * (i + sub[:, 0]) / 16 - 1) * cam.tan_half_fov[0]
            y = (1 - 2 * (j + sub[:, 1]) / 16) * cam.tan_half_fov[1]
            d = cam.forward + x[:, None] * cam.right + y[:, None] * cam.up
            p = cam.position - (cam.position[1] / d[:, 1])[:, None] * d
            total = 0.0
            for light in lights:
                to = np.asarray(light["position"]) - p
                dist = np.linalg.norm(to, axis=1)
                cos = to[:, 1] / dist
                fall = 1 / dist ** 2 if light["falloff"] == "inverse_square" else 1.0
                total = total + (np.asarray(light["intensity"]) * (cos * fall)[:, None])
            expected[j, i] = rho / np.pi * total.mean(axis=0)
    np.testing.assert_allclose(r.rgb, expected, rtol=2e-3)


def test_sampler_arguments_are_checked(box):
    loaded, s = box
    with pytest.raises(ValueError, match="square number"):
        render_path(loaded, s, spp=8, sampler="grid", progress=False)
    with pytest.raises(ValueError, match="unknown sampler"):
        render_path(loaded, s, spp=4, sampler="halton", progress=False)
    with pytest.raises(ValueError, match="positive"):
        render_path(loaded, s, spp=0, progress=False)
    with pytest.raises(ValueError, match="unknown option"):
        render_path(loaded, s, spp=1, progress=False, max_bounces=3)


def test_russian_roulette_never_cuts_a_path_silently():
    """The survival probability is capped below 1 from RR_CAPPED_BOUNCES on, so the safety cap
    MAX_BOUNCES is reached with probability < 1e-20 (documented in path.py)."""
    assert path.RR_MAX_SURVIVAL < 1
    assert path.RR_MAX_SURVIVAL ** (path.MAX_BOUNCES - path.RR_CAPPED_BOUNCES) < 1e-20
    assert estimator.DIMS_PER_VERTEX >= 5  # the decisions a vertex draws (light ×2, lobe, direction, roulette)


# --- against an independent production path tracer ---------------------------------------------

@pytest.mark.slow
def test_cornell_box_agrees_with_mitsuba(tmp_path):
    """The bundled Cornell box (its spectra as our loader makes them RGB) against Mitsuba 3's path
    tracer, when an interpreter with mitsuba is at hand ($GI_ORACLE_MITSUBA_PYTHON, else this one):
    8×8-pixel blocks within 3 % (median) and the image within 2 %, the targets of issue 3."""
    python = os.environ.get("GI_ORACLE_MITSUBA_PYTHON", sys.executable)
    if subprocess.run([python, "-c", "import mitsuba"], capture_output=True).returncode != 0:
        pytest.skip("mitsuba is not installed (pip install gi-oracle[bench], or set GI_ORACLE_MITSUBA_PYTHON)")
    size = 32
    loaded = load_scene("cornell_box", size, size)
    s = loaded.scene
    # the scene as a user would convert it: the benchmark's converter (benchmarks/path_bench.py)
    description = path_bench.mitsuba_description("cornell_box", size, 4096)
    reference = path_bench.mitsuba(python, description, tmp_path)[1]
    ours = render_path(loaded, astype(s, np.float32), spp=256, seed=1, progress=False).rgb.astype(np.float64)
    blocks = lambda a: a.reshape(size // 8, 8, size // 8, 8, 3).mean(axis=(1, 3))
    rel = np.abs(blocks(ours) - blocks(reference)) / blocks(reference)
    assert np.median(rel) < 0.03, np.median(rel)
    np.testing.assert_allclose(ours.mean(axis=(0, 1)), reference.mean(axis=(0, 1)), rtol=0.02)
