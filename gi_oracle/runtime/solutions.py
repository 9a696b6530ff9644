"""Radiosity solutions kept on disk, so that a scene solved once is not solved again by the next
process: `render --method radiosity` solves, and `grade --method radiosity` (whose reference is
the same render) or another view of the scene reads the solution back. `configure()` installs
`STORE` behind reference.execution's `store()`; without it a solution lives as long as its process.

A solution is kept in $GI_ORACLE_CACHE/radiosity (default ~/.cache/gi-oracle/radiosity) as one
.npz file: the patch mesh, the system's reflectances and emission (not its form-factor matrix,
4 P² bytes that no view needs), the patch and vertex radiosity and how the solve went. Its name
holds a digest of what the solution depends on: the caller's key (the scene's geometry, materials
and lights and the solver's settings), the gi-oracle version, a fingerprint of the oracle's
source files and the file format's version (gi_oracle.cache), so a change of the scene, an option,
the code or the format misses the cache and solves again.
A solution read back is the one that was written, bit for bit. Beside it the views of it that were
rendered (`render --method radiosity` keeps its image, keyed by the solution's key, the camera, the
image size and the shading), so that the next process asking for the same image (the grade's
reference is the render of the same scene) reads it instead of tracing it again.
"""

import dataclasses
import functools
import os
from pathlib import Path

import numpy as np

from gi_oracle import cache
from gi_oracle.reference.meshing import PatchMesh, Surfaces
from gi_oracle.reference.radiosity.solution import RadiositySolution
from gi_oracle.reference.radiosity.solvers import SolveResult
from gi_oracle.reference.radiosity.system import RadiositySystem

_SYSTEM_ARRAYS = ("reflectance", "emission", "emitted", "light_irradiance", "sources", "exposed")
SOLUTIONS = cache.Cache("radiosity", version=2)  # bumped when a solution's or a view's arrays change


def solution_folder(environ=os.environ) -> Path:
    """$GI_ORACLE_CACHE/radiosity, else ~/.cache/gi-oracle/radiosity."""
    return SOLUTIONS.folder(cache.root(environ))


def solution_path(key, folder=None, kind="solution") -> Path:
    """The file of the solution (kind "view": the image) whose settings `key` (a string) names, with
    the version and the oracle's sources."""
    from gi_oracle import __version__

    return SOLUTIONS.path(kind, key, __version__, _sources(), folder=folder or solution_folder(), prefix=f"{kind}-",
                          suffix=".npz")


@functools.lru_cache(maxsize=1)
def _sources() -> str:
    """The fingerprint of the oracle's sources (reference/): a solution changes when they do."""
    import gi_oracle.reference

    return cache.fingerprint(Path(gi_oracle.reference.__file__).resolve().parent)


def _write(path, **arrays):
    cache.write(path, lambda f: np.savez(f, **arrays))  # a read-only cache: the next process computes it again


def save_view(path, image):
    """Keep a view's image (H, W, 3)."""
    _write(path, image=np.asarray(image))


def load_view(path):
    """The image kept in `path`, None when there is none or it cannot be read."""

    def load(path):
        with np.load(path, allow_pickle=False) as z:
            return z["image"]

    return cache.read(path, load)


def save_solution(path, solution: RadiositySolution):
    """Write a solution (atomically: a reader sees the whole file or none); a read-only cache is
    left as it is."""
    mesh, system = solution.mesh, solution.system
    arrays = {f"mesh.{f.name}": np.asarray(getattr(mesh, f.name)) for f in dataclasses.fields(PatchMesh)
              if f.name != "surfaces"}
    arrays.update({f"surfaces.{f.name}": np.asarray(getattr(mesh.surfaces, f.name))
                   for f in dataclasses.fields(Surfaces)})
    arrays.update({f"system.{name}": np.asarray(getattr(system, name)) for name in _SYSTEM_ARRAYS})
    arrays.update({"system.seconds": np.float64(system.seconds), "system.shadow_rays": np.int64(system.shadow_rays),
                   "radiosity": solution.radiosity, "vertex_radiosity": solution.vertex_radiosity,
                   "residual": np.float64(solution.residual), "iterations": np.int64(solution.iterations),
                   "solver": np.str_(solution.solver), "seconds_solve": np.float64(solution.seconds_solve),
                   "vertex_mode": np.str_(solution.vertex_mode)})
    _write(path, **arrays)


def load_solution(path, loaded):
    """The RadiositySolution kept in `path`, seen from the LoadedScene `loaded`; None when there is
    none or it cannot be read (then the caller solves again)."""

    def load(path):
        with np.load(path, allow_pickle=False) as z:
            surfaces = Surfaces(**{f.name: z[f"surfaces.{f.name}"] for f in dataclasses.fields(Surfaces)})
            fields = {f.name: z[f"mesh.{f.name}"] for f in dataclasses.fields(PatchMesh) if f.name != "surfaces"}
            fields["patch_size"] = float(fields["patch_size"])
            mesh = PatchMesh(surfaces=surfaces, **fields)
            system = RadiositySystem(mesh, None, *(z[f"system.{name}"] for name in _SYSTEM_ARRAYS),
                                     float(z["system.seconds"]), int(z["system.shadow_rays"]))
            result = SolveResult(z["radiosity"], float(z["residual"]), int(z["iterations"]))
            return RadiositySolution(loaded, system, z["radiosity"], z["vertex_radiosity"], result, str(z["solver"]),
                                     float(z["seconds_solve"]), str(z["vertex_mode"]))

    return cache.read(path, load)  # damaged, or of another layout: None, and the caller solves again


class DiskStore:
    """Solutions and views under solution_folder(), read at each call (the environment may change)."""

    def solution(self, key, loaded):
        return load_solution(solution_path(key), loaded)

    def keep_solution(self, key, solution):
        save_solution(solution_path(key), solution)

    def view(self, key):
        return load_view(solution_path(key, kind="view"))

    def keep_view(self, key, image):
        save_view(solution_path(key, kind="view"), image)


STORE = DiskStore()
