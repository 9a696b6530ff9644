"""Closed forms for the Monte Carlo renderers (scenes/data/analytic.md).

- Furnace: a camera inside a closed box whose every surface has Lambertian albedo ρ and emitted
  radiance Le sees L = Le/(1 − ρ) in every pixel (path).
- Open furnace: in a uniform environment of radiance Le a convex Lambertian object shows ρ·Le,
  a mirror r·Le, a lossless glass sphere exactly Le (Fresnel split and the (n1/n2)² radiance
  scaling cancel on the way out; total internal reflection loses nothing) (path). Every sample
  is exact there, so these check the estimator's weights to rounding.
- A Lambertian floor under a square area light, against Lambert's contour formula F(x → light):
  path gives ρ·Le·F (radiance); distribution, by its own definition (a light sample y is a point
  light of intensity Le·A·cos θ_y, shaded kd·I·cos θ_x/d², no 1/π), kd·Le·∫cos θ_x cos θ_y/d² dA
  = kd·Le·π·F.

Scenes are built here; small images, and scenes of one family padded to one shape so that they
share a compiled renderer (reference.estimator.pad_scene).
"""

import numpy as np
import pytest
from scipy import stats

from gi_oracle.reference import estimator
from gi_oracle.reference.distribution import render_distribution
from gi_oracle.reference.path import render_path
from gi_oracle.reference.scene import astype
from builders import quad
from gi_oracle.scenes import scene_from_dict

LANES = 256  # the images here are 16×16: one call of 256 lanes


# --- scenes -----------------------------------------------------------------------------------

def scene(camera, materials, shapes, **extra):
    return {"format": "gi-oracle-scene", "version": 1, "camera": camera, "materials": materials,
            "shapes": shapes, **extra}


def camera(position, look_at, fov=45.0, width=16, height=16):
    return {"position": position, "look_at": look_at, "up": [0, 1, 0], "fov_y_deg": fov,
            "width": width, "height": height}


def furnace_box(albedo, emission):
    """A closed cube [−1, 1]³, faces turned inwards, and a sphere inside, all of one material."""
    walls = []
    for axis in range(3):
        for side in (-1, 1):
            c = np.zeros(3)
            c[axis] = side
            walls.append(quad(c, -c, 2.0, "wall"))
    ball = {"type": "sphere", "center": [0.3, -0.5, 0.4], "radius": 0.3, "material": "wall"}
    return scene(camera([0.2, -0.1, -0.6], [0.0, 0.1, 1.0], fov=70.0),
                 {"wall": {"albedo": albedo, "emission": emission}}, walls + [ball])


def open_furnace(material, environment):
    """One sphere of `material` in a uniform environment (the background) of radiance `environment`."""
    return scene(camera([0.0, 0.0, -3.0], [0.0, 0.0, 0.0]), {"ball": material},
                 [{"type": "sphere", "center": [0, 0, 0], "radius": 0.8, "material": "ball"}],
                 background=[environment] * 3)


LIGHT_HEIGHT, LIGHT_SIZE = 1.0, 0.5


def area_light_floor(albedo, emission, light_faces=-1):
    """A 6 × 6 floor (y = 0) under a square light of side 0.5 at y = 1, front side facing `light_faces`·y."""
    return scene(camera([0.0, 0.6, -2.5], [0.0, 0.0, 0.3], fov=40.0, width=24, height=16),
                 {"floor": {"albedo": albedo}, "light": {"emission": emission}},
                 [quad([0, 0, 0], [0, 1, 0], 6.0, "floor"),
                  quad([0, LIGHT_HEIGHT, 0], [0, light_faces, 0], LIGHT_SIZE, "light")],
                 max_depth=1)


def load(data, **pad):
    loaded = scene_from_dict(data)
    s = astype(loaded.scene, np.float32)
    return loaded, (estimator.pad_scene(s, **pad) if pad else s)


# --- closed forms, in NumPy ---------------------------------------------------------------------

def lambert_form_factor(x, n, polygon):
    """F(dA at x with normal n → polygon) = 1/(2π) Σ_k n · Γ_k, Γ_k = unit((p_k−x) × (p_k+1−x))·angle
    (Lambert's contour formula; the polygon wholly in front of x)."""
    total = 0.0
    for k in range(len(polygon)):
        a, b = polygon[k] - x, polygon[(k + 1) % len(polygon)] - x
        c = np.cross(a, b)
        angle = np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0))
        total += n @ (c / np.linalg.norm(c)) * angle
    return abs(total) / (2 * np.pi)


def pixel_rays(cam, i, j, width, height, sub):
    """Pinhole ray directions through positions `sub` ((k, 2) in [0,1)²) of pixel (i, j), docs/conventions.md §Camera."""
    x = (2 * (i + sub[:, 0]) / width - 1) * cam.tan_half_fov[0]
    y = (1 - 2 * (j + sub[:, 1]) / height) * cam.tan_half_fov[1]
    d = cam.forward + x[:, None] * cam.right + y[:, None] * cam.up
    return d / np.linalg.norm(d, axis=1, keepdims=True)


SUB = (np.stack(np.meshgrid(np.arange(6), np.arange(6)), -1).reshape(-1, 2) + 0.5) / 6


def floor_form_factors(loaded):
    """Per pixel: F(floor point → light) averaged over a 6×6 sub-grid, and a mask of the pixels that
    see nothing but floor (no light in front, every sub-sample on the floor)."""
    cam = loaded.scene.camera
    cam = type(cam)(*(np.asarray(a, np.float64) for a in cam))
    light = np.array(loaded.raw["shapes"][1]["vertices"])
    h, w = loaded.height, loaded.width
    f = np.zeros((h, w))
    mask = np.ones((h, w), bool)
    for j in range(h):
        for i in range(w):
            d = pixel_rays(cam, i, j, w, h, SUB)
            t = -cam.position[1] / np.where(d[:, 1] < 0, d[:, 1], np.nan)
            p = cam.position + t[:, None] * d
            t_light = (LIGHT_HEIGHT - cam.position[1]) / d[:, 1]
            q = cam.position + t_light[:, None] * d
            under_light = (t_light > 0) & (np.abs(q[:, 0]) <= LIGHT_SIZE / 2 + 1e-9) & (np.abs(q[:, 2]) <= LIGHT_SIZE / 2 + 1e-9)
            if not np.all(np.isfinite(t) & (np.abs(p[:, 0]) < 3) & (np.abs(p[:, 2]) < 3) & ~under_light):
                mask[j, i] = False
                continue
            f[j, i] = np.mean([lambert_form_factor(x, np.array([0.0, 1.0, 0.0]), light) for x in p])
    return f, mask


def assert_close_image(image, expected, mask, *, median_tol, mean_tol, label):
    rel = (image[mask] - expected[mask]) / expected[mask]
    mean_rel = image[mask].mean() / expected[mask].mean() - 1
    assert np.median(np.abs(rel)) < median_tol, f"{label}: median |relative error| {np.median(np.abs(rel)):.4f}"
    assert abs(mean_rel) < mean_tol, f"{label}: mean relative error {mean_rel:+.4f}"


def assert_consistent(image, variance, expected, mask, *, alpha=0.01, runs=1, label=""):
    """z-test of the image mean over `mask` against the closed form, with the renderer's own variance
    of each pixel mean (pixels independent): z = Σ(x − μ)/√Σσ². Channel 0 only: in these grey scenes
    the channels are one estimate."""
    image, variance, expected, mask = image[..., 0], variance[..., 0], expected[..., 0], mask[..., 0]
    z = np.sum(image[mask] - expected[mask]) / np.sqrt(np.sum(variance[mask]))
    p = 2 * stats.norm.sf(abs(z))
    assert p > alpha / runs, f"{label}: image mean off its closed form by z = {z:+.2f} (p = {p:.2g})"


# --- path: furnaces ---------------------------------------------------------------------------

def test_path_closed_furnace_is_le_over_one_minus_albedo():
    albedo, le = 0.7, 1.0
    loaded, s = load(furnace_box(albedo, le))
    r = render_path(loaded, s, spp=64, seed=1, lanes=LANES, progress=False)
    expected = le / (1 - albedo)
    img = r.rgb.astype(np.float64)
    assert img.shape == (16, 16, 3)
    full = np.ones(img.shape, bool)
    assert_close_image(img, np.full(img.shape, expected), full, median_tol=0.015, mean_tol=0.005,
                       label="furnace box")
    assert_consistent(img, r.variance, np.full(img.shape, expected), full, label="furnace box")
    # the variance image is the variance of each pixel's mean: z² averages to about 1
    z2 = np.mean((img - expected) ** 2 / r.variance)
    assert 0.6 < z2 < 1.6, f"mean z² = {z2:.2f}: the variance image does not describe the error"


OPEN = dict(triangles=1, spheres=1, materials=1, emitters=1, lights=1)  # one compiled shape for all


def _sphere_masks(loaded):
    """Pixels wholly on the sphere and wholly off it (every 6×6 sub-sample agrees)."""
    cam = loaded.scene.camera
    cam = type(cam)(*(np.asarray(a, np.float64) for a in cam))
    c, r = np.zeros(3), 0.8
    h, w = loaded.height, loaded.width
    on, off = np.zeros((h, w), bool), np.zeros((h, w), bool)
    for j in range(h):
        for i in range(w):
            d = pixel_rays(cam, i, j, w, h, SUB)
            delta = c - cam.position
            b = d @ delta
            hit = b * b - delta @ delta + r * r > 0
            on[j, i], off[j, i] = hit.all(), (~hit).all()
    return on, off


@pytest.mark.parametrize("name, material, on_sphere", [
    ("lambertian", {"albedo": 0.6}, 0.6),
    ("mirror", {"kr": 0.9}, 0.9),
    ("glass", {"kt": 1.0, "ior": 1.5}, 1.0),
])
def test_path_open_furnace(name, material, on_sphere):
    le = 2.0
    loaded, s = load(open_furnace(material, le), **OPEN)
    r = render_path(loaded, s, spp=64, seed=2, lanes=LANES, progress=False)
    img = r.rgb.astype(np.float64)
    on, off = _sphere_masks(loaded)
    assert on.sum() > 50 and off.sum() > 50
    np.testing.assert_allclose(img[off], le, rtol=1e-6, err_msg=f"{name}: the environment seen directly")
    # one bounce off a convex object, then the uniform environment: every sample is exactly ρ·Le
    # (Lambertian: f cos/pdf = ρ), r·Le (mirror) or Le (glass), so this checks the weights, not noise
    np.testing.assert_allclose(img[on], on_sphere * le, rtol=2e-5, err_msg=name)


# --- both methods: a floor under an area light ----------------------------------------------------

@pytest.fixture(scope="module")
def floor_scene():
    albedo, le = 0.6, 5.0
    loaded, s = load(area_light_floor(albedo, le))
    f, mask = floor_form_factors(loaded)
    return loaded, s, albedo, le, f, np.broadcast_to(mask[..., None], mask.shape + (3,))


@pytest.mark.parametrize("method", ["path", "distribution"])
def test_area_light_floor_against_lambert_contour_formula(floor_scene, method):
    loaded, s, albedo, le, f, mask = floor_scene
    if method == "path":
        r = render_path(loaded, s, spp=256, seed=3, lanes=512, progress=False)
        expected = albedo * le * f  # radiance: ρ/π · Le · π F
    else:
        r = render_distribution(loaded, s, spp=256, seed=3, lanes=512, progress=False)
        expected = albedo * le * np.pi * f  # kd · Le · ∫ cos cos / d² dA
    expected = np.repeat(expected[..., None], 3, axis=-1)
    img = r.rgb.astype(np.float64)
    assert mask.sum() > 3 * 150
    assert_close_image(img, expected, mask, median_tol=0.03, mean_tol=0.015, label=method)
    assert_consistent(img, r.variance, expected, mask, runs=2, label=method)


def test_area_light_lights_from_its_front_side_only(floor_scene):
    """The same light turned to face up: the floor receives nothing (front-side emission)."""
    loaded, s, albedo, le, f, mask = floor_scene
    turned, st = load(area_light_floor(albedo, le, light_faces=+1))
    for render in (render_path, render_distribution):
        r = render(turned, st, spp=4, seed=4, lanes=512, progress=False)
        assert np.all(r.rgb[mask] == 0.0), render.__name__


# --- max_depth −1: paths end by Russian roulette alone --------------------------------------------

def test_path_unlimited_depth_renders_the_closed_furnace():
    """max_depth −1 (docs/scene_format.md §max_depth): path's closed furnace still shows Le/(1 − ρ) (path reads no depth)."""
    albedo, le = 0.8, 1.0
    loaded, s = load({**furnace_box(albedo, le), "max_depth": -1})
    assert loaded.max_depth == -1
    r = render_path(loaded, s, spp=32, seed=5, lanes=LANES, progress=False)
    img = r.rgb.astype(np.float64)
    full = np.ones(img.shape, bool)
    expected = np.full(img.shape, le / (1 - albedo))
    assert_close_image(img, expected, full, median_tol=0.03, mean_tol=0.01, label="furnace, max_depth −1")
    assert_consistent(img, r.variance, expected, full, label="furnace, max_depth −1")


def mirror_box(max_depth, ka=0.2, kr=0.7):
    """The furnace box with every surface a mirror of reflectance kr and ambient coefficient ka,
    under ambient light 1: each node adds ka, so a pixel is ka·(1 + kr + … + kr^(max_depth−1)),
    ka/(1 − kr) without a limit."""
    data = furnace_box(0.0, 0.0)
    data["materials"] = {"wall": {"ka": ka, "kr": kr}}
    return {**data, "ambient": [1.0, 1.0, 1.0], "max_depth": max_depth}


def test_distribution_unlimited_depth_sums_the_whole_mirror_series():
    ka, kr = 0.2, 0.7
    finite, s3 = load(mirror_box(3, ka, kr))
    r = render_distribution(finite, s3, spp=4, seed=6, lanes=LANES, progress=False)
    # every sample is exact at a finite depth: one branch, weight kr per level
    np.testing.assert_allclose(r.rgb, ka * (1 + kr + kr * kr), rtol=1e-5)
    unlimited, s = load(mirror_box(-1, ka, kr))
    r = render_distribution(unlimited, s, spp=64, seed=6, lanes=LANES, progress=False)
    img = r.rgb.astype(np.float64)
    full = np.ones(img.shape, bool)
    expected = np.full(img.shape, ka / (1 - kr))
    assert_close_image(img, expected, full, median_tol=0.03, mean_tol=0.01, label="mirror box, max_depth −1")
    assert_consistent(img, r.variance, expected, full, label="mirror box, max_depth −1")
