"""Two-level radiosity: every patch gathers from clusters of patches (hierarchical radiosity's
links with two levels, Hanrahan, Salzman & Aupperle 1991).

The patches of each meshed quad are grouped into k × k blocks of its grid, a cluster J being the
quad of the block's outer corners (the bilinear map's iso-lines are straight, so the block's cells
tile that quad exactly); a triangle's lattice of n² patches into the cells of its lattice of
⌈n/k⌉², each patch to the cell holding its centroid (the cells tile the triangle, so rows sum as
the matrix's; a cluster's mean takes patches that straddle its edges whole); a sphere's patches
stay clusters of one. Patch i gathers
from cluster J through the one link F_iJ = Σ_{j∈J} F_ij (Lambert's contour formula is additive in
the target: it is computed with J as one polygon, as the matrix's row, `kernels.py`), assuming
J's radiosity constant over J, its area-weighted mean b_J = Σ_{i∈J} A_i B_i / A_J (the pull):

    B_i = E_i + ρ_i Σ_J F_iJ b_J,        b = R B,   R_Ji = A_i / A_J (i ∈ J).

All patches of a cluster share one material, so b solves a system of the matrix's own form on the
clusters, b = R E + ρ_J (R M) b with M_iJ = F_iJ·V_iJ (`solvers.solve`, any of them), and the
patches follow in one gather (the push), B = E + ρ (M b). Memory is the (P, C) links, time P·C
pairs: at 10⁵ patches and k = 8, 2·10⁸ pairs against the matrix's 10¹⁰.

The one approximation beside the matrix's is B constant over a source cluster: exact in a closed
furnace (rows of F_iJ sum to 1 as the matrix's do), smallest for far clusters, largest between
neighbours (near a room's corner). Against the exact matrix solution (bundled Cornell box):
1247 patches, k = 2, 354 clusters: area-weighted |ΔB| 0.73 %, median per patch 0.92 %, power
−0.24 % (tests/test_radiosity_two_level.py); 11,901 patches, k = 3, 1441 clusters: 0.32 %,
0.37 %, −0.21 % (the matrix with other shadow rays differs from itself by 0.26 % at 1247). Visibility V_iJ: `rays` shadow rays between i and points of J (`source_rays` when either
emits), as the matrix's (`matrix.py`); a row is divided by the patch's exposed share (`system.py`).
"""

import time
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..meshing import QUAD, TRIANGLE, PatchMesh, _polygon_centroid, polygon_normal_area
from .kernels import FRONT_TOLERANCE, _extent, patch_arrays, unoccluded_form_factors
from .matrix import blind_tiles, may_be_occluded_grid, patch_spheres, MAX_CULLING_BOXES
from .shadows import occluder_bounds, occluder_planes, occluder_scene, visibility
from .solvers import DEFAULT_TOLERANCE, SolveResult, solve

COARSE_PATCHES = 2000  # about this many clusters: k = ⌈√(P / COARSE_PATCHES)⌉
ROWS_PER_BAND = 8192  # patches whose links are culled and cast at once (bounds the index arrays)


class Clusters(NamedTuple):
    """Clusters of a mesh's patches, as patches themselves (what `patch_arrays` reads)."""

    corners: np.ndarray  # (C, 4, 3)
    normal: np.ndarray  # (C, 3)
    centroid: np.ndarray  # (C, 3)
    area: np.ndarray  # (C,)
    is_triangle: np.ndarray  # (C,) bool
    sphere_center: np.ndarray  # (C, 3)
    sphere_radius: np.ndarray  # (C,)
    owner: np.ndarray  # (P,) int: the cluster of each patch
    factor: int  # k

    @property
    def num_patches(self):
        return len(self.area)


def cluster_factor(num_patches, coarse=None):
    """k = ⌈√(P / coarse)⌉ (default COARSE_PATCHES): k × k patches a cluster, about `coarse` clusters
    where the surfaces are large quads (fewer patches a cluster on small ones)."""
    return max(1, int(np.ceil(np.sqrt(num_patches / (coarse or COARSE_PATCHES)) - 1e-9)))


def clusters(mesh: PatchMesh, factor) -> Clusters:
    """k × k blocks of each quad's grid (the last ones smaller), one patch each of the rest."""
    owner = np.empty(mesh.num_patches, np.int64)
    corners, sc, sr, tri = [], [], [], []
    s = mesh.surfaces
    for k in range(len(s.kind)):
        first, n_u, n_v = int(s.first_patch[k]), int(s.n_u[k]), int(s.n_v[k])
        if s.kind[k] == TRIANGLE and factor > 1:
            ids = np.arange(first, first + n_u * n_u)
            cells, where = _coarse_lattice(s.geometry[k][:3], -(-n_u // factor), mesh.centroid[ids])
            owner[ids] = len(corners) + where
            corners.extend(cells)
            sc.extend(np.zeros((len(cells), 3)))
            sr.extend(np.zeros(len(cells)))
            tri.extend(np.ones(len(cells), bool))
            continue
        if s.kind[k] != QUAD:
            count = (int(s.first_patch[k + 1]) if k + 1 < len(s.kind) else mesh.num_patches) - first
            ids = np.arange(first, first + count)
            owner[ids] = len(corners) + np.arange(count)
            corners.extend(mesh.corners[ids])
            sc.extend(mesh.sphere_center[ids])
            sr.extend(mesh.sphere_radius[ids])
            tri.extend(mesh.is_triangle[ids])
            continue
        patch = lambda a, b: first + b * n_u + a
        for b0 in range(0, n_v, factor):
            b1 = min(n_v, b0 + factor)
            for a0 in range(0, n_u, factor):
                a1 = min(n_u, a0 + factor)
                a, b = np.meshgrid(np.arange(a0, a1), np.arange(b0, b1))
                owner[patch(a, b).ravel()] = len(corners)
                corners.append(np.stack([mesh.corners[patch(a0, b0), 0], mesh.corners[patch(a1 - 1, b0), 1],
                                         mesh.corners[patch(a1 - 1, b1 - 1), 2], mesh.corners[patch(a0, b1 - 1), 3]]))
                sc.append(np.zeros(3))
                sr.append(0.0)
                tri.append(False)
    corners = np.asarray(corners, np.float64)
    tri = np.asarray(tri, bool)
    normal, area = polygon_normal_area(corners)
    return Clusters(corners, normal, _polygon_centroid(corners, tri), area, tri, np.asarray(sc, np.float64),
                    np.asarray(sr, np.float64), owner, factor)


def _coarse_lattice(t, m, points):
    """The m² cells of triangle t's barycentric lattice (as `meshing`'s: up-cells and down-cells,
    corners (4, 3) with the last repeated), and the cell holding each point."""
    at = lambda i, j: t[0] + (i / m) * (t[1] - t[0]) + (j / m) * (t[2] - t[0])
    cells, index = [], {}
    for j in range(m):
        for i in range(m - j):
            index[i, j, 0] = len(cells)
            cells.append([at(i, j), at(i + 1, j), at(i, j + 1), at(i, j + 1)])
            if i < m - j - 1:
                index[i, j, 1] = len(cells)
                cells.append([at(i + 1, j), at(i + 1, j + 1), at(i, j + 1), at(i, j + 1)])
    # barycentric (u, v) of each point, scaled to the lattice: cell (⌊mu⌋, ⌊mv⌋), down if the rest ≥ 1
    e = np.stack([t[1] - t[0], t[2] - t[0]], axis=1)  # (3, 2)
    uv = np.linalg.lstsq(e, (points - t[0]).T, rcond=None)[0].T * m
    ij = np.clip(np.floor(uv).astype(np.int64), 0, m - 1)
    ij[:, 0] = np.minimum(ij[:, 0], m - 1 - ij[:, 1])
    rest = uv - ij
    down = (rest.sum(axis=1) >= 1) & (ij[:, 0] < m - 1 - ij[:, 1])
    where = np.array([index[a, b, int(d)] for (a, b), d in zip(ij, down)], np.int64)
    return np.asarray(cells, np.float64), where


class Links(NamedTuple):
    matrix: np.ndarray  # (P, C) float32 M_iJ = F_iJ · V_iJ, rows over the exposed share
    shadow_rays: int


def links(system, scene, groups: Clusters, *, order=2, rays=1, source_rays=16, seed=0, tile=256,
          progress=False, dtype=jnp.float32) -> Links:
    """M (P, C): each patch's form factors to the clusters times their shadow-ray visibility."""
    mesh = system.mesh
    p, c = mesh.num_patches, groups.num_patches
    fine = patch_arrays(mesh, order, dtype, pad_to=tile)
    coarse = patch_arrays(groups, order, dtype, pad_to=tile)
    extent = _extent(mesh)
    tol = FRONT_TOLERANCE * extent
    M = unoccluded_form_factors(fine, coarse, p, c, tol, tile, progress, desc="links",
                                skip=blind_tiles(mesh, tile, tol, targets=groups))
    shadow, has_occluders = occluder_scene(scene, dtype)
    cast = 0
    if has_occluders:
        eps = float(np.asarray(scene.epsilon))
        (cf, rf), (cc, rc) = patch_spheres(mesh, 2 * eps), patch_spheres(groups, 2 * eps)
        occ_lo, occ_hi = occluder_bounds(shadow)
        emits = np.zeros(c, bool)
        np.logical_or.at(emits, groups.owner, system.sources)
        gathers = np.any(system.reflectance > 0, axis=1)  # a patch that reflects nothing needs no links
        M[~gathers] = 0.0
        for r0 in range(0, p, ROWS_PER_BAND):
            r1 = min(p, r0 + ROWS_PER_BAND)
            seen = M[r0:r1] > 0
            if len(occ_lo) <= MAX_CULLING_BOXES:
                seen &= may_be_occluded_grid(cf[r0:r1], rf[r0:r1], cc, rc, occ_lo, occ_hi, extent, dtype, tile,
                                             occluder_planes(shadow))
            i, j = np.nonzero(seen)
            i += r0
            src = system.sources[i] | emits[j]
            for mask, n in ((~src, rays), (src, source_rays)):
                if np.any(mask):
                    cast += int(np.count_nonzero(mask)) * n
                    M[i[mask], j[mask]] *= visibility(shadow, fine, coarse, i[mask], j[mask], n,
                                                      seed=seed + r0 * 7 + n)
    part = (system.exposed > 0) & (system.exposed < 1)
    M[part] /= system.exposed[part, None].astype(np.float32)
    return Links(M, cast)


def restriction(groups: Clusters, weight):
    """R (C, P) sparse: R_Ji = w_i / Σ_{i∈J} w_i, the area-weighted mean over each cluster."""
    from scipy.sparse import csr_matrix

    total = np.bincount(groups.owner, weight, groups.num_patches)
    w = weight / np.where(total > 0, total, 1.0)[groups.owner]
    return csr_matrix((w, (groups.owner, np.arange(len(weight)))), shape=(groups.num_patches, len(weight))), total


class TwoLevelResult(NamedTuple):
    radiosity: np.ndarray  # (P, C) B
    residual: float  # the cluster solve's residual
    iterations: int  # its sweeps
    clusters: np.ndarray  # (C, channels) b
    shadow_rays: int
    seconds_links: float  # time to compute the links M
    links: int  # links with a form factor above 0


def solve_two_level(system, scene, solver="gauss-seidel", tol=DEFAULT_TOLERANCE, *, factor=None, order=2,
                    rays=1, source_rays=16, seed=0, progress=False, dtype=jnp.float32, max_iterations=None,
                    groups=None):
    """B of a RadiositySystem built without its matrix, by the two-level links (module docstring):
    the clusters' system solved by `solver`, then one gather of every patch."""
    mesh = system.mesh
    groups = groups if groups is not None else clusters(mesh, factor or cluster_factor(mesh.num_patches))
    t0 = time.perf_counter()
    M, cast = links(system, scene, groups, order=order, rays=rays, source_rays=source_rays, seed=seed,
                    progress=progress, dtype=dtype)
    seconds = time.perf_counter() - t0
    R, area_c = restriction(groups, system.area)
    Fc = np.asarray(R @ M, np.float32)  # (C, C): cluster J's patches' mean links to cluster K
    rho_c = np.asarray(R @ system.reflectance)
    E_c = np.asarray(R @ system.emission)
    result = solve(Fc, rho_c.astype(np.float32), E_c.astype(np.float32), area_c.astype(np.float32), solver, tol,
                   max_iterations)
    b = np.asarray(result.radiosity, np.float64)
    B = system.emission + system.reflectance * (M @ b.astype(np.float32)).astype(np.float64)
    return TwoLevelResult(B, float(result.residual), int(result.iterations), b, cast, seconds,
                          int(np.count_nonzero(M)))
