"""Ray–primitive intersection: closed forms, watertightness, BVH against brute force."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gi_oracle.reference import intersection as isect
from gi_oracle.reference.bvh import build_bvh
from gi_oracle.reference.scene import astype
from gi_oracle.scenes import scene_from_dict

jax.config.update("jax_enable_x64", True)


def test_sphere_closed_form_and_rays_from_inside():
    o = jnp.array([0.0, 0.0, 0.0])
    d = jnp.array([0.0, 0.0, 1.0])
    # s = O·Δ ± √((O·Δ)² − |Δ|² + r²) = 5 ± 1
    assert float(isect.intersect_sphere(o, d, jnp.array([0.0, 0.0, 5.0]), 1.0)) == 4.0
    assert float(isect.intersect_sphere(o, d, jnp.array([0.0, 0.0, 0.0]), 2.0)) == 2.0  # from inside
    assert np.isinf(isect.intersect_sphere(o, d, jnp.array([0.0, 0.0, -5.0]), 1.0))  # behind
    assert np.isinf(isect.intersect_sphere(o, d, jnp.array([0.0, 2.0, 5.0]), 1.0))  # misses
    # a distant small sphere: the stable discriminant keeps full precision
    t = isect.intersect_sphere(o, d, jnp.array([0.0, 0.0, 1e7]), 1.0)
    assert float(t) == pytest.approx(1e7 - 1.0, rel=1e-15)


def test_triangle_barycentrics_follow_the_contract():
    v0, v1, v2 = jnp.array([0.0, 0, 0]), jnp.array([1.0, 0, 0]), jnp.array([0.0, 1, 0])
    t, u, v = isect.intersect_triangle(jnp.array([0.2, 0.3, -2.0]), jnp.array([0.0, 0, 1]), v0, v1, v2)
    assert (float(t), float(u), float(v)) == pytest.approx((2.0, 0.2, 0.3))
    # back faces are hit too
    t, u, v = isect.intersect_triangle(jnp.array([0.2, 0.3, 2.0]), jnp.array([0.0, 0, -1]), v0, v1, v2)
    assert float(t) == pytest.approx(2.0)
    # degenerate triangle: never hit
    t, _, _ = isect.intersect_triangle(jnp.array([0.0, 0, -1]), jnp.array([0.0, 0, 1]), v0, v0, v2)
    assert np.isinf(t)


def _grid_mesh(n, rng):
    """A closed, bumpy, star-shaped mesh: a latitude-longitude sphere with random radii (shared vertices)."""
    verts, faces = [], []
    # latitude-longitude sphere with shared vertices
    lat, lon = n, 2 * n
    for a in range(lat + 1):
        th = np.pi * a / lat
        for b in range(lon):
            ph = 2 * np.pi * b / lon
            r = 1.0 + 0.1 * rng.random() if 0 < a < lat else 1.0  # one point at each pole
            verts.append([r * np.sin(th) * np.cos(ph), r * np.cos(th), r * np.sin(th) * np.sin(ph)])
    idx = lambda a, b: a * lon + (b % lon)
    for a in range(lat):
        for b in range(lon):
            p, q, r_, s = idx(a, b), idx(a, b + 1), idx(a + 1, b + 1), idx(a + 1, b)
            if a > 0:
                faces.append((p, r_, q))
            if a < lat - 1:
                faces.append((p, s, r_))
    return np.array(verts), np.array(faces)


def _scene_of(tris):
    shapes = [{"type": "triangle", "vertices": t.tolist(), "material": "m"} for t in tris]
    return scene_from_dict({
        "format": "gi-oracle-scene", "version": 1,
        "camera": {"position": [0, 0, -5], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 40,
                   "width": 4, "height": 4},
        "materials": {"m": {"kd": 0.5}}, "shapes": shapes})


def test_closed_mesh_has_no_leaks_from_inside():
    """Rays from the centre of a closed mesh aimed at its vertices and edge midpoints always hit."""
    rng = np.random.default_rng(1)
    v, f = _grid_mesh(10, rng)
    loaded = _scene_of(v[f])
    scene = astype(loaded.scene, jnp.float32)
    targets = np.concatenate([v, 0.5 * (v[f[:, 0]] + v[f[:, 1]]), 0.5 * (v[f[:, 1]] + v[f[:, 2]])])
    o = np.zeros_like(targets) + rng.normal(scale=1e-3, size=3)
    d = targets - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit = isect.closest_hit(scene, jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32))
    assert loaded.scene.tri_v0.shape[0] > isect.BRUTE_FORCE_MAX_TRIANGLES  # through the BVH
    assert np.all(np.isfinite(hit.t)), f"{np.sum(~np.isfinite(hit.t))} of {len(d)} rays leaked"


def test_bvh_and_brute_force_find_the_same_hits():
    rng = np.random.default_rng(2)
    n = 300
    centre = rng.uniform(-1, 1, (n, 1, 3))
    tris = centre + 0.2 * rng.normal(size=(n, 3, 3))
    loaded = _scene_of(tris)
    scene = astype(loaded.scene, jnp.float64)
    o = rng.uniform(-3, 3, (2000, 3))
    d = rng.normal(size=(2000, 3))
    d[:1000] = tris[rng.integers(0, n, 1000)].mean(axis=1) - o[:1000]  # half aimed at triangles
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit = isect.closest_hit(scene, jnp.asarray(o), jnp.asarray(d))
    # brute force over the same (reordered) triangles
    t_all, _, _ = isect.intersect_triangle(jnp.asarray(o)[:, None], jnp.asarray(d)[:, None],
                                           scene.tri_v0[None], scene.tri_v1[None], scene.tri_v2[None])
    t_brute = np.min(np.asarray(t_all), axis=1)
    assert np.isfinite(t_brute).sum() > 1000
    # the same hits; t agrees to rounding (the two code paths may fuse multiply-adds differently)
    np.testing.assert_array_equal(np.isfinite(np.asarray(hit.t)), np.isfinite(t_brute))
    np.testing.assert_allclose(np.asarray(hit.t), t_brute, rtol=1e-12)
    blocked = isect.occluded(scene, jnp.asarray(o), jnp.asarray(d), 2.0)
    np.testing.assert_array_equal(np.asarray(blocked), t_brute < 2.0)


def test_bvh_nodes_bound_their_triangles():
    rng = np.random.default_rng(3)
    v0, v1, v2 = (rng.normal(size=(500, 3)) for _ in range(3))
    order, lo, hi, first, count = build_bvh(v0, v1, v2)
    assert sorted(order) == list(range(500))
    tri = np.stack([v0, v1, v2], 1)[order]
    for k in np.nonzero(count)[0]:
        pts = tri[first[k]:first[k] + count[k]].reshape(-1, 3)
        assert np.all(pts >= lo[k] - 1e-12) and np.all(pts <= hi[k] + 1e-12)
    assert count.sum() == 500


def test_spawned_rays_do_not_rehit_their_surface():
    """Rays leaving a hit point offset by ε·N never hit the surface they left (docs/conventions.md §Epsilon)."""
    loaded = scene_from_dict({
        "format": "gi-oracle-scene", "version": 1,
        "camera": {"position": [0, 0, -5], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 40, "width": 4, "height": 4},
        "materials": {"m": {"kd": 0.5}},
        "shapes": [{"type": "sphere", "center": [0, 0, 0], "radius": 1, "material": "m"},
                   {"type": "quad", "vertices": [[-9, -1, 9], [9, -1, 9], [9, -1, -9], [-9, -1, -9]], "material": "m"}]})
    scene = astype(loaded.scene, jnp.float32)
    rng = np.random.default_rng(4)
    o = np.concatenate([rng.uniform(-3, 3, (4000, 2)), np.full((4000, 1), -5.0)], 1)[:, [0, 1, 2]]
    d = np.array([0, 0, 1.0]) + 0.3 * rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o, d = jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32)
    hit = isect.closest_hit(scene, o, d)
    ok = np.isfinite(np.asarray(hit.t))
    surf = isect.surface_at(scene, o, d, hit)
    n = np.where((np.sum(np.asarray(surf.normal) * np.asarray(d), -1) < 0)[:, None], surf.normal, -surf.normal)
    new_d = rng.normal(size=(4000, 3))
    new_d = np.where((np.sum(new_d * n, -1) < 0)[:, None], -new_d, new_d)  # into the hemisphere of N
    new_d /= np.linalg.norm(new_d, axis=1, keepdims=True)
    start = np.asarray(surf.point) + float(scene.epsilon) * n
    again = isect.closest_hit(scene, jnp.asarray(start, jnp.float32), jnp.asarray(new_d, jnp.float32))
    same = (np.asarray(again.prim) == np.asarray(hit.prim)) & np.isfinite(np.asarray(again.t))
    # a sphere can be hit again on its far side only when the ray goes into it, which it never does here
    assert ok.sum() > 1000 and not np.any(same & ok)


def test_closed_small_mesh_has_no_leaks_through_the_brute_force_kernel():
    """The tiled brute-force kernel keeps the test watertight: rays from inside a closed mesh of fewer
    than BRUTE_FORCE_MAX_TRIANGLES triangles, aimed exactly at its vertices and edge midpoints, all hit."""
    rng = np.random.default_rng(5)
    v, f = _grid_mesh(6, rng)
    v[np.abs(v) < 1e-12] = 0.0  # sin π ≠ 0 in floating point: without this the poles are 1e-16-wide holes
    loaded = _scene_of(v[f])
    assert loaded.scene.tri_v0.shape[0] <= isect.BRUTE_FORCE_MAX_TRIANGLES
    targets = np.concatenate([v, 0.5 * (v[f[:, 0]] + v[f[:, 1]]), 0.5 * (v[f[:, 1]] + v[f[:, 2]])])
    for dtype in (jnp.float32, jnp.float64):
        scene = astype(loaded.scene, dtype)
        o = np.zeros_like(targets) + rng.normal(scale=1e-3, size=3)
        d = targets - o
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        hit = isect.closest_hit(scene, jnp.asarray(o, dtype), jnp.asarray(d, dtype))
        assert np.all(np.isfinite(hit.t)), f"{np.sum(~np.isfinite(hit.t))} of {len(d)} rays leaked ({dtype.__name__})"
        blocked = isect.occluded(scene, jnp.asarray(o, dtype), jnp.asarray(d, dtype), jnp.full(len(d), 10.0, dtype))
        assert np.all(np.asarray(blocked))


def test_closest_hit_keeps_any_leading_shape_under_vmap():
    """Callers pass rays of any leading shape, also under vmap: the tiles are cut back to it."""
    rng = np.random.default_rng(6)
    tris = rng.uniform(-1, 1, (40, 1, 3)) + 0.3 * rng.normal(size=(40, 3, 3))
    scene = astype(_scene_of(tris).scene, jnp.float64)
    o = rng.uniform(-3, 3, (3, 5, 70, 3))
    d = rng.normal(size=(3, 5, 70, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    flat = isect.closest_hit(scene, jnp.asarray(o.reshape(-1, 3)), jnp.asarray(d.reshape(-1, 3)))
    shaped = jax.vmap(lambda a, b: isect.closest_hit(scene, a, b))(jnp.asarray(o), jnp.asarray(d))
    assert shaped.t.shape == (3, 5, 70) and shaped.prim.shape == (3, 5, 70)
    assert np.isfinite(np.asarray(flat.t)).sum() > 20
    np.testing.assert_array_equal(np.asarray(shaped.t).ravel(), np.asarray(flat.t))
    np.testing.assert_array_equal(np.asarray(shaped.prim).ravel(), np.asarray(flat.prim))


def test_traversal_links_walk_every_node_once_in_each_octant():
    """bvh.traversal_links: for each of the 8 octants, following hit links from the root (a ray that
    enters every box) visits every node once, parents before children, and ends past the last node;
    a node's miss link is the first node after its subtree in that walk; the nearer child (by box
    centre along the octant's diagonal) comes first."""
    from gi_oracle.reference.bvh import OCTANT_SIGNS, traversal_links

    rng = np.random.default_rng(5)
    v0, v1, v2 = (rng.normal(size=(700, 3)) for _ in range(3))
    order, lo, hi, first, count = build_bvh(v0, v1, v2)
    hit, miss = traversal_links(lo, hi, first, count)
    n = len(count)
    assert hit.shape == miss.shape == (8, n) and hit.dtype == np.int32
    for s in range(8):
        walk, k = [], 0
        while k < n:
            walk.append(k)
            k = int(hit[s, k])
        assert sorted(walk) == list(range(n))
        position = {node: i for i, node in enumerate(walk)}
        size = np.ones(n, int)
        for node in reversed(range(n)):  # subtree sizes (children come after parents)
            if count[node] == 0:
                size[node] = 1 + size[node + 1] + size[first[node]]
        for node in range(n):
            after = position[node] + size[node]
            assert int(miss[s, node]) == (walk[after] if after < n else n)
            if count[node] == 0:
                near = int(hit[s, node])
                far = first[node] if near == node + 1 else node + 1
                assert near in (node + 1, first[node])
                c_near, c_far = lo[near] + hi[near], lo[far] + hi[far]
                assert (c_near - c_far) @ OCTANT_SIGNS[s] <= 0


def test_bvh_of_coincident_triangles_splits_at_the_median():
    """Centroids that no SAH bin boundary separates (1000 copies of one triangle) still build a tree
    of leaves of at most LEAF_SIZE that holds every triangle once."""
    from gi_oracle.reference.bvh import LEAF_SIZE

    v0 = np.zeros((1000, 3))
    v1, v2 = np.tile([1.0, 0, 0], (1000, 1)), np.tile([0, 1.0, 0], (1000, 1))
    order, lo, hi, first, count = build_bvh(v0, v1, v2)
    assert sorted(order) == list(range(1000)) and count.sum() == 1000
    assert count.max() <= LEAF_SIZE and len(count) < 2 * 1000 / (LEAF_SIZE / 2)
