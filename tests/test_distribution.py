"""Distribution ray tracing (reference/distribution.py) and the pixel samplers (reference/estimator.py).

- Over the whitted model, without area lights, gloss, lens or motion, the mean of distribution
  converges to the supersampled whitted image: the grid sampler hits whitted's own sub-pixel
  centres, the jittered one the pixel integral.
- Thin lens: a wall in the plane of focus is imaged sharply; a wall at depth D with the focus at F
  is blurred by a disc of radius a·|1 − D/F| (closed form: the area of a circular segment).
- Motion blur: a pixel shows a moving object for the share of the shutter its ray meets it.
- Glossy reflection and translucency: a plane under a uniform environment B shows k·B·P, P the
  share of the Phong lobe (exponent 2/g² − 2) on the side the ray goes.
- Adaptive sampling adds samples at boundaries only, and they reduce the error there.
The area-light floor (penumbra, soft shadows) against Lambert's formula is in test_furnace.py.
"""

import numpy as np
import pytest

from gi_oracle.reference import estimator
from gi_oracle.reference.distribution import glossy_exponent, render_distribution
from gi_oracle.reference.render import render
from gi_oracle.reference.scene import astype
from gi_oracle.scenes import scene_from_dict

LANES = 256


def quad(center, normal, size, material):
    c, n = np.asarray(center, float), np.asarray(normal, float)
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    t = np.cross(n, a)
    t /= np.linalg.norm(t)
    b = np.cross(n, t)
    h = np.broadcast_to(np.asarray(size, float) / 2, (2,))
    v = [c - h[0] * t - h[1] * b, c + h[0] * t - h[1] * b, c + h[0] * t + h[1] * b, c - h[0] * t + h[1] * b]
    if np.dot(np.cross(v[1] - v[0], v[2] - v[0]), n) < 0:
        v = v[::-1]
    return {"type": "quad", "vertices": [[float(x) for x in p] for p in v], "material": material}


def scene(camera, materials, shapes, **extra):
    return {"format": "gi-oracle-scene", "version": 1, "camera": camera, "materials": materials,
            "shapes": shapes, **extra}


def load(data, **pad):
    loaded = scene_from_dict(data)
    s = astype(loaded.scene, np.float32)
    return loaded, (estimator.pad_scene(s, **pad) if pad else s)


def f64_camera(loaded):
    cam = loaded.scene.camera
    return type(cam)(*(np.asarray(a, np.float64) for a in cam))


def pinhole(cam, i, j, width, height, sub):
    """Unit directions through positions sub ((k, 2), [0,1)²) of pixel (i, j) (docs/conventions.md §Camera)."""
    x = (2 * (i + sub[:, 0]) / width - 1) * cam.tan_half_fov[0]
    y = (1 - 2 * (j + sub[:, 1]) / height) * cam.tan_half_fov[1]
    d = cam.forward + x[:, None] * cam.right + y[:, None] * cam.up
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def grid(n):
    return (np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2) + 0.5) / n


# --- convergence to whitted -------------------------------------------------------------------

def whitted_scene(width, height):
    shapes = [quad([0, 0, 0], [0, 1, 0], 8.0, "floor"), quad([0, 2, 3], [0, 0, -1], (8.0, 4.0), "wall"),
              {"type": "sphere", "center": [-0.8, 0.7, 0.6], "radius": 0.7, "material": "mirror"},
              {"type": "sphere", "center": [0.9, 0.6, 0.0], "radius": 0.6, "material": "glass"}]
    return scene({"position": [0, 1.4, -4], "look_at": [0, 0.6, 0.5], "up": [0, 1, 0], "fov_y_deg": 40.0,
                  "width": width, "height": height},
                 {"floor": {"ka": 0.1, "kd": [0.7, 0.6, 0.4]},
                  "wall": {"ka": 0.1, "kd": [0.3, 0.4, 0.7], "ks": 0.3, "ns": 20.0},
                  "mirror": {"ka": 0.0, "kd": 0.1, "kr": 0.8},
                  "glass": {"ka": 0.0, "kd": 0.0, "ks": 0.3, "ns": 50.0, "kr": 0.1, "kt": 0.9, "ior": 1.5}},
                 shapes, ambient=[0.2, 0.2, 0.2], max_depth=3,
                 lights=[{"type": "point", "position": [-2, 4, -2], "intensity": [20, 20, 20],
                          "falloff": "inverse_square"}])


W, H, K = 16, 12, 4


@pytest.fixture(scope="module")
def whitted_reference():
    """The whitted image at K× the resolution (sub-pixel centres of a K×K grid), and its K×K means."""
    fine = render(scene_from_dict(whitted_scene(W * K, H * K)), "whitted", progress=False).rgb.astype(np.float64)
    blocks = fine.reshape(H, K, W, K, 3)
    return blocks.mean(axis=(1, 3)), blocks.std(axis=(1, 3))


@pytest.fixture(scope="module")
def whitted_like():
    return load(whitted_scene(W, H))


def test_grid_sampler_reproduces_supersampled_whitted(whitted_reference, whitted_like):
    """K² grid samples sit on whitted's K×K sub-pixel centres: the only noise left is the choice
    between the glass's reflected and transmitted branch, which the variance image accounts for."""
    reference, _ = whitted_reference
    loaded, s = whitted_like
    r = render_distribution(loaded, s, spp=K * K, seed=1, sampler="grid", lanes=LANES, progress=False)
    err = np.abs(r.rgb - reference)
    ok = err <= 4 * np.sqrt(r.variance) + 1e-4 * np.maximum(reference, 0.1)
    # a sub-sample exactly on an edge may fall either way in float32: a few pixels may differ
    assert ok.mean() > 0.98, f"{(~ok).sum()} values off; worst {err.max():.3g}"
    assert np.count_nonzero(r.variance.max(-1) > 0) > 5  # the glass does branch
    np.testing.assert_allclose(r.rgb.mean(axis=(0, 1)), reference.mean(axis=(0, 1)), rtol=5e-3)


def test_whitted_with_spp_is_supersampled_on_a_grid(whitted_reference, whitted_like):
    """`render(..., "whitted", spp=K²)`: Whitted's centre rays of the K × K sub-pixels, averaged,
    which is the image at K× the resolution in K × K blocks; a non-square spp or a random sampler
    is refused."""
    reference, _ = whitted_reference
    loaded, _ = whitted_like
    r = render(loaded, "whitted", spp=K * K, progress=False)
    assert r.spp == K * K and r.variance is None and r.rgb.shape == (H, W, 3)
    np.testing.assert_allclose(r.rgb, reference, rtol=1e-6, atol=1e-7)
    for bad in (dict(spp=8), dict(spp=4, sampler="jitter"), dict(sampler="adaptive")):
        with pytest.raises(estimator.SamplingError):
            render(loaded, "whitted", progress=False, **bad)


def test_jittered_mean_converges_to_whitted(whitted_reference, whitted_like):
    reference, spread = whitted_reference
    loaded, s = whitted_like
    r = render_distribution(loaded, s, spp=64, seed=2, lanes=LANES, progress=False)
    # away from edges (K×K sub-samples within 5 %) the midpoint rule knows the pixel integral
    smooth = spread < 0.05 * np.maximum(reference, 0.05)
    assert smooth.mean() > 0.5
    z = (r.rgb - reference) / np.sqrt(r.variance + (1e-4 * np.maximum(reference, 0.1)) ** 2)
    assert np.mean(np.abs(z[smooth]) < 4) > 0.99
    np.testing.assert_allclose(r.rgb.mean(axis=(0, 1)), reference.mean(axis=(0, 1)), rtol=0.01)


# --- a wall in two colours: depth of field, glossy planes, adaptive sampling ---------------------

WALL = dict(triangles=4, spheres=1, materials=2)  # one compiled shape for the scenes below
DEPTH = 3.0
BOUNDARY = 0.037  # x of the colour boundary: inside a pixel column, not between two


def two_colour_wall(aperture=0.0, focus=DEPTH, width=24, height=16):
    """A wall at z = DEPTH facing the camera, red for x < BOUNDARY, blue beyond, lit by ambient only."""
    cam = {"position": [0, 0, 0], "look_at": [0, 0, 1], "up": [0, 1, 0], "fov_y_deg": 20.0,
           "width": width, "height": height, "aperture_radius": aperture, "focus_distance": focus}
    return scene(cam, {"red": {"ka": [1.0, 0.0, 0.0], "kd": 0.0}, "blue": {"ka": [0.0, 0.0, 1.0], "kd": 0.0}},
                 [quad([BOUNDARY - 2, 0, DEPTH], [0, 0, -1], 4.0, "red"),
                  quad([BOUNDARY + 2, 0, DEPTH], [0, 0, -1], 4.0, "blue")],
                 ambient=[1.0, 1.0, 1.0], max_depth=1)


def red_share(loaded, blur_radius, sub=8):
    """Per pixel, the share of red: the circle of confusion (radius r on the wall) around each
    pinhole hit point, at X from the boundary, of which the part beyond is red:
    (acos(X/r) − (X/r)√(1 − (X/r)²))/π."""
    cam = f64_camera(loaded)
    h, w = loaded.height, loaded.width
    out = np.zeros((h, w))
    for j in range(h):
        for i in range(w):
            d = pinhole(cam, i, j, w, h, grid(sub))
            x = DEPTH * d[:, 0] / d[:, 2] - BOUNDARY
            if blur_radius == 0:
                share = (x < 0).astype(float)
            else:
                u = np.clip(x / blur_radius, -1, 1)
                share = (np.arccos(u) - u * np.sqrt(1 - u * u)) / np.pi
            out[j, i] = share.mean()
    return out


def test_thin_lens_focus_plane_is_sharp_and_defocus_blurs_by_the_circle_of_confusion():
    a = 0.15
    sharp, s_sharp = load(two_colour_wall(aperture=a, focus=DEPTH), **WALL)
    r = render_distribution(sharp, s_sharp, spp=64, seed=3, lanes=LANES, progress=False)
    expected = red_share(sharp, 0.0)
    np.testing.assert_allclose(r.rgb[..., 0], expected, atol=0.13)  # 8×8 strata: ≤ 1/8 off at the edge
    assert np.abs(r.rgb[..., 0] - expected).mean() < 0.01
    np.testing.assert_allclose(r.rgb[..., 0] + r.rgb[..., 2], 1.0, atol=1e-6)
    # focus at half the depth: blur radius a·|1 − D/F| = a on the wall
    blurred, s_blur = load(two_colour_wall(aperture=a, focus=DEPTH / 2), **WALL)
    r = render_distribution(blurred, s_blur, spp=256, seed=4, lanes=LANES, progress=False)
    expected = red_share(blurred, a * abs(1 - DEPTH / (DEPTH / 2)))
    assert np.count_nonzero((expected > 0.02) & (expected < 0.98)) >= 3 * blurred.height  # a wide penumbra
    diff = r.rgb[..., 0] - expected
    assert np.all(np.abs(diff) <= 4.5 * np.sqrt(r.variance[..., 0]) + 0.01), np.abs(diff).max()
    assert abs(diff.sum()) < 4 * np.sqrt(r.variance[..., 0].sum())


def lobe_share(cos_axis_normal, exponent, n=4000):
    """∫ over the hemisphere around the normal of the normalised Phong lobe (n+1)/(2π) cos^n α about
    an axis at angle θ from the normal (cos θ = cos_axis_normal). At angle α from the axis the share
    of azimuths φ on the normal's side, cos α cos θ + sin α sin θ cos φ > 0, is acos(c)/π with
    c = −cot α cot θ (clipped), so P = ∫₀^{π/2} (n+1) cos^n α sin α · acos(c)/π dα (midpoint rule)."""
    alpha = (np.arange(n) + 0.5) / n * (np.pi / 2)
    sin_t = np.sqrt(1 - cos_axis_normal ** 2)
    c = -np.cos(alpha) * cos_axis_normal / np.maximum(np.sin(alpha) * sin_t, 1e-300)
    share = np.arccos(np.clip(c, -1, 1)) / np.pi
    return np.sum((exponent + 1) * np.cos(alpha) ** exponent * np.sin(alpha) * share) * (np.pi / 2 / n)


@pytest.mark.parametrize("kind", ["reflection", "translucency"])
def test_glossy_plane_under_a_uniform_environment(kind):
    g, k, env = 0.5, 0.8, 2.0
    material = ({"ka": 0.0, "kd": 0.0, "kr": k, "glossiness": g} if kind == "reflection"
                else {"ka": 0.0, "kd": 0.0, "kt": k, "ior": 1.0, "glossiness": g})
    cam = {"position": [0, 1.0, -3.0], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 30.0,
           "width": 24, "height": 16}
    data = scene(cam, {"plane": material}, [quad([0, 0, 0], [0, 1, 0], 40.0, "plane")],
                 background=[env] * 3, max_depth=2)
    loaded, s = load(data, **WALL)
    r = render_distribution(loaded, s, spp=128, seed=5, lanes=LANES, progress=False)
    exponent = 2 / g ** 2 - 2
    assert float(glossy_exponent(np.float32(g))) == pytest.approx(exponent)
    cam64 = f64_camera(loaded)
    expected = np.zeros((16, 24))
    for j in range(16):
        for i in range(24):
            d = pinhole(cam64, i, j, 24, 16, np.array([[0.5, 0.5]]))[0]
            # the axis (mirror or straight-through direction) is at angle θ from the side it must stay on
            expected[j, i] = k * env * lobe_share(abs(d[1]), exponent) if d[1] < 0 else env
    on_plane = expected < env
    assert on_plane.sum() > 100 and expected[on_plane].min() < 0.8 * k * env  # grazing views lose lobe
    np.testing.assert_allclose(r.rgb[..., 1][~on_plane], env, rtol=1e-6)
    # each sample is k·B or 0 (the lobe direction below the surface): Bernoulli noise, by z-tests
    diff, var = (r.rgb[..., 1] - expected)[on_plane], r.variance[..., 1][on_plane]
    assert np.mean(np.abs(diff) <= 4 * np.sqrt(var)) > 0.99
    assert abs(diff.sum() / np.sqrt(var.sum())) < 4


def test_adaptive_sampler_refines_boundaries_only():
    loaded, s = load(two_colour_wall(), **WALL)
    spp = 4
    jitter = render_distribution(loaded, s, spp=spp, seed=6, lanes=LANES, progress=False)
    adaptive = render_distribution(loaded, s, spp=spp, seed=6, sampler="adaptive", lanes=LANES, progress=False)
    again = render_distribution(loaded, s, spp=spp, seed=6, sampler="adaptive", lanes=LANES, progress=False)
    assert np.array_equal(adaptive.rgb, again.rgb)
    expected = red_share(loaded, 0.0, sub=64)
    edge = (expected > 0) & (expected < 1)
    assert edge.sum() == loaded.height  # one column of pixels straddles the boundary
    changed = np.any(adaptive.rgb != jitter.rgb, axis=-1)
    assert not np.any(changed & ~edge) and np.any(changed)  # flat pixels keep their first pass
    # flagged: the boundary pixels and their neighbours; more samples, smaller error
    err_j = np.abs(jitter.rgb[..., 0] - expected)[edge].mean()
    err_a = np.abs(adaptive.rgb[..., 0] - expected)[edge].mean()
    assert err_a < 0.7 * err_j, (err_a, err_j)


# --- motion blur ----------------------------------------------------------------------------------

def test_motion_blur_shows_a_moving_sphere_for_its_share_of_the_shutter():
    speed, radius = 0.8, 0.3
    cam = {"position": [0, 0, -4], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 20.0,
           "width": 24, "height": 12, "shutter": [0.0, 1.0]}
    data = scene(cam, {"ball": {"ka": [0.5, 1.0, 0.25], "kd": 0.0}},
                 [{"type": "sphere", "center": [-0.4, 0, 0], "radius": radius, "material": "ball",
                   "velocity": [speed, 0, 0]}], ambient=[1.0, 1.0, 1.0], max_depth=1)
    loaded, s = load(data)
    assert estimator.scene_traits(s).motion
    r = render_distribution(loaded, s, spp=256, seed=7, lanes=LANES, progress=False)
    cam64 = f64_camera(loaded)
    times = (np.arange(64) + 0.5) / 64
    expected = np.zeros((12, 24))
    for j in range(12):
        for i in range(24):
            d = pinhole(cam64, i, j, 24, 12, grid(6))
            hits = []
            for t in times:
                delta = np.array([-0.4 + speed * t, 0, 0]) - cam64.position
                b = d @ delta
                hits.append(b * b - delta @ delta + radius ** 2 > 0)
            expected[j, i] = np.mean(hits)
    got = r.rgb[..., 1]  # the ball's green is 1: the share itself
    assert np.count_nonzero((expected > 0.05) & (expected < 0.95)) > 20  # a blurred streak
    assert np.abs(got - expected).max() < 0.12 and np.abs(got - expected).mean() < 0.02
    assert abs(got.sum() / expected.sum() - 1) < 0.01
