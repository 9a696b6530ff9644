"""The scene's form-factor matrix: unoccluded form factors times shadow-ray visibility.

F_ij = F_ij^unoccluded · V_ij, with V_ij from `rays` shadow rays per pair (default 1: the error of
one pair averages out over the many patches a patch gathers from), `source_rays` (default 16,
4 × 4 strata on each patch, paired in a random order) for a pair that involves an emitting patch,
whose shadows are what the eye sees (fewer where nearly every patch emits, to keep within
MATRIX_SOURCE_RAY_BUDGET rays). The same rays serve F_ij and F_ji (V_ij = V_ji). A pair that no
occluder can come between (`may_be_occluded`) needs no ray.
"""

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..meshing import PatchMesh
from .kernels import FRONT_TOLERANCE, _extent, patch_arrays, unoccluded_form_factors
from .visibility import occluder_scene, visibility

MATRIX_SOURCE_RAY_BUDGET = 8.0e6  # fewer rays per emitter pair where emitter pairs would need more


def occluder_bounds(shadow):
    """Bounds (K, 3), (K, 3) of the triangles and spheres of a shadow-ray scene."""
    v = np.stack([np.asarray(shadow.tri_v0), np.asarray(shadow.tri_v1), np.asarray(shadow.tri_v2)], axis=1)
    real = np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1) > 0
    lo, hi = [v[real].min(axis=1)], [v[real].max(axis=1)]
    r = np.asarray(shadow.sphere_radius)
    c = np.asarray(shadow.sphere_center)
    lo.append((c - r[:, None])[r > 0])
    hi.append((c + r[:, None])[r > 0])
    return np.concatenate(lo).astype(np.float64), np.concatenate(hi).astype(np.float64)




def may_be_occluded(center_a, radius_a, center_b, radius_b, occ_lo, occ_hi, chunk=65536):
    """False where no occluder can block any segment between two patches: every such segment lies
    within r = max(r_a, r_b) of the segment between their centres (r_a bounds patch a around its
    centre), so the pair is clear when that segment misses every occluder box widened by r (slab
    test). Such a pair needs no shadow ray."""
    out = np.zeros(len(center_a), bool)
    if len(occ_lo) == 0:
        return out
    for s in range(0, len(center_a), chunk):
        a = center_a[s:s + chunk, None, :]
        d = center_b[s:s + chunk, None, :] - a
        r = np.maximum(radius_a[s:s + chunk], radius_b[s:s + chunk])[:, None, None]
        lo, hi = occ_lo[None] - r, occ_hi[None] + r
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t0, t1 = (lo - a) * inv, (hi - a) * inv
        parallel = d == 0
        inside = (a >= lo) & (a <= hi)
        t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1))
        t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1))
        enter = np.max(t_near, axis=2)
        leave = np.min(t_far, axis=2)
        out[s:s + chunk] = np.any((enter <= leave) & (leave >= 0) & (enter <= 1), axis=1)
    return out


def patch_spheres(mesh: PatchMesh, pad=0.0):
    """Centre and radius of a ball holding each patch (its whole sphere for a sphere's patch)."""
    center = mesh.centroid.copy()
    radius = np.linalg.norm(mesh.corners - center[:, None], axis=2).max(axis=1)
    on_sphere = mesh.sphere_radius > 0
    center[on_sphere] = mesh.sphere_center[on_sphere]
    radius[on_sphere] = mesh.sphere_radius[on_sphere]
    return center, radius + pad


def blind_tiles(mesh: PatchMesh, tile, tol):
    """(I, J) tiles in which no patch j lies in front of any patch i's plane: F = 0 there."""
    p = mesh.num_patches
    out = set()
    for i0 in range(0, p, tile):
        n = mesh.normal[i0:i0 + tile]
        c = mesh.centroid[i0:i0 + tile]
        for j0 in range(0, p, tile):
            corners = mesh.corners[j0:j0 + tile].reshape(-1, 3)
            height = corners @ n.T - np.sum(n * c, axis=1)[None, :]
            if height.max() <= tol:
                out.add((i0, j0))
    return out


class FormFactors(NamedTuple):
    matrix: np.ndarray  # (P, P) float32 F
    shadow_rays: int  # rays cast to find the visibility


def form_factor_matrix(mesh: PatchMesh, scene, **options) -> np.ndarray:
    """F (P, P) float32 of `form_factors` (same options)."""
    return form_factors(mesh, scene, **options).matrix


def form_factors(mesh: PatchMesh, scene, *, order=2, rays=1, source_rays=16, sources=None,
                 tile=256, seed=0, progress=False, dtype=jnp.float32) -> FormFactors:
    """F (P, P) float32 and the shadow rays cast for it: unoccluded form factors (order×order Gauss on each source patch, Lambert's
    formula to each target) times shadow-ray visibility (module docstring). `sources`: (P,) bool,
    patches whose pairs get `source_rays` rays (emitters); `scene` is the loaded scene's Scene.

    A pair that no occluder can come between (`may_be_occluded`) is visible without a ray; tiles of
    patches that all face away from each other (one wall's own patches) are not computed.
    """
    p = mesh.num_patches
    arrays = patch_arrays(mesh, order, dtype, pad_to=tile)
    extent = _extent(mesh)
    F = unoccluded_form_factors(arrays, arrays, p, p, FRONT_TOLERANCE * extent, tile, progress,
                                skip=blind_tiles(mesh, tile, FRONT_TOLERANCE * extent))
    np.fill_diagonal(F, 0.0)  # a planar patch does not see itself
    shadow, has_occluders = occluder_scene(scene, dtype)
    if not has_occluders:
        return FormFactors(F, 0)
    eps = float(np.asarray(scene.epsilon))
    center, radius = patch_spheres(mesh, 2 * eps)
    occ_lo, occ_hi = occluder_bounds(shadow)
    sources = np.zeros(p, bool) if sources is None else np.asarray(sources, bool)
    # where most patches emit (a furnace), their pairs are no longer the few that make the shadows
    while source_rays > rays and 0.5 * np.count_nonzero(sources) * p * source_rays > MATRIX_SOURCE_RAY_BUDGET:
        source_rays = max(rays, (math.isqrt(source_rays) - 1) ** 2)
    cast = 0
    for rows in range(0, p, 4 * tile):  # pairs i < j that see each other, a band of rows at a time
        r1 = min(p, rows + 4 * tile)
        seen = (F[rows:r1] > 0) | (F[:, rows:r1].T > 0)
        i, j = np.nonzero(np.triu(seen, k=rows + 1))  # j > i
        i = i + rows
        near = may_be_occluded(center[i], radius[i], center[j], radius[j], occ_lo, occ_hi)
        i, j = i[near], j[near]
        src = sources[i] | sources[j]
        for mask, r in ((~src, rays), (src, source_rays)):
            if not np.any(mask):
                continue
            cast += int(np.count_nonzero(mask)) * r
            v = visibility(shadow, arrays, arrays, i[mask], j[mask], r, seed=seed + rows * 7 + r,
                           progress=progress, desc=f"visibility ({r} rays/pair)")
            F[i[mask], j[mask]] *= v
            F[j[mask], i[mask]] *= v
    return FormFactors(F, cast)
