"""Meshing for radiosity: a scene's surfaces cut into patches, on the host with NumPy.

Every planar polygon of the scene file is subdivided on its own (an emitter's patches never share
a patch with its neighbours), into patches no larger than `patch_size` (scene units):
- a quad into an n_u × n_v grid of its bilinear parametrisation x(s, t) (s along v0→v1, t along
  v0→v3), each cell no longer than patch_size on a side; the cells of a planar quad are planar;
- a triangle into the n² triangles of its barycentric lattice, n = ⌈longest edge / (√2·patch_size)⌉,
  so that two of them make about a patch_size square (a right isosceles triangle of legs L gives
  legs ≤ patch_size);
- a sphere (if the scene has one) into a latitude–longitude grid about the y axis, n_θ × n_φ
  cells with n_θ = max(3, ⌈π r / patch_size⌉), n_φ = max(6, 2·n_θ); its cells touching a pole are
  triangles. Its flat patches lie inside the true sphere: whoever casts rays from them first lifts
  the point radially onto the sphere (`sphere_center`, `sphere_radius`).

Every patch is stored as four corners, counter-clockwise around its front (outward) normal; a
triangle repeats its last corner (a zero-length edge adds nothing to a contour integral, and the
bilinear map of c0, c1, c2, c2 is the collapsed square of Duffy 1982).

For Gouraud display the patches' corners are welded into a vertex-sharing mesh: corners at the
same place (within 1e-6 of the scene's size), of the same material, whose surfaces' normals differ
by less than `CREASE_ANGLE_DEG`, are one vertex. So a wall is one smooth sheet, a tessellated sphere
is smooth across its seam and poles, and the box's edges and the blocks' corners stay sharp.

`Surfaces` keeps each surface's parametrisation, so a view can find the patch and the Gouraud
weights of any point a camera ray hits on the scene's own geometry.
"""

from dataclasses import dataclass

import numpy as np

QUAD, TRIANGLE, SPHERE = 0, 1, 2
CREASE_ANGLE_DEG = 40.0
DEFAULT_PATCH_COUNT = 2000  # the default patch size covers the scene with about this many patches
WELD_TOLERANCE = 1e-6  # relative to the scene's bounding-box diagonal


@dataclass(frozen=True)
class Surfaces:
    """Parametrisation of every meshed surface (S of them), for locating hits.

    kind: QUAD (corners q0..q3, grid n_u × n_v, patch first + b·n_u + a for cell (a, b)),
    TRIANGLE (corners t0, t1, t2, lattice n = n_u = n_v; up-cell (i, j) is patch
    first + 2nj − j² + 2i, the down-cell next to it + 1), SPHERE (geometry[0] the centre,
    geometry[1, 0] the radius, n_u = n_φ, n_v = n_θ, cell (a, b) is patch first + b·n_φ + a).
    """

    kind: np.ndarray  # (S,) int32
    n_u: np.ndarray  # (S,) int32
    n_v: np.ndarray  # (S,) int32
    first_patch: np.ndarray  # (S,) int32
    geometry: np.ndarray  # (S, 4, 3)
    material: np.ndarray  # (S,) int32


@dataclass(frozen=True)
class PatchMesh:
    """Patches (P) and the welded vertices (V) of their corners."""

    corners: np.ndarray  # (P, 4, 3) CCW around the normal; a triangle repeats corner 2 as corner 3
    vertex_ids: np.ndarray  # (P, 4) int: welded vertex of each corner
    grid_ids: np.ndarray  # (P, 4) int: welded vertices in the surface's grid order (see Surfaces)
    vertices: np.ndarray  # (V, 3)
    normal: np.ndarray  # (P, 3) unit, front side
    area: np.ndarray  # (P,)
    centroid: np.ndarray  # (P, 3)
    material: np.ndarray  # (P,) int32
    surface: np.ndarray  # (P,) int32 index into surfaces
    is_triangle: np.ndarray  # (P,) bool
    sphere_center: np.ndarray  # (P, 3) where rays start: lifted onto this sphere ...
    sphere_radius: np.ndarray  # (P,) ... when the radius is > 0 (patches of a tessellated sphere)
    surfaces: Surfaces
    patch_size: float

    @property
    def num_patches(self):
        return len(self.area)

    @property
    def num_vertices(self):
        return len(self.vertices)


def polygon_normal_area(vertices):
    """Unit normal and area of a planar polygon (Newell's method: exact for any planar polygon)."""
    v = np.asarray(vertices, np.float64)
    s = 0.5 * np.sum(np.cross(v, np.roll(v, -1, axis=-2)), axis=-2)
    area = np.linalg.norm(s, axis=-1)
    return s / np.where(area > 0, area, 1.0)[..., None], area


def scene_extent(polygons, spheres=()):
    """Diagonal of the bounding box of the polygons' vertices and the spheres."""
    pts = [np.asarray(p.vertices if hasattr(p, "vertices") else p[0]).reshape(-1, 3) for p in polygons]
    for c, r, *_ in spheres:
        pts.append(np.stack([np.asarray(c) - r, np.asarray(c) + r]))
    if not pts:
        return 1.0
    pts = np.concatenate(pts)
    return float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) or 1.0


def default_patch_size(polygons, spheres=(), target_patches=DEFAULT_PATCH_COUNT):
    """A patch size that covers the surfaces with about `target_patches` patches: √(total area / N).

    Tied to the count, not the scene's size, so the cost of the O(P²) form factors is the same for
    every scene (about 4·10⁶ pairs at the default).
    """
    area = sum(float(polygon_normal_area(_vertices(p))[1]) for p in polygons)
    area += sum(4.0 * np.pi * r * r for _, r, *_ in spheres)
    if area <= 0:
        return 1.0
    return float(np.sqrt(area / target_patches))


def _vertices(p):
    return np.asarray(p.vertices if hasattr(p, "vertices") else p[0], np.float64)


def _material(p):
    return int(p.material if hasattr(p, "material") else p[1])


# --- subdivision of one surface: local vertices, and patches as 4 local vertex indices -------------

def _quad_grid(q, patch_size):
    side_u = max(np.linalg.norm(q[1] - q[0]), np.linalg.norm(q[2] - q[3]))
    side_v = max(np.linalg.norm(q[3] - q[0]), np.linalg.norm(q[2] - q[1]))
    n_u = max(1, int(np.ceil(side_u / patch_size - 1e-9)))
    n_v = max(1, int(np.ceil(side_v / patch_size - 1e-9)))
    s = np.linspace(0.0, 1.0, n_u + 1)
    t = np.linspace(0.0, 1.0, n_v + 1)
    S, T = np.meshgrid(s, t)  # (n_v + 1, n_u + 1): vertex (a, b) at row b, column a
    S, T = S.ravel()[:, None], T.ravel()[:, None]
    verts = (1 - S) * (1 - T) * q[0] + S * (1 - T) * q[1] + S * T * q[2] + (1 - S) * T * q[3]
    a, b = np.meshgrid(np.arange(n_u), np.arange(n_v))
    a, b = a.ravel(), b.ravel()  # patch order b·n_u + a
    vid = lambda aa, bb: bb * (n_u + 1) + aa
    cells = np.stack([vid(a, b), vid(a + 1, b), vid(a + 1, b + 1), vid(a, b + 1)], axis=1)
    return verts, cells, n_u, n_v


def _triangle_lattice(t, patch_size):
    longest = max(np.linalg.norm(t[1] - t[0]), np.linalg.norm(t[2] - t[1]), np.linalg.norm(t[0] - t[2]))
    n = max(1, int(np.ceil(longest / (np.sqrt(2.0) * patch_size) - 1e-9)))
    index = {}
    verts = []
    for j in range(n + 1):
        for i in range(n + 1 - j):
            index[i, j] = len(verts)
            verts.append(t[0] + (i / n) * (t[1] - t[0]) + (j / n) * (t[2] - t[0]))
    cells = []
    for j in range(n):  # row j: up-cells and down-cells interleaved, 2(n − j) − 1 patches
        for i in range(n - j):
            cells.append([index[i, j], index[i + 1, j], index[i, j + 1], index[i, j + 1]])
            if i < n - j - 1:
                cells.append([index[i + 1, j], index[i + 1, j + 1], index[i, j + 1], index[i, j + 1]])
    return np.asarray(verts), np.asarray(cells, np.int64), n


def _sphere_grid(center, radius, patch_size):
    n_t = max(3, int(np.ceil(np.pi * radius / patch_size - 1e-9)))
    n_p = max(6, 2 * n_t)
    theta = np.linspace(0.0, np.pi, n_t + 1)
    phi = np.linspace(0.0, 2 * np.pi, n_p + 1)
    P, T = np.meshgrid(phi, theta)  # vertex (a, b): column a (φ), row b (θ)
    P, T = P.ravel(), T.ravel()
    # y is the pole axis; φ turns from +x towards −z, so that cells are CCW seen from outside
    dirs = np.stack([np.sin(T) * np.cos(P), np.cos(T), -np.sin(T) * np.sin(P)], axis=1)
    verts = center + radius * dirs
    normals = dirs
    a, b = np.meshgrid(np.arange(n_p), np.arange(n_t))
    a, b = a.ravel(), b.ravel()
    vid = lambda aa, bb: bb * (n_p + 1) + aa
    grid = np.stack([vid(a, b), vid(a + 1, b), vid(a + 1, b + 1), vid(a, b + 1)], axis=1)
    cells = grid[:, ::-1].copy()  # +φ then +θ turns clockwise seen from outside: reverse it
    return verts, normals, cells, grid, n_p, n_t


def _as_triangle_last(corners_idx, pos):
    """Rotate a cell whose two consecutive corners coincide so that the pair is corners 2, 3."""
    out = corners_idx.copy()
    for k in range(len(out)):
        p = pos[out[k]]
        for r in range(4):
            if np.allclose(p[(r + 2) % 4], p[(r + 3) % 4], rtol=0, atol=1e-12):
                out[k] = np.roll(out[k], -r)
                break
    return out


def mesh_surfaces(polygons, spheres=(), patch_size=None, extent=None):
    """Subdivide polygons (objects with .vertices (k,3) and .material, or (vertices, material) pairs)
    and spheres ((center, radius, material)) into a welded PatchMesh; see the module docstring.

    Polygons with more than 4 vertices are fanned into triangles (each meshed on its own).
    """
    polygons = list(polygons)
    spheres = list(spheres)
    if patch_size is None:
        patch_size = default_patch_size(polygons, spheres)
    patch_size = float(patch_size)
    if not np.isfinite(patch_size) or patch_size <= 0:
        raise ValueError(f"patch size must be a positive number, got {patch_size}")
    if extent is None:
        extent = scene_extent(polygons, spheres)

    local_pos, local_normal, local_material = [], [], []
    cells_all, grid_all, surf_of_patch = [], [], []
    kinds, n_us, n_vs, firsts, geoms, s_mats = [], [], [], [], [], []
    lift_c, lift_r = [], []
    n_local = 0
    n_patches = 0

    def add(kind, pos, normals, cells, n_u, n_v, geom, material, center=None, radius=0.0, grid=None):
        nonlocal n_local, n_patches
        s = len(kinds)
        kinds.append(kind)
        n_us.append(n_u)
        n_vs.append(n_v)
        firsts.append(n_patches)
        g = np.zeros((4, 3))
        g[: len(geom)] = geom
        geoms.append(g)
        s_mats.append(material)
        local_pos.append(pos)
        local_normal.append(normals)
        local_material.append(np.full(len(pos), material))
        cells_all.append(cells + n_local)
        grid_all.append((cells if grid is None else grid) + n_local)
        surf_of_patch.append(np.full(len(cells), s))
        lift_c.append(np.tile(np.zeros(3) if center is None else center, (len(cells), 1)))
        lift_r.append(np.full(len(cells), radius))
        n_local += len(pos)
        n_patches += len(cells)

    for p in polygons:
        v = _vertices(p)
        mat = _material(p)
        n, area = polygon_normal_area(v)
        if area <= 0:
            continue
        if len(v) == 4:
            pos, cells, n_u, n_v = _quad_grid(v, patch_size)
            add(QUAD, pos, np.tile(n, (len(pos), 1)), cells, n_u, n_v, v, mat)
        else:
            for k in range(1, len(v) - 1):
                tri = np.stack([v[0], v[k], v[k + 1]])
                nt, at = polygon_normal_area(tri)
                if at <= 0:
                    continue
                pos, cells, n = _triangle_lattice(tri, patch_size)
                add(TRIANGLE, pos, np.tile(nt, (len(pos), 1)), cells, n, n, tri, mat)
    for center, radius, mat, *_ in spheres:
        center = np.asarray(center, np.float64)
        radius = float(radius)
        if radius <= 0:
            continue
        pos, normals, cells, grid, n_p, n_t = _sphere_grid(center, radius, patch_size)
        add(SPHERE, pos, normals, _as_triangle_last(cells, pos), n_p, n_t, [center, [radius, 0.0, 0.0]],
            int(mat), center, radius, grid=grid)

    if n_patches == 0:
        raise ValueError("the scene has no surface to mesh (no polygon or sphere of positive size)")
    pos = np.concatenate(local_pos)
    normals = np.concatenate(local_normal)
    mats = np.concatenate(local_material)
    cells = np.concatenate(cells_all)
    corners = pos[cells]
    is_tri = np.all(np.isclose(corners[:, 2], corners[:, 3], rtol=0, atol=1e-12 * extent), axis=1)
    normal, area = polygon_normal_area(corners)
    centroid = _polygon_centroid(corners, is_tri)
    weld = weld_vertices(pos, normals, mats, WELD_TOLERANCE * extent)
    vertex_ids = weld[cells]
    grid_ids = weld[np.concatenate(grid_all)]
    n_v = weld.max() + 1
    vertices = np.zeros((n_v, 3))
    vertices[weld] = pos
    surfaces = Surfaces(np.asarray(kinds, np.int32), np.asarray(n_us, np.int32), np.asarray(n_vs, np.int32),
                        np.asarray(firsts, np.int32), np.asarray(geoms), np.asarray(s_mats, np.int32))
    return PatchMesh(
        corners=corners, vertex_ids=vertex_ids.astype(np.int32), grid_ids=grid_ids.astype(np.int32),
        vertices=vertices,
        normal=normal, area=area, centroid=centroid,
        material=mats[cells[:, 0]].astype(np.int32),
        surface=np.concatenate(surf_of_patch).astype(np.int32), is_triangle=is_tri,
        sphere_center=np.concatenate(lift_c), sphere_radius=np.concatenate(lift_r),
        surfaces=surfaces, patch_size=patch_size,
    )


def _polygon_centroid(corners, is_tri):
    """Area centroid of each (planar, convex) quad, or triangle for a repeated last corner."""
    c0, c1, c2, c3 = corners[:, 0], corners[:, 1], corners[:, 2], corners[:, 3]
    a1 = np.linalg.norm(np.cross(c1 - c0, c2 - c0), axis=1)
    a2 = np.linalg.norm(np.cross(c2 - c0, c3 - c0), axis=1)
    g1 = (c0 + c1 + c2) / 3
    g2 = (c0 + c2 + c3) / 3
    tot = a1 + a2
    quad = (a1[:, None] * g1 + a2[:, None] * g2) / np.where(tot > 0, tot, 1.0)[:, None]
    return np.where(is_tri[:, None], g1, quad)


def weld_vertices(pos, normals, materials, tolerance):
    """Welded index of every local vertex: same place, same material, normals within the crease angle."""
    from scipy.spatial import cKDTree

    n = len(pos)
    parent = np.arange(n)

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    cos_crease = np.cos(np.radians(CREASE_ANGLE_DEG))
    pairs = cKDTree(pos).query_pairs(r=max(tolerance, 1e-300), output_type="ndarray")
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        ok = (materials[i] == materials[j]) & (np.sum(normals[i] * normals[j], axis=1) > cos_crease)
        for a, b in pairs[ok]:
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(n)])
    _, welded = np.unique(roots, return_inverse=True)
    return welded


def mesh_scene(loaded, patch_size=None):
    """PatchMesh of a LoadedScene's polygons and spheres."""
    return mesh_surfaces(loaded.polygons, loaded.spheres, patch_size)


def triangle_surfaces(loaded, mesh: PatchMesh):
    """For each triangle of loaded.scene (in its BVH order), the index of the mesh surface it lies on.

    A triangle is matched to the polygon whose vertices it uses (a quad split along either
    diagonal, a triangle, a mesh face, or a non-planar quad's halves); −1 where none matches.
    Spheres of the scene map to the surfaces after the polygons', in order.
    """
    scene = loaded.scene
    tris = np.stack([np.asarray(scene.tri_v0), np.asarray(scene.tri_v1), np.asarray(scene.tri_v2)], axis=1)
    extent = scene_extent(loaded.polygons, loaded.spheres)
    scale = 1.0 / (1e-7 * extent)
    key = lambda pts: frozenset(tuple(np.round(np.asarray(p) * scale).astype(np.int64)) for p in pts)
    table = {}
    surface = 0
    for p in loaded.polygons:
        v = _vertices(p)
        if polygon_normal_area(v)[1] <= 0:
            continue
        if len(v) == 4:
            for face in ((0, 1, 2), (0, 2, 3), (0, 1, 3), (1, 2, 3)):
                table.setdefault((key(v[list(face)]), _material(p)), surface)
            surface += 1
        else:
            for k in range(1, len(v) - 1):
                tri = np.stack([v[0], v[k], v[k + 1]])
                if polygon_normal_area(tri)[1] > 0:
                    table.setdefault((key(tri), _material(p)), surface)
                    surface += 1
    materials = np.asarray(scene.tri_material)
    out = np.array([table.get((key(t), int(m)), -1) for t, m in zip(tris, materials)], np.int32)
    sphere_surface = np.full(len(np.asarray(scene.sphere_radius)), -1, np.int32)
    k = 0
    for s_idx, r in enumerate(np.asarray(scene.sphere_radius)):
        if r > 0:
            sphere_surface[s_idx] = surface + k
            k += 1
    return out, sphere_surface
