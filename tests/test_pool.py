"""gi_oracle.pool: every task a result, in order; a hung task killed with what it started; a dead
worker's task run once more; a worker's imports paid once."""

import ast
import os
import signal
import sys
import time
from pathlib import Path

from gi_oracle import pool


def misbehave(task):
    """A task whose name says what it does: a value, a hang, a kill of its worker, an exit, a flood of
    memory, an exception; "pid" answers its worker's process id, "grandchild" hangs beside a child."""
    what, arg = task
    if what == "value":
        return arg * 2
    if what == "pid":
        return os.getpid()
    if what == "hang":
        time.sleep(3600)
    if what == "grandchild":  # a process of its own, then a hang: both must be gone once it is killed
        import subprocess

        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(3600)"])
        Path(arg).write_text(str(child.pid))
        time.sleep(3600)
    if what == "crash":
        os.kill(os.getpid(), signal.SIGKILL)
    if what == "exit":
        os._exit(3)
    if what == "flood":
        bytearray(3 << 30)
    if what == "once":  # dies the first time (its marker file is made), lives the second
        if not os.path.exists(arg):
            Path(arg).write_text("")
            os._exit(9)
        return "second time"
    if what == "print":
        print("not a result")
        return arg
    raise ValueError(f"no such task {what}")


def test_every_task_has_its_result_in_order_and_the_workers_are_reused():
    tasks = [("value", k) for k in range(12)] + [("pid", None)] * 4
    results = pool.call(misbehave, tasks, jobs=1)
    assert [r.value for r in results[:12]] == [2 * k for k in range(12)]
    assert all(r.failure == "" for r in results)
    assert len({r.value for r in results[12:]}) == 1  # one worker took every task
    assert results[12].value != os.getpid()


def test_a_print_in_a_task_is_no_result():
    assert pool.call(misbehave, [("print", 5)])[0] == pool.Result(5)


def test_misbehaving_tasks_fail_each_with_its_reason_and_the_others_go_on(tmp_path):
    tasks = [("value", 1), ("hang", None), ("crash", None), ("exit", None), ("flood", None), ("raise", None),
             ("value", 2)]
    seen = []
    results = pool.call(misbehave, tasks, jobs=2, timeout=2.0, memory_limit=2 << 30,
                        on_result=lambda k, r: seen.append(k))
    assert sorted(seen) == list(range(len(tasks)))
    assert [r.failure for r in results] == ["", "time", "died", "died", "memory", "error", ""]
    assert (results[0].value, results[6].value) == (2, 4)
    assert results[2].detail == "killed by SIGKILL" and results[3].detail == "exit status 3"
    assert results[5].detail == "ValueError: no such task raise"


def test_a_task_whose_worker_dies_once_is_run_again(tmp_path):
    marker = tmp_path / "died"
    results = pool.call(misbehave, [("once", str(marker)), ("value", 3)], jobs=1)
    assert results == [pool.Result("second time"), pool.Result(6)]
    assert marker.exists()


def test_a_hung_task_is_killed_with_what_it_started(tmp_path):
    pid_file = tmp_path / "grandchild"
    results = pool.call(misbehave, [("grandchild", str(pid_file))], timeout=5.0)
    assert results[0].failure == "time"
    pid = int(pid_file.read_text())
    for _ in range(100):  # the kill is sent; the process may take a moment to be reaped by init
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        status = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        if status == "Z":
            break
        time.sleep(0.1)
    else:
        raise AssertionError(f"process {pid} outlived its task")


def test_workers_that_cannot_start_leave_every_task_lost():
    results = pool.call(misbehave, [("value", 1), ("value", 2)], jobs=2, preload=("no_such_module_here",))
    assert [r.failure for r in results] == ["lost", "lost"]


def test_commands_in_order_with_their_output_and_a_time_limit():
    children = [pool.Child([sys.executable, "-c", "import sys; print(sys.stdin.read().upper())"], stdin="abc"),
                pool.Child([sys.executable, "-c", "import time; time.sleep(3600)"], timeout=1.0),
                pool.Child([sys.executable, "-c", "import sys; sys.exit(4)"]),
                pool.Child(["/no/such/program"])]
    exits = pool.run(children, jobs=2)
    assert (exits[0].returncode, exits[0].stdout) == (0, "ABC\n")
    assert exits[1].timed_out and exits[1].returncode is None
    assert exits[2].returncode == 4 and not exits[2].timed_out
    assert exits[3].lost and "FileNotFoundError" in exits[3].stderr


def test_the_pool_imports_nothing_of_the_oracle():
    tree = ast.parse(Path(pool.__file__).read_text(encoding="utf-8"))
    names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not {n for n in names if n.split(".")[0] == "gi_oracle"}
