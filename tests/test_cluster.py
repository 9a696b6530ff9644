"""`grade --class --scheduler`: a class on a Dask cluster (gi_oracle.cli.cluster), a scheduler and
two workers started here on 127.0.0.1, one of them killed while it grades: every student still
gets the verdict of a local run."""

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gi_oracle.images import write_image

from builders import REF_SPP, mc, per_sample_variance, synthetic_image

distributed = pytest.importorskip("distributed")

FIELDS = ("student", "file", "passed", "score", "diagnoses", "error")


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def dask_command():
    found = shutil.which("dask", path=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    if found is None:
        pytest.skip("no `dask` command")
    return found


@pytest.fixture()
def cluster():
    """A scheduler and two one-thread workers without nannies (a killed worker stays dead)."""
    dask = dask_command()
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], **quiet)]
    workers = [subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                 "--host", "127.0.0.1"], **quiet) for _ in range(2)]
    procs += workers
    try:
        with distributed.Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
        yield address, workers
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def grade(folder, ref, out, *extra):
    run = subprocess.run([sys.executable, "-m", "gi_oracle", "grade", "--class", str(folder), "--reference",
                          str(ref), "--out", str(out), "--no-metrics", *extra],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode in (0, 1), run.stderr
    return {r["student"]: {k: r[k] for k in FIELDS} for r in csv.DictReader(open(out / "summary.csv"))}


def kill_a_busy_worker(address, workers, stop):
    """SIGKILL the worker that is running a task, as soon as one is (returns whether it did)."""
    with distributed.Client(address, timeout=60) as client:
        pids = client.run(os.getpid)  # {worker address: pid}
        deadline = time.time() + 300
        while time.time() < deadline and not stop():
            busy = [a for a, keys in client.processing().items() if keys]
            if busy:
                time.sleep(0.5)  # into the task: its inner grading worker has started
                pid = pids[busy[0]]
                victim = next(p for p in workers if p.pid == pid)
                victim.send_signal(signal.SIGKILL)
                return True
            time.sleep(0.05)
    return False


@pytest.mark.slow
def test_grade_class_on_a_cluster_gives_every_student_the_local_verdict_with_a_worker_killed(cluster, tmp_path):
    import threading

    address, workers = cluster
    truth = synthetic_image()
    ref = tmp_path / "ref.exr"
    write_image(ref, mc(truth, REF_SPP, seed=1), variance=(per_sample_variance(truth) / REF_SPP).astype(np.float32),
                metadata={"spp": REF_SPP})
    folder = tmp_path / "class"
    (folder / "alice").mkdir(parents=True)
    write_image(folder / "alice" / "render.exr", mc(truth, 16, seed=7))
    (folder / "bob").mkdir()
    write_image(folder / "bob" / "out.png", mc(truth, 16, seed=8)[::-1])
    (folder / "carol").mkdir()  # handed in nothing
    (folder / "dave.ppm").write_bytes(b"P6\n1 1\n255\n")  # truncated
    write_image(folder / "erin.pfm", mc(truth, 16, seed=9) * 2.0)
    write_image(folder / "frank.exr", mc(truth, 16, seed=10))

    local = grade(folder, ref, tmp_path / "local")
    done = threading.Event()
    killed = []
    killer = threading.Thread(target=lambda: killed.append(kill_a_busy_worker(address, workers, done.is_set)))
    killer.start()
    try:
        remote = grade(folder, ref, tmp_path / "remote", "--scheduler", address)
    finally:
        done.set()
        killer.join()
    assert killed == [True], "no worker was busy to be killed"
    assert sum(w.poll() is not None for w in workers) == 1  # one worker died, the other did the rest
    assert remote == local
    assert local["alice"]["passed"] == "True" and "vertical_flip" in local["bob"]["diagnoses"]
    for student in ("alice", "bob", "erin", "frank"):
        assert (tmp_path / "remote" / f"{student}.json").read_bytes() == (tmp_path / "local" / f"{student}.json").read_bytes()
        assert (tmp_path / "remote" / f"{student}.html").is_file()


def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path):
    folder = tmp_path / "class"
    folder.mkdir()
    truth = synthetic_image()
    write_image(folder / "alice.exr", mc(truth, 16, seed=7))
    ref = tmp_path / "ref.exr"
    write_image(ref, mc(truth, REF_SPP, seed=1), metadata={"spp": REF_SPP})
    run = subprocess.run([sys.executable, "-m", "gi_oracle", "grade", "--class", str(folder), "--reference", str(ref),
                          "--no-metrics", "--scheduler", f"tcp://127.0.0.1:{free_port()}"],
                         capture_output=True, text=True, timeout=300, env=dict(os.environ, GI_ORACLE_CLUSTER_TIMEOUT="5"))
    assert run.returncode == 2
    assert len(run.stderr.strip().splitlines()) == 1 and "--scheduler" in run.stderr, run.stderr


@pytest.mark.slow
def test_check_class_on_a_cluster_gives_every_student_the_local_verdict(cluster, tmp_path):
    """check --class --scheduler: each student's modules go to a worker as bytes and are checked there
    by the local run's own per-student check; the summary is the local one."""
    address, _ = cluster
    students = Path(__file__).parent / "students"
    folder = tmp_path / "class"
    (folder / "alice").mkdir(parents=True)
    shutil.copy(students / "correct.py", folder / "alice" / "student.py")
    shutil.copy(students / "bug_reflect_sign.py", folder / "bob.py")
    shutil.copy(students / "stub_constant.py", folder / "carol.py")
    (folder / "notes.txt").write_text("not a module")

    def check(out, *extra):
        run = subprocess.run([sys.executable, "-m", "gi_oracle", "check", "--class", str(folder), "--out", str(out),
                              "--functions", "reflect", "--max-examples", "20", *extra],
                             capture_output=True, text=True, timeout=600)
        assert run.returncode in (0, 1), run.stderr
        return {r["student"]: {k: r[k] for k in ("passed", "score", "max_score", "functions_failed")}
                for r in csv.DictReader(open(out / "summary.csv"))}

    local = check(tmp_path / "local")
    remote = check(tmp_path / "remote", "--scheduler", address)
    assert remote == local
    assert local["alice"]["passed"] == "True" and local["bob"]["passed"] == "False"
    assert "reflect" in local["bob"]["functions_failed"] and float(local["carol"]["score"]) == 0
    reports = sorted(p.name for p in (tmp_path / "local").glob("*.json"))
    assert len(reports) == 6 and reports == sorted(p.name for p in (tmp_path / "remote").glob("*.json"))
    for name in reports:
        if not name.endswith(".gradescope.json"):
            mine, theirs = (json.loads((tmp_path / side / name).read_text()) for side in ("local", "remote"))
            assert mine["passed"] == theirs["passed"] and mine["summary"] == theirs["summary"]
