"""Strong scaling over local processes (`gi-oracle bench render|radiosity --processes 1 2 4`).

The same command run as P processes of one `jax.distributed` run on this host (one device each,
coordinator on a free localhost port), P = 1 a plain single process; each figure is the wall time
from starting the processes to the last one's exit (python start, imports, JAX's start and cache,
the work, the gathers, process 0 writing), after one untimed run at each count (the caches), and
efficiency = T₁ / (P · T_P). On a machine with
fewer cores than processes, or one shared with other work, the processes share cores and the
efficiency says so, not how a cluster would do: the load (os.getloadavg) is printed beside every
figure. docs/clusters.md models a 256-node cluster from these per-process figures.
"""

import os
import socket
import subprocess
import sys
import tempfile
import time


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_processes(command, processes, timeout=3600):
    """Wall seconds of `gi-oracle --devices 1 COMMAND...` as `processes` processes of one run.
    `command(i, folder)` gives process i's arguments (its outputs in `folder`)."""
    with tempfile.TemporaryDirectory(prefix="gi-oracle-scaling-") as folder:
        port = _free_port()
        distributed = [] if processes == 1 else ["--coordinator", f"127.0.0.1:{port}",
                                                 "--num-processes", str(processes)]
        start = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-m", "gi_oracle", "--devices", "1", *command(i, folder),
                                   *distributed, *(["--process-id", str(i)] if distributed else [])],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                 for i in range(processes)]
        errors = [p.communicate(timeout=timeout)[1] for p in procs]
        seconds = time.perf_counter() - start
        for p, err in zip(procs, errors):
            if p.returncode != 0:
                raise RuntimeError(f"a process of {processes} failed (exit {p.returncode}): {err.strip()[-500:]}")
    return seconds


def scaling(command, counts, warmup=True, out=sys.stdout):
    """Time and efficiency at each process count (a first untimed run at each count fills the
    caches: JAX's compilation cache holds a program per device, and process k's device is its own)."""
    if warmup:
        for n in counts:
            run_processes(command, n)
    rows, base = [], None
    print(f"{'processes':>9} {'wall s':>8} {'speed-up':>8} {'efficiency':>10} {'load':>6}", file=out)
    for n in counts:
        seconds = run_processes(command, n)
        base = seconds if base is None and n == 1 else base
        speedup = base / seconds if base else None
        row = {"processes": n, "seconds": seconds, "load": round(os.getloadavg()[0], 2),
               "speedup": speedup, "efficiency": speedup / n if speedup else None}
        rows.append(row)
        print(f"{n:>9} {seconds:>8.2f} {speedup or float('nan'):>8.2f} {row['efficiency'] or float('nan'):>10.2f} "
              f"{row['load']:>6.2f}", file=out, flush=True)
    return {"cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
            "rows": rows}
