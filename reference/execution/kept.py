"""Radiosity's results kept for the next view: a solution is view independent, so another camera or
image size of the same scene does not solve again.

In this process the last few solutions and point locators are kept, keyed by what they depend on
(the scene's geometry, materials and lights, and the solver's settings); the store that
`gi_oracle.runtime.configure()` installs (`execution.store()`) keeps solutions and images for the
next process too (`grade --method radiosity` after `render` reads the render's solution back).
"""

import copy
import hashlib
from collections import OrderedDict

import numpy as np

from . import store

KEPT = 4  # solutions kept in this process, and locators

_SOLUTIONS = OrderedDict()
_LOCATORS = OrderedDict()


def scene_fingerprint(loaded):
    """A digest of what the radiosity solution depends on: geometry, materials, point lights."""
    h = hashlib.sha256()
    for p in loaded.polygons:
        h.update(np.ascontiguousarray(p.vertices, np.float64).tobytes())
        h.update(np.int64(p.material).tobytes())
    for c, r, m in loaded.spheres:
        h.update(np.asarray(c, np.float64).tobytes() + np.float64(r).tobytes() + np.int64(m).tobytes())
    mats = loaded.scene.materials
    for a in (mats.albedo, mats.emission):
        h.update(np.ascontiguousarray(a, np.float64).tobytes())
    lights = loaded.scene.lights
    for a in (lights.position, lights.intensity, lights.inverse_square, lights.count):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(np.float64(loaded.scene.epsilon).tobytes())
    return h.hexdigest()


def _solution_key(loaded, settings):
    patch_size, solver, dtype, options = settings
    return (scene_fingerprint(loaded), patch_size, solver, dtype, tuple(sorted(options.items())))


def _remember(kept, key, value):
    kept[key] = value
    while len(kept) > KEPT:
        kept.popitem(last=False)


def solution(loaded, settings, solve):
    """The RadiositySolution of `loaded` for `settings` (patch size, solver, dtype name, options):
    kept, read back from the store, or solve() (then kept and stored)."""
    key = _solution_key(loaded, settings)
    if key in _SOLUTIONS:
        _SOLUTIONS.move_to_end(key)
        found = _SOLUTIONS[key]
        if found.loaded is not loaded:  # same scene, maybe another camera: view through it
            found = copy.copy(found)
            found.loaded = loaded
        return found
    disk = store()
    found = disk.solution(repr(key), loaded) if disk else None
    if found is None:
        found = solve()
        if disk:
            disk.keep_solution(repr(key), found)
    _remember(_SOLUTIONS, key, found)
    return found


def view(loaded, settings, image, render):
    """The image of `loaded`'s solution for `settings` through its camera (`image`: width, height,
    shading, pixel grid): read back from the store, or render() (then stored)."""
    scene = loaded.scene
    camera = hashlib.sha256()
    for a in (*scene.camera, scene.background):
        camera.update(np.ascontiguousarray(a, np.float64).tobytes())
    key = repr((_solution_key(loaded, settings), camera.hexdigest(), *image))
    disk = store()
    found = disk.view(key) if disk else None
    if found is not None:
        return found
    found = render()
    if disk:
        disk.keep_view(key, found)
    return found


def locator(loaded, mesh, dtype, make):
    """make() (a point locator of `mesh` on the scene's primitives), kept for the last few meshes:
    another camera of the same scene shares one."""
    scene = loaded.scene
    h = hashlib.sha256()
    for a in (scene.tri_v0, scene.tri_v1, scene.tri_v2, scene.sphere_center, scene.sphere_radius):
        h.update(np.ascontiguousarray(a, np.float64).tobytes())
    key = (id(mesh), h.hexdigest(), dtype)
    hit = _LOCATORS.get(key)
    if hit is not None and hit[0] is mesh:
        _LOCATORS.move_to_end(key)
        return hit[1]
    made = make()
    _remember(_LOCATORS, key, (mesh, made))
    return made
