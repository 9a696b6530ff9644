"""A scene's radiosity solution: mesh, form factors, solve, vertex radiosity."""

import time

import jax
import jax.numpy as jnp
import numpy as np

from ..meshing import mesh_scene
from .solvers import DEFAULT_TOLERANCE, SOLVERS, solve
from .system import build_system
from .vertices import vertex_radiosity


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
                mesh=None) -> RadiositySolution:
    """Mesh a LoadedScene, compute its form factors, solve, and gather the vertex radiosity."""
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
    mesh = mesh if mesh is not None else mesh_scene(loaded, patch_size)
    system = build_system(loaded, mesh, order=order, rays=rays, source_rays=source_rays, seed=seed,
                          progress=progress, dtype=dtype)
    t0 = time.perf_counter()
    result = solve(system.form_factors, system.reflectance, system.emission, system.area, solver, tol)
    B = np.asarray(jax.block_until_ready(result.radiosity), np.float64)
    seconds = time.perf_counter() - t0
    Bv = vertex_radiosity(system, B, loaded.scene, vertex_mode, source_rays, seed + 1, progress, dtype, order)
    return RadiositySolution(loaded, system, B, Bv, result, solver, seconds, vertex_mode)
