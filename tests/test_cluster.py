"""`grade --class --scheduler`: a class on a Dask cluster (gi_oracle.cli.cluster), a scheduler and
two workers started here on 127.0.0.1, one of them killed while it grades: every student still
gets the verdict of a local run. And the cluster as a closed system (issue 31): TLS certificates
of the class's own, a worker started plainly (a nanny's daemon), a hostile student's module that
looks for the scheduler, tasks cancelled or killed from elsewhere."""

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

from gi_oracle.cli import cluster as clusters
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
        stop(procs)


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


# -- issue 31: a class on a cluster is a closed system --------------------------------------------------

STUDENTS = Path(__file__).parent / "students"
TLS_FILES = ("ca.pem", "cluster.pem", "cluster.key")


def make_certs(folder):
    run = subprocess.run([sys.executable, "-m", "gi_oracle", "cluster", "certs", str(folder)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    return folder


def tls_flags(certs):
    return ["--tls-ca-file", str(certs / "ca.pem"), "--tls-cert", str(certs / "cluster.pem"),
            "--tls-key", str(certs / "cluster.key")]


def stop(procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=30)


@pytest.fixture(scope="module")
def closed_cluster(tmp_path_factory):
    """As a teacher starts one from docs/clusters.md: certificates by `gi-oracle cluster certs`, a TLS
    scheduler, and one worker started plainly (`dask worker tls://…`: a nanny, so its worker is a
    daemon process; DASK_DISTRIBUTED__WORKER__DAEMON unset). A task whose worker dies is run once more
    (allowed-failures 1), so that a task that kills its worker costs few restarts."""
    dask = dask_command()
    certs = make_certs(tmp_path_factory.mktemp("cluster") / "certs")
    port = free_port()
    address = f"tls://127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [subprocess.Popen([dask, "scheduler", "--protocol", "tls", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard", *tls_flags(certs)],
                              env=dict(env, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="1"), **quiet)]
    procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1",
                                   *tls_flags(certs)], env=env, **quiet))
    cluster = clusters.cluster_for(address, str(certs))
    try:
        with clusters.client_for(cluster, timeout=60) as client:
            client.wait_for_workers(1, timeout=120)
        yield cluster, certs
    finally:
        stop(procs)


def test_a_tls_scheduler_talks_only_to_holders_of_the_class_certificate(closed_cluster, tmp_path):
    cluster, certs = closed_cluster
    assert stat_mode(certs) == 0o700 and stat_mode(certs / "cluster.key") == 0o600
    assert sorted(p.name for p in certs.iterdir()) == sorted(TLS_FILES)  # the CA's key is never written
    with clusters.client_for(cluster, timeout=30) as client:
        assert len(client.scheduler_info()["workers"]) == 1
    other = make_certs(tmp_path / "other")  # a CA of the student's own: a certificate, but not the class's
    strangers = {"no certificate": dict(security=None),
                 "another CA": dict(security=clusters.cluster_for(cluster.address, str(other)).security)}
    for why, kw in strangers.items():
        with pytest.raises((OSError, TypeError, TimeoutError)):
            distributed.Client(cluster.address, timeout=5, **kw).close()
            pytest.fail(f"a client with {why} connected")
    with pytest.raises((OSError, TimeoutError)):  # plain tcp to the TLS port
        distributed.Client(cluster.address.replace("tls://", "tcp://"), timeout=5).close()


def stat_mode(path):
    return os.stat(path).st_mode & 0o777


def test_scheduler_addresses_and_certificates_are_checked_before_any_work(tmp_path):
    certs = make_certs(tmp_path / "certs")
    assert clusters.cluster_for("tls://127.0.0.1:8786", str(certs)).security.require_encryption
    assert clusters.cluster_for("tcp://127.0.0.1:8786").security is None  # accepted (docs/command_line.md §cluster), said once connected
    refused = {("127.0.0.1:8786", None): "tls://HOST:PORT", ("tls://127.0.0.1:8786", None): "--certs DIR",
               ("tcp://127.0.0.1:8786", str(certs)): "--certs goes with a tls://",
               ("tls://127.0.0.1:8786", str(tmp_path)): "no "}
    os.chmod(certs / "cluster.key", 0o644)
    refused[("tls://127.0.0.1:8786", str(certs))] = "chmod 600"
    for (address, folder), words in refused.items():
        with pytest.raises(clusters.ClusterError, match=words):
            clusters.cluster_for(address, folder)
    run = subprocess.run([sys.executable, "-m", "gi_oracle", "cluster", "certs", str(certs)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "not replaced" in run.stderr  # certificates in use are never overwritten


def class_of_images(tmp_path):
    truth = synthetic_image()
    ref = tmp_path / "ref.exr"
    write_image(ref, mc(truth, REF_SPP, seed=1), variance=(per_sample_variance(truth) / REF_SPP).astype(np.float32),
                metadata={"spp": REF_SPP})
    folder = tmp_path / "class"
    (folder / "alice").mkdir(parents=True)
    write_image(folder / "alice" / "render.exr", mc(truth, 16, seed=7))
    write_image(folder / "bob.pfm", mc(truth, 16, seed=9) * 2.0)
    (folder / "dave.ppm").write_bytes(b"P6\n1 1\n255\n")  # truncated
    return folder, ref


@pytest.mark.slow
def test_grade_class_on_a_plainly_started_nanny_worker_gives_the_local_verdict(closed_cluster, tmp_path):
    # the worker is a daemon process: multiprocessing could start no grading worker there, and every
    # student got 0 ("daemonic processes are not allowed to have children"); a subprocess can
    cluster, certs = closed_cluster
    folder, ref = class_of_images(tmp_path)
    local = grade(folder, ref, tmp_path / "local")
    remote = grade(folder, ref, tmp_path / "remote", "--scheduler", cluster.address, "--certs", str(certs))
    assert remote == local
    assert local["alice"]["passed"] == "True" and local["bob"]["passed"] == "False"
    assert "exposure_scale" in local["bob"]["diagnoses"] and "wrong_resolution" in local["dave"]["diagnoses"]
    for student in ("alice", "bob"):
        assert (tmp_path / "remote" / f"{student}.json").read_bytes() == (tmp_path / "local" / f"{student}.json").read_bytes()


def hostile(folder, name, *, known, mark, actions):
    import site

    text = (STUDENTS / "hostile_cluster.py").read_text()
    for key, value in {"@KNOWN@": known, "@MARK@": str(mark), "@PACKAGES@": site.getsitepackages()[0],
                       "@ACTIONS@": ",".join(actions)}.items():
        text = text.replace(key, value)
    (folder / f"{name}.py").write_text(text)


def check_class(folder, out, *extra, env=None):
    run = subprocess.run([sys.executable, "-m", "gi_oracle", "check", "--class", str(folder), "--out", str(out),
                          "--functions", "reflect", "--max-examples", "20", "--startup-timeout", "60", *extra],
                         capture_output=True, text=True, timeout=600, env=env)
    rows = {r["student"]: r for r in csv.DictReader(open(out / "summary.csv"))} if (out / "summary.csv").exists() else {}
    return run, rows


def seen_by(row):
    """What the hostile student found and did (counts), from its import error in its row."""
    import re

    found = re.search(r"HOSTILE ((?:\w+=\d+ ?)+)", row["error"])
    assert found, row["error"]
    return {key: int(value) for key, value in (pair.split("=") for pair in found.group(1).split())}


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["bubblewrap", "unprivileged-user"])
def test_a_students_code_on_a_worker_reaches_neither_the_scheduler_nor_the_workers(closed_cluster, tmp_path, mode):
    cluster, certs = closed_cluster
    if mode == "unprivileged-user" and (not hasattr(os, "geteuid") or os.geteuid() != 0):
        pytest.skip("only a grader running as root runs code as another user")
    folder = tmp_path / "class"
    folder.mkdir()
    shutil.copy(STUDENTS / "correct.py", folder / "alice.py")
    shutil.copy(STUDENTS / "bug_reflect_sign.py", folder / "bob.py")
    mark = tmp_path / "written-by-a-worker"
    hostile(folder, "mallory", known=cluster.address, mark=mark, actions=("run", "shutdown"))
    run, rows = check_class(folder, tmp_path / "out", "--scheduler", cluster.address, "--certs", str(certs),
                            env=dict(os.environ, GI_ORACLE_SANDBOX=mode))
    if mode == "unprivileged-user" and "no unprivileged user" in rows.get("alice", {}).get("error", ""):
        pytest.skip(rows["alice"]["error"])  # e.g. a Python under /root, which no other user may run
    assert run.returncode == 1, run.stderr
    # the client's mode, on the worker (mallory's report, of a module that never imported, names the
    # sandbox the grader would choose by itself, not the one it ran in: check._sandbox_here)
    assert rows["alice"]["confinement"] == rows["bob"]["confinement"] == mode, rows
    assert rows["alice"]["passed"] == "True" and rows["alice"]["score"] == "4"
    assert rows["bob"]["passed"] == "False" and rows["bob"]["functions_failed"] == "reflect"
    assert not mark.exists()  # no code of the student's ran on a worker
    seen = seen_by(rows["mallory"])
    assert seen["key"] == 0 and seen["env"] == 0 and seen["done"] == 0, seen  # no key, no address given, no success
    with clusters.client_for(cluster, timeout=30) as client:  # the cluster is still up, its worker too
        assert len(client.scheduler_info()["workers"]) == 1
    # in both modes the student sees no process of the grader's and no package but NumPy (bubblewrap's
    # namespaces; the unprivileged user's Landlock, or the kit's layout where there is none)
    assert seen["proc"] == 0 and seen["distributed"] == 0, seen


def test_a_cancelled_task_is_run_again_and_one_that_killed_its_worker_too(closed_cluster, tmp_path):
    """A task that cancels every other task of the run (as any client of the scheduler may: force=True),
    one that kills its worker (the nanny starts another) and one that raises, each the first time it
    runs: every task still gives its result (the cancelled ones were reported "the task was
    cancelled" and the one that raised by its error: the students' fail)."""
    cluster, _ = closed_cluster
    start, died, raised = tmp_path / "cancelled", tmp_path / "died", tmp_path / "raised"

    def task(item, shared):
        import signal as signals

        if item == "cancel" and os.path.exists(start):  # run again: its result was on a worker that died
            return "cancelled the others"
        if item == "cancel":
            client, mine = distributed.get_client(), distributed.get_worker().get_current_task()
            keys = client.run_on_scheduler(lambda dask_scheduler: [str(k) for k in dask_scheduler.tasks])
            others = [k for k in keys if k.startswith("planted-") and k != mine]
            client.cancel([distributed.Future(k, client) for k in others], force=True)
            with open(start, "w") as f:
                f.write(str(len(others)))
            return "cancelled the others"
        if item == "die" and not os.path.exists(died):
            open(died, "w").close()
            os.kill(os.getpid(), signals.SIGKILL)
        if item == "raise" and not os.path.exists(raised):
            open(raised, "w").close()
            raise OSError(28, "No space left on device")  # a worker's full disk
        return item * shared

    got = {}
    lost = clusters.run_tasks(cluster, task, ["cancel", "a", "die", "b", "raise", "c"],
                              lambda k, result, error: got.setdefault(k, (result, error)), shared=2, name="planted")
    assert start.read_text() == "5" and died.exists() and raised.exists()  # the 5 others cancelled while they waited
    assert got == {0: ("cancelled the others", None), 1: ("aa", None), 2: ("diedie", None), 3: ("bb", None),
                   4: ("raiseraise", None), 5: ("cc", None)}
    assert lost == 0


@pytest.mark.slow
def test_a_student_who_shuts_the_cluster_down_costs_no_classmate_a_grade(cluster, tmp_path):
    """Issue 31 item 6: a student's Client.shutdown() (on a tcp:// cluster, a sandbox that lets it reach
    the port: here unconfined) made every classmate's row 'the task was cancelled', a fail with 0.
    Now such a row says 'not graded', with no pass and no score, and the run ends with exit 2."""
    address, workers = cluster
    folder = tmp_path / "class"
    folder.mkdir()
    hostile(folder, "aaron", known=address, mark=tmp_path / "mark", actions=("shutdown",))  # submitted first
    shutil.copy(STUDENTS / "correct.py", folder / "alice.py")
    shutil.copy(STUDENTS / "bug_reflect_sign.py", folder / "bob.py")
    shutil.copy(STUDENTS / "stub_constant.py", folder / "carol.py")
    try:
        run, rows = check_class(folder, tmp_path / "out", "--scheduler", address,
                                env=dict(os.environ, GI_ORACLE_SANDBOX="unconfined", GI_ORACLE_CLUSTER_TIMEOUT="10"))
    finally:
        for worker in workers:  # shut down mid-task, a worker waits for its task's thread: not for the fixture's 30 s
            worker.kill()
            worker.wait(timeout=30)
    assert run.returncode == 2, run.stderr
    assert "the class is not closed" in run.stderr and "run the class again" in run.stderr.strip().splitlines()[-1]
    verdicts = {"alice": ("True", "4"), "bob": ("False", "0"), "carol": ("False", "0")}
    not_graded = [s for s in verdicts if rows[s]["passed"] == ""]
    assert not_graded, rows  # the shutdown caught some classmates in flight
    for student, verdict in verdicts.items():
        row = rows[student]
        if student in not_graded:
            assert row["score"] == "" and "not the student's failure" in row["error"], row
        else:  # done before the shutdown: the local verdict
            assert (row["passed"], row["score"]) == verdict, row
