"""Hypothesis strategies for the geometry of the student functions (docs/student_functions.md): directions, rays, spheres, triangles, meshes.

Every strategy draws numpy float64 arrays of shape (3,) and Python floats, and the argument
strategies (`reflect_args`, `refract_args`, ...) draw a dict of the contract's argument names, so a
property reads `check(subject, d=..., n=...)`. Each mixes the general case with the hard ones a
renderer gets wrong: grazing angles, the neighbourhood of the critical angle (total internal
reflection just past it), normal incidence, rays starting inside a sphere, tangent rays, rays through
a triangle's edges and vertices, back faces, rays parallel to a triangle, thin and degenerate
triangles, and closed meshes (tetrahedron, cube, octahedron, icosahedron, icosphere) for leak tests.

Shrinking goes towards simple numbers (axes, the unit triangle, radius 1, index 1.0), so a
counterexample reads well. Closed meshes are scaled by powers of two and moved by whole numbers,
so their vertices, and the edge points aimed at, stay exact in binary floating point.
"""

import functools
import math
from dataclasses import dataclass

import numpy as np
from hypothesis import strategies as st


def vec(x, y, z):
    return np.array([x, y, z], dtype=np.float64)


def norm(v):
    return float(np.sqrt(np.dot(v, v)))


def normalized(v):
    return v / norm(v)


@functools.lru_cache(maxsize=None)
def _floats(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@functools.lru_cache(maxsize=None)
def _vectors(lo, hi):
    c = _floats(lo, hi)
    return st.builds(vec, c, c, c)


@functools.lru_cache(maxsize=None)
def _choice(*values):
    return st.sampled_from(values)


@functools.lru_cache(maxsize=None)
def _log_uniform(lo_exp, hi_exp):
    """10^k for k uniform in [lo_exp, hi_exp]: small offsets over many orders of magnitude."""
    return _floats(lo_exp, hi_exp).map(lambda k: 10.0 ** k)


# Strategies are built once, here: building one inside a draw costs hypothesis more than the draw.
_UNIT_INTERVAL = _floats(0.0, 1.0)
_SIGNS = st.sampled_from([1.0, -1.0])
_GRAZING_OFFSETS = _log_uniform(-12, -3)
_CRITICAL_OFFSETS = _log_uniform(-8, -2)
_EDGE_OFFSETS = _log_uniform(-10, -3)
_THINNESS = _log_uniform(-6, -3)


def _between(draw, lo, hi):
    """A float in [lo, hi] (bounds known only while drawing)."""
    return lo + draw(_UNIT_INTERVAL) * (hi - lo)


# -- directions ---------------------------------------------------------------------------------

_CUBE_POINTS = st.tuples(_floats(-1.0, 1.0), _floats(-1.0, 1.0), _floats(-1.0, 1.0)).filter(
    lambda v: v[0] ** 2 + v[1] ** 2 + v[2] ** 2 > 1e-2)
_UNIT_VECTORS = _CUBE_POINTS.map(lambda v: normalized(vec(*v)))


def perpendicular(n, u):
    """A unit vector ⟂ n, in the plane of n and u where u is not along n."""
    t = u - np.dot(u, n) * n
    if norm(t) < 1e-3:
        axis = np.eye(3)[int(np.argmin(np.abs(n)))]
        t = axis - np.dot(axis, n) * n
    return normalized(t)


def at_angle(n, tangent, theta):
    """The unit direction travelling towards the surface at angle θ from −n: sin θ·t − cos θ·n."""
    return normalized(math.sin(theta) * tangent - math.cos(theta) * n)


def towards(n, u):
    """u turned to travel towards the surface (u·n < 0): mirrored if it leaves, tilted if it grazes."""
    c = float(np.dot(u, n))
    if c > 0:
        u = u - 2.0 * c * n
    if abs(c) < 1e-9:
        u = normalized(u - n)
    return normalized(u)


def hemisphere(n, u, min_cos=0.05):
    """u turned into the hemisphere around n, at least `min_cos` away from grazing."""
    c = float(np.dot(u, n))
    if c < 0:
        u = u - 2.0 * c * n
    if float(np.dot(u, n)) < min_cos:
        u = normalized(perpendicular(n, u) + 2.0 * min_cos * n)
    return normalized(u)


def incoming(draw, n):
    """A unit direction d arriving at a surface of normal n (d·n < 0)."""
    return towards(n, draw(_UNIT_VECTORS))


def grazing(draw, n):
    """d arriving within 1e-12 … 1e-3 rad of the tangent plane."""
    t = perpendicular(n, draw(_UNIT_VECTORS))
    return at_angle(n, t, math.pi / 2 - draw(_GRAZING_OFFSETS))


# -- indices of refraction ----------------------------------------------------------------------

iors = st.one_of(st.sampled_from([1.0, 1.5, 1.333, 2.417]), _floats(1.0, 3.0))


# (n1, n2) with n1 ≥ 1.05·n2: total internal reflection exists, past the critical angle asin(n2/n1)
denser_to_rarer = st.tuples(st.one_of(st.just(1.0), _floats(1.0, 2.0)),
                            st.one_of(st.just(1.5), _floats(1.05, 2.5))).map(lambda x: (x[0] * x[1], x[0]))


# -- reflection and refraction ------------------------------------------------------------------

@st.composite
def reflect_args(draw):
    """d, n for reflect: general incidence, grazing, normal incidence."""
    n = draw(_UNIT_VECTORS)
    kind = draw(_choice("general", "grazing", "normal"))
    if kind == "general":
        d = incoming(draw, n)
    elif kind == "grazing":
        d = grazing(draw, n)
    else:
        d = -n
    return {"d": d, "n": n}


@st.composite
def refract_args(draw):
    """d, n, n1, n2 for refract, with d·n < 0; the hard cases weigh as much as the general one."""
    n = draw(_UNIT_VECTORS)
    kind = draw(_choice("general", "critical", "tir", "grazing", "normal", "same"))
    if kind in ("critical", "tir"):
        n1, n2 = draw(denser_to_rarer)
        theta_c = math.asin(n2 / n1)
        t = perpendicular(n, draw(_UNIT_VECTORS))
        if kind == "critical":
            # just before or just past the critical angle: 1e-8 … 1e-2 rad away
            delta = draw(_CRITICAL_OFFSETS) * draw(_SIGNS)
            theta = min(max(theta_c + delta, 1e-6), math.pi / 2 - 1e-9)
        else:
            theta = _between(draw, min(theta_c + 1e-2, math.pi / 2 - 1e-9), math.pi / 2 - 1e-9)
        d = at_angle(n, t, theta)
    else:
        n1, n2 = draw(iors), draw(iors)
        if kind == "same":
            n2 = n1
        if kind == "grazing":
            d = grazing(draw, n)
        elif kind == "normal":
            d = -n
        else:
            d = incoming(draw, n)
    return {"d": d, "n": n, "n1": float(n1), "n2": float(n2)}


# -- spheres --------------------------------------------------------------------------------------

centres = st.one_of(st.just(vec(0.0, 0.0, 0.0)), _vectors(-10.0, 10.0))
radii = st.one_of(st.just(1.0), _floats(0.1, 10.0))


def _outside_origin(draw, c, r):
    """A ray origin 1.01 … 11 radii from the centre."""
    return c + r * (1.0 + draw(_floats(0.01, 10.0))) * draw(_UNIT_VECTORS)


@st.composite
def ray_sphere_args(draw):
    """o, d, c, r: random rays, rays aimed at (or just past) the sphere, rays from inside,
    spheres behind the ray, and rays passing within 1e-8 … 1e-2 radii of tangency."""
    c, r = draw(centres), draw(radii)
    kind = draw(_choice("aimed", "inside", "behind", "tangent", "random"))
    if kind == "random":
        o, d = draw(_vectors(-20.0, 20.0)), draw(_UNIT_VECTORS)
    elif kind == "inside":
        o = c + r * draw(_floats(0.0, 0.99)) * draw(_UNIT_VECTORS)
        d = draw(_UNIT_VECTORS)
    elif kind == "tangent":
        d = draw(_UNIT_VECTORS)
        p = perpendicular(d, draw(_UNIT_VECTORS))
        eps = draw(_CRITICAL_OFFSETS) * draw(_SIGNS)
        closest = c + r * (1.0 + eps) * p
        o = closest - draw(_floats(0.1, 20.0)) * d
        if norm(o - c) <= r:
            o = closest - (2.0 * r + 1.0) * d
    else:
        o = _outside_origin(draw, c, r)
        aim = c + r * draw(_floats(0.0, 1.5)) * draw(_UNIT_VECTORS)
        d = aim - o
        d = normalized(d) if norm(d) > 1e-9 else normalized(c - o)
        if kind == "behind":
            d = -d if norm(o - c) > r else d
    return {"o": o, "d": d, "c": c, "r": float(r)}


@st.composite
def ray_inside_sphere_args(draw):
    """o strictly inside the sphere (up to 0.99 r from the centre), any direction."""
    c, r = draw(centres), draw(radii)
    o = c + r * draw(_floats(0.0, 0.99)) * draw(_UNIT_VECTORS)
    return {"o": o, "d": draw(_UNIT_VECTORS), "c": c, "r": float(r)}


@st.composite
def sphere_spawn_args(draw):
    """A ray that surely hits the sphere from outside, and the direction of the ray spawned there:
    `side` "reflected" (back out, from p + εN) or "transmitted" (into the sphere, from p − εN)."""
    c, r = draw(centres), draw(radii)
    o = _outside_origin(draw, c, r)
    aim = c + r * draw(_floats(0.0, 0.9)) * draw(_UNIT_VECTORS)
    d = normalized(aim - o)
    return {"o": o, "d": d, "c": c, "r": float(r), "w": draw(_UNIT_VECTORS),
            "side": draw(_choice("reflected", "transmitted"))}


# -- triangles --------------------------------------------------------------------------------------

UNIT_TRIANGLE = (vec(0.0, 0.0, 0.0), vec(1.0, 0.0, 0.0), vec(0.0, 1.0, 0.0))


def triangle_normal(v0, v1, v2):
    """(v1 − v0) × (v2 − v0): the outward (front-side) normal, twice the area long."""
    return np.cross(v1 - v0, v2 - v0)


def _well_shaped(tri):
    v0, v1, v2 = tri
    longest = max(norm(v1 - v0), norm(v2 - v1), norm(v0 - v2))
    return longest > 1e-2 and norm(triangle_normal(v0, v1, v2)) > 1e-3 * longest ** 2


general_triangles = st.one_of(
    st.just(UNIT_TRIANGLE),
    st.tuples(_vectors(-10.0, 10.0), _vectors(-10.0, 10.0), _vectors(-10.0, 10.0)).filter(_well_shaped))


@st.composite
def thin_triangles(draw):
    """Near-degenerate: v2 within 1e-6 … 1e-3 edge lengths of the line through v0 and v1."""
    v0 = draw(_vectors(-10.0, 10.0))
    e1 = draw(_UNIT_VECTORS) * draw(_floats(0.1, 10.0))
    p = perpendicular(normalized(e1), draw(_UNIT_VECTORS))
    v2 = v0 + draw(_floats(-0.5, 1.5)) * e1 + draw(_THINNESS) * norm(e1) * p
    return v0, v0 + e1, v2


_SMALL_INTS = st.integers(-4, 4)
_MULTIPLES = st.integers(-3, 3)


@st.composite
def degenerate_triangles(draw):
    """Exactly zero area: collinear or coincident vertices on small whole numbers (exact in binary)."""
    ints = _SMALL_INTS
    a = vec(draw(ints), draw(ints), draw(ints))
    e = vec(draw(ints), draw(ints), draw(ints))
    k, m = draw(_MULTIPLES), draw(_MULTIPLES)
    return a, a + k * e, a + m * e


_DEGENERATE_TRIANGLES = degenerate_triangles()
triangles = st.one_of(general_triangles, thin_triangles())

_WIDE_BARYCENTRIC = _floats(-0.5, 1.5)
_EDGE_POSITIONS = st.one_of(_choice(0.0, 0.5, 1.0), _floats(0.0, 1.0))  # 0, 1: a vertex
_EDGE_SHIFTS = st.one_of(st.just(0.0), _EDGE_OFFSETS.map(lambda x: x), _EDGE_OFFSETS.map(lambda x: -x))


@st.composite
def _edge_barycentrics(draw):
    """(a, b) on one of the three edges (or a vertex), or within 1e-10 … 1e-3 inside or outside it."""
    edge, s, shift = draw(_choice(0, 1, 2)), draw(_EDGE_POSITIONS), draw(_EDGE_SHIFTS)
    if edge == 0:  # V0–V1: b = 0
        return s, shift
    if edge == 1:  # V1–V2: a + b = 1
        return 1.0 - s - shift, s
    return shift, s  # V2–V0: a = 0


@st.composite
def _interior_barycentrics(draw):
    """(a, b) with a, b ≥ 0.05 and a + b ≤ 0.95: well inside the triangle."""
    a = draw(_floats(0.05, 0.9))
    return a, 0.05 + draw(_floats(0.0, 1.0)) * (0.9 - a)


_INTERIOR_BARYCENTRICS = _interior_barycentrics()
_EDGE_BARYCENTRICS = _edge_barycentrics()


def _aim(tri, a, b):
    v0, v1, v2 = tri
    return (1.0 - a - b) * v0 + a * v1 + b * v2


def _not_parallel(d, normal, min_cos=1e-2):
    """d tilted away from the triangle's plane when it lies within `min_cos` of it."""
    n = normalized(normal)
    c = float(np.dot(d, n))
    if abs(c) >= min_cos:
        return d
    return normalized(perpendicular(n, d) + (2.0 * min_cos if c >= 0 else -2.0 * min_cos) * n)


_EDGE_FRACTIONS = st.one_of(_choice(0.5, 0.25, 0.75, 0.125), _floats(0.0, 1.0))


@st.composite
def ray_triangle_args(draw):
    """o, d, v0, v1, v2: rays aimed at a triangle's interior, at (or just beside) its edges and
    vertices, outside it, with the triangle behind the ray, or parallel to its plane; front and
    back faces alike; well-shaped and thin triangles."""
    tri = draw(triangles)
    normal = triangle_normal(*tri)
    kind = draw(_choice("inside", "edge", "edge", "outside", "behind", "parallel"))
    if kind == "inside":
        a, b = draw(_INTERIOR_BARYCENTRICS)
    elif kind == "edge":
        a, b = draw(_EDGE_BARYCENTRICS)
    else:
        a, b = draw(_WIDE_BARYCENTRIC), draw(_WIDE_BARYCENTRIC)
    target = _aim(tri, a, b)
    if kind == "parallel":
        d = perpendicular(normalized(normal), draw(_UNIT_VECTORS))
        offset = draw(_floats(1e-3, 2.0)) * draw(_SIGNS)
        o = target - draw(_floats(0.1, 20.0)) * d + offset * normalized(normal)
    else:
        d = _not_parallel(draw(_UNIT_VECTORS), normal)
        s = draw(_floats(0.01, 20.0)) * (-1.0 if kind == "behind" else 1.0)
        o = target - s * d
    v0, v1, v2 = tri
    return {"o": o, "d": d, "v0": v0, "v1": v1, "v2": v2}


@st.composite
def back_face_args(draw):
    """A ray reaching a triangle's back side (d·N > 0) at an interior point: it must be hit."""
    tri = draw(general_triangles)
    normal = triangle_normal(*tri)
    a, b = draw(_INTERIOR_BARYCENTRICS)
    d = hemisphere(normalized(normal), draw(_UNIT_VECTORS))
    o = _aim(tri, a, b) - draw(_floats(0.1, 20.0)) * d
    v0, v1, v2 = tri
    return {"o": o, "d": d, "v0": v0, "v1": v1, "v2": v2}


@st.composite
def degenerate_triangle_args(draw):
    """A ray aimed at a point of a zero-area triangle (on its segment or its single point)."""
    v0, v1, v2 = draw(_DEGENERATE_TRIANGLES)
    target = v0 + draw(_choice(0.0, 0.5, 1.0, 0.25)) * (v1 - v0)
    d = draw(_UNIT_VECTORS)
    o = target - draw(_floats(0.5, 10.0)) * d
    return {"o": o, "d": d, "v0": v0, "v1": v1, "v2": v2}


@st.composite
def triangle_spawn_args(draw):
    """A ray that surely hits a triangle's interior, front or back, and a spawned direction `w`
    with `side` "reflected" (back towards the ray's side) or "transmitted" (through)."""
    tri = draw(general_triangles)
    normal = triangle_normal(*tri)
    a, b = draw(_INTERIOR_BARYCENTRICS)
    d = hemisphere(normalized(normal) * draw(_SIGNS), draw(_UNIT_VECTORS))
    o = _aim(tri, a, b) - draw(_floats(0.1, 20.0)) * d
    v0, v1, v2 = tri
    return {"o": o, "d": d, "v0": v0, "v1": v1, "v2": v2, "w": draw(_UNIT_VECTORS),
            "side": draw(_choice("reflected", "transmitted"))}


# -- closed meshes ------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Mesh:
    """A closed triangle mesh; faces turn counter-clockwise seen from outside (the scene format: the front is counter-clockwise)."""

    name: str
    vertices: np.ndarray  # (V, 3)
    faces: tuple  # ((i, j, k), ...)
    inside: tuple = ()  # vertex groups whose centroid lies well inside (a torus's rings); () for convex solids

    def triangles(self):
        return [(self.vertices[i], self.vertices[j], self.vertices[k]) for i, j, k in self.faces]

    def edges(self):
        return sorted({tuple(sorted((f[a], f[(a + 1) % 3]))) for f in self.faces for a in range(3)})

    @property
    def centroid(self):
        return self.vertices.mean(axis=0)

    def moved(self, scale, offset):
        return Mesh(self.name, self.vertices * scale + offset, self.faces, self.inside)

    def rounded(self, precision):
        """The mesh with its vertices rounded to `precision` (what a float32 renderer stores)."""
        if precision == "float64":
            return self
        return Mesh(self.name, self.vertices.astype(np.float32).astype(np.float64), self.faces, self.inside)

    def interior_point(self, k):
        """The k-th of the mesh's interior points (the centroid of a convex solid, ring centres of a torus)."""
        if not self.inside:
            return self.centroid
        return self.vertices[list(self.inside[k % len(self.inside)])].mean(axis=0)

    def to_json(self):
        return {"name": self.name, "vertices": self.vertices.tolist(), "faces": [list(f) for f in self.faces]}

    def __repr__(self):
        return f"Mesh({self.name}, {len(self.faces)} triangles)"


def _convex_mesh(name, vertices, faces):
    """Orient each face outward (its normal points away from the centroid of a convex solid)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    centre = vertices.mean(axis=0)
    oriented = []
    for i, j, k in faces:
        normal = triangle_normal(vertices[i], vertices[j], vertices[k])
        outward = np.dot(normal, (vertices[i] + vertices[j] + vertices[k]) / 3 - centre) > 0
        oriented.append((i, j, k) if outward else (i, k, j))
    return Mesh(name, vertices, tuple(oriented))


def _cube(diagonal):
    v = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    index = {p: i for i, p in enumerate(v)}
    faces = []
    for axis in range(3):
        for side in (-1, 1):
            quad = [p for p in v if p[axis] == side]
            quad.sort(key=lambda p: math.atan2(p[(axis + 2) % 3], p[(axis + 1) % 3]))
            a, b, c, d = (index[p] for p in quad)
            faces += [(a, b, c), (a, c, d)] if diagonal == 0 else [(a, b, d), (b, c, d)]
    return _convex_mesh(f"cube (diagonal {diagonal})", v, faces)


def _icosahedron():
    g = (1 + 5 ** 0.5) / 2
    v = [(-1, g, 0), (1, g, 0), (-1, -g, 0), (1, -g, 0), (0, -1, g), (0, 1, g), (0, -1, -g), (0, 1, -g),
         (g, 0, -1), (g, 0, 1), (-g, 0, -1), (-g, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
             (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5),
             (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    return _convex_mesh("icosahedron", v, faces)


def _icosphere(subdivisions):
    """The icosahedron with each triangle split in four, new vertices pushed onto the sphere."""
    base = _icosahedron()
    vertices = [tuple(v / np.linalg.norm(v)) for v in base.vertices]
    faces = list(base.faces)
    for _ in range(subdivisions):
        index = {v: i for i, v in enumerate(vertices)}

        def midpoint(i, j):
            m = (np.asarray(vertices[i]) + np.asarray(vertices[j])) / 2
            m = tuple(m / np.linalg.norm(m))
            if m not in index:
                index[m] = len(vertices)
                vertices.append(m)
            return index[m]

        split = []
        for i, j, k in faces:
            a, b, c = midpoint(i, j), midpoint(j, k), midpoint(k, i)
            split += [(i, a, c), (j, b, a), (k, c, b), (a, b, c)]
        faces = split
    return _convex_mesh(f"icosphere ({subdivisions} subdivision)", vertices, faces)


CLOSED_MESHES = (
    _convex_mesh("tetrahedron", [(1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)],
                 [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)]),
    _cube(0),
    _cube(1),
    _convex_mesh("octahedron", [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)],
                 [(i, j, k) for i in (0, 1) for j in (2, 3) for k in (4, 5)]),
    _icosahedron(),
    _icosphere(1),
)


def _torus(major=12, minor=6, radius=1.0, tube=0.4):
    """A torus around z: `major` rings of `minor` vertices; faces turn counter-clockwise seen from outside."""
    vertices, rings = [], []
    for i in range(major):
        theta = 2 * math.pi * i / major
        rings.append(tuple(range(len(vertices), len(vertices) + minor)))
        for j in range(minor):
            phi = 2 * math.pi * j / minor
            vertices.append(((radius + tube * math.cos(phi)) * math.cos(theta),
                             (radius + tube * math.cos(phi)) * math.sin(theta), tube * math.sin(phi)))
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = []
    for i in range(major):
        for j in range(minor):
            a, b = rings[i][j], rings[(i + 1) % major][j]
            c, d = rings[(i + 1) % major][(j + 1) % minor], rings[i][(j + 1) % minor]
            for face in ((a, b, c), (a, c, d)):
                p = vertices[list(face)].mean(axis=0)
                core = radius * normalized(vec(p[0], p[1], 0.0))
                outward = np.dot(triangle_normal(*vertices[list(face)]), p - core) > 0
                faces.append(face if outward else (face[0], face[2], face[1]))
    return Mesh(f"torus ({major}×{minor})", vertices, tuple(faces), tuple(rings))


TORI = (_torus(), _torus(8, 4, 1.0, 0.5))
SOLIDS = CLOSED_MESHES + (_icosphere(2),) + TORI  # what intersect_mesh is tried on


closed_meshes = st.builds(
    lambda mesh, k, offset: mesh.moved(2.0 ** k, offset),
    st.sampled_from(CLOSED_MESHES), st.integers(-2, 3),
    st.builds(vec, st.integers(-4, 4), st.integers(-4, 4), st.integers(-4, 4)))


@st.composite
def mesh_ray_args(draw):
    """A ray from inside a closed convex mesh aimed at one of its vertices, a point of an edge
    (dyadic fractions: exact), a face or anywhere: it must leave through some triangle."""
    mesh = draw(closed_meshes)
    scale = float(np.max(np.abs(mesh.vertices - mesh.centroid)))
    step = _choice(0.0, 0.125, -0.125, 0.25, -0.25)
    o = mesh.centroid + scale * vec(draw(step), draw(step), draw(step))  # inside every mesh above
    kind = draw(_choice("vertex", "edge", "edge", "face", "any"))
    if kind == "vertex":
        target = mesh.vertices[int(draw(_UNIT_INTERVAL) * (len(mesh.vertices) - 1) + 0.5)]
    elif kind == "edge":
        edges = mesh.edges()
        i, j = edges[int(draw(_UNIT_INTERVAL) * (len(edges) - 1) + 0.5)]
        s = draw(_EDGE_FRACTIONS)
        target = mesh.vertices[i] + s * (mesh.vertices[j] - mesh.vertices[i])
    elif kind == "face":
        v0, v1, v2 = mesh.triangles()[int(draw(_UNIT_INTERVAL) * (len(mesh.faces) - 1) + 0.5)]
        target = _aim((v0, v1, v2), draw(_floats(0.0, 1.0)), 0.0)
        target = target + draw(_floats(0.0, 1.0)) * (v2 - target)
    else:
        target = o + draw(_UNIT_VECTORS)
    d = target - o
    d = normalized(d) if norm(d) > 0 else vec(0.0, 0.0, 1.0)
    return {"mesh": mesh, "o": o, "d": d}


_solids = st.builds(
    lambda mesh, k, offset: mesh.moved(2.0 ** k, offset),
    st.sampled_from(SOLIDS), st.integers(-2, 3),
    st.builds(vec, st.integers(-4, 4), st.integers(-4, 4), st.integers(-4, 4)))


def _mesh_target(draw, mesh, kind):
    """A point of the mesh: a vertex, a point of an edge (dyadic fraction), a face's point."""
    if kind == "vertex":
        return mesh.vertices[int(draw(_UNIT_INTERVAL) * (len(mesh.vertices) - 1) + 0.5)]
    if kind == "edge":
        edges = mesh.edges()
        i, j = edges[int(draw(_UNIT_INTERVAL) * (len(edges) - 1) + 0.5)]
        return mesh.vertices[i] + draw(_EDGE_FRACTIONS) * (mesh.vertices[j] - mesh.vertices[i])
    v0, v1, v2 = mesh.triangles()[int(draw(_UNIT_INTERVAL) * (len(mesh.faces) - 1) + 0.5)]
    a, b = draw(_INTERIOR_BARYCENTRICS)
    return _aim((v0, v1, v2), a, b)


def _interior_origin(draw, mesh):
    """A point strictly inside: near the centroid of a convex solid, near a ring centre of a torus."""
    if mesh.inside:
        centre = mesh.interior_point(int(draw(_UNIT_INTERVAL) * (len(mesh.inside) - 1) + 0.5))
        ring = mesh.vertices[list(mesh.inside[0])]
        reach = 0.25 * float(np.min(np.linalg.norm(ring - ring.mean(axis=0), axis=1)))
    else:
        centre = mesh.centroid
        reach = 0.25 * float(np.max(np.abs(mesh.vertices - mesh.centroid)))
    step = _choice(0.0, 0.5, -0.5, 1.0, -1.0)
    return centre + reach * vec(draw(step), draw(step), draw(step))


_MESH_AIMS = st.sampled_from(["vertex"] * 6 + ["edge"] * 3 + ["face"])


@st.composite
def mesh_inside_args(draw):
    """intersect_mesh's arguments for a ray from inside a closed mesh (tetrahedron, cube, octahedron,
    icosahedron, icospheres, tori) aimed at a vertex (60 %: where rounding opens gaps), an edge
    (30 %) or a face: it must leave through some face. `mesh` is the Mesh itself, for the law's own
    maths and the report."""
    mesh = draw(_solids)
    o = _interior_origin(draw, mesh)
    target = _mesh_target(draw, mesh, draw(_MESH_AIMS))
    d = target - o
    d = normalized(d) if norm(d) > 0 else vec(0.0, 0.0, 1.0)
    return {"o": o, "d": d, "vertices": mesh.vertices, "faces": np.asarray(mesh.faces, dtype=np.int64),
            "mesh": mesh}


@st.composite
def mesh_ray_from_anywhere_args(draw):
    """A ray from inside or outside a closed mesh, aimed at a vertex, an edge, a face, or beside it."""
    mesh = draw(_solids)
    kind = draw(_choice("vertex", "edge", "face", "beside"))
    extent = float(np.max(np.abs(mesh.vertices - mesh.centroid)))
    if draw(_choice("outside", "inside")) == "inside" and kind != "beside":
        o = _interior_origin(draw, mesh)
    else:
        o = mesh.centroid + extent * draw(_floats(1.5, 6.0)) * draw(_UNIT_VECTORS)
    if kind == "beside":
        target = mesh.centroid + extent * draw(_floats(0.0, 2.0)) * draw(_UNIT_VECTORS)
    else:
        target = _mesh_target(draw, mesh, kind)
    d = target - o
    d = normalized(d) if norm(d) > 0 else vec(0.0, 0.0, 1.0)
    return {"o": o, "d": d, "vertices": mesh.vertices, "faces": np.asarray(mesh.faces, dtype=np.int64),
            "mesh": mesh}


_PERMUTATIONS = st.sampled_from([(0, 1, 2), (1, 2, 0), (2, 0, 1), (0, 2, 1), (2, 1, 0), (1, 0, 2)])
_POWERS = st.integers(-1, 3)
_LENGTHS = st.integers(1, 16)


@st.composite
def exact_edge_args(draw):
    """A ray along an axis through a vertex or a dyadic point of an edge of a triangle whose projection
    along the ray is a right triangle with power-of-two legs: Möller–Trumbore's u, v and t come out
    exact (u = 0 exactly on the edge V0–V2), so a closed test hits and a test with u > 0 misses."""
    ints = _SMALL_INTS
    base = vec(draw(ints), draw(ints), draw(ints))
    leg1 = vec(draw(_SIGNS) * 2.0 ** draw(_POWERS), 0.0, draw(ints))
    leg2 = vec(0.0, draw(_SIGNS) * 2.0 ** draw(_POWERS), draw(ints))
    tri = [base, base + leg1, base + leg2]
    first = draw(st.integers(0, 2))
    tri = tri[first:] + tri[:first]
    i = draw(st.integers(0, 2))
    if draw(_choice("vertex", "edge")) == "vertex":
        target, where = tri[i], f"the vertex V{i}"
    else:
        j = (i + 1) % 3
        target = tri[i] + draw(_choice(0.5, 0.25, 0.75)) * (tri[j] - tri[i])
        where = f"a point of the edge V{i}–V{j}"
    d = vec(0.0, 0.0, draw(_SIGNS))
    o = target - draw(_LENGTHS) * d
    perm = list(draw(_PERMUTATIONS))
    v0, v1, v2, o, d = (x[perm] for x in (*tri, o, d))
    return {"o": o, "d": d, "v0": v0, "v1": v1, "v2": v2, "where": where}


# -- shading and Fresnel -----------------------------------------------------------------------------

colours = st.builds(vec, _floats(0.0, 1.0), _floats(0.0, 1.0), _floats(0.0, 1.0))
lights = st.builds(vec, _floats(0.0, 10.0), _floats(0.0, 10.0), _floats(0.0, 10.0))
exponents = st.one_of(st.sampled_from([1.0, 2.0, 10.0, 32.0, 100.0]), _floats(0.5, 200.0))


@st.composite
def phong_args(draw, light_side="any"):
    """n, l, v, ka, kd, ks, ns, ambient, light; the viewer in front (n·v ≥ 0.05).

    light_side "any", or "behind" for a light under the surface (n·l ≤ −1e-9)."""
    n = draw(_UNIT_VECTORS)
    l = draw(_UNIT_VECTORS)
    if light_side == "behind":
        l = towards(n, l)
    v = hemisphere(n, draw(_UNIT_VECTORS))
    return {"n": n, "l": l, "v": v, "ka": draw(colours), "kd": draw(colours), "ks": draw(colours),
            "ns": float(draw(exponents)), "ambient": draw(colours), "light": draw(lights)}


@st.composite
def fresnel_args(draw):
    """cos_i, n1, n2: general, normal, grazing, near and past the critical angle."""
    kind = draw(_choice("general", "special", "critical", "tir"))
    if kind in ("critical", "tir"):
        n1, n2 = draw(denser_to_rarer)
        theta_c = math.asin(n2 / n1)
        if kind == "critical":
            delta = draw(_CRITICAL_OFFSETS) * draw(_SIGNS)
            theta = min(max(theta_c + delta, 0.0), math.pi / 2)
        else:
            theta = _between(draw, min(theta_c + 1e-6, math.pi / 2), math.pi / 2)
        cos_i = math.cos(theta)
    else:
        n1, n2 = draw(iors), draw(iors)
        cos_i = draw(_choice(1.0, 0.0, math.cos(math.pi / 4))) if kind == "special" \
            else draw(_floats(0.0, 1.0))
    return {"cos_i": float(max(0.0, min(1.0, cos_i))), "n1": float(n1), "n2": float(n2)}


@st.composite
def fresnel_normal_args(draw):
    """Normal incidence, cos_i = 1."""
    return {"cos_i": 1.0, "n1": float(draw(iors)), "n2": float(draw(iors))}
