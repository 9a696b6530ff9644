"""Many calls of one compiled kernel (radiosity's form-factor tiles, shadow rays), on every local
device at once and shared by the processes of a run; and work beside the main thread.
"""

import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from functools import partial

import jax
import numpy as np

from . import describe, jit, pmap, processes

IN_FLIGHT = 2  # calls queued on each device before the oldest result is read back


def _async_dispatch():
    """Whether JAX dispatches CPU computations asynchronously (its default), or runs them in the
    calling thread (the command line's choice for the commands that render)."""
    try:
        return bool(jax.config.read("jax_cpu_enable_async_dispatch"))
    except (AttributeError, KeyError):  # a JAX without the option dispatches asynchronously
        return True


_PROGRAMS = {}


def _program(fn, static, mapped):
    """fn with its static options (sorted items) as a program (reference.execution): mapped over
    the local devices, every argument with a leading device axis, or for one device."""
    key = (fn, static, mapped)
    if key not in _PROGRAMS:
        bound = partial(fn, **dict(static))
        _PROGRAMS[key] = (pmap(describe(fn), bound, static, mapped=None) if mapped
                          else jit(describe(fn), bound, static))
    return _PROGRAMS[key]


def spread(fn, shared, jobs, consume, depth=IN_FLIGHT, **static):
    """fn(*shared, *args, **static) (a compiled function) for each job (args, tag) of `jobs`, on
    all local devices at once, up to `depth` calls in flight per device; each result goes to
    consume(tag, NumPy output) in order, in the calling thread. `shared`: a tuple of inputs every
    job reads (host arrays).

    XLA runs one program on about one core, so a host device per core (the command line's
    default) runs them side by side: with asynchronous dispatch, as one program mapped over the
    devices (`jax.pmap`: compiled once for all of them), the calls of n jobs at a time in flight;
    with CPU work run in the calling thread, a thread per device calls the function compiled for
    its device (a program mapped over devices would then run them one after another). The numbers
    do not depend on the device count: every job is the same program on the same inputs.

    In a distributed run (`jax.distributed`, `processes`) job m runs on process m mod P
    and every result is gathered into every process before `consume` sees them all, in order: the
    processes then go on alike, with the numbers of one process."""
    if processes.count() > 1 and not isinstance(jobs, _local):
        return _spread_over_processes(fn, shared, jobs, consume, depth, static)

    n = jax.local_device_count()
    pending = deque()

    def collect():
        tags, out = pending.popleft()
        out = out.result() if hasattr(out, "result") else jax.tree_util.tree_map(np.asarray, out)
        for k, tag in enumerate(tags):
            consume(tag, jax.tree_util.tree_map(lambda a: a[k], out))

    if _async_dispatch():
        f = _program(fn, tuple(sorted(static.items())), mapped=True)
        stacked = jax.tree_util.tree_map(lambda a: np.stack([np.asarray(a)] * n), tuple(shared))
        batch = []

        def launch():
            args = [a for a, _ in batch] + [batch[-1][0]] * (n - len(batch))  # a device repeats the last job
            stack = jax.tree_util.tree_map(lambda *x: np.stack(x), *args)
            pending.append(([t for _, t in batch], f(*stacked, *stack)))
            batch.clear()

        for job in jobs:
            batch.append(job)
            if len(batch) == n:
                launch()
                if len(pending) > depth:
                    collect()
        if batch:
            launch()
        while pending:
            collect()
        return

    devices = jax.local_devices()
    placed = [jax.device_put(tuple(shared), d) for d in devices]
    call = _program(fn, tuple(sorted(static.items())), mapped=False)

    def run(k, args):
        out = call(*placed[k], *jax.device_put(args, devices[k]))
        return jax.tree_util.tree_map(lambda a: np.asarray(a)[None], out)

    pools = [ThreadPoolExecutor(1) for _ in devices]
    try:
        for m, (args, tag) in enumerate(jobs):
            k = m % n
            pending.append(([tag], pools[k].submit(run, k, args)))
            if len(pending) > depth * n:
                collect()
        while pending:
            collect()
    finally:
        for pool in pools:
            pool.shutdown(wait=True, cancel_futures=True)


def _spread_over_processes(fn, shared, jobs, consume, depth, static):
    """`spread` with this process's share of the jobs, the results gathered (see `spread`)."""
    me, n_proc = processes.index(), processes.count()
    tags, mine = [], []
    for m, (args, tag) in enumerate(jobs):
        tags.append(tag)
        if m % n_proc == me:
            mine.append((args, m))
    results = {}
    spread(fn, shared, _local(mine), lambda m, out: results.__setitem__(m, out), depth, **static)
    outs = [results[m] for _, m in mine]
    tree = jax.tree_util.tree_structure(outs[0]) if outs else None
    leaves = [np.stack(x) for x in zip(*(jax.tree_util.tree_leaves(o) for o in outs))]
    every = processes.allgather_arrays(leaves, _gather_name(fn))
    width = max(len(e) for e in every)
    for m, tag in enumerate(tags):
        p, k = m % n_proc, m // n_proc
        got = [leaf[k] for leaf in every[p]]
        if tree is not None:
            consume(tag, jax.tree_util.tree_unflatten(tree, got))
        else:  # this process ran no job: the result's structure is its leaves'
            consume(tag, got[0] if width == 1 else tuple(got))


_GATHERS = {}  # spreads of each kernel so far, for the names of their gathers


def _gather_name(fn):
    """A name for the gather of a spread outside the main thread, the same in every process: the
    kernel and how many such spreads of it came before (one side thread at a time calls them, in
    the same order in every process)."""
    if threading.current_thread() is threading.main_thread():
        return None  # the main thread's gathers are collectives, in program order
    name = describe(fn)
    _GATHERS[name] = _GATHERS.get(name, 0) + 1
    return f"{name}#{_GATHERS[name]}"


class _local(list):
    """Jobs already shared out: `spread` runs them here (a list is not re-shared)."""


@contextmanager
def beside(fn, *args, **kwargs):
    """fn(*args, **kwargs) in another thread while the block runs (a compilation, or work that
    needs no device the block uses): yields its future, which the block may wait on."""
    with ThreadPoolExecutor(1) as pool:
        yield pool.submit(fn, *args, **kwargs)
