"""Meshing into patches, welding for Gouraud display, and locating a hit on its patch."""

import jax.numpy as jnp
import numpy as np
import pytest

from gi_oracle.reference import meshing as M
from gi_oracle.reference import radiosity_view as V
from gi_oracle.scenes import load_scene

from builders import load, small_cornell


def _sides(corners):
    return np.linalg.norm(corners - np.roll(corners, -1, axis=1), axis=2)


def test_quad_grid():
    quad = np.array([[0, 0, 0], [3.0, 0, 0], [3.0, 1.0, 0], [0, 1.0, 0]])
    mesh = M.mesh_surfaces([(quad, 0)], patch_size=0.4)
    assert mesh.num_patches == 8 * 3 and mesh.num_vertices == 9 * 4
    assert mesh.area.sum() == pytest.approx(3.0, rel=1e-12)
    assert _sides(mesh.corners).max() <= 0.4 + 1e-12
    np.testing.assert_allclose(mesh.normal, np.tile([0, 0, 1.0], (mesh.num_patches, 1)))
    assert not mesh.is_triangle.any()


def test_triangle_lattice():
    tri = np.array([[0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    mesh = M.mesh_surfaces([(tri, 0)], patch_size=0.25)  # legs 1, n = ⌈√2/(√2·0.25)⌉ = 4
    assert mesh.num_patches == 16 and mesh.num_vertices == 15
    assert mesh.is_triangle.all()
    np.testing.assert_allclose(mesh.area, 0.5 / 16)
    np.testing.assert_allclose(mesh.corners[:, 2], mesh.corners[:, 3])  # a triangle repeats its last corner
    assert np.all(mesh.normal[:, 2] > 0.999)


def test_sphere_is_closed_outward_and_welded():
    c = np.array([1.0, 2.0, 3.0])
    mesh = M.mesh_surfaces([], [(c, 0.5, 0)], patch_size=0.1)
    n_t = int(np.ceil(np.pi * 0.5 / 0.1))
    n_p = 2 * n_t
    assert mesh.num_patches == n_t * n_p
    assert mesh.num_vertices == (n_t - 1) * n_p + 2  # seam and poles welded
    outward = np.sum(mesh.normal * (mesh.centroid - c), axis=1)
    assert np.all(outward > 0)
    assert mesh.is_triangle.sum() == 2 * n_p  # cells at the poles
    # the inscribed polyhedron's area tends to 4πr² (second order in the patch size)
    assert mesh.area.sum() == pytest.approx(4 * np.pi * 0.25, rel=0.02)


def test_welding_keeps_creases_and_emitters_apart():
    loaded = load(small_cornell())
    mesh = M.mesh_scene(loaded, 0.25)
    # the box's corners: vertices of two walls at 90° are not shared
    owner = {}
    for patch, ids in enumerate(mesh.vertex_ids):
        for v in ids:
            owner.setdefault(int(v), set()).add(int(mesh.surface[patch]))
    assert max(len(s) for s in owner.values()) == 1
    # and a flat wall is one sheet: its interior vertices are shared by 4 patches
    counts = np.bincount(mesh.vertex_ids[mesh.surface == 0].ravel(), minlength=mesh.num_vertices)
    assert counts.max() == 4


def test_coplanar_polygons_of_one_material_weld():
    a = np.array([[0, 0, 0], [1.0, 0, 0], [1.0, 1, 0], [0, 1, 0]])
    mesh = M.mesh_surfaces([(a, 0), (a + [1.0, 0, 0], 0)], patch_size=0.5)
    assert mesh.num_vertices == 5 * 3  # the shared edge's 3 vertices counted once
    mesh = M.mesh_surfaces([(a, 0), (a + [1.0, 0, 0], 1)], patch_size=0.5)
    assert mesh.num_vertices == 2 * 9  # different materials: emitters stay separate


def test_default_patch_size_covers_the_scene_with_the_target_count():
    loaded = load_scene("cornell_box")
    mesh = M.mesh_scene(loaded)
    assert 0.8 * M.DEFAULT_PATCH_COUNT < mesh.num_patches < 1.6 * M.DEFAULT_PATCH_COUNT


def test_every_scene_triangle_lies_on_a_surface():
    loaded = load_scene("cornell_box")
    mesh = M.mesh_scene(loaded, 100.0)
    tri_surface, _ = M.triangle_surfaces(loaded, mesh)
    assert np.all(tri_surface >= 0)
    # a triangle's centroid is inside the surface it is mapped to: same material
    assert np.all(mesh.surfaces.material[tri_surface] == np.asarray(loaded.scene.tri_material))


def _random_points_on_patches(mesh, rng, n=200):
    patches = rng.integers(0, mesh.num_patches, n)
    s, t = rng.uniform(0.02, 0.98, (2, n))
    c = mesh.corners[patches]
    quad = ((1 - s) * (1 - t))[:, None] * c[:, 0] + (s * (1 - t))[:, None] * c[:, 1] + (s * t)[:, None] * c[:, 2] + \
        ((1 - s) * t)[:, None] * c[:, 3]
    r = np.sqrt(s)
    tri = (1 - r)[:, None] * c[:, 0] + (r * (1 - t))[:, None] * c[:, 1] + (r * t)[:, None] * c[:, 2]
    return patches, np.where(mesh.is_triangle[patches][:, None], tri, quad)


@pytest.mark.parametrize("shape", ["quad", "triangle", "sphere"])
def test_locate_finds_the_patch_and_its_gouraud_weights(shape):
    rng = np.random.default_rng(4)
    if shape == "quad":
        polys = [(np.array([[0, 0, 0], [2.0, 0.1, 0], [2.2, 1.3, 0.2], [-0.1, 1.0, 0.1]]), 0)]
        spheres = []
    elif shape == "triangle":
        polys = [(np.array([[0, 0, 0], [2.0, 0.3, 0.1], [0.4, 1.7, -0.2]]), 0)]
        spheres = []
    else:
        polys, spheres = [], [(np.zeros(3), 1.0, 0)]
    mesh = M.mesh_surfaces(polys, spheres, patch_size=0.3)
    patches, points = _random_points_on_patches(mesh, rng)
    if shape == "sphere":
        points = points / np.linalg.norm(points, axis=1, keepdims=True)  # on the true sphere
    s = mesh.surfaces
    loc = V.Locator(jnp.zeros(1, jnp.int32), jnp.zeros(1, jnp.int32), jnp.asarray(s.kind), jnp.asarray(s.n_u),
                    jnp.asarray(s.n_v), jnp.asarray(s.first_patch), jnp.asarray(s.geometry), jnp.asarray(mesh.grid_ids),
                    jnp.asarray(mesh.surface))
    prim = np.zeros(len(points), np.int32) if shape != "sphere" else np.ones(len(points), np.int32)
    found, w, valid = V.locate(loc, jnp.asarray(prim), jnp.asarray(points), 1)
    found, w = np.asarray(found), np.asarray(w)
    assert np.all(np.asarray(valid))
    if shape == "sphere":
        assert np.mean(found == patches) > 0.97  # points near a cell's edge may lift across it
        return
    np.testing.assert_array_equal(found, patches)
    # Gouraud weights are the interpolation weights of the point itself
    np.testing.assert_allclose(np.einsum("nk,nkc->nc", w, mesh.vertices[mesh.grid_ids[found]]), points, atol=1e-4)
