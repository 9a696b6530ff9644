"""Visibility by shadow rays, and points buried inside closed objects.

V_ij is the fraction of unoccluded shadow rays between stratified, jittered points on the two
patches. A ray goes from x_i + ε n_i to y_j + ε n_j and is blocked by a hit closer than its length
minus ε (ε the scene's epsilon, docs/conventions.md §Epsilon), tested by the oracle's own `intersection.occluded`.
Triangles that lie in a face of the scene's convex hull cannot block a segment between two points
of the hull (the walls of a closed room), so they are left out of the shadow-ray scene
(`occluder_scene`); a scene with nothing else (a closed box) needs no rays at all.
"""

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .. import bvh as bvh_builder
from ..intersection import closest_hit, occluded, surface_at
from ..meshing import PatchMesh
from ..execution import jit
from ..sampling import host_fold_in, host_prng_key
from ..scene import BVH, astype
from ..execution.spread import spread
from .kernels import PatchArrays, _bar, bucket

RAYS_PER_CALL = 32768  # shadow rays per call of the compiled ray caster (one compilation for all)


def _sample_patch(corners, is_triangle, normal, sphere_center, sphere_radius, u):
    """Points on patches (N,) at unit-square samples u (N, R, 2), area-uniform on triangles, and
    the normals there; a patch of a tessellated sphere is lifted onto the true sphere, which is
    what rays see."""
    c = corners
    tri = is_triangle[:, None, None]
    s, t = u[..., 0:1], u[..., 1:2]
    quad = ((1 - s) * (1 - t) * c[:, None, 0] + s * (1 - t) * c[:, None, 1] + s * t * c[:, None, 2]
            + (1 - s) * t * c[:, None, 3])
    r = jnp.sqrt(s)
    triangle = (1 - r) * c[:, None, 0] + r * (1 - t) * c[:, None, 1] + r * t * c[:, None, 2]
    x = jnp.where(tri, triangle, quad)
    center = sphere_center[:, None]
    radius = sphere_radius[:, None, None]
    radial = x - center
    rn = jnp.sqrt(jnp.sum(radial * radial, axis=-1, keepdims=True))
    unit = radial / jnp.where(rn > 0, rn, 1.0)
    on_sphere = radius > 0
    x = jnp.where(on_sphere, center + radius * unit, x)
    n = jnp.where(on_sphere, unit, normal[:, None])
    return x, n


def _strata(key, n, rays):
    """Jittered stratified unit-square samples (n, rays, 2) on a √rays × √rays grid (rays a square)."""
    side = int(round(math.sqrt(rays)))
    k = jnp.arange(rays)
    cell = jnp.stack([k % side, k // side], axis=-1).astype(jnp.float32)
    return (cell[None] + jax.random.uniform(key, (n, rays, 2))) / side


@partial(jax.jit, static_argnames=("rays",))
def _shadow_rays(a, b, eps, key, rays):
    """Shadow rays (origin, direction, t_max), each (N·rays, ...), between stratified points of the
    patches a and b (tuples of per-pair corners, is_triangle, normal, sphere centre and radius)."""
    k1, k2, k3 = jax.random.split(key, 3)
    n = a[0].shape[0]
    ua = _strata(k1, n, rays)
    # pair the strata of the two patches in a random order (a Latin pairing per pair)
    perm = jnp.argsort(jax.random.uniform(k3, (n, rays)), axis=-1)
    ub = jnp.take_along_axis(_strata(k2, n, rays), perm[..., None], axis=1)
    xa, na = _sample_patch(*a, ua)
    xb, nb = _sample_patch(*b, ub)
    o = xa + eps * na
    d = xb + eps * nb - o
    dist = jnp.sqrt(jnp.sum(d * d, axis=-1))
    d = d / jnp.where(dist > 0, dist, 1.0)[..., None]
    return o.reshape(-1, 3), d.reshape(-1, 3), jnp.maximum(dist - eps, 0.0).reshape(-1)


@jax.jit
def _occluded(scene, o, d, t_max):
    return occluded(scene, o, d, t_max)


def cast_shadow_rays(scene, o, d, t_max):
    """occluded(scene, o, d, t_max) for any number of rays, RAYS_PER_CALL at a time (NumPy bool)."""
    n = len(o)
    out = np.zeros(n, bool)
    dtype = scene.tri_v0.dtype
    for s in range(0, n, RAYS_PER_CALL):
        m = min(RAYS_PER_CALL, n - s)
        pad = lambda x: np.concatenate([x[s:s + m], np.repeat(x[s + m - 1:s + m], RAYS_PER_CALL - m, 0)])
        r = _occluded(scene, jnp.asarray(pad(o), dtype), jnp.asarray(pad(d), dtype), jnp.asarray(pad(t_max), dtype))
        out[s:s + m] = np.asarray(r)[:m]
    return out


def _patch_fields(arrays: PatchArrays):
    return tuple(jnp.asarray(x) for x in (arrays.corners, arrays.is_triangle, arrays.normal,
                                         arrays.sphere_center, arrays.sphere_radius))


@jax.jit
def _ray_visibility(scene, a, b, eps, ia, ib, stratum, pair, side, key):
    """Blocked (RAYS_PER_CALL,) for shadow rays between patches a[ia] and b[ib] (per ray), ray k
    in stratum[k] of its pair's side × side grid, `pair` its pair in the call (padding rays a
    larger number): `_shadow_rays` ray for ray, the pairs' counts of rays in the data, so that one
    compiled program casts them for any count (threefry's numbers of a shape are a prefix of a
    longer one's; the Latin pairing sorts each pair's rays by (pair, number) at once)."""
    k1, k2, k3 = jax.random.split(key, 3)
    n = ia.shape[0]
    cell = jnp.stack([stratum % side, stratum // side], axis=-1).astype(jnp.float32)
    ua = (cell + jax.random.uniform(k1, (n, 2))) / side.astype(jnp.float32)
    ub = (cell + jax.random.uniform(k2, (n, 2))) / side.astype(jnp.float32)
    _, _, order = jax.lax.sort((pair, jax.random.uniform(k3, (n,)), jnp.arange(n)), num_keys=2, is_stable=True)
    xa, na = _sample_patch(*(x[ia] for x in a), ua[:, None])
    xb, nb = _sample_patch(*(x[ib] for x in b), ub[order][:, None])
    o = xa + eps * na
    d = xb + eps * nb - o
    dist = jnp.sqrt(jnp.sum(d * d, axis=-1))
    d = d / jnp.where(dist > 0, dist, 1.0)[..., None]
    return occluded(scene, o.reshape(-1, 3), d.reshape(-1, 3), jnp.maximum(dist - eps, 0.0).reshape(-1))


def visibility(scene, a_arr, b_arr, ia, ib, rays, seed=0, progress=False, desc="visibility", bar=None):
    """V (len(ia),): the fraction of `rays` unoccluded shadow rays between patches a_arr[ia] and
    b_arr[ib] (module docstring), RAYS_PER_CALL rays at a time on every local device
    (`execution.spread`); `bar` (optional) counts the pairs."""
    ia = np.asarray(ia, np.int32)
    ib = np.asarray(ib, np.int32)
    n = len(ia)
    out = np.ones(n, np.float32)
    if n == 0:
        return out
    chunk = max(1, RAYS_PER_CALL // rays)
    shared = (jax.tree_util.tree_map(np.asarray, scene), bucket(_patch_fields(a_arr)), bucket(_patch_fields(b_arr)),
              np.asarray(scene.epsilon))
    own = _bar(progress, n, desc) if bar is None else None
    spare = RAYS_PER_CALL - chunk * rays
    stratum = np.concatenate([np.tile(np.arange(rays, dtype=np.int32), chunk), np.zeros(spare, np.int32)])
    pair = np.concatenate([np.repeat(np.arange(chunk, dtype=np.int32), rays), np.full(spare, chunk, np.int32)])
    side = np.int32(round(math.sqrt(rays)))
    # chunk c's key is fold_in(PRNGKey(seed), c), made on the host (sampling.host_fold_in)
    keys = host_fold_in(host_prng_key(seed), np.arange(-(-n // chunk)))

    def calls():
        for c, s in enumerate(range(0, n, chunk)):
            m = min(chunk, n - s)
            per_ray = lambda x: np.concatenate([np.repeat(x[s:s + m], rays), np.repeat(x[s + m - 1], RAYS_PER_CALL - m * rays)])
            yield (per_ray(ia), per_ray(ib), stratum, pair, side, keys[c]), (s, m)

    def put(at, blocked):
        s, m = at
        hits = blocked[:m * rays].reshape(m, rays).sum(axis=1, dtype=np.float32)
        out[s:s + m] = np.float32(1.0) - hits / np.float32(rays)
        for shown in (own, bar):
            if shown:
                shown.update(m)

    spread(_ray_visibility, shared, calls(), put)
    if own:
        own.close()
    return out


def occluder_scene(scene, dtype=jnp.float32):
    """The scene's shadow-ray scene, less the triangles lying in a face of its convex hull.

    A segment between two points of a convex set lies in it, so it can meet a triangle in a face of
    the hull only at the boundary; every shadow ray here runs between points of the hull (offset
    inwards), so those triangles never block one. Returns (scene, has_occluders).
    """
    v0, v1, v2 = (np.asarray(a, np.float64) for a in (scene.tri_v0, scene.tri_v1, scene.tri_v2))
    area = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    real = area > 0
    radius = np.asarray(scene.sphere_radius, np.float64)
    centers = np.asarray(scene.sphere_center, np.float64)
    pts = [v0[real], v1[real], v2[real]]
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
    for c, r in zip(centers, radius):
        if r > 0:
            pts.append(c + r * corners)
    pts = np.concatenate(pts)
    keep = real.copy()
    extent = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) if len(pts) else 1.0
    from scipy.spatial import ConvexHull, QhullError  # here: scipy.spatial is slow to import

    try:
        hull = ConvexHull(pts)
        eq = hull.equations  # n·x + d = 0 on a face, n outward
        tol = 1e-6 * extent
        on_face = np.zeros(len(v0), bool)
        for e in eq:
            dist = np.stack([v0 @ e[:3] + e[3], v1 @ e[:3] + e[3], v2 @ e[:3] + e[3]])
            on_face |= np.all(np.abs(dist) <= tol, axis=0)
        keep &= ~on_face
    except (QhullError, ValueError):
        pass  # flat or tiny scenes: keep every triangle
    has_spheres = bool(np.any(radius > 0))
    idx = np.nonzero(keep)[0]
    has_occluders = len(idx) > 0 or has_spheres
    if len(idx) == 0:
        tv0 = tv1 = tv2 = np.zeros((1, 3))
        tm = np.zeros(1, np.int32)
        tvel = np.zeros((1, 3))
    else:
        tv0, tv1, tv2 = v0[idx], v1[idx], v2[idx]
        tm = np.asarray(scene.tri_material)[idx]
        tvel = np.asarray(scene.tri_velocity)[idx]
    order, bvh = bvh_builder.scene_bvh(tv0, tv1, tv2)
    tv0, tv1, tv2, tm, tvel = tv0[order], tv1[order], tv2[order], tm[order], tvel[order]
    shadow = scene._replace(tri_v0=tv0, tri_v1=tv1, tri_v2=tv2, tri_material=np.asarray(tm, np.int32),
                            tri_velocity=tvel,
                            bvh=BVH(*bvh))
    return astype(shadow, dtype), has_occluders



# --- points inside closed objects (the floor under a block) ----------------------------------

BURIED_TILT_DEG = 60.0


def _back_face_hits_of(scene, o, d):
    hit = closest_hit(scene, o, d)
    sp = surface_at(scene, o, d, hit)
    return jnp.isfinite(hit.t) & (jnp.sum(d * sp.normal, axis=-1) > 0)


_back_face_hits = jit("back_face_hits", _back_face_hits_of)


def buried(scene, points, normals, dtype=jnp.float32, chunk=RAYS_PER_CALL):
    """True for points inside a closed object (a patch of the floor under a block): every one of
    five rays from x + ε n (along n, and four tilted by 60° around it) first meets the back of a
    surface. Such points are never seen and receive nothing; they are left out of a patch's
    radiosity and of the vertices' averages."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    n = len(points)
    if n == 0:
        return np.zeros(0, bool)
    helper = np.where(np.abs(normals[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(normals, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    c, s_ = math.cos(math.radians(BURIED_TILT_DEG)), math.sin(math.radians(BURIED_TILT_DEG))
    dirs = np.stack([normals] + [c * normals + s_ * t for t in (t1, -t1, t2, -t2)], axis=1)  # (n, 5, 3)
    eps = float(np.asarray(scene.epsilon))
    o = np.repeat((points + eps * normals)[:, None], 5, axis=1).reshape(-1, 3)
    d = dirs.reshape(-1, 3)
    full = astype(scene, dtype)
    out = np.zeros(len(o), bool)
    for k in range(0, len(o), chunk):
        m = min(chunk, len(o) - k)
        oo = np.concatenate([o[k:k + m], np.repeat(o[k + m - 1:k + m], chunk - m, 0)])
        dd = np.concatenate([d[k:k + m], np.repeat(d[k + m - 1:k + m], chunk - m, 0)])
        out[k:k + m] = np.asarray(_back_face_hits(full, jnp.asarray(oo, dtype), jnp.asarray(dd, dtype)))[:m]
    return out.reshape(n, 5).all(axis=1)


def exposed_fraction(mesh: PatchMesh, scene, samples=4, dtype=jnp.float32):
    """Share of each patch not buried inside a closed object, from samples × samples points."""
    g = (np.arange(samples) + 0.5) / samples
    s, t = np.meshgrid(g, g, indexing="ij")
    s, t = s.ravel()[None, :, None], t.ravel()[None, :, None]
    c = mesh.corners
    quad = (1 - s) * (1 - t) * c[:, None, 0] + s * (1 - t) * c[:, None, 1] + s * t * c[:, None, 2] + (1 - s) * t * c[:, None, 3]
    r = np.sqrt(s)
    tri = (1 - r) * c[:, None, 0] + r * (1 - t) * c[:, None, 1] + r * t * c[:, None, 2]
    x = np.where(mesh.is_triangle[:, None, None], tri, quad)
    normal = np.repeat(mesh.normal[:, None], x.shape[1], axis=1)
    on_sphere = mesh.sphere_radius > 0
    if np.any(on_sphere):
        radial = x - mesh.sphere_center[:, None]
        unit = radial / np.maximum(np.linalg.norm(radial, axis=-1, keepdims=True), 1e-300)
        x = np.where(on_sphere[:, None, None], mesh.sphere_center[:, None] + mesh.sphere_radius[:, None, None] * unit, x)
        normal = np.where(on_sphere[:, None, None], unit, normal)
    x, normal = x.reshape(-1, 3), normal.reshape(-1, 3)
    # a point inside a closed object lies in that object's box: only those are tested (an object's
    # box, not one triangle's: the floor under a block lies in none of its faces' boxes)
    shadow, _ = occluder_scene(scene, dtype)
    pad = 2 * float(np.asarray(scene.epsilon))
    maybe = np.zeros(len(x), bool)
    for a, b in zip(*object_bounds(shadow, pad)):
        maybe |= np.all((x >= a) & (x <= b), axis=1)
    inside = np.zeros(len(x), bool)
    inside[maybe] = buried(scene, x[maybe], normal[maybe], dtype)
    return 1.0 - inside.reshape(mesh.num_patches, -1).mean(axis=1)


MAX_OBJECTS = 2048  # more separate pieces than this: one box around all the occluders


def object_bounds(shadow, pad):
    """Boxes (lo, hi), (K, 3) each, that hold every closed object of a shadow-ray scene: triangles
    that share a vertex are one piece, and pieces whose boxes (grown by `pad`) touch are one object
    (faces given as separate quads), each sphere its own. Past MAX_OBJECTS pieces, one box."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v = np.stack([np.asarray(shadow.tri_v0), np.asarray(shadow.tri_v1), np.asarray(shadow.tri_v2)], axis=1)
    v = v[np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1) > 0].astype(np.float64)
    lo, hi = [], []
    if len(v):
        _, vertex = np.unique(v.reshape(-1, 3), axis=0, return_inverse=True)
        k = len(v)
        tri = np.repeat(np.arange(k), 3)
        graph = coo_matrix((np.ones(len(tri)), (tri, k + vertex.ravel())), shape=(k + vertex.max() + 1,) * 2)
        n_pieces, label = connected_components(graph, directed=False)
        label = label[:k]
        order = np.argsort(label, kind="stable")
        starts = np.flatnonzero(np.concatenate([[True], np.diff(label[order]) != 0]))
        p_lo = np.minimum.reduceat(v.min(axis=1)[order], starts, axis=0) - pad
        p_hi = np.maximum.reduceat(v.max(axis=1)[order], starts, axis=0) + pad
        if len(p_lo) > MAX_OBJECTS:
            p_lo, p_hi = p_lo.min(axis=0, keepdims=True), p_hi.max(axis=0, keepdims=True)
        else:  # merge pieces whose boxes touch, until none do
            while len(p_lo) > 1:
                touch = np.all((p_lo[:, None] <= p_hi[None]) & (p_hi[:, None] >= p_lo[None]), axis=-1)
                n, group = connected_components(touch, directed=False)
                if n == len(p_lo):
                    break
                p_lo = np.stack([p_lo[group == g].min(axis=0) for g in range(n)])
                p_hi = np.stack([p_hi[group == g].max(axis=0) for g in range(n)])
        lo.append(p_lo)
        hi.append(p_hi)
    s_lo, s_hi = _sphere_bounds(shadow)
    lo.append(s_lo - pad)
    hi.append(s_hi + pad)
    return np.concatenate(lo).astype(np.float64), np.concatenate(hi).astype(np.float64)


def _sphere_bounds(shadow):
    """Boxes (lo, hi) of the real spheres of a shadow-ray scene."""
    r = np.asarray(shadow.sphere_radius)
    c = np.asarray(shadow.sphere_center)
    return (c - r[:, None])[r > 0], (c + r[:, None])[r > 0]


def _real_triangles(shadow):
    """(T', 3, 3) vertices of the triangles of nonzero area of a shadow-ray scene (padding and
    degenerate ones left out), in the scene's order: the occluders of occluder_bounds and
    occluder_planes, chosen once for both so that box k and plane k are the same triangle's."""
    v = np.stack([np.asarray(shadow.tri_v0), np.asarray(shadow.tri_v1), np.asarray(shadow.tri_v2)], axis=1)
    return v[np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1) > 0]


def occluder_bounds(shadow):
    """Bounds (K, 3), (K, 3) of the triangles and spheres of a shadow-ray scene."""
    v = _real_triangles(shadow)
    lo, hi = [v.min(axis=1)], [v.max(axis=1)]
    s_lo, s_hi = _sphere_bounds(shadow)
    lo.append(s_lo)
    hi.append(s_hi)
    return np.concatenate(lo).astype(np.float64), np.concatenate(hi).astype(np.float64)


def occluder_planes(shadow):
    """Planes (K, 4), n·x = c as (n, c), of the occluders of `occluder_bounds` in its order: a
    triangle's own, a sphere's all zero (a plane that separates nothing). A segment whose points all
    lie on one side of a triangle's plane cannot meet it."""
    v = _real_triangles(shadow).astype(np.float64)
    cross = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    length = np.linalg.norm(cross, axis=1)[:, None]
    n = cross / np.where(length > 0, length, np.inf)  # (an area of 0 only in float64: a plane of 0, separating nothing)
    planes = np.concatenate([n, np.sum(n * v[:, 0], axis=1, keepdims=True)], axis=1)
    spheres = np.zeros((len(_sphere_bounds(shadow)[0]), 4))
    return np.concatenate([planes, spheres])
