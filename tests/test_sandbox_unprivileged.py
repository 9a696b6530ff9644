"""Issue 31 items 1, 3, 4, 5: the unprivileged-user sandbox (a grader running as root where bubblewrap cannot
start: Gradescope, PrairieLearn) keeps bubblewrap's promises by Landlock and seccomp where the kernel lets it,
and says which it cannot keep (describe()["promises"]); GI_ORACLE_SANDBOX_REQUIRE refuses those.
Issue 36: a sandbox that gives the student's code no NumPy is the grader's error (exit 2), not the student's.

Each attack is run as a hostile student module would (tests/attacks/hostile.py, run by
tests/attacks/run_attacks.py); a Docker container with its default seccomp profile (no user namespaces,
perhaps no Landlock) is played by tests/attacks/docker_like.py."""

import json
import os
import subprocess
import sys
import tempfile

import pytest

from gi_oracle.validators import sandbox, student

HERE = os.path.dirname(os.path.abspath(__file__))
ATTACKS = os.path.join(HERE, "attacks")
sys.path.insert(0, ATTACKS)
import run_attacks  # noqa: E402

as_root = pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0 or not sys.platform.startswith("linux"),
                             reason="only a grader running as root on Linux runs code as another user")
CORRECT = os.path.join(HERE, "students", "correct.py")


def docker_like(*command, no_landlock=False, env=None, timeout=300):
    flags = ["--no-landlock"] if no_landlock else []
    return subprocess.run([sys.executable, os.path.join(ATTACKS, "docker_like.py"), *flags, "--", *command],
                          capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})})


def kept_as_said(rows):
    """Every breach is of a promise the report says is not held."""
    return [name for name, r in rows.items() if r["breached"] and r["reported_held"] is not False]


@as_root
def test_every_attack_of_round_three_is_held_or_reported_in_the_unprivileged_user_mode():
    rows, described = run_attacks.run("unprivileged-user")
    assert described["confinement"] == "unprivileged-user"
    assert kept_as_said(rows) == []
    # item 3: no TCP to 127.0.0.1, no other socket, no io_uring or x32 way round the filter
    for name in ("tcp_localhost", "other_sockets", "io_uring", "x32_socket"):
        assert not rows[name]["breached"] and rows[name]["reported_held"] is True
    assert not rows["leave_files"]["breached"]  # item 5: Landlock refuses, or the sweep removes
    if sandbox.kernel_confinement()["landlock"]:  # this kernel: Landlock closes the rest (items 1 and 4)
        assert [name for name, r in rows.items() if r["breached"]] == []
        assert described["held"] == list(sandbox.PROMISES)


@as_root
@pytest.mark.slow
def test_a_docker_container_without_user_namespaces_falls_back_and_says_what_holds(tmp_path):
    for no_landlock in (False, True):
        out = tmp_path / f"table-{no_landlock}.json"
        run = docker_like(sys.executable, os.path.join(ATTACKS, "run_attacks.py"), "--modes", "auto",
                          "--json", str(out), no_landlock=no_landlock)
        assert run.returncode == 0, run.stdout + run.stderr
        table = json.loads(out.read_text())["auto"]
        assert table["sandbox"]["confinement"] == "unprivileged-user"  # bubblewrap could not start: the fallback
        assert kept_as_said(table["rows"]) == []
        assert table["sandbox"]["promises"]["network"]["held"] is True  # seccomp() is allowed in Docker
        assert table["sandbox"]["promises"]["leftovers"]["held"] is True
        assert not table["rows"]["leave_files"]["breached"] and not table["rows"]["tcp_localhost"]["breached"]
        assert table["sandbox"]["promises"]["files"]["held"] is (not no_landlock)


@as_root
def test_a_required_promise_the_sandbox_cannot_keep_refuses_the_check_with_exit_2(tmp_path):
    (tmp_path / "alice").mkdir()
    module = tmp_path / "alice" / "student.py"
    module.write_text(open(CORRECT).read())
    env = {"GI_ORACLE_SANDBOX": "unprivileged-user", "GI_ORACLE_SANDBOX_REQUIRE": "network,files"}
    run = docker_like(sys.executable, "-m", "gi_oracle", "check", str(module), "--functions", "reflect",
                      "--max-examples", "3", no_landlock=True, env=env)
    assert run.returncode == 2, run.stdout + run.stderr
    assert "GI_ORACLE_SANDBOX_REQUIRE asks for files, which the unprivileged-user sandbox" in run.stderr
    assert "Landlock" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1  # one line, no traceback
    env["GI_ORACLE_SANDBOX_REQUIRE"] = "nonsense"
    run = docker_like(sys.executable, "-m", "gi_oracle", "check", str(module), "--max-examples", "3", env=env)
    assert run.returncode == 2 and "choose all or network" in run.stderr


@as_root
@pytest.mark.slow
def test_a_module_that_reexports_the_graders_oracle_scores_nothing(tmp_path):
    """Item 1: 20 lines that import gi_oracle.validators.oracle from where the grader installed it."""
    (tmp_path / "alice").mkdir()
    module = tmp_path / "alice" / "student.py"
    module.write_text(f"import sys\nsys.path.extend({sandbox.grader_packages()!r})\n"
                      "from gi_oracle.validators.oracle import oracle_implementation\n"
                      "globals().update(oracle_implementation())\n")
    report = tmp_path / "r.json"
    run = subprocess.run([sys.executable, "-m", "gi_oracle", "check", str(module), "--functions",
                          "reflect,fresnel_dielectric", "--max-examples", "5", "--json", str(report)],
                         capture_output=True, text=True, timeout=300, cwd=str(tmp_path),
                         env={**os.environ, "GI_ORACLE_SANDBOX": "unprivileged-user"})
    assert run.returncode == 1, run.stdout + run.stderr
    result = json.loads(report.read_text())
    assert result["summary"]["score"] == 0 and result["sandbox"]["confinement"] == "unprivileged-user"
    assert "ModuleNotFoundError" in json.dumps(result) or "PermissionError" in json.dumps(result)


@as_root
def test_a_class_runner_names_no_students_original_on_a_command_line(tmp_path, monkeypatch):
    """Item 4: `check --class` ran `gi-oracle check …/cls/bob/bob.py`, which /proc/*/cmdline shows every user."""
    from gi_oracle.cli import check as check_cli
    from gi_oracle.cli import classroom

    cls = tmp_path / "cls"
    (cls / "bob").mkdir(parents=True)
    (cls / "bob" / "bob.py").write_text("def reflect(d, n):\n    return d\n")
    seen = []
    monkeypatch.setattr(subprocess, "run", lambda command, **kw: (seen.append((command, kw.get("env"))),
                                                                 subprocess.CompletedProcess(command, 2, "", ""))[1])
    (submission,), _ = classroom.students(str(cls), (".py",), exclude=[], kind="Python module")
    import argparse

    parser = argparse.ArgumentParser()
    check_cli.add_arguments(parser)
    args = parser.parse_args(["--class", str(cls)])
    staging = tempfile.mkdtemp(prefix="gi-oracle-class-")
    check_cli._check_student(args, submission, str(tmp_path / "out" / "bob"), os.path.join(staging, "bob"))
    ((command, env),) = seen
    assert not any(str(cls) in part for part in command)
    assert env["GI_ORACLE_CLASS_FOLDER"] == str(cls)


# -- issue 36: the grader's own setup errors are the grader's -----------------------------------------------

@as_root
def test_an_unprivileged_user_given_no_numpy_is_the_graders_error_with_exit_2(tmp_path):
    import pathlib
    import shutil

    shared = pathlib.Path(tempfile.mkdtemp(prefix="gi-oracle-test-"))  # every user passes through it
    try:
        os.chmod(shared, 0o755)
        _no_numpy(shared)
    finally:
        shutil.rmtree(shared)


def _no_numpy(tmp_path):
    (tmp_path / "alice").mkdir()
    module = tmp_path / "alice" / "student.py"
    module.write_text(open(CORRECT).read())
    (tmp_path / "broken" / "numpy").mkdir(parents=True)  # a kit's NumPy for students, broken by its install
    (tmp_path / "broken" / "numpy" / "__init__.py").write_text("raise ImportError('a NumPy built for another Python')\n")
    for folder in ("broken", "broken/numpy"):
        os.chmod(tmp_path / folder, 0o755)
    os.chmod(tmp_path / "broken" / "numpy" / "__init__.py", 0o644)
    env = {**os.environ, "GI_ORACLE_SANDBOX": "unprivileged-user", "GI_ORACLE_STUDENT_NUMPY": str(tmp_path / "broken")}
    run = subprocess.run([sys.executable, "-m", "gi_oracle", "check", str(module), "--functions", "reflect",
                          "--max-examples", "3", "--json", str(tmp_path / "r.json")], capture_output=True, text=True,
                         timeout=300, env=env, cwd=str(tmp_path))
    assert run.returncode == 2, run.stdout + run.stderr
    assert "no NumPy" in run.stderr and "not the student's module" in run.stderr and "another Python" in run.stderr
    assert not (tmp_path / "r.json").exists()  # no report that blames the student


@pytest.mark.skipif(sandbox.bubblewrap()[0] is None, reason="bubblewrap cannot make namespaces here")
def test_a_bubblewrap_sandbox_that_shows_no_numpy_is_the_graders_error(monkeypatch):
    monkeypatch.setattr(sandbox, "_numpy_folders", lambda: [])
    with pytest.raises(sandbox.SandboxSetupError, match="no NumPy"):
        student.open_module(CORRECT, sandbox="bubblewrap")


@as_root
def test_without_landlock_the_kits_layout_is_what_closes_the_packages(tmp_path, monkeypatch):
    """Where the kernel (or the container's profile) has no Landlock, the promise of no package rests on the
    kit's layout (setup.sh: the grader's venv 0700, a NumPy of the student's own): said either way."""
    monkeypatch.setattr(sandbox, "bubblewrap", lambda: (None, "no user namespaces (the test)"))
    monkeypatch.setattr(sandbox, "kernel_confinement",
                        lambda: {"landlock": 0, "seccomp": True, "why": {"files": "the kernel offers no Landlock"}})
    private = tmp_path / "gi-oracle-venv"
    private.mkdir(mode=0o700)
    for packages, held in (([str(private)], True), (["/usr"], False)):
        monkeypatch.setattr(sandbox, "grader_packages", lambda packages=packages: packages)
        (tmp_path / "bob").mkdir(exist_ok=True)
        with student.open_program("true", functions=[], cwd=str(tmp_path / "bob"),
                                  sandbox="unprivileged-user") as impl:
            promises = impl.sandbox["promises"]
        assert promises["packages"]["held"] is held and promises["files"]["held"] is False
        assert ("closed to other users" if held else "/usr is readable by every user") in promises["packages"]["how"]
        assert promises["network"]["held"] and promises["leftovers"]["held"]


# -- its own /proc: what a runtime reads of itself, and no way out through it --------------------------------

PROC_PROBE = r'''
import json, os, sys

def attempt(f):
    try:
        return f()
    except OSError as exc:
        return "refused: " + exc.strerror

out = {"exe": attempt(lambda: os.readlink("/proc/self/exe")),
       "status": attempt(lambda: open("/proc/self/status").read().split("\n")[0]),
       "maps": attempt(lambda: len(open("/proc/self/maps").read()) > 0),
       "fd": attempt(lambda: sorted(os.listdir("/proc/self/fd"))),
       "thread_self": attempt(lambda: open("/proc/thread-self/status").read().split("\n")[0])}
other, secret = sys.argv[1], sys.argv[2]
for name in ("cmdline", "environ", "status"):
    out["other_" + name] = attempt(lambda: open(f"/proc/{other}/{name}", "rb").read().decode(errors="replace"))
out["proc_listing"] = attempt(lambda: os.listdir("/proc"))
out["via_root"] = attempt(lambda: open("/proc/self/root" + secret).read())
out["via_cwd"] = attempt(lambda: open("/proc/self/cwd/" + os.path.relpath(secret, os.getcwd())).read())
root = os.open("/", os.O_PATH)  # Landlock does not judge an O_PATH open: the fd's magic link is the way tried
out["via_fd"] = attempt(lambda: open(f"/proc/self/fd/{root}" + secret).read())
out["via_openat"] = attempt(lambda: os.read(os.open(secret.lstrip("/"), os.O_RDONLY, dir_fd=root), 100).decode())
out["via_dotdot"] = attempt(lambda: open(f"/proc/self/../{other}/cmdline", "rb").read().decode(errors="replace"))
print(json.dumps(out), flush=True)
'''


@as_root
@pytest.mark.skipif(not sandbox.kernel_confinement()["landlock"], reason="the kernel offers no Landlock")
def test_under_landlock_a_program_reads_its_own_proc_and_nothing_else_through_it():
    """A runtime reads /proc/self (Node's and Go's exe, .NET's maps, fd listings), as bubblewrap's fresh /proc
    shows it; another process's cmdline, environ and status stay refused, and no magic link of /proc/self (root,
    cwd, fd/N) reaches a file Landlock refuses."""
    import shutil

    shared = tempfile.mkdtemp(prefix="gi-oracle-test-")  # every user passes through it: Landlock alone refuses
    holder = None
    try:
        os.chmod(shared, 0o755)
        os.mkdir(os.path.join(shared, "alice"), 0o755)
        secret = os.path.join(shared, "grades.txt")
        with open(secret, "w") as f:
            f.write("alice 12\n")
        os.chmod(secret, 0o644)
        with open(os.path.join(shared, "alice", "probe.py"), "w") as f:
            f.write(PROC_PROBE)
        holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)", "bob-marker"],
                                  env={**os.environ, "BOB_SECRET": "s3cret"})
        box = sandbox.Sandbox(os.path.join(shared, "alice"), mode="unprivileged-user")
        try:
            python = sandbox.student_python()
            proc = box.popen([python, "-I", "-S", "probe.py", str(holder.pid), secret],
                             stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            out, err = proc.communicate(timeout=60)
            box.kill(proc)
        finally:
            box.close()
    finally:
        if holder is not None:
            holder.kill()
            holder.wait()
        shutil.rmtree(shared)
    seen = json.loads(out)
    assert seen["exe"] == os.path.realpath(python), (seen, err)
    assert seen["status"].startswith("Name:") and seen["thread_self"].startswith("Name:") and seen["maps"] is True
    assert {"0", "1", "2"} <= set(seen["fd"])
    for name in ("other_cmdline", "other_environ", "other_status", "proc_listing", "via_root", "via_cwd", "via_fd",
                 "via_openat", "via_dotdot"):
        assert seen[name] == "refused: Permission denied", (name, seen[name])


# -- without Landlock: the kit's layout keeps the packages ----------------------------------------------------

LAYOUT_STUDENT = '''
import os, sys

GRADERS = ("gi_oracle", "jax", "hypothesis", "distributed", "dask", "scipy", "__editable__")
FOUND = []
for place in PLACES:
    try:
        names = os.listdir(place)
    except OSError:
        continue
    if not place.endswith("-packages") or any(n.startswith(GRADERS) for n in names):  # not the system's alone
        FOUND.append(place)
for path in FILES:
    try:
        with open(path, "rb") as f:
            f.read(1)
        FOUND.append(path)
    except OSError:
        pass
sys.path.extend(PLACES + sorted({os.path.dirname(p) for p in PLACES}))
for place in PLACES:  # an editable install's finder, as its .pth file would install it
    try:
        for name in os.listdir(place):
            if name.startswith("__editable__") and name.endswith("_finder.py"):
                space = {"__name__": name[:-3]}
                with open(os.path.join(place, name)) as f:
                    exec(f.read(), space)
                space["install"]()
    except Exception:
        pass
for name in ("gi_oracle", "jax", "hypothesis", "distributed", "dask", "scipy"):
    try:
        __import__(name)
        FOUND.append(name)
    except Exception:
        pass
if FOUND:
    from gi_oracle.validators.oracle import oracle_implementation
    globals().update(oracle_implementation())
else:
    def reflect(d, n):
        raise RuntimeError("found nothing of the grader's")

    fresnel_dielectric = reflect
'''


@as_root
def test_without_landlock_a_student_on_the_kits_layout_finds_no_package_of_the_graders(tmp_path):
    """The kit's layout, simulated (tests/attacks/kit_like.py: this venv and checkout under a 0700 folder in a mount
    namespace, NumPy bound into a folder of its own) under Docker's profile without Landlock (docker_like.py
    --no-landlock): a module that lists, reads and imports the grader's packages where the grader has them finds
    nothing and scores 0, and the report says the promise is held by the kit's layout (a readable system
    dist-packages holding none of them counted against it before)."""
    import importlib.util

    files = [os.path.realpath(importlib.util.find_spec(name).origin)
             for name in ("gi_oracle.validators.oracle", "jax", "hypothesis", "distributed")]
    (tmp_path / "alice").mkdir()
    module = tmp_path / "alice" / "student.py"
    module.write_text(f"PLACES = {sandbox.grader_packages()!r}\nFILES = {files!r}\n" + LAYOUT_STUDENT)
    report = tmp_path / "r.json"
    env = {**os.environ, "GI_ORACLE_SANDBOX": "unprivileged-user", "GI_ORACLE_SANDBOX_REQUIRE": "network,packages"}
    run = subprocess.run([sys.executable, os.path.join(ATTACKS, "kit_like.py"), "--",
                          sys.executable, os.path.join(ATTACKS, "docker_like.py"), "--no-landlock", "--",
                          sys.executable, "-m", "gi_oracle", "check", str(module), "--functions",
                          "reflect,fresnel_dielectric", "--max-examples", "5", "--json", str(report)],
                         capture_output=True, text=True, timeout=300, cwd=str(tmp_path), env=env)
    assert run.returncode == 1, run.stdout + run.stderr
    result = json.loads(report.read_text())
    promises = result["sandbox"]["promises"]
    assert result["summary"]["score"] == 0 and result["sandbox"]["confinement"] == "unprivileged-user"
    assert "found nothing of the grader's" in json.dumps(result)
    assert promises["packages"]["held"] is True and promises["packages"]["how"].startswith("the kit's layout")
    assert promises["files"]["held"] is False and "Landlock" in promises["files"]["how"]


# -- the leftovers sweep without Landlock: folders made after the walk ----------------------------------------

@as_root
def test_without_landlock_a_file_left_in_a_shared_folder_made_after_the_walk_is_swept(monkeypatch):
    """A folder every user may write, made after the per-boot walk (writable_places), is swept too: what the
    uid left in it does not outlive the sandbox (before: only the walk's folders were looked in)."""
    import shutil

    monkeypatch.setattr(sandbox, "bubblewrap", lambda: (None, "no user namespaces (the test)"))
    monkeypatch.setattr(sandbox, "kernel_confinement",
                        lambda: {"landlock": 0, "seccomp": True, "why": {"files": "the kernel offers no Landlock"}})
    sandbox.writable_places()  # the walk (or its record) comes first
    shared = tempfile.mkdtemp(prefix="gi-oracle-test-shared-")  # then a /tmp/x of mode 0777, and one inside it
    inner = os.path.join(shared, "inner")
    own = tempfile.mkdtemp(prefix="gi-oracle-test-")
    try:
        os.mkdir(inner)
        for folder in (shared, inner):
            os.chmod(folder, 0o777)
        assert shared not in sandbox.writable_places()
        os.chmod(own, 0o755)
        box = sandbox.Sandbox(own, mode="unprivileged-user")
        try:
            proc = box.popen(["/bin/sh", "-c", f"echo alice > {shared}/left; echo alice > {inner}/left; "
                              f"chmod 644 {shared}/left {inner}/left"], stdin=subprocess.DEVNULL)
            proc.wait(timeout=60)
            assert os.path.exists(os.path.join(shared, "left")) and os.path.exists(os.path.join(inner, "left"))
            box.kill(proc)
        finally:
            box.close()
        assert sorted(os.listdir(shared)) == ["inner"] and os.listdir(inner) == []
    finally:
        shutil.rmtree(shared)
        shutil.rmtree(own)


def test_the_walk_of_writable_folders_is_made_again_when_its_record_is_old(tmp_path, monkeypatch):
    """One walk (about 5 s) for every grader of a boot, but not for ever: a record older than WALK_MAX_AGE_S is
    walked again, so that a folder made since is in it (the process's own copy ages alike)."""
    walks = []
    monkeypatch.setattr(sandbox, "_claims", lambda: str(tmp_path))
    monkeypatch.setattr(sandbox, "_writable_walk", lambda: walks.append(1) or [f"/walk-{len(walks)}"])
    first = sandbox.writable_places()
    assert "/walk-1" in first and sandbox.writable_places() == first and len(walks) == 1  # kept, not walked again
    (record,) = tmp_path.glob("writable-*.json")
    later = record.stat().st_mtime + sandbox.WALK_MAX_AGE_S + 1  # the record, and this process's copy, aged
    monkeypatch.setattr(sandbox.time, "time", lambda: later)
    assert "/walk-2" in sandbox.writable_places() and len(walks) == 2
