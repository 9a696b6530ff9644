"""gi-oracle check's score and laws: stubs earn nothing, a law no example exercised is "not tested",
robustness laws are advice unless strict, float32 is judged with float32's tolerances, each failed
law gives its failure rate, intersect_mesh finds a leak at vertices, student text is escaped, and
the closed forms of the local model and of the Fresnel equations catch what the oracle would not."""

import importlib.util
import json
import math
import os

import numpy as np
import pytest

from gi_oracle.validators import check
from gi_oracle.validators import properties as P

STUDENTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "students")


def load(name):
    spec = importlib.util.spec_from_file_location(f"laws_{name[:-3]}", os.path.join(STUDENTS, name))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def law_result(result, function, name):
    return next(p for p in result.functions[function].properties if p.name == name)


# -- score by function --------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["stub_trivial.py", "stub_constant.py"])
def test_stubs_score_at_most_ten_percent(name):
    result = check.check_implementation(load(name), max_examples=10, seed=0, shrink_seconds=1.0)
    grades = check.gradescope(result)
    assert grades["max_score"] == 31  # 29 for the course's six, 2 for intersect_mesh
    assert grades["score"] <= 0.1 * grades["max_score"], [(t["name"], t["score"]) for t in grades["tests"]]
    assert not result.passed


def test_correct_module_earns_every_point():
    result = check.check_implementation(load("correct.py"), max_examples=20, seed=0)
    grades = check.gradescope(result)
    assert result.passed and grades["score"] == grades["max_score"] == 29
    assert all(t["score"] == t["max_score"] for t in grades["tests"])


def test_a_law_nothing_exercised_is_not_tested():
    result = check.check_implementation(load("stub_trivial.py"), ["intersect_sphere"], max_examples=20, seed=0)
    on_surface = law_result(result, "intersect_sphere", "the hit lies on the sphere")
    assert on_surface.status == "not tested" and not on_surface.passed
    assert on_surface.exercised == 0 and on_surface.examples == 20 and on_surface.needed == 2
    assert "NOT TESTED" in check.format_report(result)


def test_a_function_whose_laws_all_hold_but_are_untested_earns_nothing():
    def intersect_sphere(o, d, c, r):  # right wherever it answers, but answers only rays from inside
        delta = c - o
        b = float(np.dot(d, delta))
        disc = b * b - float(np.dot(delta, delta)) + r * r
        if np.dot(delta, delta) >= r * r or disc < 0:
            return None
        return b + math.sqrt(disc)

    result = check.check_implementation({"intersect_sphere": intersect_sphere}, max_examples=20, seed=0)
    sphere = result.functions["intersect_sphere"]
    assert not sphere.passed and sphere.score == 0
    assert law_result(result, "intersect_sphere", "rays from inside").passed


# -- tiers ---------------------------------------------------------------------------------------------------

def test_watertightness_of_one_triangle_is_advice_unless_strict():
    leaky = load("mesh_leaky.py")  # textbook Möller–Trumbore: exact bounds, leaks through vertices by rounding
    advice = check.check_implementation({"intersect_triangle": leaky.intersect_triangle}, max_examples=100, seed=0)
    triangle = advice.functions["intersect_triangle"]
    watertight = law_result(advice, "intersect_triangle", "no leaks through a closed mesh")
    assert watertight.tier == "robustness" and watertight.status == "failed" and not watertight.required
    assert triangle.passed and triangle.score == triangle.max_score == 7
    assert "advice" in check.format_report(advice) and "required with --strict" in check.format_report(advice)

    strict = check.check_implementation({"intersect_triangle": leaky.intersect_triangle}, max_examples=100, seed=0,
                                        strict=True)
    assert not strict.functions["intersect_triangle"].passed
    assert strict.functions["intersect_triangle"].max_score == 8 and strict.to_json()["strict"] is True


def test_strict_bounds_fail_the_required_closed_triangle_law():
    result = check.check_implementation(load("bug_triangle_leaky.py"), ["intersect_triangle"], max_examples=20, seed=0)
    closed = law_result(result, "intersect_triangle", "edges and vertices belong to the triangle")
    assert closed.required and closed.status == "failed" and "u ≥ 0, not u > 0" in closed.message
    assert closed.violations >= 1 and closed.rate_examples == 20


# -- intersect_mesh --------------------------------------------------------------------------------------------

def test_a_correct_mesh_path_passes():
    result = check.check_implementation(load("mesh_correct.py"), ["intersect_mesh"], max_examples=60, seed=0)
    mesh = result.functions["intersect_mesh"]
    assert mesh.passed, check.format_report(result)
    assert all(p.exercised >= 40 for p in mesh.properties)


def test_a_mesh_path_leaking_at_vertices_is_found_with_its_rate():
    result = check.check_implementation(load("mesh_leaky.py"), ["intersect_mesh"], max_examples=100, seed=0)
    assert not result.functions["intersect_mesh"].passed
    leak = law_result(result, "intersect_mesh", "no leaks through a closed mesh")
    assert leak.status == "failed" and "leaks through an edge or a vertex" in leak.message
    assert 1 <= leak.violations <= 20 and leak.rate_examples == 100  # rare: a few rays in a hundred
    assert f"{leak.violations} of 100 examples violate" in check.format_report(result)
    assert leak.counterexample["mesh"]["faces"]  # the mesh itself is in the JSON report


def test_mesh_path_that_returns_a_far_face_breaks_closest_hit():
    correct = load("mesh_correct.py")

    def farthest(o, d, vertices, faces):
        hits = []
        for k, face in enumerate(faces):
            hit = correct.intersect_mesh(o, d, vertices, faces[k:k + 1])
            if hit is not None:
                hits.append((hit[0], k, hit[2], hit[3]))
        return max(hits) if hits else None

    result = check.check_implementation({"intersect_mesh": farthest}, max_examples=40, seed=0)
    closest = law_result(result, "intersect_mesh", "the closest hit")
    assert closest.status == "failed" and "the closest hit is wanted" in closest.message


# -- float32 ---------------------------------------------------------------------------------------------------

def _in_float32(module):
    """The module's functions computing in float32, as a float32 renderer does."""
    def wrap(fn):
        def call(*args):
            args = [a.astype(np.float32) if isinstance(a, np.ndarray) else np.float32(a) for a in args]
            with np.errstate(all="ignore"):
                return fn(*args)
        return call
    return {name: wrap(getattr(module, name)) for name in ("refract", "intersect_sphere", "intersect_triangle")}


def test_a_float32_implementation_passes_in_float32_and_fails_in_float64():
    impl = _in_float32(load("correct.py"))
    as32 = check.check_implementation(impl, max_examples=60, seed=0, precision="float32")
    assert as32.passed, check.format_report(as32, only_failures=True)
    assert as32.to_json()["precision"] == "float32" and "float32" in check.format_header(as32)
    undecided = sum(p.undecidable for f in as32.functions.values() for p in f.properties)
    assert undecided > 0  # the cases float32 cannot decide are counted apart, not failed
    as64 = check.check_implementation(impl, ["intersect_sphere"], max_examples=30, seed=0)
    assert not as64.functions["intersect_sphere"].passed  # float64's 1e-7 is beyond float32's rounding


def test_float32_rounds_the_inputs_before_the_call():
    seen = []

    def reflect(d, n):
        seen.append(d)
        return d - 2.0 * np.dot(d, n) * n

    check.check_implementation({"reflect": reflect}, max_examples=10, seed=0, precision="float32")
    assert seen and all(np.array_equal(d, d.astype(np.float32).astype(np.float64)) for d in seen)
    with pytest.raises(ValueError, match="precision"):
        check.check_implementation({"reflect": reflect}, precision="float16")


# -- failure rates -----------------------------------------------------------------------------------------------

def test_every_law_reports_how_many_examples_violate():
    result = check.check_implementation(load("bug_reflect_sign.py"), max_examples=30, seed=0)
    equal = law_result(result, "reflect", "angle of incidence = angle of reflection")
    assert 15 <= equal.violations < equal.rate_examples == 30  # wrong everywhere but at grazing angles
    assert f"{equal.violations} of 30 examples violate" in check.format_report(result)
    held = law_result(result, "reflect", "coplanar with O and N")  # R − O = 2(O·N)N is still along N
    assert held.passed and held.violations == 0 and held.rate_examples == 30
    report = result.to_json()["functions"]["reflect"]["properties"]
    assert {p["name"]: p["violations"] for p in report}["angle of incidence = angle of reflection"] == equal.violations


# -- the closed forms judge alone --------------------------------------------------------------------------------

def test_local_model_closed_form_catches_a_wrong_exponent():
    def shade_phong(n, l, v, ka, kd, ks, ns, ambient, light):
        return P.local_model(n, l, v, ka, kd, ks, ns + 1.0, ambient, light)

    result = check.check_implementation({"shade_phong": shade_phong}, max_examples=30, seed=0)
    assert law_result(result, "shade_phong", "the lecture's local model").status == "failed"
    assert law_result(result, "shade_phong", "a light behind the surface adds nothing").passed


def test_fresnel_closed_form_matches_analytic_values_and_catches_schlick():
    r, rs, rp = P.fresnel_reflectance(math.cos(math.pi / 4), 1.0, 1.5)
    assert (r, rs, rp) == pytest.approx((0.050240, 0.092013, 0.0084665), abs=1e-6)  # data/analytic.md
    assert P.fresnel_reflectance(math.cos(math.radians(60)), 1.5, 1.0)[0] == 1.0  # total internal reflection

    def schlick(cos_i, n1, n2):
        r0 = ((n1 - n2) / (n1 + n2)) ** 2
        return r0 + (1 - r0) * (1 - cos_i) ** 5

    result = check.check_implementation({"fresnel_dielectric": schlick}, max_examples=40, seed=0)
    assert law_result(result, "fresnel_dielectric", "the Fresnel equations").status == "failed"


# -- reports show the sandbox and escape what students return ---------------------------------------------------

class _Impl(dict):
    sandbox = "unconfined: no user namespaces (test)"


def test_reports_show_the_sandbox_and_escape_student_text():
    def reflect(d, n):
        raise ValueError("\x1b[2J\x1b[HPASS " + "x" * 5000)

    impl = _Impl(reflect=reflect)
    result = check.check_implementation(impl, max_examples=5, seed=0)
    report = check.format_report(result)
    grades = json.dumps(check.gradescope(result))
    as_json = json.dumps(result.to_json())
    assert "sandbox: unconfined: no user namespaces (test)" in report
    assert result.to_json()["sandbox"] == impl.sandbox and check.gradescope(result)["extra_data"]["sandbox"]
    assert "\x1b" not in report and "\\x1b[2J" in report
    assert "\\u001b" not in grades and "\\\\x1b" in grades and "\\u001b" not in as_json
    assert max(len(line) for line in report.splitlines()) < 1500  # length-capped


def test_a_float32_mesh_path_passes_in_float32():
    module = load("mesh_correct.py")
    module.EDGE_EPS = 1e-6  # float32's rounding needs a wider margin than float64's 1e-9

    def intersect_mesh(o, d, vertices, faces):  # a float32 renderer's mesh path
        return module.intersect_mesh(o.astype(np.float32), d.astype(np.float32), vertices.astype(np.float32), faces)

    as32 = check.check_implementation({"intersect_mesh": intersect_mesh}, max_examples=60, seed=0,
                                      precision="float32")
    assert as32.passed, check.format_report(as32, only_failures=True)
    as64 = check.check_implementation({"intersect_mesh": intersect_mesh}, max_examples=60, seed=0,
                                      shrink_seconds=1.0)
    assert not as64.passed


# -- every wrong function fails on every seed (issue 31) ---------------------------------------------------

TRIANGLE_BUGS = [("bug_triangle_no_u_test.py", "just outside u = 0 (edge V0–V2)"),
                 ("bug_triangle_no_uv_sum_test.py", "just outside u + v = 1 (edge V1–V2)")]


@pytest.mark.parametrize("name, clause", TRIANGLE_BUGS, ids=[b[0][13:-3] for b in TRIANGLE_BUGS])
def test_a_triangle_test_missing_one_edge_fails_at_every_seed(name, clause):
    """The cover crosses each edge from outside, so a missing edge test fails whatever the seed."""
    module = load(name)
    for seed in range(10):
        result = check.check_implementation(module, ["intersect_triangle"], max_examples=20, seed=seed,
                                            shrink_seconds=0.0, rate=False)
        triangle = result.functions["intersect_triangle"]
        assert not triangle.passed and triangle.score == 0, seed
        inside = law_result(result, "intersect_triangle", "a hit lies on the triangle")
        assert inside.status == "failed" and "outside the triangle" in inside.message, seed
        missed = law_result(result, "intersect_triangle", "None exactly when the ray misses")
        assert missed.status == "failed" and "passes outside it" in missed.message, seed
        assert any(k.startswith(clause) for k, c in missed.cover.items() if c["violations"]), (seed, missed.cover)


def test_the_report_counts_the_examples_of_each_clause():
    result = check.check_implementation(load("correct.py"), ["intersect_triangle"], max_examples=10, seed=0)
    law = result.to_json()["functions"]["intersect_triangle"]["properties"][2]
    assert law["name"] == "None exactly when the ray misses" and law["status"] == "passed"
    clauses = law["clauses"]
    for edge in ("u = 0 (edge V0–V2)", "v = 0 (edge V0–V1)", "u + v = 1 (edge V1–V2)"):
        for where in ("just inside", "just outside"):
            for face in ("front", "back"):
                counts = clauses[f"{where} {edge}, {face}"]
                assert counts["examples"] == 4 * 3 and counts["exercised"] == 12 and counts["violations"] == 0
    for vertex in ("V0", "V1", "V2"):
        assert clauses[f"near vertex {vertex}, outside, back"]["exercised"] == 6
    assert clauses["triangle behind the ray (t < 0), front"]["examples"] == 9
    assert law["cover_examples"] == sum(c["examples"] for c in clauses.values()) == 298
    assert law["cover_violations"] == 0 and law["examples"] == 10  # the random examples, counted apart
    report = check.format_report(result)
    assert "cover: 298 examples in 42 clauses" in report
    assert "just outside u = 0 (edge V0–V2), front 12 (12 exercised)" in report

    as32 = check.check_implementation(load("correct.py"), ["intersect_triangle"], max_examples=10, seed=0,
                                      precision="float32")
    near = law_result(as32, "intersect_triangle", "None exactly when the ray misses").cover
    near_edge = near["just outside u = 0 (edge V0–V2), front"]
    assert as32.passed and near_edge["undecidable"] >= 1 and near_edge["violations"] == 0  # 1e-6 from the edge
    assert "undecidable" in check.format_report(as32)
