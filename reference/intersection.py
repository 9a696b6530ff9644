"""Ray–primitive intersection and the closest hit over a scene.

`intersect_sphere` is the lecture's quadratic in its numerically stable form; `intersect_triangle`
is the watertight test of Woop, Benthin & Wald (JCGT 2013): a ray through a shared edge or vertex
of a closed mesh hits at least one of the triangles that share it, never none. Both take one ray
and broadcast over leading axes.

`closest_hit` and `occluded` run over a whole scene, and every method goes through them. The rays
go in tiles of RAY_TILE, laid out component by component so that XLA vectorises along the tile;
the same watertight test runs as dense (triangles × tile) arrays. Small scenes are brute force over
Morton-ordered chunks of triangles, a chunk skipped when no ray of the tile meets its box; meshes
go through the BVH, each tile's rays stepping together down skip pointers, the rays that reach a leaf
queued and their leaves tested a queue at a time (the queued rays gathered side by side), and the
last rays still walking gathered into narrower tiles, so that neither the leaf tests nor the long
tail of a tile's walk run over idle lanes. Everything that depends on the triangles only (edge
orders, boxes: `scene_constants`) is computed once per call, not per ray, and for a call from
Python once per placed scene.

The BVH walk as measured (200k-triangle torus in the Cornell room, 32768 rays, one device, A/B
against the walk that tested every lane's leaf at once, CPU seconds, a loaded 2-core machine): the
leaf queue 1.2–1.4× on every kind of ray; the narrower tail tiles a further 1.4–1.7× on diffuse and
1.25× on shadow rays; gathering node boxes as rows 1.06–1.2×. Tried and not kept: walking two or
four steps per loop iteration (0.94–1.0×), leaves of 8 or 12 triangles (diffuse 0.70×, 0.75×),
gathering a leaf's triangles as one contiguous block per ray (no faster than row by row).

The triangle test itself, per pair of ray and triangle: the sheared coordinates pick the ray's axes
(two selects a component) rather than dot products with a mostly-zero basis, and the mask and t are
made in one expression so that XLA evaluates the edge functions once (184 -> 101 operations per
pair in the compiled kernel); a shadow ray's tile skips the winner's barycentrics.

A call from Python (not under a trace: a user's script, the radiosity's visibility) does its own
work on the host: the scene is placed on the devices once and reused while its arrays are the same
(`_placed_scene`), the rays of a mesh are put in a coherent order by a NumPy radix sort
(`_coherent_order_host`), and the tiles are dealt to the devices in turn, tile b to device b mod k,
so that a part of the image that is costly (the mesh) is shared by every device.
"""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .bvh import BRUTE_FORCE_MAX_TRIANGLES, LEAF_SIZE
from .scene import Scene

LEAF_BATCH = 0.5  # fraction of the rays still going that must hold a leaf before leaves are tested (or a full queue)
LEAF_QUEUE = 128  # most rays whose leaves are tested at once, gathered side by side: (16 × 128) dense work (measured against 64 and 256)
WALK_WIDTHS = (128, 32)  # once no more rays than these are going, they walk on gathered into a tile this wide (queue: a quarter); (256, 64) and (128, 32, 8) measured alike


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


# --- the kernels: rays in cache-sized tiles, laid out component by component (struct of arrays),
# so that every operation below runs along a tile of rays, the axis XLA vectorises.

SORT_RAYS = True  # BVH scenes: rays regrouped by origin and direction before tiling (callers' order is kept; on the host for a call from Python)
RAY_TILE = 512  # rays per tile on a CPU: a tile's working set (a few dozen arrays of RAY_TILE floats) stays in L2 (measured against 128, 256 and 1024: bench intersect, path)
ACCELERATOR_RAY_TILE = 65536  # on a GPU, tiles run one after another too: each must fill the device
SPREAD_MIN_TILES = 5  # a call from Python of fewer whole tiles runs on one device: a program mapped over the devices costs ~1 ms more to call (Cornell box, 2 devices against 1: 1024 rays 1.8 against 0.6 ms, 2048 rays 1.9 against 0.7 ms)
_EDGES_FROM = (2, 0, 1)  # edge functions U, V, W run over the edges v2→v1, v0→v2, v1→v0
_EDGES_TO = (1, 2, 0)


class TriangleConstants(NamedTuple):
    """What the watertight test needs of each triangle and depends on the triangle only (O(T) work,
    done once per call rather than once per ray and triangle), one row of 16 per triangle so that a
    BVH leaf gathers each of its triangles in one piece: v0, v1, v2 (9), velocity (3), the swap flag
    of edge U, V, W (3: evaluated from its other end, the canonical order), valid (1: nonzero area;
    a zero-area triangle is never hit, pbrt-v4)."""

    rows: jax.Array  # (T, 16)


ROW_VELOCITY, ROW_SWAP, ROW_VALID = 9, 12, 15


def triangle_constants(v0, v1, v2, velocity) -> TriangleConstants:
    """Per-triangle constants. The canonical order of each edge is that of its endpoints at rest: both
    triangles that share an edge see the same endpoints, so they evaluate it on the same operands."""
    vertices = jnp.stack([v0, v1, v2], axis=1)
    swap = jnp.stack([_lex_greater(vertices[:, a], vertices[:, b]) for a, b in zip(_EDGES_FROM, _EDGES_TO)], axis=1)
    normal = jnp.cross(v1 - v0, v2 - v0)
    # three terms written out: XLA made jnp.sum over the axis of 3 a YNNPACK reduction, 11 ms of a call on 200k triangles
    area2 = normal[:, 0] ** 2 + normal[:, 1] ** 2 + normal[:, 2] ** 2
    dtype = v0.dtype
    return TriangleConstants(jnp.concatenate([vertices.reshape(-1, 9), velocity.astype(dtype), swap.astype(dtype),
                                              (area2 > 0).astype(dtype)[:, None]], axis=1))


class RayFrame(NamedTuple):
    """A tile of rays, component by component: origin, permuted axes and shear of Woop et al. (2013).

    A vertex p relative to the origin, r = p − o, has sheared coordinates z = r_kz, x = r_kx − S_x z,
    y = r_ky − S_y z: each component picked by the ray's axis (two selects) rather than dotted with
    a basis vector (three products, two of them by zero)."""

    o: jax.Array  # (3, R)
    kx: jax.Array  # (R,) int32
    ky: jax.Array  # (R,) int32
    kz: jax.Array  # (R,) int32
    sx: jax.Array  # (R,)
    sy: jax.Array  # (R,)
    sz: jax.Array  # (R,)


def ray_frame(o, d) -> RayFrame:
    """RayFrame of rays o, d: (R, 3)."""
    shear = ray_shear(d)
    return RayFrame(o.T, shear.kx, shear.ky, shear.kz, shear.sx, shear.sy, shear.sz)


def _triangles_tile(frame: RayFrame, rows, time, t_min, t_max):
    """The watertight test of C triangles against each ray of a tile, all at once.

    rows (C, R|1, 16): TriangleConstants rows, the same C triangles for every ray (R = 1) or C per
    ray (a BVH leaf). Returns (hit, t, e_v, e_w, det), (C, R) each, hit where t_min < t < t_max, t = inf elsewhere.
    Every vertex's sheared coordinates come from the same expression, and each edge function from
    its endpoints in canonical order, so whatever XLA fuses, two triangles sharing an edge give it
    exactly opposite values and nothing leaks between them. Written component by component, (C, R)
    arrays only: XLA fuses it into a few vectorised loops."""
    o = frame.o
    first = [(frame.kx == 0, frame.kx == 1), (frame.ky == 0, frame.ky == 1), (frame.kz == 0, frame.kz == 1)]

    def sheared(j):
        p = [rows[..., 3 * j + c] for c in range(3)]
        if time is not None:
            p = [p[c] + rows[..., ROW_VELOCITY + c] * time for c in range(3)]
        r = [p[c] - o[c] for c in range(3)]
        x, y, z = (jnp.where(is0, r[0], jnp.where(is1, r[1], r[2])) for is0, is1 in first)
        return x - frame.sx * z, y - frame.sy * z, z

    xyz = [sheared(j) for j in range(3)]

    def edge(i):
        (px, py, _), (qx, qy, _) = xyz[_EDGES_FROM[i]], xyz[_EDGES_TO[i]]
        sw = rows[..., ROW_SWAP + i] > 0
        ax, ay = jnp.where(sw, qx, px), jnp.where(sw, qy, py)
        bx, by = jnp.where(sw, px, qx), jnp.where(sw, py, qy)
        e = ax * by - ay * bx
        return jnp.where(sw, -e, e)

    e_u, e_v, e_w = edge(0), edge(1), edge(2)
    neg = (e_u < 0) | (e_v < 0) | (e_w < 0)
    pos = (e_u > 0) | (e_v > 0) | (e_w > 0)
    det = e_u + e_v + e_w
    t_scaled = (e_u * xyz[0][2] + e_v * xyz[1][2] + e_w * xyz[2][2]) * frame.sz
    # t is masked where it is made, and the range test reads the masked t: XLA then computes the edge
    # functions once per pair (with `hit` and `t` as two results it evaluated them twice, 184 against
    # 116 (C, R) operations per tile, the same hits bit for bit)
    inside = ~(neg & pos) & (det != 0) & (rows[..., ROW_VALID] > 0)
    t = jnp.where(inside, t_scaled / jnp.where(det != 0, det, 1.0), jnp.inf)
    t = jnp.where((t > t_min) & (t < t_max), t, jnp.inf)
    return t < jnp.inf, t, e_v, e_w, det


TRIANGLE_CHUNK = 32  # triangles tested at once against a tile: (32 × RAY_TILE) arrays, skipped together


def _nearest(hit, t, index, best_t, best_prim):
    """Fold the nearest of C candidates (C, R) into the running closest hit (first index on ties)."""
    t = jnp.where(hit, t, jnp.inf)
    t_k = jnp.min(t, axis=0)
    # the first candidate at the minimum, by two plain reductions (an argmin is a slower variadic one)
    prim = jnp.min(jnp.where(t == t_k, index, jnp.iinfo(jnp.int32).max), axis=0)
    closer = t_k < best_t
    return jnp.where(closer, t_k, best_t), jnp.where(closer, prim, best_prim)


def _per_ray(tris: TriangleConstants, k):
    """The rows (C, R, 16) of triangles k (C, R): C per ray."""
    return tris.rows[k]


def _brute_force_tile(tris: TriangleConstants, boxes, frame: RayFrame, inv_d, time, t_min, best_t, best_prim, any_hit):
    """Running minimum over the triangles, TRIANGLE_CHUNK at a time for the whole tile. The triangles
    are in Morton order, so a chunk is a compact cluster: a chunk whose box no ray of the tile meets
    before its closest hit so far is skipped (a tile of neighbouring rays misses most of a room).
    Shadow rays (any_hit) stop as soon as every ray of the tile is blocked."""
    n_chunks = tris.rows.shape[0] // TRIANGLE_CHUNK
    t_max = best_t

    def test(args):
        c, best = args
        rows = jax.lax.dynamic_slice_in_dim(tris.rows, c * TRIANGLE_CHUNK, TRIANGLE_CHUNK)[:, None]
        hit, t, *_ = _triangles_tile(frame, rows, time, t_min, best[0])
        index = c * TRIANGLE_CHUNK + jnp.arange(TRIANGLE_CHUNK, dtype=jnp.int32)[:, None]
        return _nearest(hit, t, index, *best)

    def body(c, best):
        reach = _slab(frame.o, inv_d, boxes[0][c][:, None], boxes[1][c][:, None], best[0])
        return jax.lax.cond(jnp.any(reach < best[0]), test, lambda a: a[1], (c, best))

    if not any_hit:  # (a loop even for one chunk: XLA fuses the test worse outside the cond)
        return jax.lax.fori_loop(0, n_chunks, body, (best_t, best_prim))
    _, best = jax.lax.while_loop(lambda s: (s[0] < n_chunks) & ~jnp.all(s[1][0] < t_max),
                                 lambda s: (s[0] + 1, body(s[0], s[1])), (jnp.int32(0), (best_t, best_prim)))
    return best


def _spread_bits(x):
    """The low 10 bits of x (uint32) moved to every third bit: b_i to bit 3i (four shift-and-mask
    steps, the "part1by2" of Morton coding, where a loop over the bits took ten)."""
    for shift, mask in ((16, 0x030000FF), (8, 0x0300F00F), (4, 0x030C30C3), (2, 0x09249249)):
        x = (x | (x << shift)) & mask
    return x


def _morton(p, lo, hi, bits, xp=jnp):
    """Morton code (3·bits bits, bits ≤ 10, uint32) of points p (N, 3) quantised in the box [lo, hi];
    `xp` the array module (NumPy for the host's sort of a call's rays)."""
    q = xp.clip((p - lo) / xp.where(hi > lo, hi - lo, 1.0) * (2 ** bits), 0, 2 ** bits - 1).astype(xp.uint32)
    return _spread_bits(q[..., 0]) | (_spread_bits(q[..., 1]) << 1) | (_spread_bits(q[..., 2]) << 2)


def _chunk_boxes(tris: TriangleConstants):
    """(lo, hi) (n_chunks, 3) of each chunk of TRIANGLE_CHUNK triangles, over the shutter (time 0 to 1)."""
    vertices = tris.rows[:, :9].reshape(-1, 3, 3)
    v = jnp.concatenate([vertices, vertices + tris.rows[:, None, ROW_VELOCITY:ROW_VELOCITY + 3]], axis=1)  # (T, 6, 3)
    v = jnp.where(tris.rows[:, ROW_VALID, None, None] > 0, v, jnp.nan)  # padding bounds nothing
    v = v.reshape(-1, TRIANGLE_CHUNK * 6, 3)
    return jnp.nanmin(v, axis=1), jnp.nanmax(v, axis=1)


def _slab(frame_o, inv_d, lo, hi, t_max):
    """Slab test of each ray against its box (lo, hi: (3, R)); the entry distance, inf on a miss."""
    t0 = (lo - frame_o) * inv_d
    t1 = (hi - frame_o) * inv_d
    t_near = jnp.max(jnp.minimum(t0, t1), axis=0)
    t_far = jnp.min(jnp.maximum(t0, t1), axis=0)
    # 1 + 2γ(3) widening keeps the slab test conservative in floating point (pbrt-v4 §6.1.2)
    t_far = t_far * (1 + 2 * 3 * jnp.finfo(lo.dtype).eps)
    hit = (t_near <= t_far) & (t_far >= 0) & (t_near < t_max)
    return jnp.where(hit, jnp.maximum(t_near, 0.0), jnp.inf)


class _Walkers(NamedTuple):
    """The rays of a tile that walk the BVH, lane by lane: what each needs besides its state."""

    frame: RayFrame
    inv_d: jax.Array  # (3, R)
    base: jax.Array  # (R,) octant × N: where the ray's links start
    time: jax.Array  # (R,) or None
    t_max: jax.Array  # (R,) the ray's own end (a shadow ray is done once it is hit before it)


def _gathered_lanes(mask, width):
    """The first `width` lanes where `mask` (R,) holds, side by side: (lane, used, at), (width,) each;
    lane R marks an empty slot (used False), `at` is lane clamped to a valid index for gathers."""
    n = mask.shape[0]
    rank = jnp.cumsum(mask.astype(jnp.int32)) - 1
    lane = jnp.full(width, n, jnp.int32).at[jnp.where(mask, rank, width)].set(jnp.arange(n, dtype=jnp.int32),
                                                                             mode="drop")
    return lane, lane < n, jnp.minimum(lane, n - 1)


def _lanes(x, at):
    """Lanes `at` of a per-lane array (R,) or (3, R)."""
    return None if x is None else x[..., at]


def _bvh_walk(tris, bvh, rays: _Walkers, state, t_min, any_hit, queue, until):
    """Rounds of walking and leaf tests (see _bvh_tile) while more than `until` rays are still going."""
    n_nodes = bvh.count.shape[0]
    n_rays = rays.frame.sz.shape[0]
    hit_link, miss_link = bvh.hit.reshape(-1), bvh.miss.reshape(-1)
    slots = jnp.arange(LEAF_SIZE, dtype=jnp.int32)[:, None]

    def test_leaves(leaf, best):
        """The leaves of the first `queue` rays holding one, tested as (LEAF_SIZE × queue) dense work."""
        lane, used, at = _gathered_lanes(leaf >= 0, queue)
        node = jnp.where(used, leaf[at], 0)
        ok = used & (slots < bvh.count[node])
        k = jnp.where(ok, bvh.first[node] + slots, 0)  # (LEAF_SIZE, queue)
        sub = RayFrame(*(_lanes(x, at) for x in rays.frame))
        sub_best = (best[0][at], best[1][at])
        hit, t, *_ = _triangles_tile(sub, _per_ray(tris, k), _lanes(rays.time, at), t_min, sub_best[0])
        new_t, new_prim = _nearest(hit & ok, t, k, *sub_best)
        put = jnp.where(used, lane, n_rays)
        best = (best[0].at[put].set(new_t, mode="drop"), best[1].at[put].set(new_prim, mode="drop"))
        return leaf.at[put].set(-1, mode="drop"), best

    def going(node, best):
        return (node < n_nodes) & ~(any_hit & (best[0] < rays.t_max))

    def walking(state):
        node, leaf, best = state
        return going(node, best) & (leaf < 0)

    def step(state):
        node, leaf, best = state
        walk = walking(state)
        at = jnp.minimum(node, n_nodes - 1)
        # rows gathered, then the small (R, 3) turned: bvh.lo.T would copy the whole (3, N) per tile
        enter = walk & (_slab(rays.frame.o, rays.inv_d, bvh.lo[at].T, bvh.hi[at].T, best[0]) < best[0])
        is_leaf = bvh.count[at] > 0
        leaf = jnp.where(enter & is_leaf, at, leaf)
        node = jnp.where(walk, jnp.where(enter, hit_link[rays.base + at], miss_link[rays.base + at]), node)
        return node, leaf, best

    def leaves_wait(state):
        """Keep walking while the queue is not full and fewer than LEAF_BATCH of the rays still going hold a leaf."""
        node, leaf, best = state
        holding = jnp.sum(leaf >= 0)
        still = jnp.sum(walking(state))
        return (still > 0) & (holding < queue) & ((holding == 0) | (holding < LEAF_BATCH * (holding + still)))

    def round_(state):
        # the walk and the leaf tests are separate loops, not a lax.cond: a cond's branch that reads
        # the triangles would pass (and XLA may copy) the whole triangle array at every step
        node, leaf, best = jax.lax.while_loop(leaves_wait, step, state)
        on = ~(any_hit & (best[0] < rays.t_max))
        leaf, best = test_leaves(jnp.where(on, leaf, -1), best)
        return node, leaf, best

    def live(state):
        node, leaf, best = state
        return jnp.sum(going(node, best) | (leaf >= 0)) > until

    return jax.lax.while_loop(live, round_, state)


def _bvh_tile(tris: TriangleConstants, bvh, frame: RayFrame, d, time, t_min, best_t, best_prim, any_hit):
    """Closest (any, for shadow rays) hit of each ray of the tile through the BVH, without a stack:
    each ray walks the nodes depth first, nearer child first for its direction's octant, down into
    a box it meets before its closest hit so far, else on to the node's miss link (skip pointers,
    Smits 1998, one set per octant). Per step and ray: one node's box and no stack traffic, which
    is what a tile of lanes stepping together under XLA wants. A ray that reaches a leaf waits there
    until a queue's worth of rays (or LEAF_BATCH of those still going) hold one; then up to a queue
    of them, gathered side by side, have their leaves tested at once (the rest keep theirs for the
    next test). The walk of a tile has a long tail (a few rays graze many boxes); once no more than
    a narrower width's rays are still going, they are gathered into that width and walk on there
    (WALK_WIDTHS), the steps and leaf tests of the tail costing a fraction of the whole tile's.
    Each ray's walk depends on that ray alone, not on the others of its tile."""
    n_nodes = bvh.count.shape[0]
    octant = _octant(d[0], d[1], d[2]).astype(jnp.int32)
    inv_d = 1.0 / jnp.where(d == 0, jnp.finfo(d.dtype).tiny, d)
    rays = _Walkers(frame, inv_d, octant * n_nodes, time, best_t)
    n_rays = frame.sz.shape[0]
    widths = [n_rays] + [w for w in WALK_WIDTHS if w < n_rays]

    def walk(level, rays, state):
        width = widths[level]
        queue = min(LEAF_QUEUE, width) if level == 0 else min(LEAF_QUEUE, widths[level] // 4)
        if level + 1 == len(widths):
            return _bvh_walk(tris, bvh, rays, state, t_min, any_hit, queue, 0)
        narrow = widths[level + 1]
        node, leaf, best = _bvh_walk(tris, bvh, rays, state, t_min, any_hit, queue, narrow)
        # the rays still going, gathered into the narrower width (lane `width`: an empty slot)
        going = ((node < n_nodes) & ~(any_hit & (best[0] < rays.t_max))) | (leaf >= 0)
        lane, used, at = _gathered_lanes(going, narrow)
        sub_rays = jax.tree_util.tree_map(lambda x: _lanes(x, at), rays)
        sub_state = (jnp.where(used, node[at], n_nodes), jnp.where(used, leaf[at], -1), (best[0][at], best[1][at]))
        _, _, sub_best = walk(level + 1, sub_rays, sub_state)
        put = jnp.where(used, lane, width)
        best = (best[0].at[put].set(sub_best[0], mode="drop"), best[1].at[put].set(sub_best[1], mode="drop"))
        return node, leaf, best

    state = (jnp.zeros(n_rays, jnp.int32), jnp.full(n_rays, -1, jnp.int32), (best_t, best_prim))
    return walk(0, rays, state)[-1]


def _spheres_tile(scene: Scene, o, d, time, t_min, t_max):
    """Nearest sphere of each ray of a tile (R, 3): (t, index); scenes hold few spheres, all tested."""
    centers = scene.sphere_center[None]
    if time is not None:
        centers = centers + scene.sphere_velocity[None] * time[:, None, None]
    t = intersect_sphere(o[:, None], d[:, None], centers, scene.sphere_radius[None], t_min)
    t = jnp.where(t < t_max[:, None], t, jnp.inf)
    # the nearest t by a min, not a gather at the argmin (the same number: a gather per ray cost as much
    # as the rest of the sphere test)
    return jnp.min(t, axis=1), jnp.argmin(t, axis=1).astype(jnp.int32)


def _closest_tile(scene: Scene, tris: TriangleConstants, boxes, any_hit, t_min, o, d, t_max, time):
    """Hit of a tile of rays o, d: (R, 3), t_max: (R,), time: (R,) or None; boxes None: the BVH."""
    frame = ray_frame(o, d)
    best = (t_max, jnp.zeros(t_max.shape, jnp.int32))
    if boxes is None:
        best_t, k = _bvh_tile(tris, scene.bvh, frame, d.T, time, t_min, *best, any_hit)
    else:
        inv_d = 1.0 / jnp.where(d == 0, jnp.finfo(d.dtype).tiny, d).T
        best_t, k = _brute_force_tile(tris, boxes, frame, inv_d, time, t_min, *best, any_hit)
    t_tri = jnp.where(best_t < t_max, best_t, jnp.inf)
    t_sph, k_sph = _spheres_tile(scene, o, d, time, t_min, t_max)
    sphere_wins = t_sph < t_tri
    n_tri = scene.tri_v0.shape[0]
    t, prim = jnp.where(sphere_wins, t_sph, t_tri), jnp.where(sphere_wins, n_tri + k_sph, k)
    if any_hit:  # a shadow ray asks only whether t < t_max: no barycentrics
        return Hit(t, prim, jnp.zeros_like(t), jnp.zeros_like(t))
    # the barycentrics of the one triangle each ray hits: the same test once more, for that triangle alone
    _, _, e_v, e_w, det = _triangles_tile(frame, _per_ray(tris, k[None]), time, t_min, jnp.inf)
    safe_det = jnp.where(det[0] != 0, det[0], 1.0)
    return Hit(t, prim, jnp.where(sphere_wins, 0.0, e_v[0] / safe_det).astype(o.dtype),
               jnp.where(sphere_wins, 0.0, e_w[0] / safe_det).astype(o.dtype))


def _padded(tris: TriangleConstants, chunk) -> TriangleConstants:
    """The constants padded with never-hit triangles to a multiple of `chunk` (or up to it)."""
    n = tris.rows.shape[0]
    extra = -n % chunk
    return jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.zeros((extra,) + x.shape[1:], x.dtype)]), tris) \
        if extra else tris


class SceneConstants(NamedTuple):
    """What the tests need of the triangles alone (`scene_constants`): made in the program under a
    caller's trace (XLA hoists it out of their loops), once per placed scene for a call from Python."""

    tris: TriangleConstants
    perm: jax.Array  # brute force: (T,) the Morton order of the triangles in `tris`; a BVH: None
    boxes: tuple  # brute force: (lo, hi) of each chunk of `tris` (_chunk_boxes); a BVH: None


def scene_constants(scene: Scene) -> SceneConstants:
    """The triangles' TriangleConstants; for a small scene (brute force), in Morton order of their
    centroids, padded to whole chunks, with each chunk's box."""
    tris = triangle_constants(scene.tri_v0, scene.tri_v1, scene.tri_v2, scene.tri_velocity)
    if scene.tri_v0.shape[0] > BRUTE_FORCE_MAX_TRIANGLES:
        return SceneConstants(tris, None, None)
    centroid = jnp.mean(tris.rows[:, :9].reshape(-1, 3, 3), axis=1)
    perm = jnp.argsort(_morton(centroid, jnp.min(centroid, 0), jnp.max(centroid, 0), 10)).astype(jnp.int32)
    tris = _padded(jax.tree_util.tree_map(lambda x: x[perm], tris), TRIANGLE_CHUNK)
    return SceneConstants(tris, perm, _chunk_boxes(tris))


def _batched(scene: Scene, o, d, t_min, t_max, time, any_hit, sort_rays=SORT_RAYS, constants=None):
    """Every ray of o, d (..., 3) in tiles of RAY_TILE (padded, then cut back to the leading shape);
    `sort_rays` False: the caller has put them in a coherent order already (`_coherent_order_host`);
    `constants`: the scene's `scene_constants`, made here when None."""
    batch = o.shape[:-1]
    n = math.prod(batch)
    dtype = o.dtype
    n_tri = scene.tri_v0.shape[0]
    full = RAY_TILE if jax.default_backend() == "cpu" else ACCELERATOR_RAY_TILE
    tile = full if n >= full else max(8, -(-n // 8) * 8)
    n_tiles = max(1, -(-n // tile))
    pad = n_tiles * tile - n

    def tiles(x, fill):
        x = x.reshape((n,) + x.shape[len(batch):])
        x = jnp.concatenate([x, jnp.full((pad,) + x.shape[1:], fill, x.dtype)]) if pad else x
        return x.reshape((n_tiles, tile) + x.shape[1:])

    o_t = tiles(o, 0)
    # padding rays point along +z (a valid shear) and end at once (t_max 0)
    d_t = tiles(d, 0).at[:, :, 2].add(jnp.where(jnp.arange(n_tiles * tile).reshape(n_tiles, tile) >= n, 1, 0).astype(dtype))
    tm_t = tiles(jnp.broadcast_to(jnp.asarray(t_max, dtype), batch), 0)
    xs = (o_t, d_t, tm_t)
    if time is not None:
        xs += (tiles(jnp.broadcast_to(jnp.asarray(time, dtype), batch), 0),)
    tris, perm, boxes = scene_constants(scene) if constants is None else constants
    sort = sort_rays and n_tiles > 1 and n_tri > BRUTE_FORCE_MAX_TRIANGLES
    if sort:  # neighbouring rays in one tile visit the same nodes
        order = _coherent_order(xs[0].reshape(-1, 3), xs[1].reshape(-1, 3))
        xs = tuple(x.reshape((n_tiles * tile,) + x.shape[2:])[order].reshape(x.shape) for x in xs)
    out = jax.lax.map(lambda x: _closest_tile(scene, tris, boxes, any_hit, t_min, *x,
                                              *(() if time is not None else (None,))), xs)
    out = jax.tree_util.tree_map(lambda x: x.reshape((n_tiles * tile,) + x.shape[2:]), out)
    if boxes is not None:  # back to the scene's numbering of triangles
        out = out._replace(prim=jnp.where(out.prim < n_tri, perm[jnp.clip(out.prim, 0, n_tri - 1)], out.prim))
    if sort:
        out = jax.tree_util.tree_map(lambda x: jnp.zeros_like(x).at[order].set(x), out)
    return jax.tree_util.tree_map(lambda x: x[:n].reshape(batch + x.shape[1:]), out)


def _octant(dx, dy, dz):
    """The octant 0..7 of directions with these components, (dx < 0)·4 + (dy < 0)·2 + (dz < 0) (uint32)."""
    return ((dx < 0).astype(np.uint32) << 2) | ((dy < 0).astype(np.uint32) << 1) | (dz < 0).astype(np.uint32)


def _coherent_order(o, d):
    """A permutation that puts rays of similar origin and direction side by side: by direction octant,
    then the Morton code of the origin, then that of the direction (a stable sort)."""
    origin = _morton(o, jnp.min(o, 0), jnp.max(o, 0), 9) | (_octant(d[:, 0], d[:, 1], d[:, 2]) << 27)
    direction = _morton(d, -1.0, 1.0, 10)
    _, _, order = jax.lax.sort((origin, direction, jnp.arange(o.shape[0], dtype=jnp.int32)), num_keys=2)
    return order


def closest_hit(scene: Scene, o, d, t_max=jnp.inf, time=None, t_min=0.0) -> Hit:
    """The nearest surface along each ray o + t d, t_min < t < t_max (o, d: (..., 3), d unit).

    `time` ∈ [0, 1] (per ray or shared) moves every primitive by velocity × time (motion blur).
    Called from Python (not under a trace), the rays are spread over the local CPU devices.
    """
    return _hits(scene, o, d, t_min, t_max, time, any_hit=False)


def occluded(scene: Scene, o, d, t_max, time=None, t_min=0.0):
    """True where some surface lies along o + t d with t_min < t < t_max (shadow rays)."""
    hit = _hits(scene, o, d, t_min, t_max, time, any_hit=True)
    return hit.t < jnp.asarray(t_max, hit.t.dtype)


# --- a call from Python: one compiled program, the rays spread over the devices -----------------

def _traced(*trees):
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(trees))


def _flat_hits(scene, o, d, t_min, t_max, time, any_hit, sort_rays=SORT_RAYS):
    return tuple(_batched(scene, o, d, t_min, t_max, time, any_hit, sort_rays))  # a tuple: exported programs keep it


def _flat_hits_with(scene, constants, o, d, t_min, t_max, time, any_hit):
    """_flat_hits of rays in a coherent order already, with the scene's constants made before the call."""
    return tuple(_batched(scene, o, d, t_min, t_max, time, any_hit, False, constants))


def _hits(scene, o, d, t_min, t_max, time, any_hit):
    """`_batched` inside a caller's trace; called from Python, the rays (whole tiles of them) go to
    the local CPU devices in equal shares, one program mapped over the devices, compiled once and its
    lowered form kept across processes (`programs`): a user's call runs as the benchmark's does, on
    every core (a call of fewer than SPREAD_MIN_TILES tiles on one device, which is faster to call;
    its hits are then returned as the program made them, not copied to the host and back). Each
    ray's hit depends on that ray alone, so the hits are the same bit for bit on any number of
    devices (tests/test_speed_devices.py).

    On a CPU the call's own work is host work: the rays are cut into shares with NumPy and the scene
    is placed on the devices once (`_placed_scene`), not at every call; eager JAX operations and the
    fifty arrays of a scene copied to every device were 1.5–3 ms of a 7 ms call on the Cornell box."""
    if _traced(scene, o, d, t_min, t_max, time):
        return _batched(scene, o, d, t_min, t_max, time, any_hit)
    if jax.default_backend() != "cpu":
        return _hits_on_accelerator(scene, o, d, t_min, t_max, time, any_hit)
    from . import execution as programs

    o = np.asarray(o)
    dtype = np.dtype(jax.dtypes.canonicalize_dtype(o.dtype))
    batch, rays = _flat_rays(np, o, d, t_max, time, dtype)
    n = len(rays[0])
    t_min = np.asarray(t_min, dtype)
    # a mesh's rays are put in a coherent order here: NumPy's key and radix sort of 65,536 rays take
    # 3.3 ms, where XLA's comparison sort on the devices took 14 ms of CPU per 32,768
    order = None
    if SORT_RAYS and n > RAY_TILE and scene.tri_v0.shape[0] > BRUTE_FORCE_MAX_TRIANGLES:
        order = _coherent_order_host(rays[0], rays[1])
        rays = [None if x is None else x[order] for x in rays]
    flat = functools.partial(_flat_hits_with, any_hit=any_hit)
    tiles = n // RAY_TILE
    k = 1 if tiles < SPREAD_MIN_TILES else min(jax.local_device_count(), tiles)
    if k == 1:
        run = programs.persistent_jit("closest_hit", flat, (any_hit,))
        out = run(*_placed_scene(scene, 1), *rays[:2], t_min, *rays[2:])
        if order is None:  # the program's own arrays, as they are: no trip to the host and back
            return Hit(*(x.reshape(batch + x.shape[1:]) for x in out))
        out = jax.device_get(out)
    else:
        share = -(-n // (k * RAY_TILE)) * RAY_TILE  # whole tiles on every device
        pad = k * share - n
        # padding rays point along +z and end at once (t_max 0), as _batched's own
        fills = (0.0, np.array([0.0, 0.0, 1.0], dtype), 0.0, 0.0)
        # tile b of the call goes to device b mod k (programs.deal): neighbouring rays cost alike (one part
        # of an image sees the mesh, another the walls), so contiguous shares left one device waiting

        def dealt(x, fill):
            x = np.concatenate([x, np.broadcast_to(np.asarray(fill, dtype), (pad,) + x.shape[1:])])
            return programs.deal(x, k, RAY_TILE)

        rays = [None if x is None else dealt(x, fill) for x, fill in zip(rays, fills)]
        run = programs.persistent_pmap("closest_hit", flat, (any_hit,), mapped=(0, 1, 2, 3, 5, 6))
        out = jax.device_get(run(*_placed_scene(scene, k), *rays[:2], t_min, *rays[2:]))
        out = [programs.undeal(x.reshape((k * share,) + x.shape[2:]), k, RAY_TILE)[:n] for x in out]
    if order is not None:  # back to the caller's order
        out = _unsorted(out, order)
    return Hit(*(jnp.asarray(x.reshape(batch + x.shape[1:])) for x in out))


def _flat_rays(xp, o, d, t_max, time, dtype):
    """(batch shape, [o (n, 3), d (n, 3), t_max (n,), time (n,) or None]) of a call's rays in `dtype`,
    `xp` the array module (NumPy for the host's own work, jax.numpy on an accelerator)."""
    batch = o.shape[:-1]
    n = math.prod(batch)
    return batch, [xp.asarray(o, dtype).reshape(n, 3), xp.asarray(d, dtype).reshape(n, 3),
                   xp.broadcast_to(xp.asarray(t_max, dtype), batch).reshape(n),
                   None if time is None else xp.broadcast_to(xp.asarray(time, dtype), batch).reshape(n)]


def _unsorted(xs, order):
    """Arrays xs in the order before `order` was applied."""
    result = []
    for x in xs:
        y = np.empty_like(x)
        y[order] = x
        result.append(y)
    return result


def _coherent_order_host(o, d):
    """The permutation (NumPy) that puts rays of one direction octant and nearby origins side by side:
    a stable radix sort of a 15-bit key, the octant and a 4-bit-per-axis Morton code of the origin
    (what decides a tile of RAY_TILE rays out of tens of thousands; the order within a tile does not
    matter, its rays step together). Every ray's hit depends on that ray alone, so an order changes
    the time of a call, never its hits."""
    by_axis = np.ascontiguousarray(o.T)  # NumPy's min over the long axis of an (N, 3) array is 40× slower
    code = _morton(o, by_axis.min(axis=1), by_axis.max(axis=1), 4, xp=np) | (_octant(d[:, 0], d[:, 1], d[:, 2]) << 12)
    return np.argsort(code.astype(np.uint16), kind="stable")  # 16 bits: NumPy's radix sort


def _hits_on_accelerator(scene, o, d, t_min, t_max, time, any_hit):
    """One device (a GPU's tiles fill it): the rays stay where they are."""
    from . import execution as programs

    o = jnp.asarray(o)
    dtype = o.dtype
    batch, rays = _flat_rays(jnp, o, d, t_max, time, dtype)
    run = programs.persistent_jit("closest_hit", functools.partial(_flat_hits, any_hit=any_hit),
                                 (any_hit, "sorted on the device"))
    out = run(scene, *rays[:2], jnp.asarray(t_min, dtype), *rays[2:])
    return Hit(*(x.reshape(batch + x.shape[1:]) for x in out))


_SNAPSHOT_BYTES = 65536  # below, an array is kept and compared as bytes (fast for many small ones); above, as an array (no copy per call)


def _snapshot(x):
    return x.tobytes() if x.nbytes <= _SNAPSHOT_BYTES else x.copy()


def _unchanged(x, snapshot):
    if isinstance(snapshot, bytes):
        return x.tobytes() == snapshot
    return x.shape == snapshot.shape and np.array_equal(x, snapshot, equal_nan=x.dtype.kind in "fc")


_PLACED_SCENES = []  # (key, tree, leaves, host copies of writeable leaves, (placed tree, constants)), newest first
_PLACED_KEEP = 4


def _flat_constants(scene):
    """scene_constants as a flat tuple (what an exported program returns)."""
    c = scene_constants(scene)
    return (c.tris.rows,) if c.perm is None else (c.tris.rows, c.perm, *c.boxes)


def _placed_scene(scene, k):
    """(scene, its scene_constants) on the k local devices (k = 1: on the default device; else a
    leading axis of one copy per device, persistent_pmap's mapped form), placed once and reused
    while its arrays are unchanged: the same objects, and a writeable NumPy array equal to the copy
    taken when it was placed (an array changed in place is placed again, never traced stale; the
    loader's arrays are read-only, so nothing of theirs is compared). The constants are made once
    here, by one compiled program, where each call made them again (a 200k-triangle mesh: 6 ms of
    every call's device time)."""
    from . import execution as programs

    leaves, tree = jax.tree_util.tree_flatten(scene)
    key = (k, bool(jax.config.jax_enable_x64))
    for entry in _PLACED_SCENES:
        key_, tree_, leaves_, copies, placed = entry
        if key_ == key and tree_ == tree and all(a is b for a, b in zip(leaves, leaves_)) and all(
                _unchanged(leaves[i], c) for i, c in copies):
            return placed
    one = jax.device_put(scene)
    flat = programs.persistent_jit("scene_constants", _flat_constants)(one)
    rows = TriangleConstants(flat[0])
    constants = SceneConstants(rows, None, None) if len(flat) == 1 else SceneConstants(rows, flat[1], tuple(flat[2:]))
    placed = (programs.replicate(scene), programs.replicate(constants)) if k > 1 else (one, constants)
    copies = [(i, _snapshot(x)) for i, x in enumerate(leaves) if isinstance(x, np.ndarray) and x.flags.writeable]
    _PLACED_SCENES.insert(0, (key, tree, leaves, copies, placed))
    del _PLACED_SCENES[_PLACED_KEEP:]
    return placed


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
