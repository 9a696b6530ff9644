"""A scene's radiosity system B = E + ρ F B: its form factors, reflectances and emission.

E_i = π·Le_i (emission radiance Le, front side only) plus ρ_i times the point lights' direct
irradiance. A patch partly inside a closed object (the floor under a block) has its row divided by
its exposed share (`exposed_fraction`), so that B_i is the radiosity of the part that can be seen.
"""

import time
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..execution.spread import beside
from ..meshing import PatchMesh
from .kernels import quadrature
from .lights import point_lights_irradiance
from .matrix import form_factors
from .shadows import exposed_fraction, occluder_scene


class RadiositySystem(NamedTuple):
    """The linear system of a meshed scene: B = E + ρ F B (NumPy arrays)."""

    mesh: PatchMesh
    form_factors: np.ndarray  # (P, P) float32; None for a system built without its matrix
    reflectance: np.ndarray  # (P, C) ρ
    emission: np.ndarray  # (P, C) E: π·Le plus ρ × point lights' irradiance
    emitted: np.ndarray  # (P, C) π·Le alone
    light_irradiance: np.ndarray  # (P, C) point lights' direct irradiance (0 without point lights)
    sources: np.ndarray  # (P,) bool: patches that emit
    exposed: np.ndarray  # (P,) share of each patch outside closed objects (1 almost everywhere)
    seconds: float  # time to compute the form factors
    shadow_rays: int = 0  # shadow rays cast for the matrix's visibility

    @property
    def area(self):
        """Exposed area of each patch, A_i · exposed_i: what emits, receives and reciprocity weighs."""
        return self.mesh.area * self.exposed


def build_system(loaded, mesh: PatchMesh, *, order=2, rays=1, source_rays=16, seed=0, progress=False,
                 dtype=jnp.float32, matrix=True) -> RadiositySystem:
    """Form factors, reflectances and emission of a LoadedScene meshed as `mesh`; with
    matrix=False everything but the form factors (for `shooting.shoot_without_matrix`).

    A patch partly inside a closed object (the floor under a block) has its row divided by its
    exposed share f_i (from 4 × 4 points tested by `buried`): its shadow rays from buried points
    are all blocked, so F_ij/f_i is the form factor of its exposed part, whose radiosity B_i then
    is; the others see that part only, through their own shadow rays.
    """
    scene = loaded.scene
    mats = scene.materials
    rho = np.clip(np.asarray(mats.albedo, np.float64)[mesh.material], 0.0, 1.0)
    emitted = np.pi * np.asarray(mats.emission, np.float64)[mesh.material]
    sources = np.any(emitted > 0, axis=1)
    t0 = time.perf_counter()
    F, shadow_rays = None, 0
    exposed = np.ones(mesh.num_patches)
    occluded = occluder_scene(scene, dtype)[1]
    with beside(exposed_fraction if occluded else (lambda *a, **k: None), mesh, scene, dtype=dtype) as shares:
        if matrix:
            F, shadow_rays = form_factors(mesh, scene, order=order, rays=rays, source_rays=source_rays,
                                          sources=sources, seed=seed, progress=progress, dtype=dtype)
        if occluded:
            exposed = shares.result()
    part = (exposed > 0) & (exposed < 1)
    if F is not None:
        F[part] /= exposed[part, None].astype(np.float32)
    irradiance = np.zeros_like(rho)
    if int(np.asarray(scene.lights.count)):
        x, w = quadrature(mesh.corners, order)
        irradiance = point_lights_irradiance(x, mesh.normal, w, scene, dtype)
    seconds = time.perf_counter() - t0
    emission = emitted + rho * irradiance
    return RadiositySystem(mesh, F, rho, emission, emitted, irradiance, sources, exposed, seconds, shadow_rays)
