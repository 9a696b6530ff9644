"""Camera rays by the pixel convention of docs/conventions.md §Camera."""

import jax
import jax.numpy as jnp
import numpy as np

from gi_oracle.reference.camera import primary_rays
from gi_oracle.reference.scene import astype
from gi_oracle.scenes import scene_from_dict

jax.config.update("jax_enable_x64", True)


def camera(**cam):
    base = {"position": [1, 2, 3], "look_at": [1, 2, 10], "up": [0, 1, 0], "fov_y_deg": 60, "width": 40, "height": 20}
    base.update(cam)
    base = {k: v for k, v in base.items() if v is not None}
    loaded = scene_from_dict({"format": "gi-oracle-scene", "version": 1, "camera": base,
                              "materials": {"m": {"kd": 1}}, "shapes": []})
    return astype(loaded.scene, jnp.float64).camera, loaded


def test_pixel_centres_follow_the_formula():
    cam, loaded = camera()
    W, H = 40, 20
    i, j = np.meshgrid(np.arange(W), np.arange(H))
    o, d = primary_rays(cam, jnp.asarray(i), jnp.asarray(j), W, H)
    f = np.array([0, 0, 1.0])
    right = np.cross(f, [0, 1, 0])  # = (−1, 0, 0): looking along +z with y up, right is −x
    up = np.cross(right, f)
    ty = np.tan(np.radians(30))
    tx = W / H * ty
    x = (2 * (i + 0.5) / W - 1) * tx
    y = (1 - 2 * (j + 0.5) / H) * ty
    expect = f + x[..., None] * right + y[..., None] * up
    expect /= np.linalg.norm(expect, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.asarray(d), expect, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(o), np.broadcast_to([1, 2, 3], o.shape))
    # column 0 looks left of centre, row 0 looks up
    assert d[0, 0, 0] > 0 and d[0, 0, 1] > 0


def test_focal_length_and_film_give_the_vertical_field_of_view():
    cam, _ = camera(fov_y_deg=None, focal_length=35.0, film_size=[36.0, 24.0])
    assert np.isclose(float(cam.tan_half_fov[1]), 12.0 / 35.0)
    assert np.isclose(float(cam.tan_half_fov[0]), 2.0 * 12.0 / 35.0)  # W/H = 2, whatever the film width


def test_direction_instead_of_look_at():
    a, _ = camera()
    b, _ = camera(look_at=None, direction=[0, 0, 2])
    np.testing.assert_allclose(np.asarray(a.forward), np.asarray(b.forward))


def test_thin_lens_rays_meet_on_the_plane_in_focus():
    cam, _ = camera(aperture_radius=0.5, focus_distance=4.0)
    lens = jnp.asarray(np.random.default_rng(0).uniform(-0.7, 0.7, (50, 2)))
    o, d = primary_rays(cam, jnp.full(50, 7), jnp.full(50, 3), 40, 20, lens=lens)
    # each ray reaches the plane z = 3 + 4 at the same point
    t = (7.0 - np.asarray(o)[:, 2]) / np.asarray(d)[:, 2]
    p = np.asarray(o) + t[:, None] * np.asarray(d)
    assert np.ptp(p, axis=0).max() < 1e-12
    assert np.ptp(np.asarray(o), axis=0).max() > 0.1
