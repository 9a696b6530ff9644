"""Radiosity at the mesh's vertices, for Gouraud display.

The direct part is gathered again at each vertex from the emitting patches (Lambert's formula and
16 shadow rays per pair), the indirect part averaged from the patches around it
(`vertex_radiosity`).
"""

import math

import jax.numpy as jnp
import numpy as np

from ..meshing import PatchMesh
from .kernels import FRONT_TOLERANCE, PatchArrays, _extent, _pad, point_arrays, quadrature, unoccluded_form_factors
from .lights import point_lights_irradiance
from .matrix import may_be_occluded_grid, patch_spheres
from .system import RadiositySystem
from .shadows import buried, occluder_bounds, occluder_planes, occluder_scene, visibility


VERTEX_MODES = ("gather", "average")
GATHER_RAY_BUDGET = 2.0e7  # shadow rays the vertex gather may cast; fewer rays per pair above it


def vertex_adjacency(mesh: PatchMesh):
    """(patch, vertex) pairs of the mesh, each once (a triangle's repeated corner counts once)."""
    p = mesh.num_patches
    pid = np.repeat(np.arange(p), 4)
    vid = mesh.vertex_ids.ravel().astype(np.int64)
    key = np.unique(pid * mesh.num_vertices + vid)
    return key // mesh.num_vertices, key % mesh.num_vertices


def vertex_average(mesh: PatchMesh, values, weights=None):
    """Area-weighted mean of per-patch values (P, ...) over the patches around each vertex."""
    pid, vid = vertex_adjacency(mesh)
    w = mesh.area[pid] if weights is None else np.asarray(weights)[pid]
    values = np.asarray(values, np.float64)
    total = np.zeros((mesh.num_vertices,) + values.shape[1:])
    np.add.at(total, vid, w.reshape((-1,) + (1,) * (values.ndim - 1)) * values[pid])
    wsum = np.zeros(mesh.num_vertices)
    np.add.at(wsum, vid, w)
    return total / np.where(wsum > 0, wsum, 1.0).reshape((-1,) + (1,) * (values.ndim - 1))


def vertex_radiosity(system: RadiositySystem, B, scene, mode="gather", source_rays=16, seed=1,
                     progress=False, dtype=jnp.float32, order=2):
    """Radiosity (V, C) at the mesh's vertices, for Gouraud shading.

    "average": the area-weighted mean of the patches around the vertex.
    "gather" (default): the direct part is gathered again at the vertex itself from the emitting
    patches, B_v = E_v + ρ_v (Σ_{j emits} F(x_v → j) V(x_v, j) B_j + point lights + H_v^indirect),
    with F(x_v → j) by Lambert's formula and V by `source_rays` shadow rays to stratified points of
    j; the indirect irradiance H^indirect_i = Σ_{j emits not} F_ij B_j is averaged from the patches
    around the vertex (Wallace, Elmquist & Haines 1989 sample the form factors at the vertices the
    same way). x_v is the vertex moved 1 % of the way towards the centroids of its patches, so that
    a vertex on an edge is judged from its own surface.
    """
    mesh = system.mesh
    B = np.asarray(B, np.float64)
    if mode not in VERTEX_MODES:
        raise ValueError(f"unknown vertex mode {mode!r}; choose one of {', '.join(VERTEX_MODES)}")
    weights = system.area
    if mode == "average":
        return _fill_unseen(mesh, vertex_average(mesh, B, weights), vertex_weight(mesh, weights) > 0)
    F = system.form_factors
    src = np.nonzero(system.sources)[0]
    H = F.astype(np.float64) @ B
    H_direct_patch = F[:, src].astype(np.float64) @ B[src] if len(src) else np.zeros_like(B)
    indirect = vertex_average(mesh, H - H_direct_patch, weights)
    normal = vertex_average(mesh, mesh.normal)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
    toward = vertex_average(mesh, mesh.centroid) - mesh.vertices
    x = mesh.vertices + 0.01 * toward
    rho = vertex_average(mesh, system.reflectance)
    emitted = vertex_average(mesh, system.emitted)
    pid, vid = vertex_adjacency(mesh)
    lift_c = np.zeros((mesh.num_vertices, 3))
    lift_r = np.zeros(mesh.num_vertices)
    lift_c[vid] = mesh.sphere_center[pid]
    lift_r[vid] = mesh.sphere_radius[pid]
    seen = vertex_weight(mesh, weights) > 0
    shadow, has_occluders = occluder_scene(scene, dtype)
    if has_occluders:
        seen &= ~buried(scene, x, normal, dtype)
    direct = np.zeros_like(indirect)
    if len(src):
        tile = 256
        pts = point_arrays(x, normal, lift_c, lift_r, dtype, pad_to=tile, order=order)
        xq, wq = quadrature(mesh.corners[src], order)
        dst = _pad(PatchArrays(mesh.corners[src], mesh.normal[src], mesh.centroid[src], xq, wq,
                               mesh.is_triangle[src], mesh.sphere_center[src], mesh.sphere_radius[src]),
                   tile, dtype)
        Fv = unoccluded_form_factors(pts, dst, mesh.num_vertices, len(src), FRONT_TOLERANCE * _extent(mesh),
                                     tile, progress, desc="vertex form factors").astype(np.float64)
        Fv[~seen] = 0.0
        if has_occluders:
            iv, js = np.nonzero(Fv > 0)
            eps = float(np.asarray(scene.epsilon))
            center, radius = patch_spheres(mesh, 2 * eps)
            occ_lo, occ_hi = occluder_bounds(shadow)
            near = may_be_occluded_grid(x, np.full(len(x), 2 * eps), center[src], radius[src], occ_lo, occ_hi,
                                        _extent(mesh), dtype, occ_plane=occluder_planes(shadow))[iv, js]
            iv, js = iv[near], js[near]
            rays = source_rays
            while rays > 1 and len(iv) * rays > GATHER_RAY_BUDGET:
                rays = (int(math.isqrt(rays)) - 1) ** 2
            v = visibility(shadow, pts, dst, iv, js, max(rays, 1), seed=seed, progress=progress,
                           desc="vertex visibility")
            Fv[iv, js] *= v
        direct = Fv @ B[src]
    lights = np.zeros_like(indirect)
    if int(np.asarray(scene.lights.count)):
        lights = point_lights_irradiance(x[:, None], normal, np.ones((len(x), 1)), scene, dtype)
    return _fill_unseen(mesh, emitted + rho * (direct + lights + indirect), seen)


def vertex_weight(mesh: PatchMesh, weights):
    """Σ of the patches' weights around each vertex."""
    pid, vid = vertex_adjacency(mesh)
    total = np.zeros(mesh.num_vertices)
    np.add.at(total, vid, np.asarray(weights, np.float64)[pid])
    return total


def _fill_unseen(mesh: PatchMesh, values, seen, rounds=8):
    """Values at vertices nobody sees (inside a closed object) from their seen neighbours, so that
    Gouraud shading of the visible part of a patch is not darkened by a buried corner."""
    values = np.array(values, np.float64)
    seen = np.array(seen, bool)
    pid, vid = vertex_adjacency(mesh)
    for _ in range(rounds):
        if seen.all():
            break
        ok = seen[vid]
        psum = np.zeros((mesh.num_patches,) + values.shape[1:])
        pcount = np.zeros(mesh.num_patches)
        np.add.at(psum, pid[ok], values[vid[ok]])
        np.add.at(pcount, pid[ok], 1.0)
        has = pcount[pid] > 0
        vsum = np.zeros_like(values)
        vcount = np.zeros(mesh.num_vertices)
        sel = has & ~seen[vid]
        np.add.at(vsum, vid[sel], psum[pid[sel]] / pcount[pid[sel], None])
        np.add.at(vcount, vid[sel], 1.0)
        new = (vcount > 0) & ~seen
        values[new] = vsum[new] / vcount[new, None]
        seen = seen | new
    return values
