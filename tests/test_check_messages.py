"""What `check` tells a student is true of their code (issue 33, item 8): a near miss of the sphere's
first root is shown with digits that differ and is never called the farther root; the one wrong
call is shown, not hidden among right ones; a count of violating examples is not read as a rate;
the closed-triangle hint names rounding beside strict bounds."""

import numpy as np

from builders import student_module as load
from gi_oracle.validators import check
from gi_oracle.validators.check import CallReport
from gi_oracle.validators.harness import fmt_apart


def law(result, function, name):
    return next(p for p in result.functions[function].properties if p.name == name)


def _nearly_right_sphere():
    """The correct first root, 10⁻⁵ relatively too far: wrong beyond the tolerance, but the near root."""
    correct = load("correct.py")

    def intersect_sphere(o, d, c, r):
        t = correct.intersect_sphere(o, d, c, r)
        return None if t is None else t * (1 + 1e-5)

    return {"intersect_sphere": intersect_sphere}


def test_a_near_miss_of_the_first_root_has_differing_digits_and_is_not_the_farther_root():
    result = check.check_implementation(_nearly_right_sphere(), ["intersect_sphere"], max_examples=30, seed=0)
    first = law(result, "intersect_sphere", "the smallest positive root")
    assert first.status == "failed", check.format_report(result)
    got, expected = first.message.split("t = ")[1].split(",")[0], first.message.split("first at t = ")[1].split(" ")[0]
    assert got != expected and "farther root" not in first.message, first.message


def test_the_farther_root_is_named_where_it_is_returned():
    result = check.check_implementation(load("bug_sphere_far_root.py"), ["intersect_sphere"], max_examples=30, seed=0)
    first = law(result, "intersect_sphere", "the smallest positive root")
    assert first.status == "failed" and "(t is the farther root)" in first.message, first.message


def test_fmt_apart_adds_digits_until_two_numbers_differ():
    assert fmt_apart(1.4736261, 1.4736262) == ("1.4736261", "1.4736262")
    assert fmt_apart(1.0, 2.0) == ("1", "2")
    assert fmt_apart(0.1, 0.1 + 2 ** -55)[0] != fmt_apart(0.1, 0.1 + 2 ** -55)[1]


def test_the_wrong_call_comes_first_and_one_more_call_is_shown_not_counted():
    right = [CallReport(f"reflect(d{k}, n)", {}, [1.0, 0.0, 0.0], None, [1.0, 0.0, 0.0]) for k in range(3)]
    wrong = CallReport("reflect(d3, n)", {}, [0.0, 1.0, 0.0], None, [1.0, 0.0, 0.0])
    failed = check.PropertyResult("reflect", "a law", "statement", False, examples=4, message="why",
                                  calls=right + [wrong])
    fn = check.FunctionResult("reflect", present=True, passed=False, properties=[failed], laws=1)
    lines = check.format_report(check.CheckResult("s.py", 0, 4, {"reflect": fn})).splitlines()
    calls = [line.strip() for line in lines if line.strip().startswith("reflect(")]
    assert calls[0].startswith("reflect(d3, n) returned") and len(calls) == 4, lines
    assert not any("more call" in line for line in lines)
    five = check.PropertyResult("reflect", "a law", "statement", False, examples=5, message="why",
                                calls=right + [right[0], wrong])
    fn = check.FunctionResult("reflect", present=True, passed=False, properties=[five], laws=1)
    lines = check.format_report(check.CheckResult("s.py", 0, 5, {"reflect": fn})).splitlines()
    assert [line.strip() for line in lines if line.strip().startswith("reflect(")][0].startswith("reflect(d3, n)")
    assert any("(… 2 more calls)" in line for line in lines)


def test_a_count_of_violations_is_not_read_as_a_rate():
    result = check.check_implementation(load("bug_triangle_leaky.py"), ["intersect_triangle"], max_examples=20, seed=0)
    closed = law(result, "intersect_triangle", "edges and vertices belong to the triangle")
    assert "so this is no failure rate" in closed.rate_text()
    assert "not u > 0" in closed.message and "normalises or divides first" in closed.message
    assert np.isfinite(closed.violations)


def _sphere32(o, d, c, r):
    """The ray-sphere quadratic computed in float32."""
    o, d, c = (np.float32(x) for x in (o, d, c))
    r = np.float32(r)
    oc = o - c
    a, b, q = np.dot(d, d), np.dot(oc, d), np.dot(oc, oc) - r * r
    disc = b * b - a * q
    if disc < 0:
        return None
    t = (-b - np.sqrt(disc)) / a
    if t <= 0:
        t = (-b + np.sqrt(disc)) / a
    return None if t <= 0 else float(t)


def test_a_float32_implementation_failing_float64_is_told_to_try_float32():
    """Issue 33: no hint to try --precision float32 when float32 code fails float64's tolerances."""
    f64 = check.check_implementation({"intersect_sphere": _sphere32}, ["intersect_sphere"], max_examples=60, seed=0)
    assert not f64.passed and "hint: every number the failed calls returned is a float32 value" in \
        check.format_report(f64)
    f32 = check.check_implementation({"intersect_sphere": _sphere32}, ["intersect_sphere"], max_examples=60, seed=0,
                                     precision="float32")
    assert f32.passed and "hint:" not in check.format_report(f32)  # the hint was true: float32 passes
    correct = load("correct.py")
    wrong = check.check_implementation({"reflect": lambda d, n: correct.reflect(d, n) * 1.1}, ["reflect"],
                                       max_examples=20, seed=0)
    assert not wrong.passed and "--precision float32" not in check.format_report(wrong)  # float64 answers: no hint
