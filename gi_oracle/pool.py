"""One supervised worker pool: tasks in child processes, each under a wall-clock limit, every task
a result, in the order of submission.

`run` runs commands (`gi-oracle check` of one student), one child each, `jobs` at once: a command
out of time is killed, and one that could not be started is started again. `call` runs a Python
function over a list of arguments in `jobs` long-lived worker processes, one argument at a time
each, so that a worker's imports are paid once, not once per task. A worker is started in a
session of its own: one whose task is out of time is killed with its whole process group, so
nothing the task started goes on, and a fresh worker takes its place. A task whose worker dies
under it is run again in a fresh worker (the death may be another's doing: a kill, the machine's
OOM killer), and fails with the death if it dies there too. A worker that cannot start is started
again, at most `retries` times in a row; past that the tasks left fail as "lost".

The children are started by `subprocess`, not `multiprocessing`: a Dask nanny's worker is a daemon
process, which may start no multiprocessing child, and one mechanism then serves every caller
(`grade --class`, `check --class` and their tasks on a cluster). It is library machinery beside
the package's layers, importing nothing of the oracle.
"""

import collections
import importlib
import os
import pickle
import selectors
import signal
import struct
import subprocess
import sys
import tempfile
import time
from typing import NamedTuple, Optional

POLL_S = 0.05  # how often the workers are looked at: short beside any worker's start-up
RETRIES = 2  # starts more of a child that could not start, in a row
STARTUP_S = 120.0  # a worker not ready by then (its imports) is lost


class Child(NamedTuple):
    """One command: its command line, its standard input (text), environment (None: this process's),
    folder (None: this one's) and seconds it may run before it is killed (None: no limit)."""

    argv: list
    stdin: str = ""
    env: Optional[dict] = None
    cwd: Optional[str] = None
    timeout: Optional[float] = None


class Exit(NamedTuple):
    """How a command ended: its status (negative: the signal that ended it; None when it was killed
    for its time or never started), its standard output and error, and which of the two it was."""

    returncode: Optional[int]
    stdout: str = ""
    stderr: str = ""
    timed_out: bool = False
    lost: bool = False


def _kill_group(process):
    """SIGKILL a worker's session (everything it started) and reap it."""
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait()


def _run_one(child, retries):
    """One command's Exit, run here (subprocess.run: killed at its limit); a command that could not
    be started at all (too many processes, no memory) is started again, at most `retries` times."""
    for attempt in range(retries + 1):
        try:
            done = subprocess.run(child.argv, input=child.stdin, capture_output=True, text=True, errors="replace",
                                  env=child.env, cwd=child.cwd, timeout=child.timeout)
        except subprocess.TimeoutExpired:
            return Exit(None, timed_out=True)
        except OSError as e:
            if attempt == retries:
                return Exit(None, "", f"{type(e).__name__}: {e}", lost=True)
            continue
        return Exit(done.returncode, done.stdout or "", done.stderr or "")


def run(children, *, jobs=1, retries=RETRIES, on_exit=None):
    """[Exit] of every Child, in their order, at most `jobs` at once (a thread each, waiting on its
    command); on_exit(k, exit) as each ends, in the thread that waited on it."""
    import concurrent.futures

    def one(k):
        exit = _run_one(children[k], retries)
        if on_exit:
            on_exit(k, exit)
        return exit

    if len(children) <= 1 or jobs <= 1:
        return [one(k) for k in range(len(children))]
    with concurrent.futures.ThreadPoolExecutor(max_workers=jobs) as threads:
        return list(threads.map(one, range(len(children))))


class Result(NamedTuple):
    """A function's outcome in a worker: its value, or why there is none: `failure` is "time" (killed
    at its limit), "memory" (MemoryError under the limit), "died" (its worker ended under it, twice;
    `detail` says how), "lost" (no worker could start) or "error" (it raised; `detail`: the exception
    in one line)."""

    value: object = None
    failure: str = ""
    detail: str = ""


_READY = "ready"


def _send(stream, message):
    data = pickle.dumps(message)
    stream.write(struct.pack("<Q", len(data)) + data)
    stream.flush()


def _receive(stream):
    """The next message on a blocking stream; None at its end."""
    head = stream.read(8)
    if len(head) < 8:
        return None
    data = stream.read(struct.unpack("<Q", head)[0])
    return pickle.loads(data)


class _Worker:
    """One worker of `call`: tasks in on its standard input, results out on its standard output."""

    def __init__(self, request, env):
        self.ready, self.task, self.since, self.buffer = False, None, None, b""
        self.started = time.monotonic()
        self.process = subprocess.Popen([sys.executable, "-c", "from gi_oracle.pool import _serve; _serve()", request],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                        start_new_session=True)
        os.set_blocking(self.process.stdout.fileno(), False)

    def give(self, k, arg):
        self.task, self.since = k, time.monotonic()
        _send(self.process.stdin, (k, arg))

    def messages(self):
        """The messages that have arrived whole; None once the worker's output has ended."""
        try:
            data = os.read(self.process.stdout.fileno(), 1 << 20)
        except BlockingIOError:  # woken with nothing to read after all
            return []
        if not data:
            return None
        self.buffer += data
        out = []
        while len(self.buffer) >= 8:
            size = struct.unpack("<Q", self.buffer[:8])[0]
            if len(self.buffer) < 8 + size:
                break
            out.append(pickle.loads(self.buffer[8:8 + size]))
            self.buffer = self.buffer[8 + size:]
        return out

    def kill(self):
        _kill_group(self.process)
        self.close()

    def close(self):
        for stream in (self.process.stdin, self.process.stdout):
            try:
                stream.close()
            except OSError:  # the worker is gone: nothing more to say to it
                pass


def _death(code):
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            pass
    return f"exit status {code}"


def call(function, args, *, jobs=1, timeout=None, memory_limit=0, preload=(), env=None, retries=RETRIES,
         on_result=None):
    """[Result] of function(a) for every a of `args`, in their order, by at most `jobs` workers.

    A worker imports the modules `preload` names, then limits its address space to `memory_limit`
    bytes (0: none), then takes tasks one at a time: `timeout` seconds (None: none) count from the
    moment it is given one. `function` (found by import in the worker, on this process's sys.path),
    the args and the values must pickle. on_result(k, result) here as each ends."""
    results, deaths = [None] * len(args), [0] * len(args)
    waiting, workers, failed_starts = collections.deque(range(len(args))), [], 0

    def finished(k, result):
        results[k] = result
        if on_result:
            on_result(k, result)

    with tempfile.TemporaryDirectory(prefix="gi-oracle-call-") as tmp, selectors.DefaultSelector() as selector:
        request = os.path.join(tmp, "request")
        with open(request, "wb") as f:
            pickle.dump(list(sys.path), f)
            pickle.dump((function, tuple(preload), memory_limit), f)

        def retire(worker, kill):
            selector.unregister(worker.process.stdout)
            workers.remove(worker)
            worker.kill() if kill else worker.close()

        try:
            while waiting or any(w.task is not None for w in workers):
                busy = sum(w.task is not None for w in workers)
                while len(workers) < min(max(1, jobs), len(waiting) + busy) and failed_starts <= retries:
                    try:
                        worker = _Worker(request, env)
                    except OSError:  # no process (too many, no memory): started again, a few times
                        failed_starts += 1
                        continue
                    workers.append(worker)
                    selector.register(worker.process.stdout, selectors.EVENT_READ, worker)
                if failed_starts > retries and not workers:
                    while waiting:
                        finished(waiting.popleft(), Result(failure="lost"))
                    break
                for worker in workers:
                    if worker.ready and worker.task is None and waiting:
                        k = waiting.popleft()
                        try:
                            worker.give(k, args[k])
                        except OSError:  # it died before its task reached it: the task waits for another
                            worker.task = None
                            waiting.appendleft(k)
                for key, _ in selector.select(POLL_S):
                    worker = key.data
                    messages = worker.messages()
                    for message in messages or ():
                        if message == _READY:
                            worker.ready, failed_starts = True, 0
                        else:
                            k, result = message
                            worker.task = None
                            finished(k, result)
                    if messages is None:  # its output ended: the worker is gone
                        k = worker.task
                        retire(worker, kill=True)
                        if k is not None:
                            deaths[k] += 1
                            if deaths[k] <= 1:  # once more, in a fresh worker, before it is failed
                                waiting.appendleft(k)
                            else:
                                finished(k, Result(failure="died", detail=_death(worker.process.returncode)))
                        elif not worker.ready:
                            failed_starts += 1
                now = time.monotonic()
                for worker in list(workers):
                    if worker.task is not None and timeout is not None and now - worker.since > timeout:
                        k = worker.task
                        retire(worker, kill=True)
                        finished(k, Result(failure="time"))
                    elif not worker.ready and now - worker.started > STARTUP_S:
                        retire(worker, kill=True)
                        failed_starts += 1
        finally:  # done or interrupted: no worker outlives the pool
            for worker in list(workers):
                retire(worker, kill=True)
    return results


def _serve():
    """A worker of `call`: its request file is its one argument; tasks arrive on its standard input
    and results leave on its standard output, which the task's own prints never reach."""
    with open(sys.argv[1], "rb") as f:
        sys.path[:] = pickle.load(f)  # the caller's, so that its function imports here as there
        function, preload, memory_limit = pickle.load(f)
    tasks, results = os.fdopen(os.dup(0), "rb"), os.fdopen(os.dup(1), "wb")
    os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
    os.dup2(2, 1)  # a print goes to the standard error, not into a result
    for name in preload:
        importlib.import_module(name)
    if memory_limit:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (memory_limit, memory_limit))
    _send(results, _READY)
    while (task := _receive(tasks)) is not None:
        k, arg = task
        try:
            result = Result(function(arg))
        except MemoryError:
            result = Result(failure="memory")
        except BaseException as e:  # noqa: B036  (its words go to the caller, whatever it was)
            result = Result(failure="error", detail=f"{type(e).__name__}: {e}")
        try:
            _send(results, (k, result))
        except (pickle.PicklingError, TypeError, AttributeError) as e:
            _send(results, (k, Result(failure="error", detail=f"its value does not pickle: {e}")))
