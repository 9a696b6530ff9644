"""Work shared by several processes (hosts) of one `jax.distributed` run, and their results gathered.

Every process runs the same program on the same inputs; each takes its share of the work's units
(pixel blocks, tiles, kernel calls), unit u going to process u mod P, traces them on its local
devices exactly as a single process would, and the shares are gathered back into every process, in
unit order. A unit's value depends only on the one-device program that computed it (see
estimator.py, "Bit for bit"), so the image of P processes equals the image of one, bit for bit.

Gathering: the shares' host arrays, serialised by NumPy (`np.savez`, no pickle) and padded to one
length, go through one all-gather of bytes (`multihost_utils.process_allgather`): XLA's
collectives, over gloo between CPU processes (`jax_cpu_collectives_implementation`, set by
`initialize`), NCCL between GPUs, each after a barrier at the coordinator (gloo's own rendezvous
gives up after 30 s), far faster than the coordinator's key-value store (gRPC). The store serves
only the gathers of work that runs beside the main thread (radiosity's exposed fractions), whose
order among the main thread's collectives is not the same in every process: they go by name.

A lost process: `initialize` sets JAX's heartbeat timeout; when a process stops sending heartbeats
(or the coordinator dies) JAX's client ends every other process (a C++ fatal error, SIGABRT).
The command line runs each process under a small supervisor that turns that into one line and exit
2 (gi_oracle.cli.distributed).
"""

import io
import os

import numpy as np


SHUTDOWN_WAIT_S = 24 * 3600  # at exit, the others wait for process 0 to write its outputs (a dead one ends it sooner)


class ProcessesError(ValueError):
    """The processes of a distributed run disagree or cannot be started (a message, exit 2)."""


def count() -> int:
    """Processes in this run (1 without jax.distributed)."""
    import jax

    return jax.process_count()


def index() -> int:
    """This process's index, 0 … count() − 1 (process 0 writes the outputs)."""
    import jax

    return jax.process_index()


def is_root() -> bool:
    return index() == 0


def cluster_environment(environ=os.environ) -> bool:
    """Whether this process was started as one task of several by SLURM or Open MPI, where
    jax.distributed.initialize() finds the coordinator and the ranks by itself."""

    def more_than_one(name):
        text = environ.get(name, "").strip()
        return text.isdigit() and int(text) > 1

    return more_than_one("SLURM_NTASKS") or more_than_one("OMPI_COMM_WORLD_SIZE")


def initialize(coordinator=None, num_processes=None, process_id=None, *, heartbeat_timeout=100,
               initialization_timeout=300):
    """jax.distributed.initialize with CPU collectives over gloo (before JAX's backends start);
    without a coordinator, JAX finds SLURM's or Open MPI's settings itself."""
    import jax

    try:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except (AttributeError, KeyError, ValueError):  # a JAX without the option: its default
        pass
    jax.distributed.initialize(coordinator, num_processes, process_id,
                               heartbeat_timeout_seconds=int(heartbeat_timeout),
                               initialization_timeout=int(initialization_timeout),
                               shutdown_timeout_seconds=SHUTDOWN_WAIT_S)
    _cache_from_every_process()


def _cache_from_every_process():
    """Let every process write JAX's persistent compilation cache, not process 0 alone (JAX's rule,
    against write contention on one key): a local program's key holds its device's id, which is
    process k's own (k·2048 on CPU), so without this every other process compiled its programs
    again on every run (docs/performance.md §Runtime). The keys differ by process, so the writes do
    not contend. Private JAX API: where it is missing, nothing changes."""
    try:
        from jax._src import compiler, distributed
    except ImportError:
        return
    write = getattr(compiler, "_cache_write", None)
    if write is None or getattr(write, "_every_process", False):
        return

    def write_from_any_process(*args, **kwargs):
        state = distributed.global_state
        own, state.process_id = state.process_id, 0
        try:
            return write(*args, **kwargs)
        finally:
            state.process_id = own

    write_from_any_process._every_process = True
    compiler._cache_write = write_from_any_process


def share(n_units, processes=None, me=None) -> np.ndarray:
    """The units this process takes of 0 … n_units − 1: u ≡ index (mod count)."""
    processes = count() if processes is None else processes
    me = index() if me is None else me
    return np.arange(me, n_units, processes)


def _to_bytes(arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, *[np.asarray(a) for a in arrays])
    return buf.getvalue()


def _from_bytes(data: bytes):
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return [z[f"arr_{k}"] for k in range(len(z.files))]


_gathers = [0]  # gathers so far: every process makes the same calls in the same order
WAIT_MS = 7 * 24 * 3600 * 1000  # a barrier waits for slow peers; lost ones end the run by heartbeat


def _in_step():
    """Wait for every process at the coordinator (a barrier of its own name) before a collective:
    gloo's own rendezvous gives up after 30 s, and a process may finish its share minutes before
    another."""
    from jax._src import distributed

    _gathers[0] += 1
    client = distributed.global_state.client
    if client is not None:
        client.wait_at_barrier(f"gi-oracle-gather-{_gathers[0]}", WAIT_MS)


def allgather_bytes(data: bytes, name=None) -> list:
    """Every process's `data`, in process order, in every process. From the main thread by a
    collective (every process makes the same gathers in the same order there); from another thread
    (work running beside the main thread's, whose gathers may come in another order in each process)
    through the coordinator's key-value store under `name`, which must then be unique in the run."""
    import threading

    from jax.experimental import multihost_utils

    if threading.current_thread() is not threading.main_thread():
        if name is None:
            raise ProcessesError("a gather outside the main thread needs a name")
        return _allgather_by_name(data, name)
    _in_step()
    sizes = np.asarray(multihost_utils.process_allgather(np.array([len(data)], np.int32))).reshape(-1)
    # lengths rounded up to a power of two: the gather compiles once for most calls, not per length
    padded = 1 << max(int(sizes.max()) - 1, 1).bit_length()
    mine = np.zeros(padded, np.uint8)
    mine[:len(data)] = np.frombuffer(data, np.uint8)
    every = np.asarray(multihost_utils.process_allgather(mine)).reshape(len(sizes), padded)
    return [every[p, :int(sizes[p])].tobytes() for p in range(len(sizes))]


def _allgather_by_name(data, name):
    from jax._src import distributed

    client = distributed.global_state.client
    client.key_value_set_bytes(f"gi-oracle/{name}/{index()}", data)
    return [client.blocking_key_value_get_bytes(f"gi-oracle/{name}/{p}", WAIT_MS) for p in range(count())]


def allgather_arrays(arrays, name=None) -> list:
    """Every process's list of host arrays (any shapes and dtypes, exactly), in process order
    (`name`: see allgather_bytes)."""
    return [_from_bytes(b) for b in allgather_bytes(_to_bytes(arrays), name)]


def gather_units(n_units, mine, processes=None, name=None):
    """Stack the per-unit results of all processes in unit order: `mine` is this process's list
    of arrays, one entry per unit of `share(n_units)`, each stacked along a leading axis
    (units, ...). Returns the arrays of all n_units units in order, in every process."""
    processes = count() if processes is None else processes
    every = allgather_arrays(mine, name)
    out = []
    for k in range(len(mine)):
        first = every[0][k]
        whole = np.empty((n_units,) + first.shape[1:], first.dtype)
        for p in range(processes):
            whole[p::processes] = every[p][k]
        out.append(whole)
    return out
