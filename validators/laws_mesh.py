"""The laws of a renderer's own mesh path, `intersect_mesh(o, d, vertices, faces) -> (t, face, u, v) | None`.

On closed meshes (tetrahedron, cubes, octahedron, icosahedron, icospheres, tori): a ray from inside
leaves through some face, vertices and edges included (watertight, Woop et al. 2013); the answer is
the closest face the ray crosses, with barycentrics that give the hit point. Each face is decided
as in laws_intersection.triangle_case, with its rounding bounds in the precision judged.
"""

import numpy as np

from . import strategies as S
from .harness import UNDECIDABLE, Violation, as_mesh_hit, fmt, law, require
from .laws_intersection import check_hit_point, check_in_triangle, mesh_scale, triangle_case


def _faces_crossed(mesh, o, d, tol):
    """(decided, near): (t, face) of the faces surely hit, and of those that may be hit (undecidable:
    the ray passes within rounding of an edge or vertex), nearest first.

    triangle_case for every face at once: signed volumes with their rounding bounds."""
    tris = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]  # (F, 3, 3)
    v0, v1, v2 = tris[:, 0], tris[:, 1], tris[:, 2]
    normal = np.cross(v1 - v0, v2 - v0)
    area2 = np.linalg.norm(normal, axis=1)
    longest = np.max(np.linalg.norm(tris - np.roll(tris, 1, axis=1), axis=2), axis=1)
    a, b, c = v0 - o, v1 - o, v2 - o
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    scale = la + longest
    volumes = np.stack([np.cross(b, c) @ d, np.cross(c, a) @ d, np.cross(a, b) @ d], axis=1)
    bounds = 16 * tol.eps * S.norm(d) * np.stack([lb * lc, lc * la, la * lb], axis=1)
    total = volumes.sum(axis=1)
    towards = normal @ d
    with np.errstate(all="ignore"):
        cos = towards / (area2 * S.norm(d))
        t = np.einsum("ij,ij->i", a, normal) / towards
        t_bound = 16 * tol.eps * la * np.linalg.norm(v1 - v0, axis=1) * np.linalg.norm(v2 - v0, axis=1)
        sign = np.sign(total)[:, None]
        margins = bounds + tol.decide * np.abs(total)[:, None]
        outside = np.any(volumes * sign < -margins, axis=1)
        inside = np.all(volumes * sign > margins, axis=1)
        t_margin = tol.decide * scale + t_bound / np.abs(towards)
    regular = (area2 > 0) & (np.abs(cos) >= 1e-6) & (np.abs(total) > bounds.sum(axis=1))
    hit = regular & inside & (t > t_margin) & ~outside
    miss = (area2 == 0) | (regular & (outside | (t < -t_margin)))
    parallel = (area2 > 0) & (np.abs(cos) < 1e-6)
    maybe = ~hit & ~miss & ~parallel & (t > 0)
    decided = sorted((float(t[k]), int(k)) for k in np.flatnonzero(hit))
    near = sorted((float(t[k]), int(k)) for k in np.flatnonzero(maybe))
    return decided, near


def _answer(s, o, d, vertices, faces):
    return as_mesh_hit(s.intersect_mesh(o, d, vertices, faces), "intersect_mesh", len(faces))


def _check_face(s, hit, mesh, o, d):
    t, face, u, v = hit
    require(t > 0, f"intersect_mesh returned t = {fmt(t)} ≤ 0 (face {face}): hits lie ahead of the ray")
    v0, v1, v2 = mesh.triangles()[face]
    case = triangle_case(o, d, v0, v1, v2, s.tol)
    require(case.state != "miss", f"intersect_mesh returned face {face} at t = {fmt(t)}, but the ray misses that "
                                  f"triangle ({fmt(v0)}, {fmt(v1)}, {fmt(v2)})")
    check_in_triangle((t, u, v), case, s.tol, what=f"intersect_mesh (face {face})")
    check_hit_point((t, u, v), o, d, v0, v1, v2, case, s.tol, what=f"intersect_mesh (face {face})")


def _check_closest(s, hit, mesh, o, decided, near):
    t, face = hit[0], hit[1]
    tol = s.tol.geom * mesh_scale(mesh, o)
    if decided:
        first_t, first = decided[0]
        require(t <= first_t + tol, f"intersect_mesh returned face {face} at t = {fmt(t)}, but face {first} is "
                                    f"hit first, at t = {fmt(first_t)} (Δ = {fmt(t - first_t)}, tolerance "
                                    f"{fmt(tol)}): the closest hit is wanted")
    nearest = min([x for x, _ in decided + near], default=t)
    require(t >= nearest - tol, f"intersect_mesh returned t = {fmt(t)} (face {face}), nearer than any face the "
                                f"ray crosses (the nearest at t = {fmt(nearest)}, Δ = {fmt(t - nearest)}, "
                                f"tolerance {fmt(tol)})")


@law("intersect_mesh", "no leaks through a closed mesh",
     "a ray from inside a closed mesh leaves through some face, through its shared edges and vertices too "
     "(watertight)", S.mesh_inside_args())
def mesh_watertight(s, o, d, vertices, faces, mesh):
    decided, near = _faces_crossed(mesh, o, d, s.tol)
    hit = _answer(s, o, d, vertices, faces)
    if hit is None:
        where = min(decided + near, default=None)
        exit_text = f" at t = {fmt(where[0])} through face {where[1]}" if where else ""
        raise Violation(f"returned None for the ray from P0 = {fmt(o)} inside the {mesh.name} along O = {fmt(d)}: "
                        f"it leaves the mesh{exit_text}, so it leaks through an edge or a vertex")
    _check_face(s, hit, mesh, o, d)
    _check_closest(s, hit, mesh, o, decided, near)


@law("intersect_mesh", "the closest hit",
     "(t, face, u, v) is the nearest face the ray crosses, with P0 + t·O = (1 − u − v)·V0 + u·V1 + v·V2 of "
     "that face; None exactly when the ray crosses no face", S.mesh_ray_from_anywhere_args())
def mesh_closest_hit(s, o, d, vertices, faces, mesh):
    decided, near = _faces_crossed(mesh, o, d, s.tol)
    hit = _answer(s, o, d, vertices, faces)
    if hit is None:
        if decided:
            t, face = decided[0]
            raise Violation(f"returned None, but the ray from P0 = {fmt(o)} crosses face {face} of the {mesh.name} "
                           f"at t = {fmt(t)}")
        return UNDECIDABLE if near else None
    if not decided and not near:
        raise Violation(f"returned (t, face, u, v) = {fmt(hit)}, but the ray from P0 = {fmt(o)} along {fmt(d)} "
                       f"crosses none of the {mesh.name}'s faces: expected None")
    _check_face(s, hit, mesh, o, d)
    _check_closest(s, hit, mesh, o, decided, near)
