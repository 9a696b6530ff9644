"""`gi-oracle check` round two (issue 18 items 4 and 12, issue 21 item 4): the assignment's functions are
required (a missing one, or one a program answers "not implemented" to, fails with 0 of its points,
and the total counts them), the whole check has a time limit, and `check --class` checks a class, one
student at a time costing only its own grade."""

import csv
import json
import os
import re
import shutil
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
STUDENTS = os.path.join(HERE, "students")
SIX = ("reflect", "refract", "intersect_sphere", "intersect_triangle", "shade_phong", "fresnel_dielectric")


def gi_oracle_check(*args, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", "gi_oracle", "check", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def without(source, *names):
    """`source` with the top-level functions `names` taken out."""
    kept, skipping = [], False
    for line in source.splitlines(keepends=True):
        match = re.match(r"def (\w+)\(", line)
        if match:
            skipping = match.group(1) in names
        elif line.strip() and not line[0].isspace():
            skipping = False
        if not skipping:
            kept.append(line)
    return "".join(kept)


# -- item 4: the assignment's functions are required ------------------------------------------------------

@pytest.mark.slow
def test_missing_functions_fail_with_their_points_counted(tmp_path):
    with open(os.path.join(STUDENTS, "correct.py")) as f:
        correct = f.read()
    reports = {}
    for name, source in (("full", correct), ("partial", without(correct, "refract", "fresnel_dielectric")),
                         ("only_reflect", without(correct, *SIX[1:]))):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "student.py").write_text(source)
        run = gi_oracle_check(str(folder / "student.py"), "--max-examples", "5", "--json", str(tmp_path / f"{name}.json"),
                              cwd=str(tmp_path))
        reports[name] = (run.returncode, json.loads((tmp_path / f"{name}.json").read_text()))
    code, full = reports["full"]
    assert code == 0 and full["summary"]["score"] == full["summary"]["max_score"]
    for name, missing in (("partial", ("refract", "fresnel_dielectric")), ("only_reflect", SIX[1:])):
        code, report = reports[name]
        assert code == 1 and report["passed"] is False
        assert report["summary"]["max_score"] == full["summary"]["max_score"]  # the total counts them
        lost = sum(full["functions"][f]["max_score"] for f in missing)
        assert report["summary"]["score"] == full["summary"]["max_score"] - lost
        for f in missing:
            assert report["functions"][f]["score"] == 0 and report["functions"][f]["passed"] is False
            assert report["functions"][f]["max_score"] == full["functions"][f]["max_score"] > 1


def test_a_program_that_answers_not_implemented_fails_those_functions(tmp_path):
    report = tmp_path / "r.json"
    (tmp_path / "program").mkdir()
    shutil.copy(os.path.join(STUDENTS, "exec_program.py"), tmp_path / "program")
    run = gi_oracle_check("--exec", f"{sys.executable} exec_program.py correct", "--max-examples", "5",
                          "--json", str(report), cwd=str(tmp_path / "program"))
    assert run.returncode == 1, run.stdout + run.stderr
    functions = json.loads(report.read_text())["functions"]
    assert functions["reflect"]["passed"] and functions["fresnel_dielectric"]["passed"]
    for name in ("refract", "intersect_sphere", "intersect_triangle", "shade_phong"):
        assert functions[name]["passed"] is False and functions[name]["score"] == 0
        assert "not offered" in " ".join(functions[name]["messages"])
    assert "intersect_mesh" not in functions  # for renderer authors: checked only where it is offered


# -- item 12: a time limit for the whole check ------------------------------------------------------------

SLOW = """
    import time
    import numpy as np

    def reflect(d, n):
        time.sleep(0.4)  # within the per-call limit, but a thousand calls are hours
        return d - 2.0 * np.dot(d, n) * n
"""


def test_the_whole_check_has_a_time_limit_and_what_it_cuts_off_scores_zero(tmp_path):
    (tmp_path / "slow.py").write_text(SLOW.replace("\n    ", "\n"))
    report = tmp_path / "r.json"
    run = gi_oracle_check(str(tmp_path / "slow.py"), "--functions", "reflect", "--time-limit", "4", "--json",
                          str(report), cwd=str(tmp_path), timeout=200)
    assert run.returncode == 1, run.stdout + run.stderr
    result = json.loads(report.read_text())
    assert any("time limit (4 s) was reached" in e for e in result["errors"])
    reflect = result["functions"]["reflect"]
    assert reflect["passed"] is False and reflect["score"] == 0
    assert "time limit" in json.dumps(reflect)


# -- issue 21 item 4: check --class -----------------------------------------------------------------------

@pytest.mark.slow
def test_check_class_gives_each_student_its_verdict(tmp_path):
    course = tmp_path / "course"
    course.mkdir()
    (course / "alice").mkdir()
    shutil.copy(os.path.join(STUDENTS, "correct.py"), course / "alice" / "raytracer.py")
    shutil.copy(os.path.join(STUDENTS, "bug_reflect_sign.py"), course / "bob.py")  # a mutant
    (course / "carol").mkdir()
    shutil.copy(os.path.join(STUDENTS, "bug_import_error.py"), course / "carol" / "student.py")
    shutil.copy(os.path.join(STUDENTS, "bug_hang_module.py"), course / "dave.py")
    shutil.copy(os.path.join(STUDENTS, "bug_import_error.py"), course / "a b.py")  # report names apart
    shutil.copy(os.path.join(STUDENTS, "bug_import_error.py"), course / "a_b.py")
    (course / "notes.txt").write_text("not a student")
    os.symlink(course / "alice" / "raytracer.py", course / "mallory.py")  # alice's work, handed in again
    out = tmp_path / "checks"
    run = subprocess.run([sys.executable, "-m", "gi_oracle", "check", "--class", str(course), "--out", str(out),
                          "--jobs", "2", "--max-examples", "5", "--timeout", "0.5", "--startup-timeout", "5",
                          "--time-limit", "60"], capture_output=True, text=True, timeout=600, cwd=str(tmp_path))
    assert run.returncode == 1, run.stdout + run.stderr
    with open(out / "summary.csv", newline="") as f:
        rows = {row["student"]: row for row in csv.DictReader(f)}
    assert rows["alice"]["passed"] == "True" and rows["alice"]["score"] == rows["alice"]["max_score"]
    assert rows["bob"]["passed"] == "False" and "reflect" in rows["bob"]["functions_failed"].split(";")
    assert rows["carol"]["passed"] == "False" and "SyntaxError" in rows["carol"]["error"]
    assert rows["carol"]["score"] == "0" and rows["carol"]["max_score"] == rows["alice"]["max_score"]
    assert rows["dave"]["passed"] == "False" and "reflect" in rows["dave"]["functions_failed"].split(";")
    dave = json.loads((out / "dave.json").read_text())
    assert "did not answer within 0.5 s" in json.dumps(dave["functions"]["reflect"])
    assert "skipped" in rows["notes.txt"]["error"] and rows["notes.txt"]["passed"] == ""
    assert "symbolic link" in rows["mallory"]["error"] and rows["mallory"]["score"] == "0"
    assert rows["a b"]["passed"] == rows["a_b"]["passed"] == "False"
    reports = sorted(p.name for p in out.glob("*.json") if not p.name.endswith(".gradescope.json"))
    assert len(reports) == 6 and {"a_b.json", "alice.json", "bob.json", "carol.json", "dave.json"} < set(reports)
    assert json.loads((out / "alice.gradescope.json").read_text())["score"] == int(rows["alice"]["score"])
    assert not [p for p in course.rglob("*") if p.name.startswith(".hypothesis")]
