"""The laws of ray–sphere and ray–triangle intersection.

Sources: data/analytic.md (the sphere's roots), Möller & Trumbore 1997 (barycentrics), Woop et al.
2013 and pbrt-v4 §6 (watertight triangles, spawned rays). Geometry is judged relative to the size
of the scene, widened by the conditioning of the case (thin triangles, rays close to a triangle's
plane, rays close to tangency); a triangle case is decided from signed volumes with their
rounding-error bounds in the precision judged, and what that precision cannot decide is not judged.
"""

import math
from dataclasses import dataclass

import numpy as np

from . import cover as C
from . import strategies as S
from .harness import (NOT_EXERCISED, PRECISIONS, ROBUSTNESS, UNDECIDABLE, Violation, as_distance, as_hit, fmt,
                      fmt_apart,
                      law, require)

FLOAT64 = PRECISIONS["float64"]


# intersect_sphere ---------------------------------------------------------------------------------------

def sphere_roots(o, d, c, r, tol=FLOAT64):
    """The ray's roots with the sphere, t = O·Δ ± √((O·Δ)² − |Δ|² + r²), Δ = C − P0 (data/analytic.md).

    Returns ('miss' | 'hit' | None, t, scale): 'hit' with the smallest positive root, None where
    the precision cannot decide (a tangent ray, an origin on the surface)."""
    delta = c - o
    b = float(np.dot(d, delta))
    perp = delta - b * d
    disc = r * r - float(np.dot(perp, perp))
    scale = S.norm(delta) + r
    margin = max(tol.decide * r * r, 8 * tol.eps * (r * r + float(np.dot(delta, delta))))
    if disc < -margin:
        return "miss", None, scale
    if disc <= margin:
        return None, None, scale
    sq = math.sqrt(disc)
    t0, t1 = b - sq, b + sq
    eps = max(tol.decide, 8 * tol.eps * scale / sq) * scale
    if t0 > eps:
        return "hit", t0, scale
    if t0 < -eps and t1 > eps:
        return "hit", t1, scale
    if t1 < -eps:
        return "miss", None, scale
    return None, None, scale


def _sphere_tolerance(s, o, d, c, r):
    """geom·scale, widened by scale/√disc (the roots' rounding near tangency); None: undecidable."""
    delta = c - o
    b = float(np.dot(d, delta))
    perp = delta - b * d
    disc = max(r * r - float(np.dot(perp, perp)), 1e-300)
    scale = S.norm(delta) + r
    tol = s.tol.conditioned(s.tol.geom, scale / math.sqrt(disc), limit=1e-3)
    return None if tol is None else tol * scale


@law("intersect_sphere", "the hit lies on the sphere", "|P0 + t·O − C| = r with t > 0", S.ray_sphere_args(),
     cover=C.sphere_rays)
def sphere_hit_on_surface(s, o, d, c, r):
    t = as_distance(s.intersect_sphere(o, d, c, r), "intersect_sphere")
    if t is None:
        return NOT_EXERCISED
    _, _, scale = sphere_roots(o, d, c, r, s.tol)
    p = o + t * d
    tol = s.tol.geom * (scale + t) + 8 * s.tol.eps * (scale + t)
    require(abs(S.norm(p - c) - r) <= tol,
            f"t = {fmt(t)} gives P = {fmt(p)} at distance {fmt(S.norm(p - c))} from the centre, not r = {fmt(r)} "
            f"(tolerance {fmt(tol)}: geom × (|C − P0| + r + t))")


@law("intersect_sphere", "the smallest positive root",
     "t = the smaller positive root of |P0 + t·O − C|² = r²: no nearer point of the sphere on the ray",
     S.ray_sphere_args(), cover=C.sphere_rays)
def sphere_smallest_root(s, o, d, c, r):
    state, expected, scale = sphere_roots(o, d, c, r, s.tol)
    if state is None:
        return UNDECIDABLE
    t = as_distance(s.intersect_sphere(o, d, c, r), "intersect_sphere")
    if state != "hit" or t is None:
        return NOT_EXERCISED
    tol = _sphere_tolerance(s, o, d, c, r)
    if tol is None:
        return UNDECIDABLE
    if abs(t - expected) <= tol:
        return
    got, first = fmt_apart(t, expected)
    b = float(np.dot(d, c - o))  # the roots lie symmetric about b: the other root is 2b − expected
    farther = abs(t - (2 * b - expected)) < abs(t - expected)
    require(False, f"t = {got}, but the ray meets the sphere first at t = {first}"
            + (" (t is the farther root)" if farther else "")
            + f" (tolerance {fmt(tol)}: geom × scale, widened by scale/√disc near tangency)")


@law("intersect_sphere", "None exactly when there is no positive root",
     "None iff the ray misses the sphere or the sphere lies behind it (both roots ≤ 0)", S.ray_sphere_args(),
     cover=C.sphere_rays)
def sphere_none_iff_miss(s, o, d, c, r):
    state, expected, _ = sphere_roots(o, d, c, r, s.tol)
    t = as_distance(s.intersect_sphere(o, d, c, r), "intersect_sphere")
    if state == "miss":
        require(t is None, f"returned t = {fmt(t)}, but the ray has no positive root (it misses the sphere "
                           "or the sphere is behind it): expected None")
    elif state == "hit":
        inside = S.norm(o - c) < r
        require(t is not None, f"returned None, but the ray meets the sphere at t = {fmt(expected)}"
                               + (" (it starts inside the sphere)" if inside else ""))
    else:
        return UNDECIDABLE


@law("intersect_sphere", "rays from inside",
     "a ray starting inside the sphere leaves it at the larger root t = O·Δ + √((O·Δ)² − |Δ|² + r²) > 0",
     S.ray_inside_sphere_args(), cover=C.sphere_inside)
def sphere_from_inside(s, o, d, c, r):
    state, expected, scale = sphere_roots(o, d, c, r, s.tol)
    if state != "hit":
        return UNDECIDABLE
    t = as_distance(s.intersect_sphere(o, d, c, r), "intersect_sphere")
    require(t is not None, f"returned None, but the ray starts inside the sphere (|P0 − C| = "
                           f"{fmt(S.norm(o - c))} < r = {fmt(r)}) and must leave it at t = {fmt(expected)}")
    tol = _sphere_tolerance(s, o, d, c, r)
    if tol is None:
        return UNDECIDABLE
    require(abs(t - expected) <= tol, f"t = {fmt(t)}, but the ray from inside leaves the sphere at t = {fmt(expected)} "
                                      f"(tolerance {fmt(tol)})")


@law("intersect_sphere", "spawned rays do not re-hit their own surface",
     "from P ± ε·N (ε = 1e-4 × scene size): a ray leaving outwards misses, one going in hits the far side",
     S.sphere_spawn_args(), cover=C.sphere_spawns)
def sphere_spawned_ray(s, o, d, c, r, w, side):
    t = as_distance(s.intersect_sphere(o, d, c, r), "intersect_sphere")
    if t is None:
        return NOT_EXERCISED  # judged by "None exactly when there is no positive root"
    p = o + t * d
    normal = S.normalized(p - c)
    eps = 1e-4 * (S.norm(o - c) + r)
    if side == "reflected":
        w = S.hemisphere(normal, w)
        t2 = as_distance(s.intersect_sphere(p + eps * normal, w, c, r), "intersect_sphere (spawned ray)")
        require(t2 is None, f"the ray spawned outwards at P + εN = {fmt(p + eps * normal)} (ε = {fmt(eps)}) "
                            f"in direction {fmt(w)} hits its own sphere again at t = {fmt(t2)}")
    else:
        w = S.hemisphere(-normal, w, min_cos=0.1)
        start = p - eps * normal
        state, expected, scale = sphere_roots(start, w, c, r, s.tol)
        t2 = as_distance(s.intersect_sphere(start, w, c, r), "intersect_sphere (spawned ray)")
        tol = _sphere_tolerance(s, start, w, c, r)
        if state != "hit" or tol is None:
            return UNDECIDABLE
        require(t2 is not None and abs(t2 - expected) <= tol,
                f"the ray spawned inwards at P − εN = {fmt(start)} in direction {fmt(w)} must reach the far "
                f"side at t = {fmt(expected)}, got {fmt(t2)}")


# intersect_triangle ----------------------------------------------------------------------------------------

@dataclass
class TriangleCase:
    state: str  # 'hit', 'miss' or None (undecidable in the precision judged)
    t: float
    u: float
    v: float
    scale: float  # size of the scene (origin to triangle + longest edge)
    bary_err: float  # bound on the rounding error of the barycentrics (inf: degenerate, parallel)


def triangle_case(o, d, v0, v1, v2, tol=FLOAT64):
    """The maths of a ray and a triangle, with rounding-error bounds so that only what the precision
    can decide is judged.

    The ray's line crosses the triangle iff the signed volumes T0 = O·((V1−P0) × (V2−P0)),
    T1 = O·((V2−P0) × (V0−P0)), T2 = O·((V0−P0) × (V1−P0)) share a sign; then (1 − u − v, u, v)
    = (T0, T1, T2)/(T0 + T1 + T2) and t = (V0 − P0)·N / (O·N), N = (V1 − V0) × (V2 − V0).
    Each T is decided only where it exceeds its error bound (16 ε |O| |a| |b|) by `decide` of the
    total: a ray that close to an edge may hit or miss.
    """
    e1, e2 = v1 - v0, v2 - v0
    normal = np.cross(e1, e2)
    area2 = S.norm(normal)
    longest = max(S.norm(e1), S.norm(e2), S.norm(v2 - v1))
    scale = S.norm(o - v0) + longest
    if area2 == 0.0:
        return TriangleCase("miss", None, None, None, scale, math.inf)
    cos = float(np.dot(d, normal)) / (area2 * S.norm(d))
    if abs(cos) < 1e-6:
        off_plane = abs(float(np.dot(o - v0, normal))) / area2
        return TriangleCase("miss" if off_plane > tol.decide * scale else None, None, None, None, scale, math.inf)
    a, b, c = v0 - o, v1 - o, v2 - o
    volumes = np.array([np.dot(d, np.cross(b, c)), np.dot(d, np.cross(c, a)), np.dot(d, np.cross(a, b))])
    bounds = 16 * tol.eps * S.norm(d) * np.array([S.norm(b) * S.norm(c), S.norm(c) * S.norm(a),
                                                   S.norm(a) * S.norm(b)])
    total = float(volumes.sum())
    t_num = float(np.dot(a, normal))
    t = t_num / float(np.dot(d, normal))
    t_bound = 16 * tol.eps * S.norm(a) * S.norm(e1) * S.norm(e2)
    if abs(total) <= bounds.sum():
        return TriangleCase(None, t, None, None, scale, math.inf)
    u, v = float(volumes[1] / total), float(volumes[2] / total)
    bary_err = float(bounds.sum() / abs(total))
    sign = np.sign(total)
    # judged only `decide` beyond the rounding bounds: a conservative (slightly widened) test is right too
    margins = bounds + tol.decide * abs(total)
    outside = np.any(volumes * sign < -margins)
    inside = np.all(volumes * sign > margins)
    t_margin = tol.decide * scale + t_bound / abs(float(np.dot(d, normal)))
    behind = t < -t_margin
    ahead = t > t_margin
    if outside or behind:
        return TriangleCase("miss", t, u, v, scale, bary_err)
    if inside and ahead:
        return TriangleCase("hit", t, u, v, scale, bary_err)
    return TriangleCase(None, t, u, v, scale, bary_err)


def t_tolerance(tol, o, d, vertex_norm, t, cos, scale, limit=1e-2):
    """How far t may be off: geom·scale plus what rounding the inputs by one unit of `tol`'s precision
    does to the exact t = (V0 − P0)·N / (O·N): moving P0 by ε|P0|, O by ε|O| and a vertex by ε|V|
    moves the plane point by ε(|P0| + |t|·|O| + max|V|), and t by that over |cos θ| (θ between the ray
    and the normal: 1/cos at grazing angles), times 16 for the few roundings of any implementation.
    NaN where that alone exceeds `limit` of the scene's size (undecidable). Works on arrays of faces."""
    with np.errstate(all="ignore"):
        extra = 16 * tol.eps * (S.norm(o) + np.abs(t) * S.norm(d) + vertex_norm) / np.abs(cos)
        return np.where(extra > limit * scale, np.nan, tol.geom * scale + extra)


def check_in_triangle(hit, case, tol=FLOAT64, what="intersect_triangle"):
    """t > 0, u ≥ 0, v ≥ 0, u + v ≤ 1 (within the rounding error of the case)."""
    t, u, v = hit
    require(t > 0, f"{what} returned t = {fmt(t)} ≤ 0: the triangle must lie ahead of the ray (t > 0)")
    if case.bary_err == math.inf:
        return  # zero area or a ray in the plane: barycentrics are not defined
    margin = tol.geom + tol.bary_factor * case.bary_err
    require(u >= -margin and v >= -margin and u + v <= 1 + margin,
            f"{what} returned (u, v) = ({fmt(u)}, {fmt(v)}): outside the triangle (u ≥ 0, v ≥ 0, u + v ≤ 1, "
            f"each to {fmt(margin)}: geom + the barycentrics' rounding bound)")


def check_hit_point(hit, o, d, v0, v1, v2, case, tol=FLOAT64, what="intersect_triangle"):
    """P0 + t·O on the triangle's plane and equal to (1 − u − v)·V0 + u·V1 + v·V2."""
    t, u, v = hit
    normal = S.normalized(np.cross(v1 - v0, v2 - v0))
    p = o + t * d
    longest = max(S.norm(v1 - v0), S.norm(v2 - v0), S.norm(v2 - v1))
    margin = tol.geom * (case.scale + abs(t)) + tol.bary_factor * case.bary_err * longest
    height = float(np.dot(p - v0, normal))
    require(abs(height) <= margin, f"{what}: the hit P0 + t·O = {fmt(p)} is {fmt(height)} off the triangle's plane "
                                   f"(tolerance {fmt(margin)})")
    q = (1 - u - v) * v0 + u * v1 + v * v2
    off = S.norm(p - q)
    swapped = S.norm(p - ((1 - u - v) * v0 + v * v1 + u * v2)) <= margin < off / 10
    require(off <= margin,
            f"{what}: the barycentrics give (1−u−v)·V0 + u·V1 + v·V2 = {fmt(q)}, but the hit P0 + t·O = {fmt(p)}"
            + (" (u and v are swapped: u weighs V1, v weighs V2)" if swapped else "")
            + f" (tolerance {fmt(margin)}: geom × (scale + t) + the barycentrics' rounding × the longest edge)")


def _judgeable(s, case):
    """False where the barycentrics' rounding in this precision is too large to judge (slivers)."""
    return case.bary_err == math.inf or s.tol.bary_factor * case.bary_err <= 1e-2


@law("intersect_triangle", "a hit lies on the triangle",
     "t > 0, u ≥ 0, v ≥ 0, u + v ≤ 1", S.ray_triangle_args(), cover=C.triangle_rays)
def triangle_hit_inside(s, o, d, v0, v1, v2):
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    if hit is None:
        return NOT_EXERCISED
    case = triangle_case(o, d, v0, v1, v2, s.tol)
    if not _judgeable(s, case):
        return UNDECIDABLE
    check_in_triangle(hit, case, s.tol)


@law("intersect_triangle", "barycentrics give the hit point",
     "P0 + t·O lies in the triangle's plane and equals (1 − u − v)·V0 + u·V1 + v·V2", S.ray_triangle_args(),
     cover=C.triangle_rays)
def triangle_barycentrics(s, o, d, v0, v1, v2):
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    case = triangle_case(o, d, v0, v1, v2, s.tol)
    if hit is None:
        return NOT_EXERCISED
    if case.bary_err == math.inf or not _judgeable(s, case):
        return UNDECIDABLE
    check_hit_point(hit, o, d, v0, v1, v2, case, s.tol)


@law("intersect_triangle", "None exactly when the ray misses",
     "None iff the ray's plane point is outside the triangle or behind the origin (t ≤ 0), "
     "or the ray runs parallel to the plane", S.ray_triangle_args(), cover=C.triangle_rays)
def triangle_none_iff_miss(s, o, d, v0, v1, v2):
    case = triangle_case(o, d, v0, v1, v2, s.tol)
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    if case.state == "miss":
        if hit is None:
            return None
        where = ("the triangle is behind the ray" if case.t is not None and case.t < 0 else
                 "the ray runs parallel to the triangle's plane" if case.t is None else
                 f"the ray passes outside it, at barycentrics (u, v) = ({fmt(case.u)}, {fmt(case.v)})")
        raise Violation(f"returned (t, u, v) = {fmt(hit)}, but {where}: expected None")
    if case.state == "hit":
        require(hit is not None, f"returned None, but the ray hits the triangle at t = {fmt(case.t)}, "
                                 f"(u, v) = ({fmt(case.u)}, {fmt(case.v)})")
        return None
    return UNDECIDABLE


@law("intersect_triangle", "back faces are hit too",
     "a ray reaching the back side (O·N > 0) at an interior point hits: no culling", S.back_face_args(),
     cover=C.triangle_back_faces)
def triangle_back_face(s, o, d, v0, v1, v2):
    case = triangle_case(o, d, v0, v1, v2, s.tol)
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    if case.state != "hit" or not _judgeable(s, case):
        return UNDECIDABLE
    require(hit is not None, f"returned None for a ray reaching the back face (O·N = "
                             f"{fmt(np.dot(d, S.normalized(np.cross(v1 - v0, v2 - v0))))} > 0) at t = "
                             f"{fmt(case.t)}: back faces must be hit too")
    check_in_triangle(hit, case, s.tol)
    check_hit_point(hit, o, d, v0, v1, v2, case, s.tol)


@law("intersect_triangle", "edges and vertices belong to the triangle",
     "a ray through a vertex or an edge point hits it (u ≥ 0, v ≥ 0, u + v ≤ 1, equality included), on "
     "axis-aligned rays and power-of-two triangles where Möller–Trumbore's arithmetic is exact",
     S.exact_edge_args(), cover=C.exact_edges)
def triangle_closed(s, o, d, v0, v1, v2, where):
    case = triangle_case(o, d, v0, v1, v2, s.tol)
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    t = float(np.dot(v0 - o, np.cross(v1 - v0, v2 - v0)) / np.dot(d, np.cross(v1 - v0, v2 - v0)))
    require(hit is not None, f"returned None for the ray from P0 = {fmt(o)} along {fmt(d)} through {where} "
                             f"{fmt(o + t * d)} at t = {fmt(t)}: the triangle is closed, a point on its "
                             "boundary is hit (u ≥ 0, not u > 0, by arithmetic that keeps this exact edge point "
                             "at 0: Möller–Trumbore's is exact here, a variant that normalises or divides first "
                             "may not be), else a mesh leaks through its shared edges")
    check_in_triangle(hit, case, s.tol)
    check_hit_point(hit, o, d, v0, v1, v2, case, s.tol)


def exit_distance(mesh, o, d):
    """Where a ray from inside a convex mesh leaves it: min over the faces it moves towards."""
    best = math.inf
    for v0, v1, v2 in mesh.triangles():
        normal = np.cross(v1 - v0, v2 - v0)
        towards = float(np.dot(d, normal))
        if towards > 0:
            best = min(best, float(np.dot(v0 - o, normal)) / towards)
    return best


def mesh_scale(mesh, o):
    return S.norm(o - mesh.centroid) + float(np.max(np.abs(mesh.vertices - mesh.centroid))) * 2


@law("intersect_triangle", "no leaks through a closed mesh",
     "a ray from inside a closed mesh hits one of its triangles where it leaves, through shared edges "
     "and vertices too (watertight)", S.mesh_ray_args(), tier=ROBUSTNESS,
     cover=C.triangle_mesh_inside)
def triangle_watertight(s, mesh, o, d):
    hits = []
    for k, (v0, v1, v2) in enumerate(mesh.triangles()):
        hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), f"intersect_triangle (triangle {k} of the {mesh.name})")
        if hit is not None:
            hits.append((k, hit))
    t_exit = exit_distance(mesh, o, d)
    require(hits, f"the ray from P0 = {fmt(o)} inside the {mesh.name} in direction O = {fmt(d)} leaves it at "
                  f"t = {fmt(t_exit)} ({fmt(o + t_exit * d)}) but hits none of its {len(mesh.faces)} triangles: "
                  "it leaks through an edge or a vertex")
    scale = mesh_scale(mesh, o)
    triangles = mesh.triangles()
    for k, (t, u, v) in hits:
        v0, v1, v2 = triangles[k]
        normal = np.cross(v1 - v0, v2 - v0)
        cos = float(np.dot(d, normal)) / (S.norm(normal) * S.norm(d))
        tol = float(t_tolerance(s.tol, o, d, max(S.norm(v0), S.norm(v1), S.norm(v2)), t_exit, cos, scale))
        if not np.isfinite(tol):
            return UNDECIDABLE
        require(abs(t - t_exit) <= tol,
                f"triangle {k} of the {mesh.name} reports a hit at t = {fmt(t)}, but the ray from inside "
                f"leaves the mesh at t = {fmt(t_exit)}")


@law("intersect_triangle", "degenerate triangles are never hit",
     "a triangle of zero area (collinear or coincident vertices) gives None, without NaN or an error",
     S.degenerate_triangle_args(), cover=C.degenerate_triangles)
def triangle_degenerate(s, o, d, v0, v1, v2):
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    require(hit is None, f"returned (t, u, v) = {fmt(hit)} for a triangle of zero area "
                         "(its vertices are collinear or coincide): expected None")


@law("intersect_triangle", "spawned rays do not re-hit their own surface",
     "a ray spawned at the hit point P ± ε·N (ε = 1e-4 × scene size), reflected or transmitted, misses "
     "the triangle", S.triangle_spawn_args(), cover=C.triangle_spawns)
def triangle_spawned_ray(s, o, d, v0, v1, v2, w, side):
    hit = as_hit(s.intersect_triangle(o, d, v0, v1, v2), "intersect_triangle")
    if hit is None:
        return NOT_EXERCISED  # judged by "None exactly when the ray misses"
    p = o + hit[0] * d
    normal = S.normalized(np.cross(v1 - v0, v2 - v0))
    facing = normal if np.dot(d, normal) < 0 else -normal  # N faces the incoming ray
    eps = 1e-4 * (S.norm(o - v0) + max(S.norm(v1 - v0), S.norm(v2 - v0), S.norm(v2 - v1)))
    side_normal = facing if side == "reflected" else -facing
    start = p + eps * side_normal
    w = S.hemisphere(side_normal, w)
    again = as_hit(s.intersect_triangle(start, w, v0, v1, v2), "intersect_triangle (spawned ray)")
    require(again is None, f"the {side} ray spawned at P {'+' if side == 'reflected' else '−'} εN = {fmt(start)} "
                           f"(ε = {fmt(eps)}) in direction {fmt(w)} hits its own triangle again at "
                           f"t = {fmt(again[0]) if again else ''}")
