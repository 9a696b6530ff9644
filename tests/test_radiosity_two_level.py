"""Two-level radiosity (reference/radiosity/two_level.py): patches gathering from clusters of
patches, against the matrix's own numbers, the enclosure law and the exact matrix solution."""

import math

import numpy as np
import pytest

from gi_oracle.reference import radiosity as R
from gi_oracle.reference.meshing import mesh_scene, polygon_normal_area
from gi_oracle.reference.radiosity import two_level as T
from gi_oracle.validators import radiosity_properties as props

from builders import furnace_box, load

ALBEDO, EMISSION = 0.7, 0.4


@pytest.fixture(scope="module")
def furnace():
    loaded = load(furnace_box(albedo=ALBEDO, emission=EMISSION))
    return loaded, R.build_system(loaded, mesh_scene(loaded, 0.1))


def test_clusters_tile_their_patches(furnace):
    # a block of a quad's grid is the quad of its outer corners: the areas add up exactly
    loaded, system = furnace
    mesh = system.mesh
    groups = T.clusters(mesh, 3)
    np.testing.assert_allclose(groups.area, np.bincount(groups.owner, mesh.area), rtol=1e-12)
    assert groups.num_patches < mesh.num_patches / 6
    np.testing.assert_allclose(groups.normal[groups.owner], mesh.normal, atol=1e-12)


def test_links_are_the_matrix_rows_summed_over_each_cluster(furnace):
    # Lambert's contour formula is additive in the target: F_iJ = Σ_{j∈J} F_ij (no occluders here)
    loaded, system = furnace
    groups = T.clusters(system.mesh, 3)
    free = R.build_system(loaded, system.mesh, matrix=False)
    M = T.links(free, loaded.scene, groups).matrix
    summed = np.zeros_like(M, np.float64)
    for J in range(groups.num_patches):
        summed[:, J] = system.form_factors[:, groups.owner == J].sum(axis=1)
    np.testing.assert_allclose(M, summed, atol=2e-6)
    np.testing.assert_allclose(M.sum(axis=1), 1.0, atol=1e-4)  # rows of a closed box sum to 1


def test_two_level_meets_the_enclosure_law(furnace):
    # scenes/data/analytic.md: B = E/(1 − ρ) everywhere in a closed enclosure, any mesh
    loaded, system = furnace
    free = R.build_system(loaded, system.mesh, matrix=False)
    for solver in ("jacobi", "gauss-seidel"):
        result = T.solve_two_level(free, loaded.scene, solver, 1e-7, factor=4)
        props.check_enclosure(result.radiosity, np.pi * EMISSION, ALBEDO, rtol=2e-5)
        assert result.residual <= 1e-6


def test_two_level_agrees_with_the_exact_matrix_solution():
    """The bundled Cornell box at 1247 patches, clusters of 2 × 2 (354 clusters), against the
    matrix's Gauss–Seidel solution. Measured: power −0.24 %, area-weighted |ΔB| 0.73 %, median
    per-patch |ΔB|/B 0.92 % (k = 1, the matrix's links with other rays: 0.26 % and 0.26 %, the
    rays' noise; k = 3: 1.5 % and 2.1 %, the error growing with the clusters). Bounds: about
    twice those at k = 2."""
    from gi_oracle.scenes import load_scene

    loaded = load_scene("cornell_box")
    area = sum(float(polygon_normal_area(p.vertices)[1]) for p in loaded.polygons)
    mesh = mesh_scene(loaded, math.sqrt(area / 1000))
    system = R.build_system(loaded, mesh)
    exact = np.asarray(R.solve(system.form_factors, system.reflectance, system.emission, system.area,
                               "gauss-seidel", tol=1e-7).radiosity, np.float64)
    free = R.build_system(loaded, mesh, matrix=False)
    result = T.solve_two_level(free, loaded.scene, "gauss-seidel", 1e-7, factor=2)
    B = result.radiosity
    a = system.area[:, None]
    assert mesh.num_patches == 1247 and len(result.clusters) == 354
    assert abs(np.sum(B * a) / np.sum(exact * a) - 1) < 0.007
    assert np.sum(np.abs(B - exact) * a) / np.sum(exact * a) < 0.015
    lit = ~system.sources & (exact.sum(axis=1) > 0)
    rel = np.abs(B[lit] - exact[lit]).sum(axis=1) / exact[lit].sum(axis=1)
    assert np.median(rel) < 0.018
    assert np.all(B[exact.sum(axis=1) == 0] == 0)  # the floor under the blocks: buried, as in the matrix


def test_solve_scene_gathers_from_clusters_above_the_limit(monkeypatch):
    from gi_oracle.reference.radiosity import solution

    loaded = load(furnace_box(albedo=ALBEDO, emission=EMISSION))
    monkeypatch.setattr(solution, "MATRIX_MAX_PATCHES", 200)
    monkeypatch.setattr(T, "COARSE_PATCHES", 50)
    s = R.solve_scene(loaded, 0.1, "gauss-seidel", tol=1e-7)
    assert s.mesh.num_patches > 200 and s.system.form_factors is None and s.vertex_mode == "average"
    props.check_enclosure(s.radiosity, np.pi * EMISSION, ALBEDO, rtol=2e-5)
    props.check_enclosure(s.vertex_radiosity, np.pi * EMISSION, ALBEDO, rtol=2e-5)


def test_a_triangles_clusters_are_the_cells_of_a_coarser_lattice():
    # the cells tile the triangle (their areas add up to its own) and each point goes to the cell
    # that holds it (its barycentric coordinates in that cell all ≥ 0)
    t = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.9, 0.1]])
    rng = np.random.default_rng(0)
    u = rng.random((2000, 2))
    u = np.where(u.sum(axis=1, keepdims=True) > 1, 1 - u, u)
    points = t[0] + u[:, :1] * (t[1] - t[0]) + u[:, 1:] * (t[2] - t[0])
    cells, where = T._coarse_lattice(t, 5, points)
    assert len(cells) == 25
    area = lambda a, b, c: 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=-1)
    np.testing.assert_allclose(area(cells[:, 0], cells[:, 1], cells[:, 2]).sum(), area(*t), rtol=1e-12)
    c = cells[where]
    whole = area(c[:, 0], c[:, 1], c[:, 2])
    parts = area(points, c[:, 1], c[:, 2]) + area(c[:, 0], points, c[:, 2]) + area(c[:, 0], c[:, 1], points)
    np.testing.assert_allclose(parts, whole, rtol=1e-9)  # inside: the three sub-triangles make the cell
