"""A scene's radiosity solution: mesh, form factors, solve, vertex radiosity."""

import time

import jax
import jax.numpy as jnp
import numpy as np

from ..meshing import mesh_scene
from .shooting import shoot_without_matrix
from .solvers import DEFAULT_TOLERANCE, SOLVERS, SolveResult, solve
from .system import build_system
from .two_level import cluster_factor, clusters, solve_two_level
from .vertices import vertex_radiosity

MATRIX_MAX_PATCHES = 20000  # above this the (P, P) float32 matrix would pass 1.6 GB: shoot without it


class MatrixTooLarge(ValueError):
    """A solver that needs the form-factor matrix, asked for more patches than it may hold."""


class RadiositySolution:
    """A scene's view-independent radiosity: patch and vertex radiosity, and how it was found.

    It knows nothing of views: `radiosity_view.view_solution(solution, camera, …)` renders it from any
    camera without solving again.
    """

    def __init__(self, loaded, system, radiosity, vertex_radiosity, result, solver, seconds_solve,
                 vertex_mode):
        self.loaded = loaded
        self.system = system
        self.mesh = system.mesh
        self.radiosity = np.asarray(radiosity)
        self.vertex_radiosity = np.asarray(vertex_radiosity)
        self.residual = float(result.residual)
        self.iterations = int(result.iterations)
        self.solver = solver
        self.seconds_form_factors = system.seconds
        self.seconds_solve = seconds_solve
        self.vertex_mode = vertex_mode

    @property
    def radiance(self):
        """Patch radiance L = B/π."""
        return self.radiosity / np.pi

    @property
    def vertex_radiance(self):
        return self.vertex_radiosity / np.pi


def solve_scene(loaded, patch_size=None, solver="gauss-seidel", *, tol=DEFAULT_TOLERANCE, order=2, rays=1,
                source_rays=16, vertex_mode="gather", seed=0, progress=False, dtype=jnp.float32,
                mesh=None, matrix=None, max_shots=None) -> RadiositySolution:
    """Mesh a LoadedScene, compute its form factors, solve, and gather the vertex radiosity.

    matrix=None: with the matrix up to MATRIX_MAX_PATCHES patches, without it above: progressive
    refinement shooting without the matrix (`shooting.py`), or for Jacobi and Gauss–Seidel the
    two-level links (`two_level.py`: each patch gathers from clusters of k × k patches, `solver`
    solving the clusters' system), where clusters of k ≥ 2 patches make at most MATRIX_MAX_PATCHES
    clusters. The vertices then take the average of their patches, since the gather needs the
    matrix's rows. `max_shots` bounds the shots of the matrix-free solve.
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
    mesh = mesh if mesh is not None else mesh_scene(loaded, patch_size)
    if matrix is None:
        matrix = mesh.num_patches <= MATRIX_MAX_PATCHES
    groups = None
    if not matrix and solver != "progressive":
        k = cluster_factor(mesh.num_patches)
        groups = clusters(mesh, k) if k >= 2 else None
        if groups is None or groups.num_patches > MATRIX_MAX_PATCHES:
            raise MatrixTooLarge(f"{mesh.num_patches} patches: {solver} needs the {mesh.num_patches}² form-factor "
                                 f"matrix ({4 * mesh.num_patches ** 2 / 2 ** 30:.1f} GiB) and its patches make no "
                                 f"fewer clusters; above {MATRIX_MAX_PATCHES} patches use the progressive solver, "
                                 f"which shoots without it")
    system = build_system(loaded, mesh, order=order, rays=rays, source_rays=source_rays, seed=seed,
                          progress=progress, dtype=dtype, matrix=matrix)
    t0 = time.perf_counter()
    if matrix:
        result = solve(system.form_factors, system.reflectance, system.emission, system.area, solver, tol,
                       max_shots if solver == "progressive" else None)
    elif groups is not None:
        two = solve_two_level(system, loaded.scene, solver, tol, order=order, rays=rays, source_rays=source_rays,
                              seed=seed, progress=progress, dtype=dtype, groups=groups)
        result = SolveResult(two.radiosity, two.residual, two.iterations)
        # the links are the form factors of this solve: their time and rays are reported as theirs
        system = system._replace(seconds=system.seconds + two.seconds_links, shadow_rays=two.shadow_rays)
        t0 += two.seconds_links
        vertex_mode = "average"
    else:
        result = shoot_without_matrix(system, loaded.scene, tol=tol, max_shots=max_shots, order=order, rays=rays,
                                      source_rays=source_rays, seed=seed, dtype=dtype)
        vertex_mode = "average"
    B = np.asarray(jax.block_until_ready(result.radiosity), np.float64)
    seconds = time.perf_counter() - t0
    Bv = vertex_radiosity(system, B, loaded.scene, vertex_mode, source_rays, seed + 1, progress, dtype, order)
    return RadiositySolution(loaded, system, B, Bv, result, solver, seconds, vertex_mode)
