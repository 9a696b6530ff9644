"""A class folder as `grade --class` (and `check --class`) sees it: only each student's own regular
files, every skipped entry named with its reason, no student able to stop the class or take
another's report name (gi_oracle/cli/classroom.py)."""

import csv
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from gi_oracle.cli import classroom
from gi_oracle.cli.classroom import students
from gi_oracle.images import write_image

SUFFIXES = (".exr", ".png")


def nested(folder, depth, leaf="render.png"):
    """`depth` folders inside each other under `folder` (made by descriptor: the path is too long
    for one mkdir), with a file at the bottom."""
    folder.mkdir()
    fd = os.open(folder, os.O_RDONLY)
    for _ in range(depth):
        os.mkdir("d", dir_fd=fd)
        inner = os.open("d", os.O_RDONLY, dir_fd=fd)
        os.close(fd)
        fd = inner
    os.close(os.open(leaf, os.O_WRONLY | os.O_CREAT, dir_fd=fd))
    os.close(fd)


def unnest(folder):
    """Remove what `nested` made, a level at a time (shutil.rmtree recurses, and so fails on it)."""
    while (folder / "d" / "d").is_dir():
        os.rename(folder / "d" / "d", folder / "t")
        shutil.rmtree(folder / "d")
        os.rename(folder / "t", folder / "d")
    shutil.rmtree(folder)


@pytest.fixture
def hostile_class(tmp_path):
    """A class folder with every way round the rules the second round of hostile inputs found."""
    teacher = tmp_path / "teacher"
    teacher.mkdir()
    (teacher / "answer_key.exr").write_bytes(b"the key")
    c = tmp_path / "class"
    c.mkdir()
    (c / "alice").mkdir()
    (c / "alice" / "render.exr").write_bytes(b"alice's work")
    (c / "bob").mkdir()
    os.symlink("../alice/render.exr", c / "bob" / "render.exr")  # a link to a classmate's file
    (c / "carl").mkdir()
    os.link(teacher / "answer_key.exr", c / "carl" / "render.exr")  # a hard link to the key
    (c / "dora").mkdir()
    os.symlink(teacher / "answer_key.exr", c / "dora" / "render.exr")  # a link to the key
    os.symlink(teacher, c / "eve")  # a student folder that is the teacher's folder
    os.symlink("/", c / "root")
    (c / "ivan.zip").write_bytes(b"PK")
    (c / "notes.txt").write_text("grades so far")
    (c / ".hidden").write_text("")
    nested(c / "deep", 1500)
    (c / "heidi").mkdir()
    (c / "heidi" / "render.png").write_bytes(b"heidi's folder")
    (c / "heidi.exr").write_bytes(b"heidi's file")
    for name in ("a b", "a_b"):
        (c / name).mkdir()
        (c / name / "render.png").write_bytes(name.encode())
    (c / "kim").mkdir()
    (c / "kim" / "render.exr").write_bytes(b"kim's work")
    os.symlink("render.exr", c / "kim" / "copy.png")  # a link inside the folder: refused too
    os.symlink("loop.exr", c / "loop.exr")  # a link to itself
    yield c, teacher
    unnest(c / "deep")


def test_only_each_students_own_regular_files(hostile_class):
    c, teacher = hostile_class
    found, skipped = students(c, SUFFIXES, protect=[teacher / "answer_key.exr"])
    by = {s.student: s for s in found}
    reasons = {s.name: s.reason for s in skipped}
    assert by["alice"].path == (c / "alice" / "render.exr").resolve() and by["alice"].problem == ""
    assert by["kim"].path == (c / "kim" / "render.exr").resolve() and "symbolic link" in reasons["kim/copy.png"]
    for name in ("bob", "carl", "dora", "eve", "root", "loop"):  # nothing of theirs is graded
        assert by[name].path is None and by[name].files == () and by[name].problem, name
    assert "symbolic link to ../alice/render.exr" in by["bob"].problem
    assert "hard link" in by["carl"].problem and "the teacher's answer_key.exr" in by["carl"].problem
    assert "symbolic link" in reasons["dora/render.exr"]
    assert "symbolic link" in by["eve"].problem and "a folder" in by["eve"].problem
    assert "symbolic link to /" in by["root"].problem
    assert "a loop" in by["loop"].problem


def test_every_skipped_entry_is_named_with_its_reason(hostile_class):
    c, teacher = hostile_class
    found, skipped = students(c, SUFFIXES, protect=[teacher / "answer_key.exr"])
    reasons = {s.name: s.reason for s in skipped}
    assert "another kind (.zip)" in reasons["ivan.zip"] and "another kind (.txt)" in reasons["notes.txt"]
    assert "hidden" in reasons[".hidden"]
    deep = [r for n, r in reasons.items() if n.startswith("deep/")]
    assert len(deep) == 1 and f"more than {classroom.MAX_DEPTH} deep" in deep[0]
    assert next(s for s in found if s.student == "deep").problem.startswith("no file in the folder")
    assert all(len(n) <= classroom.MAX_NAME_SHOWN + 1 for n in reasons)


def test_report_names_never_collide(hostile_class):
    c, _ = hostile_class
    found, _ = students(c, SUFFIXES)
    names = [s.student for s in found]
    stems = [s.stem for s in found]
    assert len(set(names)) == len(names) and len({s.casefold() for s in stems}) == len(stems)
    by = {s.student: s for s in found}
    assert {"heidi", "heidi.exr", "a b", "a_b"} <= set(by)
    assert by["a_b"].stem == "a_b" and by["a b"].stem.startswith("a_b-") and by["heidi.exr"].stem == "heidi.exr"
    assert by["heidi"].path.name == "render.png" and by["heidi.exr"].path.name == "heidi.exr"


def test_a_name_chosen_to_collide_with_a_hashed_one_gets_its_own(tmp_path):
    taken = classroom.report_stem("a b")
    for name in ("a b", taken, "A_B", "a_b"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "r.png").write_bytes(b"x")
    found, _ = students(tmp_path, SUFFIXES)
    assert len({s.stem.casefold() for s in found}) == 4


def test_a_folder_that_cannot_be_listed_costs_only_its_student(tmp_path, monkeypatch):
    """Root reads any folder, so the PermissionError is planted: the walk names it and goes on."""
    for name in ("alice", "zed"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "r.exr").write_bytes(b"x")
    real_scandir = os.scandir

    def scandir(path):
        if Path(path).name == "alice":
            raise PermissionError(13, "Permission denied")
        return real_scandir(path)

    monkeypatch.setattr(classroom.os, "scandir", scandir)
    found, skipped = students(tmp_path, SUFFIXES)
    by = {s.student: s for s in found}
    assert by["zed"].path is not None and by["alice"].path is None
    assert "cannot be listed (Permission denied)" in by["alice"].problem


def test_grade_class_survives_the_hostile_folder(hostile_class, tmp_path):
    """The whole class graded (exit 1, no traceback): one summary row per student and per skipped
    entry, each with its reason; none of the links graded as its student's work."""
    import argparse

    from gi_oracle.cli import errors, grade as cmd_grade

    c, teacher = hostile_class
    truth = np.full((6, 8, 3), 0.5, np.float32)
    truth[:, :4] = 0.1  # information enough to be a reference
    write_image(teacher / "ref.exr", truth)
    write_image(c / "alice" / "render.exr", truth)
    write_image(teacher / "answer_key.exr", truth)  # replaces the key's content, carl's link follows it
    os.unlink(c / "carl" / "render.exr")
    os.link(teacher / "answer_key.exr", c / "carl" / "render.exr")
    out = tmp_path / "grades"
    parser = argparse.ArgumentParser()
    cmd_grade.add_arguments(parser)
    args = parser.parse_args(["--class", str(c), "--reference", str(teacher / "ref.exr"), "--out", str(out),
                              "--jobs", "1", "--no-metrics"])
    try:
        code = cmd_grade.run(args)
    except Exception as e:
        code = errors.exit_code(e)
        assert code is not None, e
    assert code == 1
    rows = {r["student"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    assert rows["alice"]["passed"] == "True"
    for name in ("bob", "carl", "dora", "eve", "root", "deep"):
        assert rows[name]["passed"] == "False" and float(rows[name]["score"]) == 0 and rows[name]["error"], name
    for name in ("ivan.zip", "notes.txt", ".hidden", "kim/copy.png"):
        assert rows[name]["error"].startswith("skipped: "), name
    assert json.loads((out / "alice.json").read_text())["score"] == 100
    carl = json.loads((out / "carl.json").read_text())  # every student gets a report, the reason in it
    assert carl["score"] == 0 and carl["diagnoses"] == ["unreadable"] and "hard link" in carl["checks"][0]["output"]
