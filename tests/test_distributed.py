"""Several processes of one run (jax.distributed, reference.execution.processes): two processes on localhost,
one CPU device each, against one process; and a process that dies ends the other with one line."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from gi_oracle.images import read_image
from gi_oracle.reference.execution.processes import cluster_environment, share

from builders import small_cornell

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="processes on localhost, Linux")

PATH_RENDER = ["render", "cornell_box", "--method", "path", "--spp", "16", "--width", "64", "--height", "64",
               "--no-progress"]


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def gi_oracle(args, env=None, **kw):
    env = env or dict(os.environ, GI_ORACLE_DEVICES="1")
    return subprocess.Popen([sys.executable, "-m", "gi_oracle", "--devices", "1", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def processes(args, n=2, port=None, extra=(), env=None):
    port = port or free_port()
    return [gi_oracle([*args(i), "--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n),
                       "--process-id", str(i), "--heartbeat-timeout", "5", "--init-timeout", "120", *extra], env)
            for i in range(n)]


def finished(procs, timeout=600):
    out = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=timeout)
        out.append((p.returncode, stdout, stderr))
    return out


def test_shares_cover_the_units_once():
    units = sorted(np.concatenate([share(10, 3, p) for p in range(3)]).tolist())
    assert units == list(range(10))
    assert share(2, 3, 2).size == 0


def test_cluster_environment_from_slurm_and_open_mpi():
    assert cluster_environment({"SLURM_NTASKS": "4"})
    assert cluster_environment({"OMPI_COMM_WORLD_SIZE": "2"})
    assert not cluster_environment({"SLURM_NTASKS": "1"})
    assert not cluster_environment({})


@pytest.mark.slow
def test_path_render_over_two_processes_is_the_one_process_image_bit_for_bit(tmp_path):
    one = tmp_path / "one.exr"
    names = [tmp_path / "two.exr", tmp_path / "other.exr"]
    single = gi_oracle([*PATH_RENDER, "-o", str(one)])
    runs = finished(processes(lambda i: [*PATH_RENDER, "-o", str(names[i])]) + [single])
    for code, stdout, stderr in runs:
        assert code == 0, stderr
    assert "wrote" in runs[0][1] and runs[1][1] == ""  # process 0 writes and says so; process 1 neither
    assert not names[1].exists()
    a, b = read_image(one), read_image(names[0])
    assert np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.variance, b.variance)


def test_a_run_of_two_processes_writes_one_timings_report_process_0s(tmp_path):
    # each process has a supervisor and a child, all four told the same file: the supervisors' own
    # one-stage reports overwrote the child's once it ended (gi_oracle.timings.not_reported)
    report = tmp_path / "t.json"
    render = ["render", "cornell_box", "--method", "whitted", "--width", "16", "--height", "16", "--no-progress"]
    procs = processes(lambda i: [*render, "-o", str(tmp_path / f"{i}.exr")], env=dict(
        os.environ, GI_ORACLE_DEVICES="1", GI_ORACLE_TIMINGS=str(report)))
    for code, _, stderr in finished(procs):
        assert code == 0, stderr
    names = [name for name, _ in json.loads(report.read_text())["stages"]]
    assert names == ["command line", "JAX and the runtime", "modules", "scene", "programs", "render", "write"]


@pytest.mark.slow
def test_radiosity_view_over_two_processes_agrees_with_one(tmp_path):
    scene = tmp_path / "box.json"
    scene.write_text(json.dumps(small_cornell(width=32, height=32)))
    args = lambda out: ["radiosity", str(scene), "--patch-size", "0.25", "--view", str(out), "--no-progress"]
    one, two = tmp_path / "one.exr", tmp_path / "two.exr"
    runs = finished(processes(lambda i: args(two if i == 0 else tmp_path / "other.exr"))
                    + [gi_oracle(args(one))])
    for code, stdout, stderr in runs:
        assert code == 0, stderr
    assert not (tmp_path / "other.exr").exists()
    a, b = read_image(one).rgb, read_image(two).rgb
    assert np.max(np.abs(a - b)) <= 1e-5 * np.max(np.abs(a))
    assert np.max(a) > 0


def _joined(port, n):
    """Whether n clients hold connections to the coordinator's port (Linux /proc/net/tcp)."""
    count = 0
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            fields = row.split()
            if int(fields[1].split(":")[1], 16) == port and fields[3] == "01":  # ESTABLISHED, server side
                count += 1
    return count >= n


@pytest.mark.slow
def test_a_process_that_dies_ends_the_other_with_one_line(tmp_path):
    port = free_port()
    long_render = ["render", "cornell_box", "--method", "path", "--spp", "4096", "--width", "64", "--height", "64",
                   "--no-progress"]
    procs = processes(lambda i: [*long_render, "-o", str(tmp_path / f"p{i}.exr")], port=port)
    deadline = time.time() + 120
    while not _joined(port, 2) and time.time() < deadline:
        time.sleep(0.2)
    assert _joined(port, 2), "the processes never joined"
    time.sleep(1.0)
    procs[1].send_signal(signal.SIGKILL)  # its child, the worker, dies with it
    start = time.time()
    code, stdout, stderr = finished(procs[:1], timeout=120)[0]
    procs[1].wait()
    assert code not in (0, None)
    # the long render's own warning (its time estimate) may come first: then one line on the lost process
    lines = [line for line in stderr.splitlines() if line.strip() and "warning: this render will take" not in line]
    assert len(lines) == 1, stderr
    assert "process 0 of 2" in lines[0] and "heartbeats" in lines[0], lines[0]
    assert time.time() - start < 60  # found by the heartbeat (5 s), not a hang
    assert not (tmp_path / "p0.exr").exists()


# -- issue 31 item 11: the flags are checked, and one process waits for no one --------------------------

def test_a_coordinators_port_outside_1_to_65535_is_refused_naming_the_flag(tmp_path):
    # :99999 was accepted and :0 waited the whole --init-timeout for a coordinator no one could reach
    for port, n in ((99999, 2), (0, 2), (0, 1), (65536, 1)):
        run = subprocess.run([sys.executable, "-m", "gi_oracle", "render", "cornell_box", "-o", str(tmp_path / "x.exr"),
                              "--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n), "--process-id", "0",
                              "--init-timeout", "5", "--no-progress"],
                             capture_output=True, text=True, timeout=120, env=dict(os.environ, GI_ORACLE_DEVICES="1"))
        lines = run.stderr.strip().splitlines()
        assert run.returncode == 2 and len(lines) == 1, run.stderr
        assert "--coordinator" in lines[0] and "from 1 to 65535" in lines[0] and str(port) in lines[0], lines[0]
    assert not (tmp_path / "x.exr").exists()


def test_one_process_runs_here_at_once_with_no_coordinator(monkeypatch):
    from gi_oracle.cli import build_parser, distributed

    def supervised(*args):
        raise AssertionError("a one-process run was handed to jax.distributed")

    monkeypatch.setattr(distributed, "supervise", supervised)
    for flags in (["--num-processes", "1"], ["--num-processes", "1", "--process-id", "0"],
                  ["--coordinator", "127.0.0.1:7777", "--num-processes", "1", "--process-id", "0"]):
        args = build_parser().parse_args(["render", "cornell_box", "-o", "x.exr", *flags])
        assert distributed.start(args, None) is None, flags  # the command runs here, as without the flags
        assert not distributed._child[0]
    args = build_parser().parse_args(["render", "cornell_box", "-o", "x.exr", "--num-processes", "2"])
    with pytest.raises(Exception, match="together"):  # two processes still need all three
        distributed.start(args, None)


def test_a_one_process_render_without_a_coordinator_writes_its_image(tmp_path):
    out = tmp_path / "one.exr"
    run = gi_oracle(["render", "cornell_box", "--method", "whitted", "--width", "16", "--height", "16", "--no-progress",
                     "-o", str(out), "--num-processes", "1", "--process-id", "0"])
    stdout, stderr = run.communicate(timeout=600)
    assert run.returncode == 0, stderr
    assert read_image(out).rgb.shape == (16, 16, 3)
