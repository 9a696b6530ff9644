"""The radiosity system: form-factor matrices, visibility, solvers, against the laws of radiosity."""

import numpy as np
import pytest

from gi_oracle.reference import radiosity as R
from gi_oracle.reference.meshing import mesh_scene
from gi_oracle.validators import radiosity_properties as props

from builders import furnace_box, load, small_cornell, solid_angle_of_centred_rectangle

ALBEDO, EMISSION = 0.7, 0.4


@pytest.fixture(scope="module")
def furnace():
    loaded = load(furnace_box(albedo=ALBEDO, emission=EMISSION))
    mesh = mesh_scene(loaded, 0.3)
    return loaded, R.build_system(loaded, mesh)


@pytest.fixture(scope="module")
def cornell():
    loaded = load(small_cornell())
    mesh = mesh_scene(loaded, 0.2)
    return loaded, R.build_system(loaded, mesh)


def test_closed_box_rows_sum_to_one(furnace):
    _, system = furnace
    # Lambert's formula is exact for every target, so any quadrature of the source sums to 1
    assert props.check_row_sums(system.form_factors, rtol=2e-5) < 2e-5


def test_planar_patches_do_not_see_themselves(furnace):
    props.check_self_form_factor(furnace[1].form_factors, atol=0.0)


def test_matrix_reciprocity(furnace):
    _, system = furnace
    # 2 × 2 Gauss: a few per cent for patches touching at a corner, far less on average
    worst, mean = props.check_matrix_reciprocity(system.form_factors, system.mesh.area, rtol=0.05)
    assert mean < 5e-3


def test_matrix_entries_against_the_exact_form_factor(furnace):
    _, system = furnace
    mesh, F = system.mesh, system.form_factors
    rng = np.random.default_rng(0)
    pairs = np.argwhere(F > 1e-3)
    pairs = pairs[rng.choice(len(pairs), 40, replace=False)]
    exact = np.array([R.form_factor(mesh.corners[i], mesh.corners[j]) for i, j in pairs])
    got = F[pairs[:, 0], pairs[:, 1]]
    rel = np.abs(got - exact) / exact
    # 2 × 2 Gauss on the source: a few per cent for neighbours sharing an edge, far better apart
    assert rel.max() < 0.03
    assert np.median(rel) < 1e-3


def test_higher_order_converges_to_the_exact_form_factor():
    lower, upper = props.parallel_rectangles(1.0, 1.0, 1.0)
    base, wall = props.perpendicular_rectangles(1.0, 1.0, 1.0)
    from gi_oracle.reference.meshing import mesh_surfaces

    for (p, q), exact in [((lower, upper), props.howell_parallel(1, 1, 1)),
                          ((base, wall), props.howell_perpendicular(1, 1, 1))]:
        mesh = mesh_surfaces([(p, 0), (q, 0)], patch_size=2.0)
        errors = []
        for order in (2, 4):
            arrays = R.patch_arrays(mesh, order)
            F = R.unoccluded_form_factors(arrays, arrays, 2, 2, 1e-6)
            errors.append(abs(F[0, 1] - exact) / exact)
        assert errors[0] < 1e-2 and errors[1] < 2e-5


@pytest.mark.parametrize("solver", R.SOLVERS)
def test_enclosure_radiosity_is_emission_over_one_minus_albedo(furnace, solver):
    _, system = furnace
    result = R.solve(system.form_factors, system.reflectance, system.emission, system.mesh.area, solver, tol=1e-7)
    expected = np.pi * EMISSION
    props.check_enclosure(result.radiosity, expected, ALBEDO, rtol=2e-5)
    assert float(result.residual) < 1e-5


def test_ambient_term_is_exact_in_a_uniform_enclosure(furnace):
    # before any shot, B + ρ·ambient = E + ρ Ē/(1 − ρ) = E/(1 − ρ): Cohen et al.'s estimate is exact here
    _, system = furnace
    shown, _ = R.progressive_passes(system.form_factors, system.reflectance, system.emission, system.mesh.area, [])
    props.check_enclosure(shown[0], np.pi * EMISSION, ALBEDO, rtol=1e-5)


def test_progressive_passes_converge_to_the_solution(cornell):
    _, system = cornell
    F, rho, E, area = system.form_factors, system.reflectance, system.emission, system.mesh.area
    exact = np.asarray(R.solve(F, rho, E, area, "gauss-seidel", tol=1e-7).radiosity)
    shown, state = R.progressive_passes(F, rho, E, area, [50, 200, 2000, 20000])
    errors = [np.max(np.abs(s - exact)) / exact.max() for s in shown]
    assert errors[-1] < 1e-4 and errors[-1] < errors[1] < errors[0]
    assert int(state.shots) == 22250


def test_solvers_agree(cornell):
    _, system = cornell
    errors = props.check_solver_agreement(lambda *a, solver: R.solve(*a, solver=solver, tol=1e-7),
                                          system.form_factors, system.reflectance, system.emission,
                                          system.mesh.area, list(R.SOLVERS), rtol=2e-5)
    assert max(errors.values()) < 2e-5


def test_converged_solution_solves_the_equation(cornell):
    _, system = cornell
    B = R.solve(system.form_factors, system.reflectance, system.emission, solver="jacobi", tol=1e-7).radiosity
    props.check_converged(system.form_factors, system.reflectance, system.emission, B, rtol=1e-5)


def test_energy_balance_in_a_closed_box_with_a_block(cornell):
    _, system = cornell
    B = R.solve(system.form_factors, system.reflectance, system.emission, solver="gauss-seidel", tol=1e-7).radiosity
    # emitted = absorbed + what the matrix lets escape (shadow-ray noise), over the exposed areas;
    # the balance needs reciprocity, which 2 × 2 Gauss keeps to a few 1e-3
    assert props.check_energy_balance(system.form_factors, system.reflectance, system.emission,
                                      system.area, B, rtol=1e-2) < 1e-2


def test_rows_sum_to_at_most_one_with_occlusion(cornell):
    _, system = cornell
    s = system.form_factors.sum(axis=1)
    lit = ~system.sources
    # a closed scene: rows sum to 1 up to the shadow rays' noise (one ray per pair) ...
    assert np.median(np.abs(s[lit] - 1.0)) < 0.02
    # ... and patches wholly under the block see nothing
    mesh = system.mesh
    inside = lambda v, lo, hi: (v >= lo - 1e-9) & (v <= hi + 1e-9)
    under = (np.abs(mesh.centroid[:, 1]) < 1e-9) & np.all(inside(mesh.corners[:, :, 0], 0.2, 0.5)
                                                          & inside(mesh.corners[:, :, 2], 0.4, 0.7), axis=1)
    assert under.any() and np.all(s[under] == 0.0)


def test_blocked_and_clear_visibility():
    # two facing unit squares 1 apart, with a larger square halfway between them: F = 0; without it, Howell
    lower, upper = props.parallel_rectangles(1.0, 1.0, 1.0)
    wall = np.array([[-1, -1, 0.5], [2, -1, 0.5], [2, 2, 0.5], [-1, 2, 0.5]], float)
    base = {"format": "gi-oracle-scene", "version": 1,
            "camera": {"position": [0.5, 0.5, -3], "look_at": [0.5, 0.5, 0], "up": [0, 1, 0], "fov_y_deg": 40,
                       "width": 8, "height": 8},
            "materials": {"w": {"albedo": 0.5}},
            "shapes": [{"type": "quad", "vertices": lower.tolist(), "material": "w"},
                       {"type": "quad", "vertices": upper.tolist(), "material": "w"}]}
    clear = load(base)
    blocked = load({**base, "shapes": base["shapes"] + [{"type": "quad", "vertices": wall.tolist(), "material": "w"}]})
    for loaded, expected in [(clear, props.howell_parallel(1, 1, 1)), (blocked, 0.0)]:
        mesh = mesh_scene(loaded, 1.0)
        F = R.form_factor_matrix(mesh, loaded.scene, rays=16)
        assert F[0, 1] == pytest.approx(expected, abs=2e-3)


def test_convex_hull_walls_cast_no_shadow_rays():
    _, has = R.occluder_scene(load(furnace_box()).scene)
    assert not has
    shadow, has = R.occluder_scene(load(small_cornell()).scene)
    assert has and shadow.tri_v0.shape[0] == 12  # the block's 5 quads and the light


def test_point_light_power_on_the_floor():
    # all of a point light's power below the floor's solid angle lands on the floor: Σ A_i H_i = I·Ω
    data = small_cornell(point_light=True)
    data["shapes"] = data["shapes"][:6]  # an empty box
    data["lights"][0]["position"] = [0.5, 0.6, 0.5]
    loaded = load(data)
    mesh = mesh_scene(loaded, 0.1)
    floor = np.abs(mesh.centroid[:, 1]) < 1e-9
    x, w = R.quadrature(mesh.corners[floor], 2)
    irradiance = R.point_lights_irradiance(x, mesh.normal[floor], w, loaded.scene)
    power = np.sum(irradiance[:, 0] * mesh.area[floor])
    assert power == pytest.approx(solid_angle_of_centred_rectangle(1.0, 1.0, 0.6), rel=1e-3)


def test_point_light_is_shadowed_and_reflected_as_initial_radiosity():
    data = small_cornell(point_light=True)
    data["materials"]["light"] = {"albedo": 0.5}  # no area light: the point light alone
    loaded = load(data)
    mesh = mesh_scene(loaded, 0.1)
    floor = np.nonzero(np.abs(mesh.centroid[:, 1]) < 1e-9)[0]
    x, w = R.quadrature(mesh.corners[floor], 2)
    h = R.point_lights_irradiance(x, mesh.normal[floor], w, loaded.scene)[:, 0]
    c = mesh.corners[floor]
    under = np.all((c[:, :, 0] >= 0.2 - 1e-9) & (c[:, :, 0] <= 0.5 + 1e-9) & (c[:, :, 2] >= 0.4 - 1e-9)
                   & (c[:, :, 2] <= 0.7 + 1e-9), axis=1)
    assert under.sum() == 9 and np.all(h[under] == 0.0)  # in the block's shadow
    # in the open, straight below the light at height 0.9: I cos θ / d² over the patch
    below = np.argmin(np.linalg.norm(mesh.centroid[floor] - [0.55, 0.0, 0.35], axis=1))
    pts = x[below]
    d2 = np.sum((pts - [0.5, 0.9, 0.5]) ** 2, axis=1)
    assert h[below] == pytest.approx(np.sum(w[below] * 0.9 / d2 ** 1.5), rel=1e-5)
    system = R.build_system(loaded, mesh_scene(loaded, 0.34))
    np.testing.assert_allclose(system.emission, system.reflectance * system.light_irradiance, rtol=1e-12)


# --- progressive refinement without the matrix (reference/radiosity/shooting.py) ---------------------

def test_shooting_without_the_matrix_meets_the_enclosure_law():
    loaded = load(furnace_box(albedo=ALBEDO, emission=EMISSION))
    system = R.build_system(loaded, mesh_scene(loaded, 0.3), matrix=False)
    assert system.form_factors is None
    result = R.shoot_without_matrix(system, loaded.scene, tol=1e-7)
    props.check_enclosure(result.radiosity, np.pi * EMISSION, ALBEDO, rtol=2e-5)
    assert float(result.residual) <= 1e-7


def test_shooting_without_the_matrix_agrees_with_the_matrix(cornell):
    # the same form factors column by column, other shadow rays: patches agree to the rays' noise
    loaded, system = cornell
    exact = np.asarray(R.solve(system.form_factors, system.reflectance, system.emission, system.area,
                               "gauss-seidel", tol=1e-7).radiosity)
    free = R.build_system(loaded, system.mesh, matrix=False)
    np.testing.assert_array_equal(free.exposed, system.exposed)
    B = np.asarray(R.shoot_without_matrix(free, loaded.scene, tol=1e-6).radiosity)
    area = system.area[:, None]
    assert abs(np.sum(B * area) / np.sum(exact * area) - 1) < 0.01  # power
    lit = ~system.sources & (exact.sum(axis=1) > 0)  # not the light, nor the floor under the block
    rel = np.abs(B[lit] - exact[lit]).sum(axis=1) / exact[lit].sum(axis=1)
    assert np.median(rel) < 0.05
    assert np.all(B[exact.sum(axis=1) == 0] == 0)


def test_solve_scene_shoots_without_the_matrix_above_its_limit(monkeypatch):
    from gi_oracle.reference.radiosity import solution

    loaded = load(furnace_box(albedo=ALBEDO, emission=EMISSION))
    monkeypatch.setattr(solution, "MATRIX_MAX_PATCHES", 10)
    with pytest.raises(R.MatrixTooLarge, match="progressive"):
        R.solve_scene(loaded, 0.3, "gauss-seidel")
    s = R.solve_scene(loaded, 0.3, "progressive", tol=1e-7)
    assert s.system.form_factors is None and s.vertex_mode == "average"
    props.check_enclosure(s.radiosity, np.pi * EMISSION, ALBEDO, rtol=2e-5)


def test_the_floor_under_a_block_is_buried_and_the_rest_exposed():
    """exposed_fraction: the floor patches under the small Cornell box's block lie inside a closed
    object (share 0), every other patch is wholly exposed. (Boxes per triangle once left all 36
    exposed: the floor under a block lies in none of its faces' boxes.)"""
    from builders import load, small_cornell

    from gi_oracle.reference.meshing import mesh_scene
    from gi_oracle.reference.radiosity import exposed_fraction

    loaded = load(small_cornell())
    mesh = mesh_scene(loaded, 0.05)
    share = exposed_fraction(mesh, loaded.scene)
    c = mesh.corners.mean(axis=1)
    under = ((np.abs(mesh.normal[:, 1] - 1) < 1e-6) & (np.abs(c[:, 1]) < 1e-9) & (c[:, 0] > 0.2) & (c[:, 0] < 0.5)
             & (c[:, 2] > 0.4) & (c[:, 2] < 0.7))
    assert under.sum() == 36
    np.testing.assert_array_equal(share[under], 0.0)
    np.testing.assert_array_equal(share[~under], 1.0)
