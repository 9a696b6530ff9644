"""reference.cone: Amanatides' cones, one per pixel, against Whitted's centre ray and the box-filtered
pixel (the mean of 16×16 sub-pixel Whitted trees, traced here by reference.whitted.trace_tree).

- where every cone of a pixel's tree sees one surface whole, the pixel is Whitted's centre ray;
- a straight edge across a pixel gives the covered fraction of the cone's disc, exactly, and the
  pixel square's area fraction where the edge passes through the centre;
- on the pixels where anti-aliasing matters, the cone's error against the box-filtered pixel is a
  small fraction of the centre ray's.

The scenes are padded to whitted_1980's shapes at one image size, so one compiled program serves
every render here.
"""

import argparse
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from builders import load
from gi_oracle.reference import estimator
from gi_oracle.reference.camera import primary_rays
from gi_oracle.reference.cone import cone_image, pixel_cones
from gi_oracle.reference.scene import astype
from gi_oracle.reference.whitted import render_whitted, trace_tree

W, H = 32, 24
SUB = 16  # the box filter's sub-pixel grid: 16 × 16 rays


@pytest.fixture(scope="module")
def whitted_1980():
    from gi_oracle.scenes import load_scene

    loaded = load_scene("whitted_1980", width=W, height=H)
    return loaded, astype(loaded.scene, jnp.float32)


def shapes_of(scene):
    return dict(triangles=scene.tri_v0.shape[0], spheres=scene.sphere_center.shape[0],
                lights=scene.lights.position.shape[0], emitters=scene.emitters.triangle.shape[0],
                materials=scene.materials.ka.shape[0])


@pytest.fixture(scope="module")
def cone_1980(whitted_1980):
    loaded, scene = whitted_1980
    return cone_image(scene, width=W, height=H, max_depth=loaded.max_depth, progress=False)


@pytest.mark.slow
def test_whole_cones_are_the_centre_ray(whitted_1980, cone_1980):
    """Pixels whose cones each see one surface whole: Whitted's pixel, bit for bit on most of them and
    within 4e-6 relative on all (the same arithmetic compiled in another program)."""
    loaded, scene = whitted_1980
    rgb, whole = cone_1980
    centre = render_whitted(scene, width=W, height=H, max_depth=loaded.max_depth, progress=False).rgb
    assert whole.mean() > 0.5
    diff = np.abs(rgb - centre)[whole]
    assert np.mean(np.all(diff == 0, axis=-1)) > 0.9
    assert np.all(diff <= 4e-6 * np.maximum(1.0, np.abs(centre[whole])))


def box_filtered(scene, max_depth, n=SUB):
    """The pixel-area average of n × n Whitted trees at the centres of an n × n sub-pixel grid."""
    g = (np.arange(n) + 0.5) / n
    sub = jnp.asarray(np.stack(np.meshgrid(g, g), -1).reshape(-1, 2), jnp.float32)

    @jax.jit
    def row(scene, j):
        i = jnp.repeat(jnp.arange(W), n * n)
        o, d = primary_rays(scene.camera, i, jnp.full_like(i, j), jnp.float32(W), jnp.float32(H),
                            sub=jnp.tile(sub, (W, 1)))
        tree = trace_tree(scene, o, d, max_depth, capacity=16 * o.shape[0])
        return tree.value[: o.shape[0]].reshape(W, n * n, 3).mean(1), tree.overflow

    rows = []
    for j in range(H):
        value, overflow = row(scene, j)
        assert not bool(overflow)
        rows.append(np.asarray(value))
    return np.stack(rows)


@pytest.mark.slow
def test_cones_anti_alias(whitted_1980, cone_1980):
    """whitted_1980 (mirror and glass spheres over a checkerboard, a point light): on the pixels where
    the centre ray is off the box-filtered pixel by more than 1 %, the cone's mean error is under 0.4
    of the centre ray's (0.25 measured at 64×48, 0.28 here); where its trees see surfaces whole it is the centre's."""
    loaded, scene = whitted_1980
    rgb, whole = cone_1980
    box = box_filtered(scene, loaded.max_depth)
    centre = render_whitted(scene, width=W, height=H, max_depth=loaded.max_depth, progress=False).rgb
    err_cone = np.abs(rgb - box).mean(-1)
    err_centre = np.abs(centre - box).mean(-1)
    aliased = err_centre > 0.01 * np.maximum(box.mean(-1), 0.05)
    assert aliased.sum() > 0.1 * aliased.size
    ratio = err_cone[aliased].mean() / err_centre[aliased].mean()
    assert ratio < 0.4, ratio
    assert np.allclose(err_cone[whole], err_centre[whole], atol=1e-5)


def edge_scene(offset, tilt_deg=23.0):
    """A large triangle of ka = 1 under ambient 1, on a black background, no lights: a pixel's value is
    the fraction of its cone the triangle covers. One edge, tilted by tilt_deg, crosses pixel (16, 12)
    `offset` pixel widths from its centre (positive: the centre is on the triangle's side)."""
    pixel_angle = 2 * math.tan(math.radians(20.0)) / H  # a pixel's side on the image plane at distance 1
    tan_y = math.tan(math.radians(20.0))
    cx, cy = (2 * 16.5 / W - 1) * tan_y * W / H, (1 - 2 * 12.5 / H) * tan_y
    forward, up = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up)  # the contract's basis: (−1, 0, 0) here
    z = 5.0
    tilt = math.radians(tilt_deg)
    t = math.cos(tilt) * right + math.sin(tilt) * up  # the edge, at tilt_deg in the image
    n = -math.sin(tilt) * right + math.cos(tilt) * up  # across it, in the image
    centre = z * (forward + cx * right + cy * up)
    point = centre + offset * pixel_angle * z * n  # the edge passes here: the centre is on −n's side
    a, b = point - 60 * t, point + 60 * t
    tri = [a, b, point - 60 * n]  # on the −n side, its other edges far from the pixel
    if np.dot(np.cross(tri[1] - tri[0], tri[2] - tri[0]), [0, 0, -1]) < 0:
        tri = tri[::-1]
    return {"format": "gi-oracle-scene", "version": 1, "max_depth": 6, "background": [0, 0, 0], "ambient": [1, 1, 1],
            "camera": {"position": [0, 0, 0], "look_at": [0, 0, 1], "up": [0, 1, 0], "fov_y_deg": 40.0,
                       "width": W, "height": H},
            "materials": {"flat": {"ka": 1.0, "kd": 0.0, "ks": 0.0}},
            "shapes": [{"type": "triangle", "vertices": [[float(c) for c in v] for v in tri],
                        "material": "flat"}]}, (a, b)


def disc_fraction(scene, edge, centre_inside):
    """The exact fraction of pixel (16, 12)'s cone on the triangle's side of the edge (float64, by hand):
    the edge's line seen from the eye cuts the cone's disc at g = (distance of the line from the axis
    in the plane at unit depth along the axis) / tan α."""
    cam = scene.camera
    o, d = (np.asarray(x, np.float64) for x in primary_rays(cam, jnp.asarray(16), jnp.asarray(12), W, H))
    cone = pixel_cones(cam, jnp.asarray(16), jnp.asarray(12), jnp.float32(W), jnp.float32(H))
    s = float(cone.spread)
    a, b = (np.asarray(p, np.float64) - o for p in edge)
    pa, pb = a / np.dot(a, d), b / np.dot(b, d)  # on the plane at unit depth along the axis
    pa, pb = pa - d, pb - d
    line = pb - pa
    g = np.linalg.norm(np.cross(pa, line)) / np.linalg.norm(line) / s
    beyond = (math.acos(min(g, 1.0)) - min(g, 1.0) * math.sqrt(max(1 - g * g, 0.0))) / math.pi
    return 1 - beyond if centre_inside else beyond


def square_fraction(offset, tilt_deg=23.0, n=2000):
    """The pixel square's area on the triangle's side, by counting an n × n grid of the image plane."""
    pixel = 2 * math.tan(math.radians(20.0)) / H
    g = ((np.arange(n) + 0.5) / n - 0.5) * pixel
    x, y = np.meshgrid(g, g)
    t = math.radians(tilt_deg)
    across = -math.sin(t) * x + math.cos(t) * y  # along n, from the pixel centre
    return np.mean(across < offset * pixel)


@pytest.mark.slow
@pytest.mark.parametrize("offset", [0.0, 0.3, -0.35])
def test_a_tilted_edge_covers_its_exact_fraction(whitted_1980, offset):
    """The covered fraction of the cone's disc, to 1e-5; where the edge runs through the centre, the
    pixel square's exact half too; elsewhere the disc's fraction is within 0.02 of the square's (the
    cone is the disc of the pixel's solid angle, not its square)."""
    _, reference = whitted_1980
    data, edge = edge_scene(offset)
    loaded = load(data)
    scene = estimator.pad_scene(astype(loaded.scene, jnp.float32), **shapes_of(reference))
    scene = scene._replace(bvh=reference.bvh)  # brute force either way (no BVH under 256 triangles)
    rgb, whole = cone_image(scene, width=W, height=H, max_depth=6, progress=False)
    value = float(rgb[12, 16, 0])
    assert not whole[12, 16]
    assert value == pytest.approx(disc_fraction(scene, edge, offset >= 0), abs=1e-5)
    if offset == 0.0:
        assert value == pytest.approx(0.5, abs=1e-5)
    assert abs(value - square_fraction(offset)) < 0.02
    # a pixel far from the edge sees the triangle whole, or nothing
    assert rgb[12, 2, 0] in (0.0, 1.0)


def test_the_cone_sampler_is_for_whitted():
    from gi_oracle.cli import errors, render as cmd_render

    parser = argparse.ArgumentParser()
    cmd_render.add_arguments(parser)
    args = parser.parse_args(["whitted_1980", "-o", "/tmp/never.exr", "--method", "path", "--sampler", "cone",
                              "--width", "8", "--height", "6"])
    with pytest.raises(ValueError) as caught:
        cmd_render.run(args)
    assert errors.exit_code(caught.value) == 2
    assert "cone" in str(caught.value) and "whitted" in str(caught.value)


@pytest.mark.slow
@pytest.mark.parametrize("pixel", [(15, 10), (9, 13)])  # glass sphere before the mirror sphere; mirror over the floor
def test_tree_lists_the_pixels_cones(whitted_1980, cone_1980, tmp_path, pixel):
    """`gi-oracle tree --sampler cone --json`: the cones (apex, axis, radius, spread), the surfaces each
    blends; the post-order sum of the nodes is "value", and that is the pixel render gives."""
    import json

    from gi_oracle.cli import tree as cmd_tree, tree_view
    from gi_oracle.reference.tree import accumulate

    loaded, scene = whitted_1980
    rgb, _ = cone_1980
    i, j = pixel
    parser = argparse.ArgumentParser()
    cmd_tree.add_arguments(parser)
    out = tmp_path / "cones.json"
    args = parser.parse_args(["whitted_1980", "--pixel", str(i), str(j), "--sampler", "cone", "--json", str(out),
                              "--width", str(W), "--height", str(H)])
    assert cmd_tree.run(args) == 0
    doc = json.loads(out.read_text())
    nodes = doc["nodes"]
    assert np.allclose(accumulate(nodes), doc["value"], rtol=1e-6, atol=1e-7)
    assert np.allclose(doc["value"], rgb[j, i], rtol=1e-5, atol=1e-6)
    root = nodes[0]
    cone = pixel_cones(scene.camera, jnp.asarray(i), jnp.asarray(j), jnp.float32(W), jnp.float32(H))
    assert np.allclose(root["cone"]["apex"], np.asarray(scene.camera.position), atol=1e-6)
    assert root["cone"]["spread"] == pytest.approx(float(cone.spread), rel=1e-6) and root["cone"]["radius"] == 0
    assert len(root["surfaces"]) >= 2 and sum(s["weight"] for s in root["surfaces"]) == pytest.approx(1.0, abs=1e-5)
    kinds = {n["kind"] for n in nodes}
    assert {"primary", "reflected", "shadow"} <= kinds
    for n in nodes[1:]:
        if n["kind"] in ("reflected", "transmitted"):
            parent = nodes[n["parent"]]
            assert n["cone"]["radius"] > 0 and 0 <= n["surface"] < len(parent["surfaces"]) + 2
    pytest.importorskip("pyvista")
    assert len(tree_view.cone_outlines(loaded, doc)) >= 2 * 32
