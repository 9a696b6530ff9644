"""The culling of shadow rays (reference/radiosity/matrix.py): a pair that no occluder can come
between gets no ray, so it must never be blocked."""

import math

import numpy as np

from gi_oracle.reference import radiosity as R
from gi_oracle.reference.meshing import mesh_scene, polygon_normal_area
from gi_oracle.reference.radiosity.kernels import _extent, patch_arrays
from gi_oracle.reference.radiosity.shadows import occluder_planes


def test_the_occluders_planes_clear_only_pairs_that_nothing_blocks():
    # the bundled Cornell box's blocks are turned: their faces' boxes are loose, their planes not;
    # every pair the planes clear beyond the boxes is unblocked on all of 16 rays
    from gi_oracle.scenes import load_scene

    loaded = load_scene("cornell_box")
    area = sum(float(polygon_normal_area(p.vertices)[1]) for p in loaded.polygons)
    mesh = mesh_scene(loaded, math.sqrt(area / 600))
    shadow, _ = R.occluder_scene(loaded.scene)
    center, radius = R.patch_spheres(mesh, 2 * float(np.asarray(loaded.scene.epsilon)))
    lo, hi = R.occluder_bounds(shadow)
    boxes = R.may_be_occluded_grid(center, radius, center, radius, lo, hi, _extent(mesh))
    planes = R.may_be_occluded_grid(center, radius, center, radius, lo, hi, _extent(mesh),
                                    occ_plane=occluder_planes(shadow))
    assert not np.any(planes & ~boxes)
    i, j = np.nonzero(boxes & ~planes)
    assert len(i) > 1000
    arrays = patch_arrays(mesh)
    assert np.all(R.visibility(shadow, arrays, arrays, i, j, 16) == 1.0)
