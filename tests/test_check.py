"""gi-oracle check: planted bugs are caught, a correct submission passes, misbehaving programs fail
their check while the rest goes on, and the command line keeps its exit codes (docs/command_line.md §Exit codes, docs/student_functions.md §Isolation)."""

import importlib.util
import json
import os
import subprocess
import sys

import pytest

from gi_oracle.validators import check, student

STUDENTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "students")
PROGRAM = os.path.join(STUDENTS, "exec_program.py")


def students(name):
    return os.path.join(STUDENTS, name)


def load(name):
    """A fixture module imported in this process (the planted bugs are plain Python, not hostile)."""
    spec = importlib.util.spec_from_file_location(f"student_{name[:-3]}", students(name))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def failed_properties(result, function):
    return {p.name: p for p in result.functions[function].properties if not p.passed}


# -- planted bugs ------------------------------------------------------------------------------------------

PLANTED = [
    ("bug_reflect_sign.py", "reflect", "angle of incidence = angle of reflection"),
    ("bug_refract_misprint.py", "refract", "Snell's law"),
    ("bug_refract_never_none.py", "refract", "None exactly under total internal reflection"),
    ("bug_sphere_far_root.py", "intersect_sphere", "the smallest positive root"),
    ("bug_sphere_no_inside.py", "intersect_sphere", "rays from inside"),
    ("bug_triangle_swapped_uv.py", "intersect_triangle", "barycentrics give the hit point"),
    ("bug_triangle_leaky.py", "intersect_triangle", "no leaks through a closed mesh"),
    # a hit behind the origin breaks any of these, whichever hypothesis meets first
    ("bug_triangle_negative_t.py", "intersect_triangle",
     ("a hit lies on the triangle", "None exactly when the ray misses", "spawned rays do not re-hit their own surface")),
    ("bug_triangle_culls_back.py", "intersect_triangle", "back faces are hit too"),
    ("bug_phong_mirror.py", "shade_phong", "the lecture's local model"),
    ("bug_phong_no_max.py", "shade_phong", "a light behind the surface adds nothing"),
    ("bug_fresnel_rs_only.py", "fresnel_dielectric", "45° from air into glass"),
    ("bug_reflect_raises.py", "reflect", "unit length"),
]


@pytest.mark.parametrize("name, function, law", PLANTED, ids=[p[0][4:-3] for p in PLANTED])
def test_planted_bug_is_caught(name, function, law):
    result = check.check_implementation(load(name), max_examples=20, seed=0)
    assert not result.passed
    fr = result.functions[function]
    assert fr.present and fr.passed is False
    failed = failed_properties(result, function)
    laws = law if isinstance(law, tuple) else (law,)
    caught = [name_ for name_ in laws if name_ in failed]
    assert caught, f"{name}: only {sorted(failed)} failed"
    prop = failed[caught[0]]
    assert prop.counterexample and prop.calls and prop.message
    assert prop.calls[0].call.startswith(function + "(")
    # every other function of the contract is absent, not failed
    assert all(f.passed is None for f in result.functions.values() if f.name != function)


def test_messages_name_the_law_and_the_numbers():
    result = check.check_implementation(load("bug_fresnel_rs_only.py"), max_examples=5, seed=0)
    prop = failed_properties(result, "fresnel_dielectric")["45° from air into glass"]
    assert "Rs alone" in prop.message and "0.0920" in prop.message
    result = check.check_implementation(load("bug_triangle_swapped_uv.py"), ["intersect_triangle"],
                                        max_examples=20, seed=0)
    assert "swapped" in failed_properties(result, "intersect_triangle")["barycentrics give the hit point"].message
    result = check.check_implementation(load("bug_reflect_raises.py"), max_examples=20, seed=0)
    assert "ValueError: normal incidence is not handled yet" in \
        failed_properties(result, "reflect")["unit length"].message


def test_correct_module_passes_in_its_worker_process():
    with student.open_module(students("correct.py")) as impl:
        assert list(impl) == list(check.FUNCTIONS)
        result = check.check_implementation(impl, max_examples=10, seed=0)
    assert result.passed, check.format_report(result, only_failures=True)
    assert result.summary()["functions_passed"] == 6


def test_same_seed_same_counterexample():
    first = check.check_implementation(load("bug_sphere_far_root.py"), max_examples=15, seed=3).to_json()
    again = check.check_implementation(load("bug_sphere_far_root.py"), max_examples=15, seed=3).to_json()
    assert first["functions"] == again["functions"]


def test_functions_asked_for_but_absent_fail():
    result = check.check_implementation(load("bug_reflect_sign.py"), ["refract"], max_examples=5)
    assert not result.passed and result.functions["refract"].messages == ["not defined"]
    with pytest.raises(ValueError, match="unknown function"):
        check.check_implementation(load("bug_reflect_sign.py"), ["reflekt"])


# -- untrusted processes -----------------------------------------------------------------------------------

FAULTS = [
    ("hang", "did not answer within"),
    ("crash", "RuntimeError: boom"),
    ("segfault", "SIGSEGV"),
    ("garbage", "not a JSON answer: 'the answer is 42'"),
    ("nan", "NaN"),
    ("shape", "shape (2,)"),
    ("memory", "ran out of memory"),
]


@pytest.mark.parametrize("mode, message", FAULTS, ids=[f[0] for f in FAULTS])
def test_misbehaving_program_fails_its_function_and_the_check_goes_on(mode, message):
    command = f"{sys.executable} {PROGRAM} {mode}"
    with student.open_program(command, functions=["reflect", "fresnel_dielectric"], time_limit=1.0,
                              startup_s=1.0, cwd=STUDENTS) as impl:
        result = check.check_implementation(impl, ["reflect", "fresnel_dielectric"], max_examples=8, seed=0,
                                            max_process_failures=2)
    reflect = result.functions["reflect"]
    assert reflect.passed is False
    texts = [p.message or "" for p in reflect.properties] + [p.skipped or "" for p in reflect.properties]
    assert any(message in t for t in texts), texts
    assert result.functions["fresnel_dielectric"].passed, check.format_report(result, only_failures=True)


def test_probing_finds_what_a_program_defines():
    with student.open_program(f"{sys.executable} {PROGRAM} correct", cwd=STUDENTS) as impl:
        assert list(impl) == ["reflect", "fresnel_dielectric"]
        assert impl.probe_failures == {}
        assert "unknown function refract" in impl.absent_reasons["refract"]


def test_hanging_module_is_killed_restarted_and_shrunk():
    with student.open_module(students("bug_hang_module.py"), time_limit=0.5, startup_s=5.0) as impl:
        result = check.check_implementation(impl, ["reflect"], max_examples=30, seed=0, max_process_failures=2)
        assert impl.process.starts >= 2  # killed after the hang, started afresh
        assert impl["fresnel_dielectric"](1.0, 1.0, 1.5) == pytest.approx(0.04)  # the worker answers again
    failed = [p for p in result.functions["reflect"].properties if not p.passed]
    assert failed and "did not answer within 0.5 s" in failed[0].message
    assert failed[0].counterexample["d"][2] > 0  # the loop runs while d·z > 0


def test_module_that_does_not_import():
    with pytest.raises(student.StudentImportError, match=r"SyntaxError.*line 4"):
        student.open_module(students("bug_import_error.py"))


# -- the command line ---------------------------------------------------------------------------------------

def gi_oracle(*args, timeout=240):
    return subprocess.run([sys.executable, "-m", "gi_oracle", "check", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=STUDENTS)


def test_cli_correct_module_exits_0_and_writes_reports(tmp_path):
    report, grades = tmp_path / "r.json", tmp_path / "results.json"
    run = gi_oracle("correct.py", "--functions", "reflect,intersect_sphere", "--max-examples", "10",
                    "--json", str(report), "--gradescope", str(grades))
    assert run.returncode == 0, run.stdout + run.stderr
    assert "reflect                PASS" in run.stdout and "PASS: 2 of 2 functions pass" in run.stdout
    r = json.loads(report.read_text())
    assert r["format"] == "gi-oracle-check" and r["passed"] is True and r["seed"] == 0
    assert list(r["functions"]) == ["reflect", "intersect_sphere"] and r["functions"]["reflect"]["passed"] is True
    assert all(p["passed"] for p in r["functions"]["intersect_sphere"]["properties"])
    g = json.loads(grades.read_text())
    assert g["score"] == g["max_score"] == 4 + 5
    assert [t["name"] for t in g["tests"]] == ["reflect", "intersect_sphere"]
    assert all(t["status"] == "passed" and t["visibility"] == "visible" and t["output"] for t in g["tests"])


def test_cli_planted_bug_exits_1_with_counterexample(tmp_path):
    grades = tmp_path / "results.json"
    run = gi_oracle("bug_refract_misprint.py", "--max-examples", "10", "--gradescope", str(grades))
    assert run.returncode == 1, run.stderr
    assert "refract                FAIL" in run.stdout
    assert "counterexample: d = [" in run.stdout and "the oracle gives" in run.stdout and "why: " in run.stdout
    assert "Traceback" not in run.stdout + run.stderr
    g = json.loads(grades.read_text())
    assert g["tests"][0]["status"] == "failed" and g["score"] < g["max_score"]


def test_cli_misbehaving_program_exits_1_without_traceback(tmp_path):
    report = tmp_path / "r.json"
    run = gi_oracle("--exec", f"{sys.executable} {PROGRAM} all", "--max-examples", "3", "--timeout", "1",
                    "--startup-timeout", "1", "--json", str(report))
    assert run.returncode == 1, run.stdout + run.stderr
    assert "Traceback" not in run.stdout + run.stderr
    functions = json.loads(report.read_text())["functions"]
    assert all(f["present"] and f["passed"] is False for f in functions.values())

    def said(name):
        f = functions[name]
        return " ".join(f["messages"] + [p["message"] or "" for p in f["properties"]])

    assert "did not answer within" in said("reflect")
    assert "crashed" in said("refract") and "boom" in said("refract")
    assert "not a JSON answer" in said("intersect_sphere")
    assert "ran out of memory" in said("intersect_triangle")
    assert "shape (2,)" in said("shade_phong")
    assert "NaN" in said("fresnel_dielectric")


@pytest.mark.parametrize("args, message", [
    (["no_such_student.py"], "no such file"),
    (["correct.py", "--functions", "reflect,reflekt"], "unknown function reflekt"),
    ([], "exactly one"),
    (["--exec", "no-such-program-gi-oracle"], "could not run"),
    (["correct.py", "--json", "/no/such/folder/r.json"], "does not exist"),
], ids=["missing-file", "bad-function", "no-input", "bad-command", "bad-output"])
def test_cli_unusable_input_exits_2(args, message):
    run = gi_oracle(*args)
    assert run.returncode == 2, run.stdout + run.stderr
    assert message in run.stderr and "Traceback" not in run.stderr


def test_cli_module_that_does_not_import_exits_1(tmp_path):
    grades = tmp_path / "results.json"
    run = gi_oracle("bug_import_error.py", "--gradescope", str(grades))
    assert run.returncode == 1
    assert "could not be imported: SyntaxError" in run.stdout
    g = json.loads(grades.read_text())
    assert g["score"] == 0 and g["tests"][0]["status"] == "failed"


@pytest.mark.parametrize("how", ["module", "exec"])
def test_intersect_mesh_through_the_sandbox(tmp_path, how, monkeypatch):
    """intersect_mesh crosses the worker and the JSON-lines protocol: (V, 3) vertices, (F, 3) faces,
    (t, face, u, v) back; the correct mesh path passes and the one leaking at vertices fails."""
    from gi_oracle.cli import main

    monkeypatch.chdir(STUDENTS)  # an --exec program's submission is the current folder: the students'

    codes = {}
    for kind in ("correct", "leaky"):
        report = tmp_path / f"{kind}.json"
        if how == "module":
            argv = [os.path.join(STUDENTS, f"mesh_{kind}.py")]
        else:
            argv = ["--exec", f"{sys.executable} {os.path.join(STUDENTS, 'exec_mesh.py')} {kind}"]
        codes[kind] = main(["check", *argv, "--functions", "intersect_mesh", "--max-examples", "100",
                            "--json", str(report)])
        doc = json.loads(report.read_text())
        fn = doc["functions"]["intersect_mesh"]
        assert fn["passed"] is (kind == "correct"), fn
    assert codes == {"correct": 0, "leaky": 1}
