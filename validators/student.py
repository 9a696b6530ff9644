"""Running untrusted student code in a sandbox, with a time and a memory limit (the student functions (docs/student_functions.md)).

Two kinds of submission speak the same JSON-lines protocol (see student_worker.py):

- a Python module, run by the worker `python -I -B student_worker.py STUDENT.py`, which says on
  start which functions the module defines;
- any program (`--exec "CMD"`, run by /bin/sh): C++, Rust, Java ... reading
  `{"id": 1, "fn": "reflect", "args": [[...], [...]]}` lines on stdin and writing
  `{"id": 1, "result": [...]}` (`null` for None) or `{"id": 1, "error": "..."}` on stdout.
  Which functions it has is found by one probe call each (a valid call, see PROBE_ARGS): an error
  answer ("unknown function", "not implemented", ...) means absent; an answer means present; a
  crash, hang or garbled line means present and failed at once. `--functions` skips the probes.

Both run in a validators.sandbox.Sandbox: no network, no file of the teacher's but a private copy of
the submission's folder (read-only), only the standard library and NumPy, limits on memory, CPU,
processes and output. Every call has a wall-clock limit, and a Deadline may bound the whole check
(the calls after it fail at once, "not run: the check's time limit (N s) was reached"). A crash, a hang, a line that is not a JSON answer or a wrong id
ends that call with `CallFailed` and a message that says which; the process is killed (with every
process it started) and started afresh for the next call, so one bad answer never stops the rest of
the check. Whatever the student's code writes reaches a message only through `printable`: control
characters shown as escapes, the length capped.
"""

import json
import os
import re
import select
import signal
import subprocess
import sys
import threading
import time
import unicodedata
from collections.abc import Mapping

import numpy as np

from . import sandbox as sandboxes
from .student_worker import FUNCTIONS, SIGNATURES

DEFAULT_TIME_LIMIT_S = 2.0  # per call; student geometry answers in microseconds
DEFAULT_STARTUP_S = 10.0  # extra time for the first call after a (re)start: interpreter, JVM ...
DEFAULT_MEMORY_MB = 4096
MAX_LINE_BYTES = 1 << 20
MAX_OUTPUT_BYTES = 64 << 20  # all a process may write on stdout before it is killed
MAX_LATE_ANSWERS = 100  # answers to earlier calls skipped while waiting for one call's answer
STDERR_TAIL_BYTES = 8192  # what is kept of stderr (the last words); the rest is read and dropped
MAX_TEXT = 300  # characters of the student's text in one message
WORKER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "student_worker.py")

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
    "intersect_mesh": ([0.25, 0.25, 1.0], [0.0, 0.0, -1.0], [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
                       [[0, 1, 2]]),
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


class Deadline:
    """The time limit of a whole check: after it every call fails at once, with `message`."""

    def __init__(self, seconds):
        self.seconds = float(seconds)
        self.end = time.monotonic() + self.seconds
        self.message = f"not run: the check's time limit ({self.seconds:g} s) was reached"
        self.hit = False  # a call was refused or cut short by it

    def left(self):
        return self.end - time.monotonic()

    def passed(self):
        if self.left() > 0:
            return False
        self.hit = True
        return True


class StudentImportError(Exception):
    """The submission could not be started: the module does not import, or the worker died at once."""


def _homes():
    homes = {os.path.expanduser("~"), os.path.realpath(os.path.expanduser("~"))}
    return sorted((h for h in homes if len(h) > 1), key=len, reverse=True)


_HOMES = _homes()


def printable(text, limit=MAX_TEXT):
    """The student's text made safe for a terminal and a report: control and format characters (escape
    sequences, carriage returns, bidi overrides) shown as escapes, the teacher's home folder as ~, at
    most `limit` characters."""
    text = text if isinstance(text, str) else bytes(text).decode("utf-8", "replace")
    for home in _HOMES:
        text = text.replace(home + "/", "~/")
    out, length = [], 0
    for ch in text:
        if unicodedata.category(ch) in ("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"):
            ch = ch.encode("unicode_escape").decode("ascii")
        out.append(ch)
        length += len(ch)
        if length > limit:
            return "".join(out)[:limit] + "…"
    return "".join(out)


def _shorten(text, limit=160):
    text = text if isinstance(text, str) else bytes(text).decode("utf-8", "replace")
    return printable(text.strip(), limit)


class StudentProcess:
    """One student process speaking JSON lines; restarted after every crash, hang or garbled answer."""

    def __init__(self, argv, *, label, sandbox, time_limit=DEFAULT_TIME_LIMIT_S,
                 startup_s=DEFAULT_STARTUP_S, handshake=False, deadline=None):
        self.argv = list(argv)
        self.deadline = deadline
        self.label = label
        self.sandbox = sandbox
        self.memory_mb = sandbox.limits.memory_mb
        self.time_limit = float(time_limit)
        self.startup_s = float(startup_s)
        self.handshake = handshake
        self.starts = 0
        self.functions = None  # from the worker's handshake
        self.last_status = None  # exit status of the last process that died
        self._proc = None
        self._buffer = b""
        self._output_bytes = 0
        self._stderr = bytearray()
        self._stderr_thread = None
        self._fresh = False
        self._next_id = 0

    # -- process life ------------------------------------------------------------------------
    def _spawn(self):
        self._proc = self.sandbox.popen(self.argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, bufsize=0)
        self.starts += 1
        self._buffer = b""
        self._output_bytes = 0
        self._stderr = bytearray()
        self._stderr_thread = threading.Thread(target=self._drain_stderr, args=(self._proc.stderr, self._stderr),
                                               daemon=True)
        self._stderr_thread.start()
        self._fresh = True

    @staticmethod
    def _drain_stderr(stream, tail):
        """Read stderr to its end (a full pipe would block the student), keeping only the last bytes."""
        try:
            for chunk in iter(lambda: stream.read(65536), b""):
                tail += chunk
                del tail[:-STDERR_TAIL_BYTES]
        except (OSError, ValueError):  # the stream was closed under us: the process is gone
            pass

    def _stderr_lines(self):
        return [line.rstrip() for line in bytes(self._stderr).decode("utf-8", "replace").splitlines()]

    def _missing_words(self, missing):
        """What to do about a module the student's code imports and the sandbox does not offer."""
        if not isinstance(missing, str) or not missing:
            return ""
        top = printable(missing.split(".")[0], 60)
        allowed = list(getattr(self.sandbox, "allowed", ()))
        offered = ", ".join(["Python's standard library", "NumPy", *map(printable, allowed)])
        return (f"; the sandbox offers {offered} and the submission's own files only, not {top} (a teacher "
                f"can allow it: gi-oracle check --allow-import {top})")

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
            refused = self.last_status == sandboxes.confine.REFUSED or (self._proc and self._proc.returncode
                                                                          == sandboxes.confine.REFUSED)
            if refused or any("can't open file" in line and "student_worker" in line for line in self._stderr_lines()):
                self.kill()
                raise sandboxes.SandboxSetupError(
                    f"the {self.sandbox.confinement} sandbox could not start the worker ({why}): the grader's "
                    "setup, not the student's module; see docs/teachers.md §The sandbox") from None
            raise StudentImportError(f"{self.label} could not be started: it {why}")
        except (ValueError, RecursionError, _Garbage):  # the module may write on the protocol's descriptor
            self.kill()
            raise StudentImportError(f"{self.label}: the worker wrote no handshake")
        if not message["ready"] and message.get("setup_error"):
            self.kill()
            raise sandboxes.SandboxSetupError(
                f"the {self.sandbox.confinement} sandbox gives the student's code no NumPy "
                f"({printable(str(message['setup_error']))}): the grader's setup, not the student's module. Fix: "
                "install NumPy where the sandbox's Python finds it (bubblewrap shows the grader's NumPy; an "
                "unprivileged user needs one it can read: GI_ORACLE_STUDENT_NUMPY)")
        if not message["ready"]:
            self.kill()
            raise StudentImportError(f"{self.label} could not be imported: {printable(str(message.get('error')))}"
                                     + self._missing_words(message.get("missing")))
        offered = message.get("functions")
        offered = offered if isinstance(offered, list) else []
        self.functions = [f for f in offered if isinstance(f, str) and f in SIGNATURES]
        self._fresh = False

    def alive(self):
        return self._proc is not None and self._proc.poll() is None

    def kill(self):
        """Kill the process and every process it started, and wait until they are gone."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        self.sandbox.kill(proc)
        if self._stderr_thread is not None:
            self._stderr_thread.join(timeout=2)  # at the end of stderr once every writer is dead
        for stream in (proc.stdin, proc.stdout, proc.stderr):
            try:
                stream.close()
            except (OSError, ValueError):
                pass

    def close(self):
        """Kill every process of the submission and remove its sandbox."""
        self.kill()
        self.sandbox.close()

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
            self._output_bytes += len(chunk)
            if self._output_bytes > MAX_OUTPUT_BYTES:
                raise _Garbage(b"more than %d MiB of output" % (MAX_OUTPUT_BYTES >> 20))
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
        tail = [line for line in self._stderr_lines() if line.strip()]
        last = _shorten(tail[-1]) if tail else ""
        out_of_memory = self.sandbox.ran_out_of_memory()
        self.kill()
        text = "\n".join(tail[-5:])
        if out_of_memory:
            return "memory", f"ran out of memory (the sandbox's limit is {self.memory_mb} MiB)"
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
            if -status == signal.SIGXCPU:
                why += f": it used up its CPU time ({self.sandbox.limits.cpu_s} s)"
            if -status in (signal.SIGSEGV, signal.SIGBUS, signal.SIGABRT) and self.memory_mb:
                why += f" (a crash, possibly memory: the limit is {self.memory_mb} MiB)"
        elif 128 < status < 128 + 65 and (self.argv[:2] == ["/bin/sh", "-c"] or self.sandbox.confined):
            try:  # the shell and bubblewrap report a command killed by signal N as status 128 + N
                name = signal.Signals(status - 128).name
            except ValueError:
                name = f"signal {status - 128}"
            why = f"was killed by {name} (exit status {status})"
            if status - 128 == signal.SIGXCPU:
                why += f": it used up its CPU time ({self.sandbox.limits.cpu_s} s)"
        else:
            why = f"exited with status {status}"
        return "crash", f"crashed: the process {why}" + (f"; its last words: {last}" if last else "")

    # -- calling -----------------------------------------------------------------------------
    def call(self, fn, args):
        """Send one call and return the decoded JSON result; CallFailed when there is none."""
        if self.deadline is not None and self.deadline.passed():
            raise CallFailed("timeout", self.deadline.message)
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
        if self.deadline is not None:
            limit = min(limit, max(0.0, self.deadline.left()))
        request = json.dumps({"id": call_id, "fn": fn, "args": args}, allow_nan=True) + "\n"
        try:
            self._proc.stdin.write(request.encode())
            self._proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            kind, message = self._death_message()
            raise CallFailed(kind, message) from None
        deadline = time.monotonic() + limit
        late = 0
        while True:
            try:
                raw = self._read_line(deadline)
            except _Timeout:
                self.kill()
                if self.deadline is not None and self.deadline.passed():
                    raise CallFailed("timeout", self.deadline.message) from None
                raise CallFailed("timeout", f"did not answer within {limit:g} s (a hang?)") from None
            except _EndOfOutput:
                kind, message = self._death_message()
                raise CallFailed(kind, message) from None
            except _Garbage as exc:
                self.kill()
                raise CallFailed("garbage", f"wrote a line over {MAX_LINE_BYTES} bytes or too much output: "
                                            f"{_shorten(exc.args[0])!r}") from None
            try:
                message = json.loads(raw)
            except (ValueError, RecursionError):  # RecursionError: arrays nested a hundred thousand deep
                self.kill()
                raise CallFailed("garbage", f"wrote a line that is not a JSON answer: {_shorten(raw)!r}") from None
            if not isinstance(message, dict) or ("result" not in message and "error" not in message):
                self.kill()
                raise CallFailed("garbage", f"wrote {_shorten(raw)!r}, not {{\"id\": {call_id}, \"result\": ...}}")
            if message.get("id") != call_id:
                if isinstance(message.get("id"), int) and message["id"] < call_id and late < MAX_LATE_ANSWERS:
                    late += 1
                    continue  # a late answer to an earlier call
                self.kill()
                raise CallFailed("garbage", f"answered with id {_shorten(repr(message.get('id')), 40)}, "
                                            f"expected {call_id}")
            self._fresh = False
            if "error" in message:
                raise CallFailed("error", f"raised {_shorten(str(message['error']), 300)}")
            return _safe(message["result"])


class _Timeout(Exception):
    pass


class _EndOfOutput(Exception):
    pass


class _Garbage(Exception):
    pass


def _safe(value, depth=0):
    """A JSON answer with every string made printable; anything larger than an answer can be, a string."""
    if isinstance(value, str):
        return printable(value, 120)
    if isinstance(value, list):
        if len(value) > 64 or depth > 3:
            return f"<a list of {len(value)} items>"
        return [_safe(v, depth + 1) for v in value]
    if isinstance(value, dict):
        return printable(json.dumps(value)[:400], 120)
    return value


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

    @property
    def sandbox(self):
        """What the sandbox guarantees (validators.sandbox.Sandbox.describe), for the reports."""
        return self.process.sandbox.describe()

    def close(self):
        """Kill every process of the submission (none survives) and remove its sandbox."""
        self.process.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _sandbox(folder, memory_mb, sandbox, limits, exposed=None, seen_at=None, python=False, packages=()):
    limits = limits or sandboxes.Limits(memory_mb=int(memory_mb or 0))
    try:
        return sandboxes.Sandbox(folder, limits, exposed=exposed, mode=sandbox, seen_at=seen_at, python=python,
                                 packages=packages)
    except OSError as exc:  # the folder could not be copied (unreadable)
        raise StudentImportError(f"the submission's folder could not be copied: {printable(str(exc))}") from None


_CONTRACT_DEF = re.compile(r"^def (" + "|".join(FUNCTIONS) + r")\(", re.MULTILINE)


def defines_contract_functions(path):
    """Whether the Python file `path` defines (at its top level) a function of the contract."""
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return bool(_CONTRACT_DEF.search(f.read(1 << 20)))
    except OSError:
        return False


def other_submissions(path):
    """Python files beside the module `path` that define a function of the contract: the module's
    sandbox shows its whole folder, so it could import them (a folder per student avoids it)."""
    folder, name = os.path.split(os.path.abspath(path))
    return [other for other in sorted(os.listdir(folder))
            if other != name and other.endswith(".py") and os.path.isfile(os.path.join(folder, other))
            and defines_contract_functions(os.path.join(folder, other))]


def open_module(path, *, time_limit=DEFAULT_TIME_LIMIT_S, memory_mb=DEFAULT_MEMORY_MB,
                startup_s=DEFAULT_STARTUP_S, sandbox="auto", limits=None, deadline=None, packages=()):
    """A student's Python module, imported in the worker process. StudentImportError if it does not import.

    The worker runs in a Sandbox (mode `sandbox`: "auto", "bubblewrap" or "unconfined"; `limits`, a
    sandbox.Limits, default: its defaults with `memory_mb`) that shows the module's own folder,
    read-only at /submission, so that it may import its helpers and learns no path of the teacher's.
    deadline: a Deadline for the whole check (every call after it fails at once). packages: import
    names the module may use beside the standard library and NumPy (`check --allow-import`).
    """
    path = os.path.abspath(path)  # not resolved: a module that links to a file outside its folder is not found
    worker = os.path.join(sandboxes.WORKER_FOLDER, "student_worker.py")
    box = _sandbox(os.path.dirname(path), memory_mb, sandbox, limits, exposed={worker: WORKER}, seen_at="/submission",
                   python=True, packages=packages)
    argv = [*box.python(), "-B", box.path(worker), "--numpy", box.worker_numpy(),  # -B: no __pycache__
            os.path.join(box.program_folder(), os.path.basename(path))]
    label = printable(os.path.basename(path), 120)  # a student may name a file with escape codes
    process = StudentProcess(argv, label=label, sandbox=box, time_limit=time_limit, startup_s=startup_s,
                             handshake=True, deadline=deadline)
    try:
        process.start()
    except BaseException as exc:
        if isinstance(exc, StudentImportError):  # the report of a module that did not import says what held too
            exc.sandbox = box.describe()
        process.close()
        raise
    return StudentImplementation(process, process.functions, label)


def open_program(command, *, functions=None, time_limit=DEFAULT_TIME_LIMIT_S, memory_mb=DEFAULT_MEMORY_MB,
                 startup_s=DEFAULT_STARTUP_S, cwd=None, sandbox="auto", limits=None, deadline=None):
    """Any program speaking the JSON-lines protocol (`--exec`), run by /bin/sh in a Sandbox.

    The sandbox shows a copy of the folder `cwd` (default: the current folder), read-only at the
    folder's own path, as the program's working folder. With `functions` given those are taken as
    present; otherwise each function is probed once.
    """
    box = _sandbox(cwd or os.getcwd(), memory_mb, sandbox, limits)
    process = StudentProcess(["/bin/sh", "-c", command], label=command, sandbox=box, time_limit=time_limit,
                             startup_s=startup_s, deadline=deadline)
    if functions is not None:
        return StudentImplementation(process, functions, command)
    try:
        return _probed(process, command)
    except BaseException:
        process.close()
        raise


def _probed(process, command):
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
