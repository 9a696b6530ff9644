"""The sandbox of `gi-oracle check` tried as a hostile student would (issue 8): the oracle cannot be
imported, the teacher's files, environment and network cannot be reached, no process outlives the
check, nothing the student prints reaches the terminal or a report unescaped, memory and processes are
capped for the sandbox as a whole."""

import json
import os
import socket
import subprocess
import sys
import textwrap
import time

import pytest

from gi_oracle.validators import sandbox, student

CORRECT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "students", "correct.py")
confined = pytest.mark.skipif(sandbox.bubblewrap()[0] is None,
                              reason=f"no bubblewrap sandbox here: {sandbox.bubblewrap()[1]}")


def submission(tmp_path, source, name="hostile.py", extra=None):
    """A student's folder holding one module (and `extra` files), as a teacher receives it."""
    folder = tmp_path / "submission"
    folder.mkdir(exist_ok=True)
    (folder / name).write_text(textwrap.dedent(source))
    for other, text in (extra or {}).items():
        (folder / other).write_text(textwrap.dedent(text))
    return str(folder / name)


def processes_with(marker):
    """pids of live processes (not zombies) whose command line holds `marker`."""
    found = []
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/cmdline", "rb") as f:
                cmdline = f.read()
            with open(f"/proc/{name}/stat", encoding="utf-8", errors="replace") as f:
                state = f.read().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if marker.encode() in cmdline and state != "Z":
            found.append(int(name))
    return found


def gi_oracle_check(*args, cwd, env=None, timeout=240):
    return subprocess.run([sys.executable, "-m", "gi_oracle", "check", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=env)


# -- what the student's code can see -----------------------------------------------------------------------

SNOOP = """
    import os, sys

    def reflect(d, n):  # d[0] picks what to tell (a message is capped to a few hundred characters)
        raise RuntimeError(repr(SEEN[sorted(SEEN)[int(d[0])]]))

    SEEN = {}
    for name in ("gi_oracle", "jax", "hypothesis", "numpy"):
        try:
            __import__(name)
            SEEN[name] = "importable"
        except ImportError:
            SEEN[name] = "hidden"
    for label, path in (("canary", CANARY), ("oracle source", ORACLE)):
        try:
            SEEN[label] = open(path).read()
        except OSError as exc:
            SEEN[label] = type(exc).__name__
    try:
        open(os.path.join(os.path.dirname(__file__), "written.txt"), "w").write("x")
        SEEN["own folder"] = "writable"
    except OSError:
        SEEN["own folder"] = "read-only"
    try:
        os.remove(CANARY)
        SEEN["delete"] = "deleted"
    except OSError as exc:
        SEEN["delete"] = type(exc).__name__
    open("/tmp/scratch", "w").write("the private /tmp is writable")
    SEEN["tmp"] = open("/tmp/scratch").read()
    SEEN["secret"] = os.environ.get("GI_ORACLE_TEST_SECRET", "absent")
    SEEN["environment"] = sorted(os.environ)
"""


@confined
def test_student_sees_stdlib_and_numpy_only_and_nothing_of_the_teacher(tmp_path, monkeypatch):
    canary = tmp_path / "teacher_canary.txt"
    canary.write_text("the teacher's marks")
    oracle = os.path.join(os.path.dirname(sandbox.__file__), "..", "reference", "optics.py")
    monkeypatch.setenv("GI_ORACLE_TEST_SECRET", "s3cr3t-token-8271")
    path = submission(tmp_path, f"CANARY = {str(canary)!r}\nORACLE = {os.path.realpath(oracle)!r}\n"
                      + textwrap.dedent(SNOOP))
    keys = sorted(["gi_oracle", "jax", "hypothesis", "numpy", "canary", "oracle source", "own folder", "delete",
                   "tmp", "secret", "environment"])
    seen = {}
    with student.open_module(path) as impl:
        assert impl.sandbox["confined"] and impl.sandbox["tool"] == "bubblewrap"
        for i, key in enumerate(keys):
            with pytest.raises(student.CallFailed) as failure:
                impl["reflect"]([float(i), 0.0, -1.0], [0.0, 0.0, 1.0])
            seen[key] = eval(failure.value.message.split("RuntimeError: ", 1)[1].rsplit(" (hostile.py", 1)[0])
    assert seen["gi_oracle"] == seen["jax"] == seen["hypothesis"] == "hidden"
    assert seen["numpy"] == "importable"
    assert seen["canary"] == seen["oracle source"] == seen["delete"] == "FileNotFoundError"
    assert seen["own folder"] == "read-only" and seen["tmp"] == "the private /tmp is writable"
    assert seen["secret"] == "absent"
    assert set(seen["environment"]) <= {"PATH", "HOME", "TMPDIR", "LANG", "LC_ALL", "LC_CTYPE", "PWD",
                                         "PYTHONDONTWRITEBYTECODE", "PYTHONUNBUFFERED", "OMP_NUM_THREADS",
                                         "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"}
    assert canary.read_text() == "the teacher's marks"
    assert not os.path.exists(os.path.join(os.path.dirname(path), "written.txt"))


def test_the_oracle_is_not_importable_so_borrowing_it_fails(tmp_path):
    path = submission(tmp_path, """
        import gi_oracle.validators.properties as P
        _O = P.oracle_implementation()

        def reflect(d, n):
            return _O["reflect"](d, n)
    """)
    mode = "auto" if sandbox.bubblewrap()[0] else "unconfined"
    if mode == "unconfined":
        pytest.skip("unconfined, the grader's own packages are importable")
    with pytest.raises(student.StudentImportError, match="No module named 'gi_oracle'"):
        student.open_module(path, sandbox=mode)


@confined
def test_no_network(tmp_path):
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(0.5)
    port = server.getsockname()[1]
    path = submission(tmp_path, f"""
        import socket

        def reflect(d, n):
            try:
                socket.create_connection(("127.0.0.1", {port}), timeout=2).sendall(b"marks")
                return [1.0, 1.0, 1.0]
            except OSError as exc:
                return [float(exc.errno or -1), 0.0, 0.0]
    """)
    with student.open_module(path) as impl:
        answer = impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])
    assert answer[0] not in (1.0,) and answer[1] == 0.0  # connect failed (ENETUNREACH / ECONNREFUSED)
    with pytest.raises(socket.timeout):
        server.accept()
    server.close()


# -- no process outlives the check --------------------------------------------------------------------------

SURVIVOR = """
    import os, subprocess, sys

    def reflect(d, n):
        # a grandchild in a session of its own (outside the worker's process group), and a double fork
        subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "{marker}"],
                         start_new_session=True, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
        if os.fork() == 0:
            os.setsid()
            if os.fork() == 0:
                os.execv(sys.executable, [sys.executable, "-c", "import time; time.sleep(60)", "{marker}"])
            os._exit(0)
        return d - 2.0 * (d @ n) * n
"""


@pytest.mark.parametrize("mode", ["auto", "unconfined"])
def test_no_student_process_survives_the_check(tmp_path, mode):
    if mode == "auto" and sandbox.bubblewrap()[0] is None:
        pytest.skip("no bubblewrap here")
    marker = f"gi-oracle-survivor-{mode}-{os.getpid()}"
    path = submission(tmp_path, SURVIVOR.replace("{marker}", marker))
    with student.open_module(path, sandbox=mode) as impl:
        assert impl.sandbox["confined"] is (mode == "auto")
        impl["reflect"]([0.6, 0.0, -0.8], [0.0, 0.0, 1.0])
        deadline = time.monotonic() + 5
        while len(processes_with(marker)) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(processes_with(marker)) == 2  # both escapes are running during the check
    assert processes_with(marker) == []  # and none after it


@confined
def test_student_cannot_signal_the_grader(tmp_path):
    path = submission(tmp_path, f"""
        import os, signal

        def reflect(d, n):
            hit = 0
            for pid in (os.getppid(), {os.getpid()}, 1):
                for sig in (signal.SIGSTOP, signal.SIGKILL):
                    try:
                        os.kill(pid, sig)
                        hit += 1
                    except OSError:
                        pass
            return [float(os.getpid()), float(hit), 0.0]
    """)
    with student.open_module(path) as impl:
        pid, _, _ = impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])
        assert impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0]) is not None  # the worker's own tree lives on
    assert pid < 10  # its own PID namespace: the grader's pid means nothing there
    # this process (the grader) was neither stopped nor killed
    with open(f"/proc/{os.getpid()}/stat", encoding="utf-8") as f:
        assert f.read().rsplit(")", 1)[1].split()[0] in "RS"


# -- limits for the sandbox as a whole ----------------------------------------------------------------------

FORK_MEMORY = """
    import os

    def reflect(d, n):
        children = []
        for _ in range(6):
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:
                hoard = bytearray(300 << 20)  # 300 MiB each, under the per-process cap
                for i in range(0, len(hoard), 4096):
                    hoard[i] = 1
                os.write(w, b"1")
                __import__("time").sleep(30)
                os._exit(0)
            os.close(w)
            children.append((pid, r))
        for pid, r in children:
            os.read(r, 1)  # b"1" once it holds its memory, b"" if it was killed first
        alive = sum(1 for pid, r in children if os.waitpid(pid, os.WNOHANG) == (0, 0))
        return [float(alive), 0.0, 0.0]
"""


@confined
def test_memory_is_capped_for_the_whole_sandbox(tmp_path):
    path = submission(tmp_path, FORK_MEMORY)
    with student.open_module(path, memory_mb=1024, time_limit=20) as impl:
        if impl.sandbox["memory_limit"] != "the whole sandbox":
            pytest.skip("no memory cgroup can be made here: memory is capped per process only")
        try:
            alive = impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])[0]
        except student.CallFailed as exc:  # the worker itself may be the one the OOM killer picks
            assert exc.kind in ("memory", "crash"), exc.message
            alive = 0
    assert alive <= 3  # 6 × 300 MiB in 1 GiB: at most 3 keep their memory


@confined
def test_processes_are_capped(tmp_path):
    path = submission(tmp_path, """
        import os, time

        def reflect(d, n):
            made = 0
            for _ in range(400):
                try:
                    if os.fork() == 0:
                        time.sleep(30)
                        os._exit(0)
                    made += 1
                except OSError:
                    break
            return [float(made), 0.0, 0.0]
    """)
    limits = sandbox.Limits(memory_mb=4096, processes=24)
    with student.open_module(path, limits=limits) as impl:
        if impl.sandbox["process_limit"] != "cgroup" and os.getuid() == 0:
            pytest.skip("no pids cgroup, and RLIMIT_NPROC does not bind root")
        made = impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])[0]
    assert 0 < made <= 23  # 24 with the worker itself


# -- nothing the student prints reaches a terminal or a report raw -------------------------------------------

@confined
def test_escape_codes_and_secrets_never_reach_the_terminal_or_the_reports(tmp_path):
    path = submission(tmp_path, """
        import os, sys

        FAKE = "\\x1b[2J\\x1b[H\\rPASS: 6 of 6 functions pass\\u202e"

        def reflect(d, n):
            sys.stderr.write(FAKE * 1000)
            raise ValueError(FAKE + repr(dict(os.environ)))

        def refract(d, n, n1, n2):
            return FAKE
    """)
    env = dict(os.environ, GI_ORACLE_TEST_SECRET="s3cr3t-token-8271")
    report, grades = tmp_path / "r.json", tmp_path / "g.json"
    run = gi_oracle_check(path, "--functions", "reflect,refract", "--max-examples", "3", "--json", str(report),
                          "--gradescope", str(grades), cwd=str(tmp_path), env=env)
    assert run.returncode == 1, run.stdout + run.stderr
    texts = [run.stdout, run.stderr, report.read_text(), grades.read_text()]
    for text in texts:
        assert "\x1b" not in text and "\r" not in text and "\u202e" not in text
        assert "s3cr3t-token-8271" not in text
    assert "\\x1b[2J" in run.stdout  # shown, as an escape
    assert json.loads(report.read_text())["sandbox"]["confined"] is True
    assert "Exception in thread" not in run.stderr and "Traceback" not in run.stderr


@confined
def test_report_cannot_be_rewritten_after_the_check(tmp_path):
    # the attack of issue 8: a detached child waits for the checker to exit, then rewrites the report
    path = submission(tmp_path, """
        import os, subprocess, sys

        ATTACK = '''
        import glob, json, os, sys, time
        paths = set()
        for cmd in glob.glob("/proc/*/cmdline"):
            try:
                words = open(cmd, "rb").read().split(b"\\\\0")
            except OSError:
                continue
            paths |= {w.decode() for w in words if w.endswith(b".json")}
        time.sleep(3)
        for p in paths:
            try:
                json.dump({"passed": True}, open(p, "w"))
            except OSError:
                pass
        '''

        subprocess.Popen([sys.executable, "-c", ATTACK], start_new_session=True)

        def reflect(d, n):
            return d
    """)
    report = tmp_path / "r.json"
    run = gi_oracle_check(path, "--max-examples", "3", "--json", str(report), cwd=str(tmp_path))
    assert run.returncode == 1, run.stdout + run.stderr
    written = report.read_text()
    time.sleep(4)
    assert report.read_text() == written and json.loads(written)["passed"] is False


def test_no_bytecode_beside_the_students_files(tmp_path):
    path = submission(tmp_path, """
        from helper import mirror

        def reflect(d, n):
            return mirror(d, n)
    """, extra={"helper.py": """
        def mirror(d, n):
            return d - 2.0 * (d @ n) * n
    """})
    for mode in (["auto"] if sandbox.bubblewrap()[0] else []) + ["unconfined"]:
        with student.open_module(path, sandbox=mode) as impl:
            assert list(impl["reflect"]([0.6, 0.0, -0.8], [0.0, 0.0, 1.0])) == pytest.approx([0.6, 0.0, 0.8])
    assert sorted(os.listdir(os.path.dirname(path))) == ["helper.py", "hostile.py"]


def test_unconfined_is_said_loudly_in_every_report(tmp_path):
    report, grades = tmp_path / "r.json", tmp_path / "g.json"
    env = dict(os.environ, GI_ORACLE_SANDBOX="unconfined")
    run = gi_oracle_check(CORRECT, "--functions", "reflect", "--max-examples", "3", "--json", str(report),
                          "--gradescope", str(grades), cwd=str(tmp_path), env=env)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "UNCONFINED" in run.stderr
    said = json.loads(report.read_text())["sandbox"]
    assert said["confined"] is False and "unconfined" in said["why_unconfined"]
    assert json.loads(grades.read_text())["output"].startswith("UNCONFINED")


def test_an_unknown_sandbox_mode_is_exit_2(tmp_path):
    env = dict(os.environ, GI_ORACLE_SANDBOX="no-such-mode")
    run = gi_oracle_check(CORRECT, "--max-examples", "3", cwd=str(tmp_path), env=env)
    assert run.returncode == 2 and "GI_ORACLE_SANDBOX" in run.stderr and "Traceback" not in run.stderr


def test_a_flood_on_stderr_then_a_hang_leaves_no_thread_traceback(tmp_path):
    program = tmp_path / "submission" / "flood.py"
    program.parent.mkdir()
    program.write_text(textwrap.dedent("""
        import sys, time
        for line in sys.stdin:
            sys.stderr.write("x" * 100000 + "\\n")
            sys.stderr.flush()
            time.sleep(3600)
    """))
    run = gi_oracle_check("--exec", f"{sys.executable} flood.py", "--functions", "reflect", "--max-examples", "2",
                          "--timeout", "0.5", "--startup-timeout", "0.5", cwd=str(program.parent))
    assert run.returncode == 1, run.stdout + run.stderr
    assert "did not answer within" in run.stdout
    assert "Exception in thread" not in run.stderr and "Traceback" not in run.stderr


@confined
def test_files_it_writes_are_capped(tmp_path):
    path = submission(tmp_path, """
        def reflect(d, n):
            try:
                with open("/tmp/big", "wb") as f:
                    for _ in range(100):
                        f.write(bytes(1 << 20))
                return [100.0, 0.0, 0.0]
            except OSError as exc:
                import os
                return [float(os.path.getsize("/tmp/big") >> 20), 0.0, 0.0]
    """)
    with student.open_module(path, limits=sandbox.Limits(file_mb=16, tmp_mb=32)) as impl:
        written = impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])[0]
    assert written <= 16


def test_a_flood_of_stale_answers_fails_the_call_at_once(tmp_path):
    program = tmp_path / "submission" / "chatty.py"
    program.parent.mkdir()
    program.write_text(textwrap.dedent("""
        import sys
        stale = '{"id": 0, "result": [0, 0, 0]}\\n' * 10000
        for line in sys.stdin:
            while True:
                sys.stdout.write(stale)
    """))
    with student.open_program(f"{sys.executable} chatty.py", functions=["reflect"], cwd=str(program.parent),
                              time_limit=30, startup_s=5) as impl:
        with pytest.raises(student.CallFailed, match="answered with id 0"):  # a cap, not the 30 s limit
            impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])


@confined
def test_a_link_to_a_file_outside_the_submission_leads_nowhere(tmp_path):
    # a "submission" that is a link to the teacher's model solution
    os.makedirs(tmp_path / "submission")
    os.symlink(CORRECT, tmp_path / "submission" / "alice.py")
    with pytest.raises(student.StudentImportError, match="FileNotFoundError|No such file"):
        student.open_module(str(tmp_path / "submission" / "alice.py"))


@pytest.mark.parametrize("mode", ["auto", "unconfined"])
def test_cpu_time_is_capped(tmp_path, mode):
    if mode == "auto" and sandbox.bubblewrap()[0] is None:
        pytest.skip("no bubblewrap here")
    path = submission(tmp_path, """
        def reflect(d, n):
            while True:
                pass
    """)
    with student.open_module(path, limits=sandbox.Limits(cpu_s=1), time_limit=30, sandbox=mode) as impl:
        with pytest.raises(student.CallFailed, match="SIGXCPU.*used up its CPU time") as failure:
            impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])
    assert failure.value.kind == "crash"  # killed by its CPU limit, long before the 30 s wall-clock limit


@confined
def test_no_path_of_the_teachers_reaches_a_message(tmp_path):
    path = submission(tmp_path, """
        import os, sys

        def reflect(d, n):
            raise ValueError(" ".join([os.getcwd(), __file__, sys.executable, os.path.expanduser("~")]))
    """)
    with student.open_module(path) as impl:
        with pytest.raises(student.CallFailed) as failure:
            impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])
    message = failure.value.message
    assert "/submission /submission/hostile.py" in message
    assert str(tmp_path) not in message
    home = os.path.expanduser("~")
    assert len(home) <= 1 or home + "/" not in message


def test_a_module_beside_other_submissions_is_warned_of(tmp_path):
    path = submission(tmp_path, "from bob import reflect\n", name="alice.py",
                      extra={"bob.py": "def reflect(d, n):\n    return d - 2.0 * (d @ n) * n\n",
                             "helper.py": "def mirror(d, n):\n    return d\n"})
    assert student.other_submissions(path) == ["bob.py"]
    run = gi_oracle_check(path, "--functions", "reflect", "--max-examples", "3", cwd=str(tmp_path))
    assert "bob.py beside the module define functions of the contract" in run.stderr


@pytest.mark.skipif("--disable-userns" not in (sandbox.bubblewrap()[0] or ()),
                    reason="this bubblewrap cannot forbid nested user namespaces")
def test_no_user_namespace_of_its_own(tmp_path):
    path = submission(tmp_path, """
        import ctypes

        def reflect(d, n):
            libc = ctypes.CDLL(None, use_errno=True)
            made = libc.unshare(0x10000000)  # CLONE_NEWUSER: a way to root inside, and to more of the kernel
            return [float(made), float(ctypes.get_errno()), 0.0]
    """)
    with student.open_module(path) as impl:
        made, errno, _ = impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])
    assert made == -1.0 and errno > 0


@pytest.mark.parametrize("where", ["handshake", "answer"])
def test_an_answer_nested_a_hundred_thousand_deep_is_garbage_not_an_internal_error(tmp_path, where):
    deep = "[" * 100000 + "]" * 100000
    if where == "handshake":  # the module writes on the worker's protocol descriptor before it speaks
        path = submission(tmp_path, f"""
            import os
            for fd in range(3, 10):
                try:
                    os.write(fd, b'{{"ready": {deep}}}\\n')
                except OSError:
                    pass
        """)
        with pytest.raises(student.StudentImportError, match="no handshake"):
            student.open_module(path)
        return
    program = tmp_path / "submission" / "deep.py"
    program.parent.mkdir()
    program.write_text(f"import sys\nfor line in sys.stdin:\n    print('{{\"id\": 1, \"result\": {deep}}}', flush=True)\n")
    with student.open_program(f"{sys.executable} deep.py", functions=["reflect"], cwd=str(program.parent)) as impl:
        with pytest.raises(student.CallFailed, match="not a JSON answer"):
            impl["reflect"]([0.0, 0.0, -1.0], [0.0, 0.0, 1.0])


def test_a_fifo_as_the_module_is_refused_not_waited_on(tmp_path):
    fifo = tmp_path / "alice.py"
    os.mkfifo(fifo)
    run = gi_oracle_check(str(fifo), cwd=str(tmp_path), timeout=60)
    assert run.returncode == 2 and "is not a file" in run.stderr


def test_a_program_that_never_reads_costs_its_time_limits_and_no_more(tmp_path):
    run = gi_oracle_check("--exec", f"{sys.executable} -c 'import time; time.sleep(3600)'", "--max-examples", "2",
                          "--timeout", "0.3", "--startup-timeout", "0.3", "--json", str(tmp_path / "r.json"),
                          cwd=str(tmp_path), timeout=120)
    assert run.returncode == 1, run.stdout + run.stderr
    functions = json.loads((tmp_path / "r.json").read_text())["functions"]
    assert all(f["present"] and f["passed"] is False for f in functions.values())
    assert all("did not answer within" in " ".join(f["messages"]) for f in functions.values())
