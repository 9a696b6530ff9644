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

import jax
import jax.numpy as jnp
import numpy as np

from ..execution.spread import beside, spread
from ..meshing import PatchMesh
from .kernels import FRONT_TOLERANCE, _bar, _extent, patch_arrays, unoccluded_form_factors
from .shadows import occluder_bounds, occluder_planes, occluder_scene, visibility

MATRIX_SOURCE_RAY_BUDGET = 8.0e6  # fewer rays per emitter pair where emitter pairs would need more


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


OCCLUDER_BOXES_PER_STEP = 8  # occluder boxes per step of the compiled culling of a tile of pairs
MAX_CULLING_BOXES = 256  # above this many occluders, every pair that sees the other gets rays


@jax.jit
def _may_be_occluded_tile(center_a, radius_a, center_b, radius_b, occ_lo, occ_hi, occ_plane, margin):
    """`may_be_occluded` for every pair of a tile (I, J), occluder boxes (K, 3) and planes (K, 4) a
    few at a time; K a multiple of OCCLUDER_BOXES_PER_STEP. Written axis by axis on (I, J) arrays,
    so that XLA fuses each box's slab test into one loop over the pairs."""
    a = [center_a[:, None, c] for c in range(3)]
    d = [center_b[None, :, c] - a[c] for c in range(3)]
    parallel = [dc == 0 for dc in d]
    inv = [1.0 / jnp.where(par, 1.0, dc) for par, dc in zip(parallel, d)]
    r = jnp.maximum(radius_a[:, None], radius_b[None, :])
    steps = occ_lo.shape[0] // OCCLUDER_BOXES_PER_STEP

    def step(k, hit):
        lo_k = jax.lax.dynamic_slice_in_dim(occ_lo, k * OCCLUDER_BOXES_PER_STEP, OCCLUDER_BOXES_PER_STEP)
        hi_k = jax.lax.dynamic_slice_in_dim(occ_hi, k * OCCLUDER_BOXES_PER_STEP, OCCLUDER_BOXES_PER_STEP)
        pl_k = jax.lax.dynamic_slice_in_dim(occ_plane, k * OCCLUDER_BOXES_PER_STEP, OCCLUDER_BOXES_PER_STEP)
        for b in range(OCCLUDER_BOXES_PER_STEP):
            enter, leave = -jnp.inf, jnp.inf
            for c in range(3):
                lo, hi = lo_k[b, c] - r, hi_k[b, c] + r
                t0, t1 = (lo - a[c]) * inv[c], (hi - a[c]) * inv[c]
                inside = (a[c] >= lo) & (a[c] <= hi)
                t_near = jnp.where(parallel[c], jnp.where(inside, -jnp.inf, jnp.inf), jnp.minimum(t0, t1))
                t_far = jnp.where(parallel[c], jnp.where(inside, jnp.inf, -jnp.inf), jnp.maximum(t0, t1))
                enter, leave = jnp.maximum(enter, t_near), jnp.minimum(leave, t_far)
            side_a = sum(center_a[:, None, c] * pl_k[b, c] for c in range(3)) - pl_k[b, 3]  # (I, 1)
            side_b = sum(center_b[None, :, c] * pl_k[b, c] for c in range(3)) - pl_k[b, 3]  # (1, J)
            rr = r + margin
            apart = ((side_a > rr) & (side_b > rr)) | ((side_a < -rr) & (side_b < -rr))
            hit = hit | ((enter <= leave) & (leave >= 0) & (enter <= 1) & ~apart)
        return hit

    return jax.lax.fori_loop(0, steps, step, jnp.zeros(r.shape, bool))


def _culling_boxes(occ_lo, occ_hi, extent, dtype, occ_plane=None):
    """Occluder boxes and planes for the compiled culling: a multiple of OCCLUDER_BOXES_PER_STEP
    (the first repeated), widened by a margin far above the rounding of the device's float32
    (returned too: the plane test widens by it). No planes: planes that separate nothing."""
    k = -(-len(occ_lo) // OCCLUDER_BOXES_PER_STEP) * OCCLUDER_BOXES_PER_STEP
    margin = 1e-4 * extent
    rep = lambda x: np.concatenate([x, np.repeat(x[:1], k - len(x), 0)])
    lo = (rep(occ_lo) - margin).astype(dtype)
    hi = (rep(occ_hi) + margin).astype(dtype)
    plane = rep(np.zeros((len(occ_lo), 4)) if occ_plane is None else occ_plane).astype(dtype)
    return lo, hi, plane, np.asarray(margin, dtype)


def may_be_occluded_grid(center_a, radius_a, center_b, radius_b, occ_lo, occ_hi, extent, dtype=jnp.float32,
                         tile=256, occ_plane=None):
    """`may_be_occluded` for every pair of a × b, (Na, Nb) bool, in the compiled tiles of the matrix
    (the same program: b is padded to whole tiles). Above MAX_CULLING_BOXES occluders, all True.
    `occ_plane` (K, 4), each occluder's plane n·x = c (`occluder_planes`), clears besides a pair
    whose centres lie on one side of it, both farther than r."""
    out = np.ones((len(center_a), len(center_b)), bool)
    if len(occ_lo) == 0:
        return ~out
    if len(occ_lo) > MAX_CULLING_BOXES:
        return out
    lo, hi, plane, margin = _culling_boxes(occ_lo, occ_hi, extent, dtype, occ_plane)

    def padded(c, r):
        n = -(-len(c) // tile) * tile
        return (np.concatenate([c, np.zeros((n - len(c), 3))]).astype(dtype),
                np.concatenate([r, np.zeros(n - len(r))]).astype(dtype))

    (ca, ra), (cb, rb) = padded(center_a, radius_a), padded(center_b, radius_b)

    def tiles():
        for i0 in range(0, len(center_a), tile):
            for j0 in range(0, len(center_b), tile):
                yield (ca[i0:i0 + tile], ra[i0:i0 + tile], cb[j0:j0 + tile], rb[j0:j0 + tile]), (i0, j0)

    def put(at, near):
        i0, j0 = at
        block = out[i0:i0 + tile, j0:j0 + tile]
        block[...] = near[:block.shape[0], :block.shape[1]]

    spread(_cull_tile, (lo, hi, plane, margin), tiles(), put)
    return out


@jax.jit
def _cull_tile(occ_lo, occ_hi, occ_plane, margin, center_a, radius_a, center_b, radius_b):
    return _may_be_occluded_tile(center_a, radius_a, center_b, radius_b, occ_lo, occ_hi, occ_plane, margin)


def patch_spheres(mesh: PatchMesh, pad=0.0):
    """Centre and radius of a ball holding each patch (its whole sphere for a sphere's patch); `mesh`
    may be anything with a PatchMesh's centroid, corners and sphere fields (two_level's clusters)."""
    center = mesh.centroid.copy()
    radius = np.linalg.norm(mesh.corners - center[:, None], axis=2).max(axis=1)
    on_sphere = mesh.sphere_radius > 0
    center[on_sphere] = mesh.sphere_center[on_sphere]
    radius[on_sphere] = mesh.sphere_radius[on_sphere]
    return center, radius + pad


def blind_tiles(mesh: PatchMesh, tile, tol, targets=None):
    """(I, J) tiles in which no patch j lies in front of any patch i's plane: F = 0 there. Judged by
    the corners of the box around tile J (a linear function is largest at a corner of a box
    holding the points): exact for the flat tiles of a wall, cautious for a tilted one. `targets`
    (anything with corners, default the mesh itself) are the j."""
    targets = mesh if targets is None else targets
    starts = range(0, mesh.num_patches, tile)
    target_starts = range(0, targets.num_patches, tile)
    signs = np.array([[sx, sy, sz] for sx in (0, 1) for sy in (0, 1) for sz in (0, 1)], bool)
    boxes = []
    for j0 in target_starts:
        c = targets.corners[j0:j0 + tile].reshape(-1, 3)
        boxes.append(np.where(signs, c.max(axis=0), c.min(axis=0)))  # (8, 3)
    boxes = np.stack(boxes)  # (T, 8, 3)
    height = np.einsum("tkc,pc->ptk", boxes, mesh.normal).max(axis=2) - np.sum(mesh.normal * mesh.centroid, axis=1)[:, None]
    out = set()
    for a, i0 in enumerate(starts):
        top = height[i0:i0 + tile].max(axis=0)
        out.update((i0, j0) for b, j0 in enumerate(target_starts) if top[b] <= tol)
    return out


class FormFactors(NamedTuple):
    matrix: np.ndarray  # (P, P) float32 F
    shadow_rays: int  # rays cast to find the visibility


def form_factor_matrix(mesh: PatchMesh, scene, **options) -> np.ndarray:
    """F (P, P) float32 of `form_factors` (same options)."""
    return form_factors(mesh, scene, **options).matrix


def form_factors(mesh: PatchMesh, scene, *, order=2, rays=1, source_rays=16, sources=None,
                 tile=256, seed=0, progress=False, dtype=jnp.float32) -> FormFactors:
    """F (P, P) float32 and the shadow rays cast for it: unoccluded form factors (order×order Gauss
    on each source patch, Lambert's formula to each target) times shadow-ray visibility (module
    docstring). `sources`: (P,) bool, patches whose pairs get `source_rays` rays (emitters);
    `scene` is the loaded scene's Scene.

    A pair that no occluder can come between (`may_be_occluded`, tested for a tile of pairs at a
    time) is visible without a ray; tiles of patches that all face away from each other (one
    wall's own patches) are not computed.
    """
    p = mesh.num_patches
    arrays = patch_arrays(mesh, order, dtype, pad_to=tile)
    extent = _extent(mesh)
    shadow, has_occluders = occluder_scene(scene, dtype)
    # the shadow-ray program (the largest to compile) is made by a first call on one pair beside
    # the unoccluded form factors
    warm = (visibility, shadow, arrays, arrays, [0], [min(1, p - 1)], rays) if has_occluders else (lambda: None,)
    with beside(*warm) as warmed:
        F = unoccluded_form_factors(arrays, arrays, p, p, FRONT_TOLERANCE * extent, tile, progress,
                                    skip=blind_tiles(mesh, tile, FRONT_TOLERANCE * extent))
        warmed.result()
    np.fill_diagonal(F, 0.0)  # a planar patch does not see itself
    if not has_occluders:
        return FormFactors(F, 0)
    eps = float(np.asarray(scene.epsilon))
    center, radius = patch_spheres(mesh, 2 * eps)
    occ_lo, occ_hi = occluder_bounds(shadow)
    cull = len(occ_lo) <= MAX_CULLING_BOXES
    if cull:
        culling = _culling_boxes(occ_lo, occ_hi, extent, dtype, occluder_planes(shadow))
        padded = -(-p // tile) * tile
        c_host = np.concatenate([center, np.zeros((padded - p, 3))]).astype(dtype)
        r_host = np.concatenate([radius, np.zeros(padded - p)]).astype(dtype)
    sources = np.zeros(p, bool) if sources is None else np.asarray(sources, bool)
    # where most patches emit (a furnace), their pairs are no longer the few that make the shadows
    while source_rays > rays and 0.5 * np.count_nonzero(sources) * p * source_rays > MATRIX_SOURCE_RAY_BUDGET:
        source_rays = max(rays, (math.isqrt(source_rays) - 1) ** 2)
    starts = range(0, p, tile)
    bar = _bar(progress, len(starts) * (len(starts) + 1) // 2, "visibility")
    cast = 0
    band = 4 * tile
    for rows in range(0, p, band):  # pairs i < j that see each other, a band of rows at a time
        found = []

        def tiles():
            for i0 in range(rows, min(p, rows + band), tile):
                i1 = min(p, i0 + tile)
                for j0 in range(i0, p, tile):
                    j1 = min(p, j0 + tile)
                    seen = (F[i0:i1, j0:j1] > 0) | (F[j0:j1, i0:i1].T > 0)
                    if i0 == j0:
                        seen = np.triu(seen, k=1)
                    if bar:
                        bar.update(1)
                    if cull and seen.any():
                        yield (c_host[i0:i0 + tile], r_host[i0:i0 + tile], c_host[j0:j0 + tile],
                               r_host[j0:j0 + tile]), (i0, j0, seen)
                    elif seen.any():
                        i, j = np.nonzero(seen)
                        found.append((i + i0, j + j0))

        def keep(at, near):
            i0, j0, seen = at
            i, j = np.nonzero(seen & near[:seen.shape[0], :seen.shape[1]])
            found.append((i + i0, j + j0))

        spread(_cull_tile, culling, tiles(), keep)
        if not found:
            continue
        i = np.concatenate([a for a, _ in found])
        j = np.concatenate([b for _, b in found])
        src = sources[i] | sources[j]
        for mask, r in ((~src, rays), (src, source_rays)):
            if not np.any(mask):
                continue
            cast += int(np.count_nonzero(mask)) * r
            v = visibility(shadow, arrays, arrays, i[mask], j[mask], r, seed=seed + rows * 7 + r)
            F[i[mask], j[mask]] *= v
            F[j[mask], i[mask]] *= v
    if bar:
        bar.close()
    return FormFactors(F, cast)
