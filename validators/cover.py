"""The cover: a fixed set of examples, each built to land in one clause of a function's contract,
that every law runs before its random (seeded) examples, so that a wrong function fails on every
seed and not by luck (issue 31).

A clause is one way the contract can go: for a triangle, the ray crossing each of the three edges
just outside or just inside (u < 0, v < 0, u + v > 1 separately), near each vertex, through the
interior from the front and from the back, grazing, parallel, t near 0 and the triangle behind; for
a sphere, the origin outside, inside, behind, tangent rays, near and far roots; for refract and
fresnel_dielectric the critical angle from both sides and both orders of the media, normal and
grazing incidence; for shade_phong the N·L ≤ 0 and N·H ≤ 0 clamps. Each cover is a list of
`(clause, example)`, the example a dict of the law's arguments, built from fixed numbers (no
random draw): the same on every seed, in every process. The offsets from a boundary are relative
(1e-6, 1e-2 of the triangle's size), so float64 decides them; float32 counts the closest ones
undecidable, never failed.
"""

import functools
import math

import numpy as np

from . import strategies as S

vec, normalized = S.vec, S.normalized

# -- triangles ---------------------------------------------------------------------------------------

# the unit triangle (exact, |N|² = 1), a general one away from the origin, and a small one
# (|det| ≪ 1): between them every term of Möller–Trumbore matters
TRIANGLES = (
    ("unit", S.UNIT_TRIANGLE),
    ("general", (vec(1.0, -2.0, 0.5), vec(3.5, -1.0, 1.0), vec(0.5, 1.5, 2.0))),
    ("small", (vec(-0.3, 0.2, 0.1), vec(-0.2, 0.25, 0.12), vec(-0.28, 0.31, 0.05))),
)
# (u, v) of the point aimed at: on each edge at two positions (asymmetric: swapped u and v show)
EDGES = (("u = 0 (edge V0–V2)", lambda s, x: (x, s)), ("v = 0 (edge V0–V1)", lambda s, x: (s, x)),
         ("u + v = 1 (edge V1–V2)", lambda s, x: (1.0 - s - x, s)))
OFFSETS = (1e-6, 1e-2)  # how far inside (+) or outside (−) the edge, in barycentric units
TILTS = (vec(0.3, -0.2, 0.0), vec(-0.15, 0.35, 0.1))  # rays oblique to the normal (and ⟂ parts differ)


def _ray_to(tri, u, v, side, tilt, distance):
    """A ray from the `side` (+1 front, −1 back) that reaches barycentrics (u, v) at t = distance."""
    v0, v1, v2 = tri
    n = normalized(S.triangle_normal(*tri))
    target = (1.0 - u - v) * v0 + u * v1 + v * v2
    d = normalized(-side * n + tilt - np.dot(tilt, n) * n)
    return {"o": target - distance * d, "d": d, "v0": v0, "v1": v1, "v2": v2}


@functools.lru_cache(maxsize=None)
def triangle_rays():
    """intersect_triangle's cover: (clause, {o, d, v0, v1, v2})."""
    cases = []
    for index, (name, tri) in enumerate(TRIANGLES):
        size = max(S.norm(tri[1] - tri[0]), S.norm(tri[2] - tri[0]), S.norm(tri[2] - tri[1]))
        for side, face in ((1.0, "front"), (-1.0, "back")):
            tilt = TILTS[(index + (side < 0)) % 2]  # one oblique direction a side, alternating
            ray = lambda u, v, dist=2.0 * size, tilt=tilt: _ray_to(tri, u, v, side, tilt, dist)
            cases.append((f"interior, {face}", ray(0.2, 0.3)))
            for edge, at in EDGES:
                for s in (0.3, 0.6):
                    for x in OFFSETS:
                        cases.append((f"just inside {edge}, {face}", ray(*at(s, x))))
                        cases.append((f"just outside {edge}, {face}", ray(*at(s, -x))))
                cases.append((f"well outside {edge}, {face}", ray(*at(0.4, -0.3))))
            for vertex, (u, v) in (("V0", (0.0, 0.0)), ("V1", (1.0, 0.0)), ("V2", (0.0, 1.0))):
                inward = (1.0 / 3 - u, 1.0 / 3 - v)
                for x in OFFSETS:
                    cases.append((f"near vertex {vertex}, inside, {face}",
                                  ray(u + x * inward[0], v + x * inward[1])))
                    cases.append((f"near vertex {vertex}, outside, {face}",
                                  ray(u - x * inward[0], v - x * inward[1])))
            for t in (1e-6 * size, 1e-3 * size, 0.25 * size):
                cases.append((f"t near 0, {face}", ray(0.25, 0.35, t)))
            for t in (-1e-3 * size, -0.5 * size, -20.0 * size):
                cases.append((f"triangle behind the ray (t < 0), {face}", ray(0.25, 0.35, t)))
            cases.append((f"far hit, {face}", ray(0.4, 0.1, 200.0 * size)))
            n = normalized(S.triangle_normal(*tri))
            for angle in (1e-2, 1e-4):  # grazing: the ray nearly in the plane
                t_dir = normalized(tri[1] - tri[0])
                d = normalized(math.cos(angle) * t_dir - side * math.sin(angle) * n)
                target = 0.5 * tri[0] + 0.25 * tri[1] + 0.25 * tri[2]
                cases.append((f"grazing, {face}", {"o": target - size * d, "d": d, "v0": tri[0], "v1": tri[1],
                                                    "v2": tri[2]}))
    v0, v1, v2 = S.UNIT_TRIANGLE
    for dz in (1.0, -1.0):  # the origin on the triangle, exactly: t = 0, which is not t > 0
        cases.append(("origin on the triangle (t = 0)", {"o": vec(0.25, 0.25, 0.0), "d": vec(0.0, 0.0, dz),
                                                          "v0": v0, "v1": v1, "v2": v2}))
    for o in (vec(-1.0, 0.25, 0.0), vec(-1.0, 0.25, 0.5)):  # in the plane (det = 0 exactly), beside it
        cases.append(("parallel to the plane", {"o": o, "d": vec(1.0, 0.0, 0.0), "v0": v0, "v1": v1, "v2": v2}))
    return tuple(cases)


@functools.lru_cache(maxsize=None)
def triangle_back_faces():
    """Interior points reached from the back (d·N > 0)."""
    return tuple((c, e) for c, e in triangle_rays() if c.startswith(("interior, back", "t near 0, back",
                                                                      "far hit, back")))


@functools.lru_cache(maxsize=None)
def triangle_spawns():
    """Interior hits, front and back, with a reflected and a transmitted spawned ray."""
    w = normalized(vec(0.2, 0.5, 0.7))
    out = []
    for clause, e in triangle_rays():
        if clause.startswith("interior"):
            for side in ("reflected", "transmitted"):
                out.append((f"{side}, {clause.split(', ')[1]}", dict(e, w=w, side=side)))
    return tuple(out)


@functools.lru_cache(maxsize=None)
def exact_edges():
    """Axis-aligned rays through each vertex and each edge's midpoint of power-of-two right triangles,
    front and back, in each vertex order: Möller–Trumbore's u, v, t are exact (u = 0, v = 0 or
    u + v = 1 exactly on the edge)."""
    out = []
    for base, l1, l2 in ((vec(0.0, 0.0, 0.0), 1.0, 1.0), (vec(1.0, -2.0, 3.0), 2.0, -0.5)):
        tri = [base, base + vec(l1, 0.0, 0.0), base + vec(0.0, l2, 0.0)]
        for first in range(3):
            v0, v1, v2 = tri[first:] + tri[:first]
            names = ("V0", "V1", "V2")
            points = [(f"vertex {names[i]}", (v0, v1, v2)[i]) for i in range(3)]
            points += [(f"edge {names[i]}–{names[(i + 1) % 3]}",
                        0.5 * ((v0, v1, v2)[i] + (v0, v1, v2)[(i + 1) % 3])) for i in range(3)]
            for where, target in points:
                for dz, face in ((1.0, "from below"), (-1.0, "from above")):
                    d = vec(0.0, 0.0, dz)
                    out.append((f"{where}, {face}", {"o": target - 2.0 * d, "d": d, "v0": v0, "v1": v1, "v2": v2,
                                                     "where": f"the {where}"}))
    return tuple(out)


def degenerate_triangles():
    a, e = vec(1.0, 2.0, -1.0), vec(1.0, -1.0, 2.0)
    out = []
    for name, (v0, v1, v2) in (("collinear", (a, a + e, a + 2 * e)), ("two vertices coincide", (a, a, a + e)),
                               ("a point", (a, a, a))):
        d = normalized(vec(0.3, 0.4, -0.5))
        out.append((name, {"o": v0 + 0.5 * (v1 - v0) - 3.0 * d, "d": d, "v0": v0, "v1": v1, "v2": v2}))
    return tuple(out)


# -- spheres -------------------------------------------------------------------------------------------

SPHERES = ((vec(1.0, -2.0, 0.5), 0.5), (vec(0.0, 0.0, 0.0), 1.0), (vec(3.0, 1.0, -2.0), 2.5))


@functools.lru_cache(maxsize=None)
def sphere_rays():
    """intersect_sphere's cover: (clause, {o, d, c, r})."""
    out = []
    axis, side = normalized(vec(1.0, 2.0, -2.0)), normalized(vec(2.0, -1.0, 0.0))  # ⟂ to each other
    for c, r in SPHERES:
        def ray(clause, o, d):
            out.append((clause, {"o": o, "d": normalized(d), "c": c, "r": r}))

        for dist in (3.0, 50.0):
            for b in (0.0, 0.5, 0.9):  # impact parameter, in radii
                o = c - dist * r * axis + b * r * side
                ray("outside, both roots ahead (near root wanted)", o, axis)
                ray("outside, sphere behind the ray", o, -axis)
            ray("outside, missing", c - dist * r * axis + 1.5 * r * side, axis)
        for b in (1.0 - 1e-6, 1.0 - 1e-3):
            ray("near tangent, hit", c - 3 * r * axis + b * r * side, axis)
        for b in (1.0 + 1e-6, 1.0 + 1e-3):
            ray("near tangent, miss", c - 3 * r * axis + b * r * side, axis)
        for k in (0.0, 0.5, 1.0 - 1e-4):
            ray("inside, far root only", c + k * r * side, axis)
            ray("inside, heading to the near surface", c + k * r * side, side)
            ray("inside, heading away", c + k * r * side, -side)
        for gap in (1e-4, 1e-2):  # the hit just ahead of the origin
            ray("t near 0, from outside", c - (1.0 + gap) * r * axis, axis)
        for x in (1.0, -1.0):  # on the surface (exact: one root is 0, which is not t > 0)
            ray("origin on the sphere", c + vec(x * r, 0.0, 0.0), vec(-x, 0.0, 0.0))
            ray("origin on the sphere", c + vec(x * r, 0.0, 0.0), vec(x, 0.0, 0.0))
    return tuple(out)


def sphere_inside():
    return tuple((c, e) for c, e in sphere_rays() if c.startswith("inside"))


def sphere_spawns():
    w = normalized(vec(0.2, 0.5, 0.7))
    return tuple((f"{side}, {c}", dict(e, w=w, side=side)) for c, e in sphere_rays()
                 if c.startswith("outside, both") for side in ("reflected", "transmitted"))


# -- reflection, refraction, Fresnel -------------------------------------------------------------------------

NORMALS = (normalized(vec(1.0, 2.0, 2.0)), vec(0.0, 0.0, 1.0))
MEDIA = ((1.0, 1.5), (1.5, 1.0), (1.0, 2.417), (2.417, 1.0), (1.333, 1.0), (1.5, 1.5))
ANGLES = (("normal incidence", 0.0), ("general", 0.5), ("general", 1.1), ("grazing", math.pi / 2 - 1e-4),
          ("grazing", math.pi / 2 - 1e-7))


def _direction(n, theta):
    return S.at_angle(n, S.perpendicular(n, vec(0.3, -0.7, 0.2)), theta)


@functools.lru_cache(maxsize=None)
def reflect_rays():
    return tuple((clause, {"d": _direction(n, theta), "n": n}) for n in NORMALS for clause, theta in ANGLES)


def _critical_angles(n1, n2):
    """(clause, θ) just before and just past the critical angle asin(n2/n1), where there is one."""
    if n1 <= n2:
        return ()
    theta_c = math.asin(n2 / n1)
    return tuple((f"{'just past' if sign > 0 else 'just before'} the critical angle (n1 > n2)",
                  theta_c + sign * delta) for delta in (1e-6, 1e-3) for sign in (1.0, -1.0)) + \
        (("total internal reflection (n1 > n2)", 0.5 * (theta_c + math.pi / 2)),)


@functools.lru_cache(maxsize=None)
def refract_rays():
    out = []
    for n in NORMALS:
        for n1, n2 in MEDIA:
            order = "n1 = n2" if n1 == n2 else "n1 < n2" if n1 < n2 else "n1 > n2"
            angles = [(f"{c} ({order})", th) for c, th in ANGLES] + list(_critical_angles(n1, n2))
            for clause, theta in angles:
                out.append((clause, {"d": _direction(n, theta), "n": n, "n1": n1, "n2": n2}))
    return tuple(out)


@functools.lru_cache(maxsize=None)
def fresnel_cases():
    out = []
    for n1, n2 in MEDIA:
        order = "n1 = n2" if n1 == n2 else "n1 < n2" if n1 < n2 else "n1 > n2"
        for clause, theta in ANGLES:
            out.append((f"{clause} ({order})", {"cos_i": math.cos(theta), "n1": n1, "n2": n2}))
        out.append((f"grazing, cos θi = 0 ({order})", {"cos_i": 0.0, "n1": n1, "n2": n2}))
        for clause, theta in _critical_angles(n1, n2):
            out.append((clause, {"cos_i": math.cos(theta), "n1": n1, "n2": n2}))
    return tuple(out)


def fresnel_normal():
    return tuple(("normal incidence", {"cos_i": 1.0, "n1": n1, "n2": n2}) for n1, n2 in MEDIA)


# -- shading ---------------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def phong_cases():
    """shade_phong's cover: N·L < 0 (the clamp), N·L small and 1, N·H ≤ 0 (a viewer under the surface:
    the specular clamp), the mirror direction (N·H = 1), diffuse or specular alone; ka, kd, ks,
    ambient and the light all different from 1, ns ≠ 1."""
    n = NORMALS[0]
    tangent = S.perpendicular(n, vec(0.3, -0.7, 0.2))
    ka, kd, ks = vec(0.2, 0.3, 0.4), vec(0.6, 0.5, 0.1), vec(0.7, 0.2, 0.5)
    ambient, light = vec(0.3, 0.5, 0.2), vec(2.0, 3.0, 0.5)
    up = lambda theta: normalized(math.sin(theta) * tangent + math.cos(theta) * n)  # θ from N
    out = []
    views = (("viewer in front", up(-0.4)), ("mirror direction (N·H = 1)", up(-0.7)))
    for light_clause, theta in (("N·L = 1", 0.0), ("N·L general", 0.7), ("N·L small", math.pi / 2 - 1e-3),
                                ("N·L < 0 (the clamp)", 2.0), ("N·L < 0, just", math.pi / 2 + 1e-3)):
        for view_clause, v in views:
            for ns in (7.3, 100.0):
                for what, (a, b) in (("diffuse and specular", (kd, ks)), ("specular alone", (0 * kd, ks)),
                                     ("diffuse alone", (kd, 0 * ks))):
                    out.append((f"{light_clause}, {view_clause}, {what}",
                                {"n": n, "l": up(theta), "v": v, "ka": ka, "kd": a, "ks": b, "ns": ns,
                                 "ambient": ambient, "light": light}))
    for theta in (1.2, 1.5):  # the light low, the viewer below the surface: N·H < 0, the specular clamp
        out.append(("N·H < 0 (the clamp)", {"n": n, "l": up(theta), "v": up(-2.9), "ka": ka, "kd": kd, "ks": ks,
                                             "ns": 7.3, "ambient": ambient, "light": light}))
    return tuple(out)


def phong_behind():
    return tuple((c, e) for c, e in phong_cases() if "N·L < 0" in c)


# -- meshes --------------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def _cover_meshes():
    tetra, cube, _, octa, icosa = S.CLOSED_MESHES[:5]
    return (tetra.moved(0.25, vec(1.0, 2.0, -1.0)), cube.moved(0.5, vec(-1.0, 0.0, 2.0)), octa.moved(2.0, vec(0, 0, 0)),
            icosa.moved(1.0, vec(3.0, -1.0, 1.0)))


# Rays through a shared edge where rounding puts u + v just above 1 on both faces that share it (found
# by searching mesh_ray_args against a Möller–Trumbore whose u + v ≤ 1 has no margin); integer
# vertices and repr-exact directions keep them exact.
ROUNDED_EDGE_RAYS = (
    ("cube (diagonal 0)", 8.0, vec(-4.0, 0.0, -3.0), vec(-2.0, 1.0, -2.0),
     vec(-0.7106690545187014, 0.49746833816309105, 0.49746833816309105)),
    ("cube (diagonal 1)", 1.0, vec(-2.0, 4.0, 1.0), vec(-2.25, 3.875, 0.75),
     vec(0.5965499862718936, 0.5368949876447042, 0.5965499862718936)),
)


def _mesh_example(mesh, o, d):
    return {"o": o, "d": normalized(d), "vertices": mesh.vertices, "faces": np.asarray(mesh.faces, dtype=np.int64),
            "mesh": mesh}


@functools.lru_cache(maxsize=None)
def mesh_inside():
    """From an off-centre interior point towards every vertex, every edge's midpoint and a point of every face."""
    out = []
    for mesh in _cover_meshes():
        extent = float(np.max(np.abs(mesh.vertices - mesh.centroid)))
        o = mesh.centroid + 0.125 * extent * vec(1.0, -1.0, 0.5)
        for vertex in mesh.vertices:
            out.append(("towards a vertex", _mesh_example(mesh, o, vertex - o)))
        for i, j in mesh.edges():
            out.append(("towards an edge", _mesh_example(mesh, o, 0.5 * (mesh.vertices[i] + mesh.vertices[j]) - o)))
        for v0, v1, v2 in mesh.triangles():
            out.append(("towards a face", _mesh_example(mesh, o, 0.2 * v0 + 0.3 * v1 + 0.5 * v2 - o)))
    meshes = {m.name: m for m in S.CLOSED_MESHES}
    for name, scale, offset, o, d in ROUNDED_EDGE_RAYS:
        mesh = meshes[name].moved(scale, offset)
        out.append(("through an edge, rounded outside both faces", _mesh_example(mesh, o, d)))
    return tuple(out)


@functools.lru_cache(maxsize=None)
def mesh_anywhere():
    """From outside: at each face (from the front), and beside it across each of its edges (the plane
    point just outside the face), and a ray that misses the mesh."""
    out = []
    for mesh in _cover_meshes():
        extent = float(np.max(np.abs(mesh.vertices - mesh.centroid)))
        for v0, v1, v2 in mesh.triangles():
            n = normalized(S.triangle_normal(v0, v1, v2))
            d = normalized(-n + 0.2 * S.perpendicular(n, vec(0.3, -0.7, 0.2)))
            for clause, (u, v) in (("a face, from outside", (0.2, 0.3)), ("beside a face, u < 0", (-0.05, 0.4)),
                                   ("beside a face, v < 0", (0.4, -0.05)),
                                   ("beside a face, u + v > 1", (0.6, 0.45))):
                target = (1 - u - v) * v0 + u * v1 + v * v2
                out.append((clause, _mesh_example(mesh, target - 3.0 * extent * d, d)))
        o = mesh.centroid + 3.0 * extent * vec(1.0, 0.0, 0.0)
        out.append(("missing the mesh", _mesh_example(mesh, o, vec(0.0, 1.0, 0.0))))
    return tuple(out)


def triangle_mesh_inside():
    """mesh_inside for intersect_triangle's watertightness law (the mesh and the ray alone)."""
    return tuple((c, {"mesh": e["mesh"], "o": e["o"], "d": e["d"]}) for c, e in mesh_inside())
