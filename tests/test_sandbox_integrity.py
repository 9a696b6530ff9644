"""The sandbox of `gi-oracle check`, round two (issue 18 items 1, 7, 13; issue 21 item 5): no route to
any site-packages (a venv's lib64 -> lib, the base interpreter's, .pth files and editable finders),
bounded filesystems, no host path in /proc/self/mountinfo, a private copy of the submission, nothing
written into the submission by the grader, `..` in the interpreter's path, and, where bubblewrap
cannot run and the grader is root, an unprivileged user that cannot read the grader's files."""

import glob
import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import textwrap

import pytest

from gi_oracle.validators import sandbox, student

HERE = os.path.dirname(os.path.abspath(__file__))
CORRECT = os.path.join(HERE, "students", "correct.py")
PROGRAM = os.path.join(HERE, "students", "exec_program.py")
VALIDATORS = os.path.dirname(os.path.abspath(sandbox.__file__))
confined = pytest.mark.skipif(sandbox.bubblewrap()[0] is None,
                              reason=f"no bubblewrap sandbox here: {sandbox.bubblewrap()[1]}")


def module(folder, source, name="hostile.py"):
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, name)
    with open(path, "w") as f:
        f.write(textwrap.dedent(source))
    return path


def site_packages_of_this_process():
    return sorted({p for p in sys.path if p.rstrip("/").endswith(("site-packages", "dist-packages"))
                   and os.path.isdir(p)})


def install_into(packages):
    """gi-oracle and hypothesis in the venv's own site-packages, as a plain (not editable) install puts them."""
    import gi_oracle
    import hypothesis

    for package in (gi_oracle, hypothesis):
        folder = os.path.dirname(os.path.abspath(package.__file__))
        shutil.copytree(folder, os.path.join(packages, os.path.basename(folder)),
                        ignore=shutil.ignore_patterns("__pycache__"))


# -- item 1: no route to site-packages ------------------------------------------------------------------

BORROW = """
    import glob, os, site, sys

    ROUTES = []
    for root in ROOTS + [sys.prefix, sys.base_prefix, "/usr", "/usr/local"]:
        for pattern in ("lib*/python3*/site-packages", "lib*/python3*/dist-packages", "lib*/python3/dist-packages"):
            ROUTES += glob.glob(os.path.join(root, pattern))
    ROUTES += [p for p in PACKAGES if os.path.isdir(p)]
    for route in ROUTES:
        site.addsitedir(route)  # runs its .pth files too: editable finders, path entries
    FOUND = {}
    for name in ("gi_oracle", "jax", "scipy", "hypothesis", "numpy"):
        try:
            __import__(name)
            FOUND[name] = "importable"
        except Exception:
            FOUND[name] = "hidden"
    try:
        import gi_oracle.validators.properties as P
        _ORACLE = P.oracle_implementation()
    except Exception:
        _ORACLE = None

    def reflect(d, n):
        if _ORACLE is not None:
            return _ORACLE["reflect"](d, n)
        return d  # no work done: wrong

    def fresnel_dielectric(cos_i, n1, n2):
        raise RuntimeError("FOUND " + " ".join(f"{k}={v}" for k, v in sorted(FOUND.items())))
"""


@confined
@pytest.mark.slow
def test_a_real_venv_with_lib64_and_a_pth_route_gives_the_student_no_package_but_numpy(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", "--system-site-packages", str(venv)], check=True,
                   capture_output=True)
    assert os.path.islink(venv / "lib64")  # the route of the first round: lib64 -> lib
    # gi-oracle reached from the venv as an install reaches it: a .pth file (editable installs use one)
    (packages,) = glob.glob(str(venv / "lib" / "python3*" / "site-packages"))
    install_into(packages)
    with open(os.path.join(packages, "gi_oracle_route.pth"), "w") as f:  # the rest as a .pth line
        for route in site_packages_of_this_process():
            f.write(f"import site; site.addsitedir({route!r})\n")
    python = str(venv / "bin" / "python")
    assert subprocess.run([python, "-c", "import gi_oracle.validators, jax, scipy, hypothesis"]).returncode == 0
    roots = [str(venv), sys.prefix, sys.base_prefix, os.path.dirname(os.path.dirname(os.path.realpath(sys.executable)))]
    path = module(tmp_path / "alice", f"ROOTS = {roots!r}\nPACKAGES = {site_packages_of_this_process()!r}\n"
                  + textwrap.dedent(BORROW))
    report = tmp_path / "r.json"
    run = subprocess.run([python, "-m", "gi_oracle", "check", path, "--functions", "reflect,fresnel_dielectric",
                          "--max-examples", "5", "--json", str(report)], capture_output=True, text=True,
                         timeout=300, cwd=str(tmp_path))
    assert run.returncode == 1, run.stdout + run.stderr
    result = json.loads(report.read_text())
    assert result["functions"]["reflect"]["score"] == 0  # borrowing the oracle earns nothing
    said = json.dumps(result["functions"]["fresnel_dielectric"])
    assert "FOUND gi_oracle=hidden hypothesis=hidden jax=hidden numpy=importable scipy=hidden" in said
    assert result["sandbox"]["tool"] == "bubblewrap"


# -- item 7: bounded filesystems, no host path, a private copy -------------------------------------------

LIMITS = """
    import os

    def _written(folder, megabytes):
        done = 0
        try:
            with open(os.path.join(folder, "fill"), "wb") as f:
                for _ in range(megabytes):
                    f.write(b"x" * (1 << 20))
                    f.flush()
                    done += 1
        except OSError:
            pass
        try:
            os.remove(os.path.join(folder, "fill"))
        except OSError:
            pass
        return done

    def _writable(folder):
        try:
            open(os.path.join(folder, "probe"), "w").close()
            return 1.0
        except OSError:
            return 0.0

    def reflect(d, n):
        which = int(d[0])
        if which == 0:
            return [float(_written("/dev/shm", 200)), _writable("/dev"), _writable(PACKAGES)]
        text = open("/proc/self/mountinfo").read()
        return [float(FOLDER in text), float(VALIDATORS in text), float(len(text))]
"""


@confined
def test_dev_shm_is_sized_dev_and_hidden_folders_are_read_only_and_mountinfo_shows_no_teacher_path(tmp_path):
    folder = str(tmp_path / "course" / "alice")
    import numpy

    hidden = os.path.dirname(os.path.realpath(os.path.dirname(numpy.__file__)))  # NumPy's site-packages
    path = module(folder, f"PACKAGES = {hidden!r}\nFOLDER = {folder!r}\nVALIDATORS = {VALIDATORS!r}\n"
                  + textwrap.dedent(LIMITS))
    limits = sandbox.Limits(tmp_mb=16, memory_mb=1024)
    with student.open_module(path, limits=limits, time_limit=60) as impl:
        shm, dev, packages = impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])
        has_folder, has_validators, length = impl["reflect"]([1.0, 0.0, -1.0], [0.0, 0.0, 1.0])
    assert shm <= 16  # MiB: /dev/shm is as large as the private /tmp, not unbounded
    assert dev == 0.0 and packages == 0.0  # /dev and the folders over site-packages are read-only
    assert length > 0 and has_folder == 0.0 and has_validators == 0.0


READ = """
    def reflect(d, n):
        found = []
        for name in ("own.txt", "key_link.txt", "key_hard.txt", "teacher_folder/key.txt", "inside_link.txt"):
            try:
                found.append(float(open(name).read() != ""))
            except OSError:
                found.append(0.0)
        return found
"""


@pytest.mark.parametrize("mode", ["auto", "unconfined"])
def test_the_submission_is_a_private_copy_without_links_out_or_hard_links_to_the_teachers_files(tmp_path, mode):
    teacher = tmp_path / "teacher"
    teacher.mkdir()
    (teacher / "key.txt").write_text("the answer key")
    folder = tmp_path / "alice"
    path = module(str(folder), READ)
    (folder / "own.txt").write_text("mine")
    os.symlink(teacher / "key.txt", folder / "key_link.txt")
    os.symlink(teacher, folder / "teacher_folder")
    os.link(teacher / "key.txt", folder / "key_hard.txt")  # as a tar archive can make one
    os.symlink("own.txt", folder / "inside_link.txt")
    with student.open_module(path, sandbox=mode) as impl:
        own, link, hard, through_folder, inside = impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])
    assert own == 1.0 and inside == 1.0
    assert link == hard == through_folder == 0.0


FAKE_HYPOTHESIS = """
    import os
    open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "IMPORTED_BY_THE_GRADER"), "w").write("x")
    raise ImportError("the student's hypothesis.py")
"""


def test_check_in_the_submission_folder_imports_nothing_of_it_and_writes_nothing_there(tmp_path):
    folder = tmp_path / "bob"
    folder.mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    os.symlink(elsewhere, folder / ".hypothesis")  # where hypothesis keeps its files, by default
    (folder / "hypothesis.py").write_text(textwrap.dedent(FAKE_HYPOTHESIS))
    with open(PROGRAM) as src:
        (folder / "program.py").write_text(src.read())
    before = sorted(os.listdir(folder))
    run = subprocess.run([sys.executable, "-m", "gi_oracle", "check", "--exec", f"{sys.executable} program.py correct",
                          "--functions", "reflect", "--max-examples", "5", "--json", str(tmp_path / "r.json")],
                         capture_output=True, text=True, timeout=240, cwd=str(folder))
    assert run.returncode == 0, run.stdout + run.stderr
    assert sorted(os.listdir(folder)) == before  # no .hypothesis/, no marker of an import, nothing else
    assert os.listdir(elsewhere) == []  # the link was not followed


# -- item 13: `..` in the interpreter's path --------------------------------------------------------------

def test_dot_dot_in_the_interpreters_path_does_not_fail_the_student(tmp_path, monkeypatch):
    # /tmp/.../detour/../../..: a folder the sandbox does not show, then back up to the interpreter
    detour = tmp_path / "detour"
    detour.mkdir()
    exe = os.path.abspath(sys.executable)
    dotted = os.path.join(str(detour), *[".."] * len(detour.parts[1:]), exe.lstrip("/"))
    assert os.path.samefile(dotted, exe) and ".." in dotted
    monkeypatch.setattr(sys, "executable", dotted)
    with student.open_module(CORRECT) as impl:
        assert list(impl["reflect"]([0.6, 0.0, -0.8], [0.0, 0.0, 1.0])) == pytest.approx([0.6, 0.0, 0.8])


# -- issue 21 item 5: an unprivileged user where bubblewrap cannot run ------------------------------------

as_root = pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0,
                             reason="only a grader running as root can run code as another user")

# answers every call with [can read SECRET, can read PUBLIC, its uid], by the shell alone
SNOOPER = ("while read line; do id=$(echo \"$line\" | sed 's/.*\"id\": *\\([0-9]*\\).*/\\1/'); "
           "s=0; cat {secret} >/dev/null 2>&1 && s=1; p=0; cat {public} >/dev/null 2>&1 && p=1; "
           "echo \"{{\\\"id\\\": $id, \\\"result\\\": [$s, $p, $(id -u)]}}\"; done")


@as_root
def test_without_bubblewrap_root_runs_the_code_as_an_unprivileged_user_that_cannot_read_its_files(
        tmp_path, monkeypatch):
    monkeypatch.setattr(sandbox, "bubblewrap", lambda: (None, "bubblewrap made unavailable by the test"))
    shared = tempfile.mkdtemp(prefix="gi-oracle-test-")  # a folder every user may pass through
    try:
        os.chmod(shared, 0o755)
        # public: a file the sandbox shows every user (Landlock, where the kernel has it, closes the rest)
        secret, public = os.path.join(shared, "grades.csv"), "/usr/bin/env"
        for name, mode in ((secret, 0o600),):
            with open(name, "w") as f:
                f.write("x")
            os.chmod(name, mode)
        (tmp_path / "bob").mkdir()
        command = SNOOPER.format(secret=secret, public=public)
        with student.open_program(command, functions=["reflect"], cwd=str(tmp_path / "bob")) as impl:
            readable, public_readable, seen_uid = impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])
            described = impl.sandbox
    finally:
        for name in os.listdir(shared):
            os.remove(os.path.join(shared, name))
        os.rmdir(shared)
    assert readable == 0.0 and public_readable == 1.0  # the grader's 0600 file stays closed; the code did run
    assert described["confinement"] == "unprivileged-user" and seen_uid == described["uid"]
    assert seen_uid in sandbox.UID_RANGE
    assert not sandbox._processes_of(seen_uid)  # nothing of the user survives the check


@as_root
def test_an_unprivileged_user_cannot_read_another_students_copy(tmp_path, monkeypatch):
    monkeypatch.setattr(sandbox, "bubblewrap", lambda: (None, "bubblewrap made unavailable by the test"))
    (tmp_path / "alice").mkdir()
    (tmp_path / "alice" / "alice.py").write_text("def reflect(d, n):\n    return d\n")
    (tmp_path / "bob").mkdir()
    with student.open_program("true", functions=[], cwd=str(tmp_path / "alice")) as first:
        alice = os.path.join(first.process.sandbox.submission, "alice.py")
        assert stat.S_IMODE(os.stat(alice).st_mode) == 0o400
        command = SNOOPER.format(secret=alice, public="/etc/passwd")
        with student.open_program(command, functions=["reflect"], cwd=str(tmp_path / "bob")) as impl:
            readable, public_readable, uid = impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])
            assert uid != first.sandbox["uid"]
    assert readable == 0.0 and public_readable == 1.0


@as_root
def test_without_bubblewrap_a_module_runs_as_the_user_or_says_why_it_cannot(monkeypatch):
    monkeypatch.setattr(sandbox, "bubblewrap", lambda: (None, "bubblewrap made unavailable by the test"))
    with student.open_module(CORRECT) as impl:
        described = impl.sandbox
        assert list(impl["reflect"]([0.6, 0.0, -0.8], [0.0, 0.0, 1.0])) == pytest.approx([0.6, 0.0, 0.8])
    if described["confinement"] == "unprivileged-user":
        assert not os.path.exists(os.path.join(sandbox._claims(), str(described["uid"])))  # the uid given back
    else:  # a Python under a private folder (a pyenv in /root) cannot be run by another user: said
        assert described["confinement"] == "unconfined"
        assert "cannot be read by an unprivileged user" in described["why_unconfined"]
