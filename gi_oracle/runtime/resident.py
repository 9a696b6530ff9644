"""A resident `gi-oracle`: one warm process that runs the renders of the commands that find it.

`gi-oracle serve` imports JAX and sets the runtime up once, then waits on a Unix socket of the
user's own. A `gi-oracle render` started while it runs hands its command line over (`forward`)
instead of starting JAX itself: the command runs there, in the caller's folder and umask, its
output is printed by the caller, which exits with its code. What that saves is every command's
start-up, JAX's import, the runtime and the loading of the kept programs (docs/performance.md,
"A resident process"); the image is the one a process of its own renders, bit for bit: the same
code runs the same programs.

A command is handed over only where it runs there as it would where it was started:
- it is `render`, not `--method radiosity` (which sets JAX's dispatch up otherwise), with no
  global option (`--devices`) and not one process of several (`--coordinator`, SLURM, Open MPI);
- the resident process runs the same install (`install_fingerprint`: the files of gi-oracle and of
  the libraries it runs on, by name, size and time) in the same environment where the environment
  sets the process up (`SETTINGS`, compared as `runtime.configure` would leave them);
  GI_ORACLE_TIMINGS and GI_ORACLE_DEBUG go with the command;
- it is not busy with another command.
Otherwise, and wherever the resident process cannot be reached, the command runs where it was
started, as if there were none; GI_ORACLE_RESIDENT=0 never hands one over. A resident process that
ends during a command (killed) leaves the command to run where it was started, from the beginning.

The socket lies in a folder of the user's own, mode 0700 ($XDG_RUNTIME_DIR/gi-oracle, else the
cache's `resident` folder; a folder of the temporary directory's where that path is too long for a
socket), named after the install, and the process serves its own user only
(SO_PEERCRED where the system has it). Ctrl-C in the caller ends the caller at once (exit 130) and
stops the command at its next step there. The resident process ends by Ctrl-C while idle (during a
command, Ctrl-C stops that command), `gi-oracle serve --stop`, or after --idle-timeout.
"""

import _thread
import contextlib
import hashlib
import importlib.util
import io
import json
import os
import queue
import shutil
import signal
import socket
import stat
import struct
import sys
import threading
import time
from pathlib import Path

ENV = "GI_ORACLE_RESIDENT"  # "0": never hand a command over
PER_COMMAND = ("GI_ORACLE_TIMINGS", "GI_ORACLE_DEBUG")  # what the caller's environment gives the command itself
# the environment that sets a process up (the runtime, XLA, JAX, BLAS, the cache): the caller's must match
SETTINGS = ("GI_ORACLE_", "JAX_", "XLA_", "OMP_", "OPENBLAS_", "MKL_")  # not TF_: JAX sets its log level itself
SETTINGS_NAMES = ("HOME", "XDG_CACHE_HOME", "TMPDIR")
SEVERAL_PROCESSES = ("SLURM_", "OMPI_", "PMI_")  # a process of a multi-process job: never handed over
SEVERAL_PROCESSES_ARGUMENTS = ("coordinator", "num_processes", "process_id")  # render's options of a multi-process run
DISTRIBUTED_OPTIONS = tuple("--" + name.replace("_", "-") for name in SEVERAL_PROCESSES_ARGUMENTS)
LIBRARIES = ("jax", "jaxlib", "numpy", "OpenEXR", "colour")  # what a render runs on, besides gi-oracle
PACKAGES = ("gi_oracle", "gi_oracle.reference", "gi_oracle.scenes", "gi_oracle.validators", "gi_oracle.benchmarks")
HELLO_TIMEOUT_S = 10.0  # the most a caller waits for the resident process to take or refuse its command
MAX_MESSAGE = 1 << 24
SOCKET_PATH_MAX = 100  # bytes: a Unix socket's path is at most 107 (Linux), 103 (macOS)


# --- where, and who ------------------------------------------------------------------------------

def socket_path(environ=os.environ) -> Path:
    """The socket of this install's resident process: one per install (its Python and its files), in
    $XDG_RUNTIME_DIR/gi-oracle, else the cache's `resident` folder; where that path is longer than a
    Unix socket's may be, in the user's own folder of the temporary directory, named after it."""
    from . import cache_root

    runtime_dir = environ.get("XDG_RUNTIME_DIR", "").strip()
    folder = Path(runtime_dir) / "gi-oracle" if runtime_dir else cache_root(environ) / "resident"
    tag = hashlib.sha256(f"{sys.prefix}\n{Path(__file__).resolve().parent}".encode()).hexdigest()[:16]
    path = folder / f"serve-{tag}.sock"
    if len(os.fsencode(path)) <= SOCKET_PATH_MAX:
        return path
    import tempfile

    short = hashlib.sha256(os.fsencode(path)).hexdigest()[:24]
    return Path(tempfile.gettempdir()) / f"gi-oracle-{os.geteuid()}" / f"{short}.sock"


def private_folder(folder: Path, create: bool) -> bool:
    """Whether `folder` is a directory (not a link) of this user's alone (no group or other
    permission), made so when `create` and missing."""
    if create:
        with contextlib.suppress(FileExistsError):
            folder.mkdir(mode=0o700, parents=True)
    try:
        st = folder.lstat()
    except OSError:
        return False
    return stat.S_ISDIR(st.st_mode) and st.st_uid == os.geteuid() and not st.st_mode & 0o077


def install_fingerprint() -> str:
    """What the code a command runs consists of: every Python file of gi-oracle's packages, by name,
    size and time, and the libraries' own entry files and versions. A changed file (an editable
    install edited, a library upgraded) makes another fingerprint."""
    h = hashlib.sha256(f"{sys.executable}\n{sys.version}".encode())
    for name in PACKAGES + LIBRARIES:
        spec = importlib.util.find_spec(name)
        if spec is None:
            h.update(f"{name}: none".encode())
            continue
        folders = list(spec.submodule_search_locations or [])
        files = [Path(spec.origin)] if spec.origin else []
        if name in PACKAGES:
            files = sorted(p for f in folders for p in Path(f).rglob("*.py"))
        for path in files:
            with contextlib.suppress(OSError):
                st = path.stat()
                h.update(f"{path}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def settings(environ) -> dict:
    """The part of `environ` that sets a process up."""
    return {k: v for k, v in environ.items()
            if (k.startswith(SETTINGS) or k in SETTINGS_NAMES) and k not in PER_COMMAND and k != ENV}


def configured(environ) -> dict:
    """`settings(environ)` as `gi_oracle.runtime.configure` leaves them in a process started there."""
    from gi_oracle.runtime import ConfigurationError, configure

    env = settings(environ)
    with contextlib.suppress(ConfigurationError):
        configure(None, env)
    return env


# --- messages: a 4-byte length, then JSON ----------------------------------------------------------

def send(sock, message):
    data = json.dumps(message).encode()
    sock.sendall(struct.pack(">I", len(data)) + data)


def receive(sock):
    """The next message; EOFError when the other side has closed."""
    head = _exactly(sock, 4)
    (n,) = struct.unpack(">I", head)
    if n > MAX_MESSAGE:
        raise ValueError(f"a message of {n} bytes")
    return json.loads(_exactly(sock, n))


def _exactly(sock, n):
    parts, left = [], n
    while left:
        part = sock.recv(left)
        if not part:
            raise EOFError("closed")
        parts.append(part)
        left -= len(part)
    return b"".join(parts)


# --- the caller ----------------------------------------------------------------------------------

def handed_over(argv, environ=os.environ) -> bool:
    """Whether this command line may go to a resident process (the rest is the resident process's to
    judge, with the command line parsed: `Server.refusal`)."""
    if environ.get(ENV, "").strip() == "0" or not argv or argv[0] != "render":
        return False
    if any(k.startswith(SEVERAL_PROCESSES) for k in environ):
        return False
    return not any(a.split("=")[0] in DISTRIBUTED_OPTIONS for a in argv)


def forward(argv, environ=os.environ, stdout=None, stderr=None):
    """Run `argv` in this install's resident process and return its exit code, printing what it
    prints; None where it goes on here (no resident process, busy, another install or environment,
    or gone before the command's end)."""
    if not handed_over(argv, environ):
        return None
    path = socket_path(environ)
    if not path.exists() or not private_folder(path.parent, create=False):
        return None
    stdout, stderr = stdout or sys.stdout, stderr or sys.stderr
    try:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    except OSError:
        return None
    with sock:
        try:
            sock.settimeout(HELLO_TIMEOUT_S)
            sock.connect(str(path))
            send(sock, _request(argv, environ, stdout, stderr))
            if receive(sock).get("accepted") is not True:
                return None
            sock.settimeout(None)
        except (OSError, ValueError, EOFError):
            return None
        except KeyboardInterrupt:
            print("gi-oracle: interrupted", file=stderr)
            return 130
        try:
            while True:
                message = receive(sock)
                if "exit" in message:
                    return int(message["exit"])
                stream = stdout if "out" in message else stderr
                stream.write(message.get("out", message.get("err", "")))
                stream.flush()
        except KeyboardInterrupt:
            print("gi-oracle: interrupted", file=stderr)
            return 130
        except (OSError, ValueError, EOFError):
            print("gi-oracle: the resident process (gi-oracle serve) ended during the command; "
                  "running it here", file=stderr)
            return None


def _tty(stream):
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _request(argv, environ, stdout, stderr):
    umask = os.umask(0o22)
    os.umask(umask)
    return {"fingerprint": install_fingerprint(), "argv": list(argv), "cwd": os.getcwd(), "umask": umask,
            "settings": settings(environ), "per_command": {k: environ[k] for k in PER_COMMAND if k in environ},
            "tty": [_tty(stdout), _tty(stderr)], "columns": shutil.get_terminal_size().columns}


# --- the resident process ---------------------------------------------------------------------------

class _Stream(io.TextIOBase):
    """stdout or stderr of the command under way: each write goes to the caller."""

    def __init__(self, sock, lock, key, tty):
        self._sock, self._lock, self._key, self._tty = sock, lock, key, tty

    def write(self, text):
        with self._lock, contextlib.suppress(OSError):
            send(self._sock, {self._key: text})
        return len(text)

    def isatty(self):
        return self._tty

    @property
    def encoding(self):
        return "utf-8"


class Server:
    """The resident process: `run(argv) -> int` (the command line's main) for one command at a time,
    taken on `path` by a thread of its own; serve() returns when stopped or idle for `idle_s`."""

    def __init__(self, path: Path, run, parse, idle_s, log=None):
        self.path, self.run, self.parse, self.idle_s = path, run, parse, idle_s
        self.log = sys.stderr if log is None else log  # the process's own stderr, not a command's
        self.fingerprint = install_fingerprint()
        self.settings = settings(os.environ)
        self.served = 0
        self._commands = queue.Queue()
        self._lock = threading.Lock()
        self._busy = False
        self._running = False  # a command is running in the main thread (a caller's Ctrl-C may interrupt it)
        self._cancelled = False

    def refusal(self, request):
        """Why `request` must run where it was started, or None."""
        if request.get("fingerprint") != self.fingerprint:
            return "another install, or its files changed since the resident process started"
        theirs = configured(request.get("settings", {}))
        if theirs != self.settings:
            names = sorted(k for k in set(theirs) | set(self.settings) if theirs.get(k) != self.settings.get(k))
            return f"another environment: {', '.join(names)}"
        args = self.parse(request.get("argv", []))
        if args is None:
            return None  # the command says what is wrong with its line, as it would where it was started
        if getattr(args, "method", None) == "radiosity":
            return "radiosity sets JAX up otherwise"
        if any(getattr(args, name, None) is not None for name in SEVERAL_PROCESSES_ARGUMENTS):
            return "one process of several"  # the caller's check reads the options' full names; argparse takes prefixes
        return None

    def listen(self):
        """The socket bound, or an OSError naming why not (a resident process already there)."""
        if not private_folder(self.path.parent, create=True):
            raise OSError(f"{self.path.parent} is not a folder of this user's alone (mode 0700)")
        if self.path.exists():
            if status(self.path) is not None:
                raise OSError(f"a resident process already serves {self.path}")
            self.path.unlink()  # left by one that was killed
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        listener.bind(str(self.path))
        os.chmod(self.path, 0o600)
        listener.listen(16)
        self._listener, self._inode = listener, self.path.stat().st_ino
        return listener

    def serve(self):
        # a caller's Ctrl-C reaches the command by a signal of its own: SIGINT may be ignored here (`serve &`)
        signal.signal(CANCEL, _cancel)
        threading.Thread(target=self._accept, daemon=True, name="gi-oracle serve").start()
        try:
            while True:
                try:
                    item = self._commands.get(timeout=self.idle_s)
                except queue.Empty:
                    print(f"gi-oracle serve: idle for {self.idle_s:g} s, ending", file=self.log, flush=True)
                    return
                if item is None:
                    print("gi-oracle serve: stopped", file=self.log, flush=True)
                    return
                self._run(*item)
        except KeyboardInterrupt:
            print("gi-oracle serve: interrupted, ending", file=self.log, flush=True)
        finally:
            self.close()

    def close(self):
        with contextlib.suppress(OSError):
            self._listener.close()
        with contextlib.suppress(OSError):
            if self.path.stat().st_ino == self._inode:  # ours, not a later resident process's
                self.path.unlink()

    def _accept(self):
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError:
                return
            try:
                self._greet(conn)
            except Exception:  # noqa: BLE001 -- a caller's bad request, or a refusal that failed: that caller runs its own
                conn.close()

    def _greet(self, conn):
        conn.settimeout(HELLO_TIMEOUT_S)
        if not _same_user(conn):
            conn.close()
            return
        request = receive(conn)
        if request.get("stop"):
            send(conn, {"stopping": True})
            conn.close()
            self._commands.put(None)
            return
        if request.get("status"):
            with self._lock:
                busy = self._busy
            send(conn, {"pid": os.getpid(), "served": self.served, "busy": busy, "fingerprint": self.fingerprint})
            conn.close()
            return
        with self._lock:
            busy, self._busy = self._busy, True
        if busy:
            send(conn, {"accepted": False, "reason": "busy with another command"})
            conn.close()
            return
        try:
            reason = self.refusal(request)
            send(conn, {"accepted": reason is None, "reason": reason})
        except BaseException:
            with self._lock:
                self._busy = False
            raise
        if reason is not None:
            with self._lock:
                self._busy = False
            conn.close()
            return
        conn.settimeout(None)
        self._commands.put((conn, request))

    def _run(self, conn, request):
        started = time.perf_counter()
        lock = threading.Lock()
        out, err = (_Stream(conn, lock, key, tty) for key, tty in zip(("out", "err"), request["tty"]))
        try:
            home = os.getcwd()
        except OSError:  # the folder it was started in is gone
            home = "/"
        saved = home, sys.stdout, sys.stderr, {k: os.environ.get(k) for k in PER_COMMAND + ("COLUMNS",)}
        umask = os.umask(int(request["umask"]))
        code = 2
        try:
            os.chdir(request["cwd"])
            for k in PER_COMMAND:
                os.environ.pop(k, None)
            os.environ.update(request["per_command"], COLUMNS=str(request["columns"]))
            sys.stdout, sys.stderr = out, err
            with self._lock:
                self._running, self._cancelled = True, False
            threading.Thread(target=self._watch, args=(conn,), daemon=True).start()
            try:
                try:
                    code = self.run(list(request["argv"]))
                finally:
                    with self._lock:
                        self._running = False
            except SystemExit as e:  # argparse: --help, a usage error
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
            except KeyboardInterrupt:
                code = 130
        except OSError as e:  # the caller's folder is gone
            with contextlib.suppress(OSError):
                print(f"gi-oracle: {e}", file=err)
        finally:
            sys.stdout, sys.stderr = saved[1], saved[2]
            for k, v in saved[3].items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
            os.umask(umask)
            with contextlib.suppress(OSError):
                os.chdir(saved[0])
        with lock, contextlib.suppress(OSError):
            send(conn, {"exit": int(code)})
        with contextlib.suppress(OSError):
            conn.shutdown(socket.SHUT_RDWR)
        conn.close()
        self.served += 1
        with self._lock:
            self._busy = False
        what = " ".join(request["argv"])
        print(f"gi-oracle serve: {what} -> {code} in {time.perf_counter() - started:.2f} s", file=self.log, flush=True)

    def _watch(self, conn):
        """The caller gone (Ctrl-C) while its command runs: stop the command at its next step."""
        try:
            conn.recv(1)
        except OSError:
            pass
        with self._lock:
            if self._running and not self._cancelled:
                self._cancelled = True
                _thread.interrupt_main(CANCEL)


CANCEL = signal.SIGUSR1  # what the watcher trips in the main thread (no signal is sent: `_thread.interrupt_main`)


class Cancelled(KeyboardInterrupt):
    """The caller of the command under way is gone: the command stops as on Ctrl-C."""


def _cancel(signum, frame):
    raise Cancelled()


def _same_user(conn) -> bool:
    """Whether the process at the other end is this user's (where the system says; the folder's mode
    keeps other users out besides)."""
    option = getattr(socket, "SO_PEERCRED", None)
    if option is None:
        return True
    creds = conn.getsockopt(socket.SOL_SOCKET, option, struct.calcsize("3i"))
    _, uid, _ = struct.unpack("3i", creds)
    return uid == os.geteuid()


def _ask(path, message):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    with sock:
        sock.settimeout(HELLO_TIMEOUT_S)
        sock.connect(str(path))
        send(sock, message)
        return receive(sock)


def status(path):
    """What the resident process on `path` says of itself ({pid, served, busy, fingerprint}), None
    where none answers."""
    try:
        return _ask(path, {"status": True})
    except (OSError, ValueError, EOFError):
        return None


def stop(path) -> bool:
    """Ask the resident process on `path` to end; whether one answered."""
    try:
        return bool(_ask(path, {"stop": True}).get("stopping"))
    except (OSError, ValueError, EOFError):
        return False
