"""The laws of a renderer's own mesh path, `intersect_mesh(o, d, vertices, faces) -> (t, face, u, v) | None`.

On closed meshes (tetrahedron, cubes, octahedron, icosahedron, icospheres, tori): a ray from inside
leaves through some face, vertices and edges included (watertight, Woop et al. 2013); the answer is
the closest face the ray crosses, with barycentrics that give the hit point. Each face is decided
as in laws_intersection.triangle_case, with its rounding bounds in the precision judged, and each
face's t is judged to its conditioning (laws_intersection.t_tolerance: a one-ulp move of the
inputs moves t by ε(|P0| + t + max|V|)/|cos θ|, 1/cos at grazing angles). What the precision cannot
decide (a ray within rounding of an edge or a vertex, t too ill-conditioned) is not judged.
Each message names the quantity that is wrong: the face, t, or (u, v).
"""

from dataclasses import dataclass

import numpy as np

from . import cover as C
from . import strategies as S
from .harness import UNDECIDABLE, Violation, as_mesh_hit, fmt, law, require
from .laws_intersection import check_in_triangle, mesh_scale, t_tolerance, triangle_case


@dataclass
class Crossings:
    """What the maths says of one ray and one mesh, face by face (arrays over the faces).

    t: where the ray meets each face's plane; t_tol: its tolerance (NaN: too ill-conditioned to
    judge); hit / maybe: faces surely crossed ahead of the origin / within rounding of an edge or
    vertex (undecidable)."""

    t: np.ndarray
    t_tol: np.ndarray
    hit: np.ndarray
    maybe: np.ndarray

    def listed(self, which):
        return sorted((float(self.t[k]), int(k)) for k in np.flatnonzero(which))

    @property
    def decided(self):
        """(t, face) of the faces surely crossed, nearest first."""
        return self.listed(self.hit)

    @property
    def near(self):
        """(t, face) of the faces that may be crossed (undecidable), nearest first."""
        return self.listed(self.maybe)


def faces_crossed(mesh, o, d, tol):
    """triangle_case for every face at once: signed volumes with their rounding bounds, t with its
    tolerance from conditioning."""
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
        t_tol = t_tolerance(tol, o, d, np.max(np.linalg.norm(tris, axis=2), axis=1), t, cos, scale)
    regular = (area2 > 0) & (np.abs(cos) >= 1e-6) & (np.abs(total) > bounds.sum(axis=1))
    hit = regular & inside & (t > t_margin) & ~outside
    miss = (area2 == 0) | (regular & (outside | (t < -t_margin)))
    parallel = (area2 > 0) & (np.abs(cos) < 1e-6)
    maybe = ~hit & ~miss & ~parallel & (t > 0)
    return Crossings(t, t_tol, hit, maybe)


def _answer(s, o, d, vertices, faces):
    return as_mesh_hit(s.intersect_mesh(o, d, vertices, faces), "intersect_mesh", len(faces))


def _fits(crossings, face, t):
    """Another face the answer's t fits (the face index is what is wrong), or None."""
    for t_k, k in crossings.decided:
        if k != face and abs(t - t_k) <= crossings.t_tol[k]:
            return k
    return None


def _check_face(s, hit, mesh, o, d, crossings):
    """The face the answer names: the ray crosses it (face), at its t (t), at (u, v) on the ray (u, v).
    UNDECIDABLE where that face's t is too ill-conditioned in the precision judged."""
    t, face, u, v = hit
    require(t > 0, f"intersect_mesh returned t = {fmt(t)} ≤ 0 (face {face}): hits lie ahead of the ray")
    v0, v1, v2 = mesh.triangles()[face]
    case = triangle_case(o, d, v0, v1, v2, s.tol)
    if case.state == "miss":
        if not crossings.decided and not crossings.near:
            raise Violation(f"returned (t, face, u, v) = {fmt(hit)}, but the ray from P0 = {fmt(o)} along {fmt(d)} "
                            f"crosses none of the {mesh.name}'s faces: expected None")
        other = _fits(crossings, face, t)
        raise Violation(f"intersect_mesh returned face {face} at t = {fmt(t)}, but the ray misses that triangle "
                        f"({fmt(v0)}, {fmt(v1)}, {fmt(v2)}): the face is wrong"
                        + (f" (t fits face {other}, which the ray crosses at t = {fmt(crossings.t[other])})"
                           if other is not None else ""))
    t_face, t_tol = float(crossings.t[face]), float(crossings.t_tol[face])
    if not np.isfinite(t_face) or not np.isfinite(t_tol):
        return UNDECIDABLE  # the ray runs (nearly) in the face's plane: its t is not defined in this precision
    require(abs(t - t_face) <= t_tol,
            f"intersect_mesh returned t = {fmt(t)} on face {face}, but the ray meets that face at t = {fmt(t_face)} "
            f"(Δ = {fmt(t - t_face)}, tolerance {fmt(t_tol)} from its conditioning): t is wrong")
    check_in_triangle((t, u, v), case, s.tol, what=f"intersect_mesh (face {face})")
    # (u, v) name a point of the face's plane; it must lie on the ray (the distance along it is t's)
    q = (1 - u - v) * v0 + u * v1 + v * v2
    off = S.norm(np.cross(q - o, d)) / S.norm(d)
    longest = max(S.norm(v1 - v0), S.norm(v2 - v0), S.norm(v2 - v1))
    margin = s.tol.geom * (case.scale + abs(t)) + s.tol.bary_factor * case.bary_err * longest
    if off > margin:
        swapped = (1 - u - v) * v0 + v * v1 + u * v2
        hint = " (u and v are swapped: u weighs V1, v weighs V2)" if S.norm(np.cross(swapped - o, d)) <= margin else ""
        raise Violation(f"intersect_mesh (face {face}) returned (u, v) = ({fmt(u)}, {fmt(v)}): (1−u−v)·V0 + u·V1 + v·V2 "
                        f"= {fmt(q)} lies {fmt(off)} off the ray (tolerance {fmt(margin)}): u and v are wrong" + hint)
    return None


def _check_closest(hit, mesh, crossings):
    """No face the ray surely crosses lies nearer than the one named, beyond both their tolerances.
    UNDECIDABLE where the named face lies beyond the first but their t are too ill-conditioned to tell."""
    face = hit[1]
    decided = crossings.decided
    if not decided:
        return None
    first_t, first = decided[0]
    t_face = float(crossings.t[face])
    if t_face <= first_t:
        return None
    slack = float(crossings.t_tol[first]) + float(crossings.t_tol[face])
    if not np.isfinite(slack):
        return UNDECIDABLE
    require(t_face <= first_t + slack,
            f"intersect_mesh returned face {face} at t = {fmt(hit[0])}, but face {first} of the {mesh.name} is hit "
            f"first, at t = {fmt(first_t)} (Δ = {fmt(t_face - first_t)}, tolerance {fmt(slack)}): the face is "
            "wrong, the closest hit is wanted")
    return None


def _judge_hit(s, hit, mesh, o, d, crossings):
    outcome = _check_face(s, hit, mesh, o, d, crossings)
    if outcome is UNDECIDABLE:
        return UNDECIDABLE
    return _check_closest(hit, mesh, crossings)


@law("intersect_mesh", "no leaks through a closed mesh",
     "a ray from inside a closed mesh leaves through some face, through its shared edges and vertices too "
     "(watertight)", S.mesh_inside_args(), cover=C.mesh_inside)
def mesh_watertight(s, o, d, vertices, faces, mesh):
    crossings = faces_crossed(mesh, o, d, s.tol)
    hit = _answer(s, o, d, vertices, faces)
    if hit is None:
        # from inside, the ray surely leaves: which face it leaves by may be undecidable, that it leaves is not
        where = min(crossings.decided + crossings.near, default=None)
        exit_text = f" at t = {fmt(where[0])} through face {where[1]}" if where else ""
        raise Violation(f"returned None for the ray from P0 = {fmt(o)} inside the {mesh.name} along O = {fmt(d)}: "
                        f"it leaves the mesh{exit_text}, so it leaks through an edge or a vertex")
    return _judge_hit(s, hit, mesh, o, d, crossings)


@law("intersect_mesh", "the closest hit",
     "(t, face, u, v) is the nearest face the ray crosses, with P0 + t·O = (1 − u − v)·V0 + u·V1 + v·V2 of "
     "that face; None exactly when the ray crosses no face", S.mesh_ray_from_anywhere_args(), cover=C.mesh_anywhere)
def mesh_closest_hit(s, o, d, vertices, faces, mesh):
    crossings = faces_crossed(mesh, o, d, s.tol)
    hit = _answer(s, o, d, vertices, faces)
    if hit is None:
        if crossings.decided:
            t, face = crossings.decided[0]
            raise Violation(f"returned None, but the ray from P0 = {fmt(o)} crosses face {face} of the {mesh.name} "
                            f"at t = {fmt(t)}")
        # the faces it may cross lie within rounding of an edge or vertex: a miss is as right as a hit
        return UNDECIDABLE if crossings.near else None
    return _judge_hit(s, hit, mesh, o, d, crossings)
