"""Running untrusted student code in a separate process, with a time and a memory limit (contract §6).

Two kinds of submission speak the same JSON-lines protocol (see student_worker.py):

- a Python module, run by the worker `python -I -m gi_oracle.validators.student_worker STUDENT.py`,
  which says on start which functions the module defines;
- any program (`--exec "CMD"`, run by /bin/sh): C++, Rust, Java ... reading
  `{"id": 1, "fn": "reflect", "args": [[...], [...]]}` lines on stdin and writing
  `{"id": 1, "result": [...]}` (`null` for None) or `{"id": 1, "error": "..."}` on stdout.
  Which functions it has is found by one probe call each (a valid call, see PROBE_ARGS): an error
  answer ("unknown function", "not implemented", ...) means absent; an answer means present; a
  crash, hang or garbled line means present and failed at once. `--functions` skips the probes.

Every call has a wall-clock limit; the process's address space is capped with RLIMIT_AS, set by
`resource.setrlimit` in a small launcher that then execs the program (see `limited`). A crash,
a hang, a line that is not a JSON answer or a wrong id ends that call with `CallFailed` and a message
that says which; the process is killed (its whole process group) and started afresh for the next
call, so one bad answer never stops the rest of the check.
"""

import collections
import json
import os
import re
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping

import numpy as np

from .student_worker import FUNCTIONS, SIGNATURES

DEFAULT_TIME_LIMIT_S = 2.0  # per call; student geometry answers in microseconds
DEFAULT_STARTUP_S = 10.0  # extra time for the first call after a (re)start: interpreter, JVM ...
DEFAULT_MEMORY_MB = 4096
MAX_LINE_BYTES = 1 << 20
STDERR_TAIL_LINES = 20

# one valid call per function, for probing a program: a ray straight down onto the plane z = 0
PROBE_ARGS = {
    "reflect": ([0.6, 0.0, -0.8], [0.0, 0.0, 1.0]),
    "refract": ([0.6, 0.0, -0.8], [0.0, 0.0, 1.0], 1.0, 1.5),
    "intersect_sphere": ([0.0, 0.0, 5.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0], 1.0),
    "intersect_triangle": ([0.25, 0.25, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0],
                           [0.0, 1.0, 0.0]),
    "shade_phong": ([0.0, 0.0, 1.0], [0.0, 0.6, 0.8], [0.0, -0.6, 0.8], [0.1, 0.1, 0.1],
                    [0.5, 0.5, 0.5], [0.5, 0.5, 0.5], 10.0, [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]),
    "fresnel_dielectric": (0.8, 1.0, 1.5),
}


class CallFailed(Exception):
    """A call got no usable answer. `kind`: error (the code raised), timeout, crash, memory, garbage.

    `restarted` is True when the process had to be killed or had died (everything but `error`).
    """

    def __init__(self, kind, message):
        super().__init__(message)
        self.kind = kind
        self.message = message
        self.restarted = kind != "error"


class StudentImportError(Exception):
    """The submission could not be started: the module does not import, or the worker died at once."""


# Sets the limits, then becomes the program (os.execv): setrlimit(RLIMIT_AS) happens before the
# student's code runs, and no Python code runs in a forked child of this (JAX-threaded) process, as a
# preexec_fn would (fork in a multithreaded process may deadlock the child).
_LIMIT_THEN_EXEC = (
    "import os, resource, sys\n"
    "limit = int(sys.argv[1])\n"
    "if limit > 0:\n"
    "    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))\n"
    "resource.setrlimit(resource.RLIMIT_CORE, (0, 0))\n"
    "os.execv(sys.argv[2], sys.argv[2:])\n"
)


def limited(argv, memory_mb):
    """argv run under an address-space cap of `memory_mb` MiB (0 or None: no cap) and no core files."""
    limit = int(memory_mb or 0) * 1024 * 1024
    return [sys.executable, "-I", "-S", "-c", _LIMIT_THEN_EXEC, str(limit), *argv]


def _shorten(text, limit=160):
    text = text if isinstance(text, str) else text.decode("utf-8", "replace")
    text = text.strip()
    return text if len(text) <= limit else text[:limit] + "…"


class StudentProcess:
    """One student process speaking JSON lines; restarted after every crash, hang or garbled answer."""

    def __init__(self, argv, *, label, cwd=None, time_limit=DEFAULT_TIME_LIMIT_S,
                 startup_s=DEFAULT_STARTUP_S, memory_mb=DEFAULT_MEMORY_MB, handshake=False):
        self.argv = list(argv)
        self.label = label
        self.cwd = cwd
        self.time_limit = float(time_limit)
        self.startup_s = float(startup_s)
        self.memory_mb = memory_mb
        self.handshake = handshake
        self.starts = 0
        self.functions = None  # from the worker's handshake
        self.last_status = None  # exit status of the last process that died
        self._proc = None
        self._buffer = b""
        self._stderr = collections.deque(maxlen=STDERR_TAIL_LINES)
        self._stderr_thread = None
        self._fresh = False
        self._next_id = 0

    # -- process life ------------------------------------------------------------------------
    def _spawn(self):
        env = dict(os.environ)
        # one thread each: a BLAS thread pool reserves address space the memory cap would refuse
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = "1"
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        env["PYTHONUNBUFFERED"] = "1"
        self._proc = subprocess.Popen(
            limited(self.argv, self.memory_mb), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, cwd=self.cwd, env=env, bufsize=0, start_new_session=True)
        self.starts += 1
        self._buffer = b""
        self._stderr = collections.deque(maxlen=STDERR_TAIL_LINES)
        self._stderr_thread = threading.Thread(target=self._drain_stderr, args=(self._proc, self._stderr),
                                               daemon=True)
        self._stderr_thread.start()
        self._fresh = True

    @staticmethod
    def _drain_stderr(proc, tail):
        for line in iter(lambda: proc.stderr.readline(4096), b""):
            tail.append(line.decode("utf-8", "replace").rstrip())

    def start(self):
        """Start the process (and, for the module worker, read its handshake)."""
        self._spawn()
        if not self.handshake:
            return
        deadline = time.monotonic() + self.startup_s + self.time_limit
        try:
            line = self._read_line(deadline)
            message = json.loads(line)
            if not isinstance(message, dict) or "ready" not in message:
                raise ValueError(line)
        except _Timeout:
            self.kill()
            raise StudentImportError(f"{self.label} did not start within {self.startup_s + self.time_limit:g} s "
                                     "(does importing it run a long computation?)")
        except _EndOfOutput:
            _, why = self._death_message()
            raise StudentImportError(f"{self.label} could not be started: it {why}")
        except ValueError:
            self.kill()
            raise StudentImportError(f"{self.label}: the worker wrote no handshake")
        if not message["ready"]:
            self.kill()
            raise StudentImportError(f"{self.label} could not be imported: {message.get('error')}")
        self.functions = [f for f in message.get("functions", []) if f in SIGNATURES]
        self._fresh = False

    def alive(self):
        return self._proc is not None and self._proc.poll() is None

    def kill(self):
        """Kill the process and everything it started (its own process group)."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
        for stream in (proc.stdin, proc.stdout, proc.stderr):
            try:
                stream.close()
            except OSError:
                pass

    close = kill

    # -- reading -----------------------------------------------------------------------------
    def _read_line(self, deadline):
        fd = self._proc.stdout.fileno()
        while True:
            end = self._buffer.find(b"\n")
            if end >= 0:
                line, self._buffer = self._buffer[:end], self._buffer[end + 1:]
                return line
            if len(self._buffer) > MAX_LINE_BYTES:
                raise _Garbage(self._buffer[:200])
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise _Timeout()
            readable, _, _ = select.select([fd], [], [], remaining)
            if not readable:
                continue
            chunk = os.read(fd, 65536)
            if not chunk:
                raise _EndOfOutput()
            self._buffer += chunk

    def _death_message(self):
        """Why the process ended, with its last words on stderr."""
        proc = self._proc
        status = None
        if proc is not None:
            try:
                status = proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                status = None
            if self._stderr_thread is not None:
                self._stderr_thread.join(timeout=1)
        self.last_status = status
        tail = [line for line in self._stderr if line.strip()]
        last = _shorten(tail[-1]) if tail else ""
        self.kill()
        text = "\n".join(tail[-5:])
        if re.search(r"MemoryError|bad_alloc|out of memory|Cannot allocate memory|memory allocation failed|"
                     r"Could not reserve enough space", text, re.IGNORECASE):
            return "memory", f"ran out of memory (limit {self.memory_mb} MiB)" + (f": {last}" if last else "")
        if status is None:
            why = "closed its output"
        elif status < 0:
            try:
                name = signal.Signals(-status).name
            except ValueError:
                name = f"signal {-status}"
            why = f"was killed by {name}"
            if -status in (signal.SIGSEGV, signal.SIGBUS, signal.SIGABRT) and self.memory_mb:
                why += f" (a crash, possibly memory: the limit is {self.memory_mb} MiB)"
        elif 128 < status < 128 + 65 and self.argv[:2] == ["/bin/sh", "-c"]:
            try:  # the shell reports a command killed by signal N as status 128 + N
                name = signal.Signals(status - 128).name
            except ValueError:
                name = f"signal {status - 128}"
            why = f"was killed by {name} (exit status {status})"
        else:
            why = f"exited with status {status}"
        return "crash", f"crashed: the process {why}" + (f"; its last words: {last}" if last else "")

    # -- calling -----------------------------------------------------------------------------
    def call(self, fn, args):
        """Send one call and return the decoded JSON result; CallFailed when there is none."""
        if not self.alive():
            if self._proc is not None:
                self.kill()
            try:
                self.start()
            except StudentImportError as exc:
                raise CallFailed("crash", f"could not be restarted: {exc}") from None
        self._next_id += 1
        call_id = self._next_id
        limit = self.time_limit + (self.startup_s if self._fresh else 0.0)
        request = json.dumps({"id": call_id, "fn": fn, "args": args}, allow_nan=True) + "\n"
        try:
            self._proc.stdin.write(request.encode())
            self._proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            kind, message = self._death_message()
            raise CallFailed(kind, message) from None
        deadline = time.monotonic() + limit
        while True:
            try:
                raw = self._read_line(deadline)
            except _Timeout:
                self.kill()
                raise CallFailed("timeout", f"did not answer within {limit:g} s (a hang?)") from None
            except _EndOfOutput:
                kind, message = self._death_message()
                raise CallFailed(kind, message) from None
            except _Garbage as exc:
                self.kill()
                raise CallFailed("garbage", f"wrote a line over {MAX_LINE_BYTES} bytes: "
                                            f"{_shorten(exc.args[0])!r}") from None
            try:
                message = json.loads(raw)
            except ValueError:
                self.kill()
                raise CallFailed("garbage", f"wrote a line that is not a JSON answer: {_shorten(raw)!r}") from None
            if not isinstance(message, dict) or ("result" not in message and "error" not in message):
                self.kill()
                raise CallFailed("garbage", f"wrote {_shorten(raw)!r}, not {{\"id\": {call_id}, \"result\": ...}}")
            if message.get("id") != call_id:
                if isinstance(message.get("id"), int) and message["id"] < call_id:
                    continue  # a late answer to an earlier call
                self.kill()
                raise CallFailed("garbage", f"answered with id {message.get('id')!r}, expected {call_id}")
            self._fresh = False
            if "error" in message:
                raise CallFailed("error", f"raised {_shorten(str(message['error']), 300)}")
            return message["result"]


class _Timeout(Exception):
    pass


class _EndOfOutput(Exception):
    pass


class _Garbage(Exception):
    pass


def _to_json(value):
    if isinstance(value, np.ndarray):
        return value.astype(np.float64).tolist()
    if isinstance(value, (np.floating, np.integer)):
        return float(value)
    return value


def _from_json(value):
    """JSON answer → float, float64 array (a flat list of numbers) or the value as it came."""
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        return np.asarray(value, dtype=np.float64)
    return value


class StudentImplementation(Mapping):
    """The functions of a submission as a mapping name → callable (numpy in, numpy out, None for None).

    A callable raises `CallFailed` when the process gives no usable answer. `probe_failures` holds,
    for a program, the functions whose probe call already crashed or hung (each fails at once).
    """

    def __init__(self, process, functions, label, probe_failures=None):
        self.process = process
        self.label = label
        self._functions = tuple(f for f in FUNCTIONS if f in set(functions))
        self.probe_failures = dict(probe_failures or {})
        self.absent_reasons = {}  # function → why it counts as absent (a program's probe answer)

    def __getitem__(self, name):
        if name not in self._functions:
            raise KeyError(name)

        def call(*args):
            return _from_json(self.process.call(name, [_to_json(a) for a in args]))

        call.__name__ = name
        return call

    def __iter__(self):
        return iter(self._functions)

    def __len__(self):
        return len(self._functions)

    def close(self):
        self.process.kill()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_module(path, *, time_limit=DEFAULT_TIME_LIMIT_S, memory_mb=DEFAULT_MEMORY_MB,
                startup_s=DEFAULT_STARTUP_S):
    """A student's Python module, imported in the worker process. StudentImportError if it does not import."""
    path = os.path.abspath(path)
    argv = [sys.executable, "-I", "-m", "gi_oracle.validators.student_worker", path]
    process = StudentProcess(argv, label=os.path.basename(path), cwd=os.path.dirname(path),
                             time_limit=time_limit, startup_s=startup_s, memory_mb=memory_mb,
                             handshake=True)
    process.start()
    return StudentImplementation(process, process.functions, os.path.basename(path))


def open_program(command, *, functions=None, time_limit=DEFAULT_TIME_LIMIT_S, memory_mb=DEFAULT_MEMORY_MB,
                 startup_s=DEFAULT_STARTUP_S, cwd=None):
    """Any program speaking the JSON-lines protocol (`--exec`), run by /bin/sh.

    With `functions` given those are taken as present; otherwise each function is probed once.
    """
    process = StudentProcess(["/bin/sh", "-c", command], label=command, cwd=cwd, time_limit=time_limit,
                             startup_s=startup_s, memory_mb=memory_mb)
    if functions is not None:
        return StudentImplementation(process, functions, command)
    present, failures, absent = [], {}, {}
    for fn in FUNCTIONS:
        try:
            process.call(fn, list(PROBE_ARGS[fn]))
        except CallFailed as exc:
            if exc.kind == "crash" and process.last_status in (126, 127) and not present:
                # the shell could not run the command at all: unusable input, not a failed check
                raise StudentImportError(f"could not run {command!r}: {exc.message}") from None
            if exc.kind == "error":  # an error answer: the program does not offer this function
                answer = exc.message[len("raised "):] if exc.message.startswith("raised ") else exc.message
                absent[fn] = f"not offered: the probe call answered {_shorten(answer, 120)!r}"
                continue
            failures[fn] = exc  # a crash, hang or garbled answer: present, and failed at once
        present.append(fn)
    implementation = StudentImplementation(process, present, command, failures)
    implementation.absent_reasons = absent
    return implementation
