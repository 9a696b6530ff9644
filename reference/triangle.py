"""The watertight ray–triangle test of Woop, Benthin & Wald (JCGT 2(1), 2013).

The ray is carried to a frame where it starts at the origin and runs along +z: its axes are
permuted so that z is the direction's largest component (kz; kx, ky the next two, swapped when
d_kz < 0 to keep the winding), then sheared, so that a vertex p relative to the origin, r = p − o,
goes to

    x = r_kx − S_x r_kz,   y = r_ky − S_y r_kz,   z = r_kz,   S_x = d_kx/d_kz, S_y = d_ky/d_kz, S_z = 1/d_kz.

In that frame the ray is the point (0, 0) and the test is 2D: the edge functions

    U = C_x B_y − C_y B_x,   V = A_x C_y − A_y C_x,   W = B_x A_y − B_y A_x

(A, B, C the sheared v0, v1, v2) all ≥ 0 or all ≤ 0 where the ray passes inside; det = U + V + W,
t = S_z (U A_z + V B_z + W C_z) / det and the barycentrics of v1 and v2 are (V, W) / det.

Watertight: the two triangles that share an edge evaluate its edge function on the same operands,
the edge's endpoints taken in one canonical order (lexicographic, at rest) and the sign flipped
back, so they get exact negatives; a ray on the edge (an edge function of 0) hits both, and a ray
through a shared edge or vertex of a closed mesh never slips between its triangles. A degenerate
triangle (zero area) is never hit (pbrt-v4 §6.5.3).

`intersect_triangle` is the test for one ray (broadcasting over leading axes). `triangle_constants`
and `ray_frame` are what depends on the triangle alone and on the ray alone, computed once;
`intersect_triangles` is the same test over a (triangles × rays) tile, component by component, the
form the traversal (reference/traversal.py) calls.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp


def _max_axis(d):
    """kz: the axis of d's largest |component| (the first on ties)."""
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
    """The permutation and shear that carry a ray of direction d (..., 3) to +z."""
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


_EDGES_FROM = (2, 0, 1)  # edge functions U, V, W run over the edges v2→v1, v0→v2, v1→v0
_EDGES_TO = (1, 2, 0)


class TriangleConstants(NamedTuple):
    """What the watertight test needs of each triangle and depends on the triangle only (made once,
    not once per ray and triangle), one row of 16 per triangle so that a BVH leaf gathers each of its
    triangles in one piece: v0, v1, v2 (9), velocity (3), the swap flag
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
    # three terms written out: XLA makes jnp.sum over an axis of 3 a slow library reduction (docs/performance.md)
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


def intersect_triangles(frame: RayFrame, rows, time, t_min, t_max):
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
    # t is masked where it is made and the range test reads the masked t, so that XLA evaluates the
    # edge functions once per pair, not once for `hit` and again for `t` (docs/performance.md)
    inside = ~(neg & pos) & (det != 0) & (rows[..., ROW_VALID] > 0)
    t = jnp.where(inside, t_scaled / jnp.where(det != 0, det, 1.0), jnp.inf)
    t = jnp.where((t > t_min) & (t < t_max), t, jnp.inf)
    return t < jnp.inf, t, e_v, e_w, det
