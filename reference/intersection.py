"""Ray–primitive intersection and the closest hit over a scene.

`intersect_sphere` is the lecture's quadratic in its numerically stable form; `intersect_triangle`
is the watertight test of Woop, Benthin & Wald (JCGT 2013): a ray through a shared edge or vertex
of a closed mesh hits at least one of the triangles that share it, never none. Both take one ray
and broadcast over leading axes with `jnp.vectorize`; `closest_hit` and `occluded` run over a
whole scene, by brute force for a few triangles and through the BVH for meshes.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .bvh import LEAF_SIZE
from .scene import Scene

BRUTE_FORCE_MAX_TRIANGLES = 256  # above this, triangles are traversed through the BVH (below, testing all is cheaper)
BVH_STACK_SIZE = 64


class Hit(NamedTuple):
    """The closest hit along a ray: t = inf where nothing is hit.

    prim < T is a triangle index, prim ≥ T is sphere prim − T; (u, v) are the triangle's
    barycentrics of v1 and v2 (hit = (1−u−v)·v0 + u·v1 + v·v2).
    """

    t: jax.Array
    prim: jax.Array
    u: jax.Array
    v: jax.Array


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)




def intersect_sphere(o, d, center, radius, t_min=0.0):
    """Smallest t > t_min with |o + t d − center| = radius, inf when there is none.

    With Δ = center − o and |d| = 1 the roots are t = O·Δ ± √((O·Δ)² − |Δ|² + r²). The
    discriminant is computed as r² − |Δ − (O·Δ) d|² (no cancellation for distant spheres), and
    the roots as q = b + sign(b)·√disc and c/q (Press et al.; Haines et al., Ray Tracing Gems ch. 7).
    """
    delta = center - o
    b = _dot(d, delta)
    perp = delta - b[..., None] * d
    disc = radius * radius - _dot(perp, perp)
    c = _dot(delta, delta) - radius * radius
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    q = b + jnp.where(b >= 0, sq, -sq)
    t_a = q
    t_b = jnp.where(q != 0, c / jnp.where(q != 0, q, 1.0), q)
    t0 = jnp.minimum(t_a, t_b)
    t1 = jnp.maximum(t_a, t_b)
    hit = (disc >= 0) & (radius > 0)
    t = jnp.where(t0 > t_min, t0, jnp.where(t1 > t_min, t1, jnp.inf))
    return jnp.where(hit, t, jnp.inf)


def _max_axis(d):
    ad = jnp.abs(d)
    return jnp.where((ad[..., 0] >= ad[..., 1]) & (ad[..., 0] >= ad[..., 2]), 0,
                     jnp.where(ad[..., 1] >= ad[..., 2], 1, 2))


def _component(v, k):
    """v[..., k] for an axis index k that broadcasts against v's leading axes (exact: a sum of one term)."""
    return jnp.sum(jnp.where(jnp.arange(3) == jnp.asarray(k)[..., None], v, 0), axis=-1)


class RayShear(NamedTuple):
    """Per-ray constants of the watertight test: axis permutation and shear (Woop et al. 2013)."""

    kx: jax.Array
    ky: jax.Array
    kz: jax.Array
    sx: jax.Array
    sy: jax.Array
    sz: jax.Array


def ray_shear(d):
    kz = _max_axis(d)
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    dz = _component(d, kz)
    # keep the winding: swap x and y when the dominant component is negative
    kx, ky = jnp.where(dz < 0, ky, kx), jnp.where(dz < 0, kx, ky)
    dx = _component(d, kx)
    dy = _component(d, ky)
    return RayShear(kx, ky, kz, dx / dz, dy / dz, 1.0 / dz)


def _permute(p, shear):
    """Vertex relative to the ray origin, in the ray's permuted axes (p: (..., 3))."""
    px = _component(p, shear.kx)
    py = _component(p, shear.ky)
    pz = _component(p, shear.kz)
    return px - shear.sx * pz, py - shear.sy * pz, pz


def _lex_greater(p, q):
    """p > q in lexicographic (x, y, z) order, for (..., 3) arrays."""
    return (p[..., 0] > q[..., 0]) | ((p[..., 0] == q[..., 0]) & (
        (p[..., 1] > q[..., 1]) | ((p[..., 1] == q[..., 1]) & (p[..., 2] > q[..., 2]))))


def _edge_function(p, q, p_world, q_world):
    """px·qy − py·qx, evaluated for the edge's endpoints in a canonical order and negated back.

    The two triangles that share an edge see it in opposite directions; evaluating the same
    expression on the same operands (whatever the compiler fuses, e.g. into an FMA) and flipping
    the sign makes their edge functions exact negatives, which is what watertightness rests on.
    """
    swap = _lex_greater(p_world, q_world)
    ax, ay = jnp.where(swap, q[0], p[0]), jnp.where(swap, q[1], p[1])
    bx, by = jnp.where(swap, p[0], q[0]), jnp.where(swap, p[1], q[1])
    e = ax * by - ay * bx
    return jnp.where(swap, -e, e)


def intersect_triangle_sheared(o, shear, v0, v1, v2, t_min=0.0, t_max=jnp.inf):
    """Watertight ray–triangle test with precomputed ray constants. Returns (t, u, v); t = inf on a miss.

    Edge functions U, V, W of the sheared vertices decide the hit; a ray exactly on an edge
    (an edge function of 0) counts as a hit of both neighbours, so nothing leaks through. A
    degenerate triangle (det = 0) is never hit. The two triangles sharing an edge get exactly
    opposite edge functions for it (see _edge_function), so they never both reject a ray.
    """
    ax, ay, az = _permute(v0 - o, shear)
    bx, by, bz = _permute(v1 - o, shear)
    cx, cy, cz = _permute(v2 - o, shear)
    e_u = _edge_function((cx, cy), (bx, by), v2, v1)
    e_v = _edge_function((ax, ay), (cx, cy), v0, v2)
    e_w = _edge_function((bx, by), (ax, ay), v1, v0)
    neg = (e_u < 0) | (e_v < 0) | (e_w < 0)
    pos = (e_u > 0) | (e_v > 0) | (e_w > 0)
    det = e_u + e_v + e_w
    t_scaled = (e_u * az + e_v * bz + e_w * cz) * shear.sz
    safe_det = jnp.where(det != 0, det, 1.0)
    t = t_scaled / safe_det
    # a zero-area triangle is never hit: det alone, a sum of rounded terms, need not vanish (pbrt-v4)
    area2 = jnp.sum(jnp.cross(v1 - v0, v2 - v0) ** 2, axis=-1)
    hit = ~(neg & pos) & (det != 0) & (area2 > 0) & (t > t_min) & (t < t_max)
    return jnp.where(hit, t, jnp.inf), e_v / safe_det, e_w / safe_det


def intersect_triangle(o, d, v0, v1, v2, t_min=0.0):
    """Watertight ray–triangle intersection: (t, u, v) with hit = (1−u−v)v0 + u v1 + v v2, t = inf on a miss."""
    return intersect_triangle_sheared(o, ray_shear(d), v0, v1, v2, t_min)


def _moved(points, velocity, time):
    return points if time is None else points + velocity * time


def _closest_brute(scene: Scene, o, d, shear, t_min, t_max, time):
    """Closest triangle hit of one ray by testing every triangle."""
    v0 = _moved(scene.tri_v0, scene.tri_velocity, time)
    v1 = _moved(scene.tri_v1, scene.tri_velocity, time)
    v2 = _moved(scene.tri_v2, scene.tri_velocity, time)
    t, u, v = intersect_triangle_sheared(o, shear, v0, v1, v2, t_min, t_max)
    k = jnp.argmin(t)
    return t[k], k.astype(jnp.int32), u[k], v[k]


def _ray_box(o, inv_d, lo, hi, t_max):
    """Slab test; returns the entry distance (inf on a miss)."""
    t0 = (lo - o) * inv_d
    t1 = (hi - o) * inv_d
    t_near = jnp.max(jnp.minimum(t0, t1), axis=-1)
    t_far = jnp.min(jnp.maximum(t0, t1), axis=-1)
    # 1 + 2γ(3) widening keeps the slab test conservative in floating point (pbrt-v4 §6.1.2)
    t_far = t_far * (1 + 2 * 3 * jnp.finfo(o.dtype).eps)
    hit = (t_near <= t_far) & (t_far >= 0) & (t_near < t_max)
    return jnp.where(hit, jnp.maximum(t_near, 0.0), jnp.inf)


def _closest_bvh(scene: Scene, o, d, shear, t_min, t_max, time, leaf_size, any_hit=False):
    """Closest (or, with any_hit, any) triangle hit of one ray through the BVH (stack traversal)."""
    bvh = scene.bvh
    inv_d = 1.0 / jnp.where(d == 0, jnp.finfo(d.dtype).tiny, d)
    dtype = o.dtype
    big = jnp.asarray(t_max, dtype)  # nothing at or beyond t_max counts: any_hit stops at the first closer hit

    def leaf_hits(node, best):
        idx = bvh.first[node] + jnp.arange(leaf_size)
        ok = jnp.arange(leaf_size) < bvh.count[node]
        idx = jnp.where(ok, idx, 0)
        v0 = _moved(scene.tri_v0[idx], scene.tri_velocity[idx], time)
        v1 = _moved(scene.tri_v1[idx], scene.tri_velocity[idx], time)
        v2 = _moved(scene.tri_v2[idx], scene.tri_velocity[idx], time)
        t, u, v = intersect_triangle_sheared(o, shear, v0, v1, v2, t_min, best[0])
        t = jnp.where(ok, t, jnp.inf)
        k = jnp.argmin(t)
        better = t[k] < best[0]
        return jax.tree_util.tree_map(lambda a, b: jnp.where(better, a, b),
                                      (t[k], idx[k].astype(jnp.int32), u[k], v[k]), best)

    def cond(state):
        sp, _, best = state
        done = any_hit & (best[0] < big)
        return (sp > 0) & ~done

    def body(state):
        sp, stack, best = state
        sp = sp - 1
        node = stack[sp]
        t_box = _ray_box(o, inv_d, bvh.lo[node], bvh.hi[node], best[0])
        visit = t_box < best[0]
        is_leaf = bvh.count[node] > 0
        best = jax.lax.cond(visit & is_leaf, leaf_hits, lambda n, b: b, node, best)
        # inner node: push the far child first so the near one is popped next
        left, right = node + 1, bvh.first[node]
        tl = _ray_box(o, inv_d, bvh.lo[left], bvh.hi[left], best[0])
        tr = _ray_box(o, inv_d, bvh.lo[right], bvh.hi[right], best[0])
        near, far = jnp.where(tl <= tr, left, right), jnp.where(tl <= tr, right, left)
        t_near, t_far = jnp.minimum(tl, tr), jnp.maximum(tl, tr)
        inner = visit & ~is_leaf
        push_far = inner & (t_far < best[0])
        stack = stack.at[sp].set(jnp.where(push_far, far, stack[sp]))
        sp = sp + push_far.astype(sp.dtype)
        push_near = inner & (t_near < best[0])
        stack = stack.at[sp].set(jnp.where(push_near, near, stack[sp]))
        sp = sp + push_near.astype(sp.dtype)
        return sp, stack, best

    stack = jnp.zeros(BVH_STACK_SIZE, jnp.int32)
    best = (big, jnp.int32(0), jnp.zeros((), dtype), jnp.zeros((), dtype))
    _, _, best = jax.lax.while_loop(cond, body, (jnp.int32(1), stack, best))
    t = jnp.where(best[0] < big, best[0], jnp.inf)
    return (t,) + best[1:]


def _closest_one(scene: Scene, o, d, t_min, t_max, time, any_hit):
    shear = ray_shear(d)
    if scene.tri_v0.shape[0] > BRUTE_FORCE_MAX_TRIANGLES:
        t_tri, k_tri, u, v = _closest_bvh(scene, o, d, shear, t_min, t_max, time, LEAF_SIZE, any_hit)
    else:
        t_tri, k_tri, u, v = _closest_brute(scene, o, d, shear, t_min, t_max, time)
    centers = _moved(scene.sphere_center, scene.sphere_velocity, time)
    t_sph = intersect_sphere(o, d, centers, scene.sphere_radius, t_min)
    t_sph = jnp.where(t_sph < t_max, t_sph, jnp.inf)
    k_sph = jnp.argmin(t_sph)
    sphere_wins = t_sph[k_sph] < t_tri
    n_tri = scene.tri_v0.shape[0]
    return Hit(
        t=jnp.where(sphere_wins, t_sph[k_sph], t_tri),
        prim=jnp.where(sphere_wins, n_tri + k_sph.astype(jnp.int32), k_tri),
        u=jnp.where(sphere_wins, 0.0, u).astype(o.dtype),
        v=jnp.where(sphere_wins, 0.0, v).astype(o.dtype),
    )


def _batched(fn, scene, o, d, t_min, t_max, time):
    """Map a one-ray function over the leading axes of o and d (t_max, time broadcast)."""
    batch = o.shape[:-1]
    n = 1
    for s in batch:
        n *= s
    o2 = o.reshape(n, 3)
    d2 = d.reshape(n, 3)
    t_max = jnp.broadcast_to(jnp.asarray(t_max, o.dtype), batch).reshape(n)
    if time is None:
        out = jax.vmap(lambda a, b, c: fn(scene, a, b, t_min, c, None))(o2, d2, t_max)
    else:
        time = jnp.broadcast_to(jnp.asarray(time, o.dtype), batch).reshape(n)
        out = jax.vmap(lambda a, b, c, s: fn(scene, a, b, t_min, c, s))(o2, d2, t_max, time)
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), out)


def closest_hit(scene: Scene, o, d, t_max=jnp.inf, time=None, t_min=0.0) -> Hit:
    """The nearest surface along each ray o + t d, t_min < t < t_max (o, d: (..., 3), d unit).

    `time` ∈ [0, 1] (per ray or shared) moves every primitive by velocity × time (motion blur).
    """
    return _batched(lambda s, a, b, lo, hi, tm: _closest_one(s, a, b, lo, hi, tm, False),
                    scene, o, d, t_min, t_max, time)


def occluded(scene: Scene, o, d, t_max, time=None, t_min=0.0):
    """True where some surface lies along o + t d with t_min < t < t_max (shadow rays)."""
    hit = _batched(lambda s, a, b, lo, hi, tm: _closest_one(s, a, b, lo, hi, tm, True),
                   scene, o, d, t_min, t_max, time)
    return hit.t < jnp.asarray(t_max, o.dtype)


class SurfacePoint(NamedTuple):
    """What shading needs at a hit: the point, the outward geometric normal, the material."""

    point: jax.Array  # (..., 3)
    normal: jax.Array  # (..., 3) unit, outward (triangle: (v1−v0)×(v2−v0); sphere: away from centre)
    material: jax.Array  # (...,) int32
    is_sphere: jax.Array  # (...,) bool


def surface_at(scene: Scene, o, d, hit: Hit, time=None) -> SurfacePoint:
    """Hit point and outward unit normal of each hit (garbage but finite where t = inf)."""
    n_tri = scene.tri_v0.shape[0]
    is_sphere = hit.prim >= n_tri
    k_tri = jnp.clip(hit.prim, 0, n_tri - 1)
    k_sph = jnp.clip(hit.prim - n_tri, 0, scene.sphere_center.shape[0] - 1)
    t = jnp.where(jnp.isfinite(hit.t), hit.t, 0.0)
    point = o + t[..., None] * d
    v0 = scene.tri_v0[k_tri]
    e1 = scene.tri_v1[k_tri] - v0
    e2 = scene.tri_v2[k_tri] - v0
    n_tri_geo = jnp.cross(e1, e2)
    center = scene.sphere_center[k_sph]
    if time is not None:
        center = center + scene.sphere_velocity[k_sph] * jnp.asarray(time)[..., None]
    n_sph = point - center
    n = jnp.where(is_sphere[..., None], n_sph, n_tri_geo)
    length = jnp.sqrt(jnp.sum(n * n, axis=-1, keepdims=True))
    n = n / jnp.where(length > 0, length, 1.0)
    material = jnp.where(is_sphere, scene.sphere_material[k_sph], scene.tri_material[k_tri])
    return SurfacePoint(point, n, material.astype(jnp.int32), is_sphere)
