"""One command run by several processes, on one host or many (`jax.distributed`; docs/clusters.md).

    gi-oracle render|radiosity SCENE ... --coordinator HOST:PORT --num-processes N --process-id I
    gi-oracle bench render|radiosity ... --coordinator HOST:PORT --num-processes N --process-id I

and with none of them under SLURM (SLURM_NTASKS > 1) or Open MPI (OMPI_COMM_WORLD_SIZE > 1), where
jax.distributed.initialize() reads the ranks and the coordinator from the environment. Every
process takes its share of the work over its local devices (reference.execution.processes); process 0
writes the outputs and says what it wrote, the others write nothing and exit 0.

A lost process. JAX's client ends a process whose peers stop sending heartbeats
(--heartbeat-timeout) or whose coordinator is gone by a C++ fatal error: an abort and a stack trace
on stderr. So each process runs the command in a child (`python -m gi_oracle` with the same
arguments) whose own output goes to the real stdout and stderr while the C++ log (and gloo's
greetings) go to a pipe the parent reads; when the child dies the parent says why in one line and exits 2 (GI_ORACLE_DEBUG=1
shows the C++ log too). The child dies with its parent (PR_SET_PDEATHSIG), so killing either ends
both.
"""

import os
import re
import signal
import subprocess
import sys
import threading

CHILD = "GI_ORACLE_PROCESS_CHILD"  # set in the child: the file descriptors of the real stdout and stderr
HEARTBEAT_TIMEOUT_S = 100  # JAX's default
INIT_TIMEOUT_S = 300
LOST = 75  # a child's exit code: JAX's runtime failed (a peer or the coordinator is gone)
_child = [False]  # whether this process is the supervised child of a distributed run


def add_arguments(p):
    g = p.add_argument_group("several processes (jax.distributed; found by itself under SLURM / Open MPI)")
    g.add_argument("--coordinator", metavar="HOST:PORT", default=None,
                   help="address of process 0's coordinator (every process gives the same)")
    g.add_argument("--num-processes", type=int, default=None, metavar="N", help="processes in the run")
    g.add_argument("--process-id", type=int, default=None, metavar="I", help="this process, 0 … N−1 (0 writes)")
    g.add_argument("--heartbeat-timeout", type=float, default=HEARTBEAT_TIMEOUT_S, metavar="S",
                   help="seconds without a heartbeat before a process counts as lost (default %(default)g)")
    g.add_argument("--init-timeout", type=float, default=INIT_TIMEOUT_S, metavar="S",
                   help="seconds to wait for every process to join (default %(default)g)")


def parse_options(options):
    """The distributed flags among a benchmark's pass-through options: (namespace, the rest)."""
    import argparse

    p = argparse.ArgumentParser(add_help=False)
    add_arguments(p)
    return p.parse_known_args(options)


def requested(args, environ=os.environ) -> bool:
    from gi_oracle.reference.execution.processes import cluster_environment

    return (getattr(args, "coordinator", None) is not None or getattr(args, "num_processes", None) is not None
            or getattr(args, "process_id", None) is not None or cluster_environment(environ))


def alone(args) -> bool:
    """A run of one process (--num-processes 1): nothing to wait for, so it runs here at once, with no
    coordinator (given or not) and no jax.distributed."""
    return args.num_processes == 1


def check(args):
    from .errors import UsageError

    if args.num_processes is not None and args.num_processes < 1:
        raise UsageError(f"--num-processes must be a positive integer, not {args.num_processes}")
    if args.process_id is not None and args.num_processes is not None and not 0 <= args.process_id < args.num_processes:
        raise UsageError(f"--process-id must be from 0 to {args.num_processes - 1}, not {args.process_id}")
    if args.coordinator is not None:
        found = re.fullmatch(r"(\[[0-9A-Fa-f:.]+\]|[\w.:-]+):(\d+)", args.coordinator)
        if not found:
            raise UsageError(f"--coordinator must be HOST:PORT, not {args.coordinator!r}")
        if not 1 <= int(found.group(2)) <= 65535:
            raise UsageError(f"--coordinator {args.coordinator}: the port must be from 1 to 65535, "
                             f"not {found.group(2)}")
    given = [args.coordinator, args.num_processes, args.process_id]
    if any(v is not None for v in given) and any(v is None for v in given) and not alone(args):
        raise UsageError("give --coordinator, --num-processes and --process-id together "
                         "(or none of them under SLURM or Open MPI; --num-processes 1 needs neither of the others)")
    if not (args.heartbeat_timeout >= 1 and args.init_timeout >= 1):
        raise UsageError("--heartbeat-timeout and --init-timeout must be at least 1 second")


def _die_with_parent():
    """In the child, before exec: SIGKILL when the parent dies (Linux prctl; elsewhere nothing)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def supervise(argv, command, label) -> int:
    """Run this command as a child with its C++ log captured; one line if it dies."""
    sys.stdout.flush()
    real = (os.dup(1), os.dup(2))
    env = dict(os.environ, **{CHILD: ",".join(map(str, real))})
    child = subprocess.Popen([sys.executable, "-m", "gi_oracle", *argv], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, pass_fds=real, preexec_fn=_die_with_parent)
    for fd in real:
        os.close(fd)
    log = []
    debug = bool(os.environ.get("GI_ORACLE_DEBUG"))

    def read():
        for line in iter(child.stdout.readline, b""):
            log.append(line.decode(errors="replace"))
            del log[:-200]
            if debug:
                sys.stderr.write(log[-1])

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    forward = lambda signum, frame: child.send_signal(signum)  # noqa: E731
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, forward)
    code = child.wait()
    reader.join(timeout=5)
    if code >= 0 and code != LOST:
        return code  # the command ended by itself (its message, if any, is printed)
    print(f"gi-oracle {command}: {label}: {_reason(log, code)}", file=sys.stderr)
    return 2


def _reason(log, code):
    """Why a process of a distributed run ended, from JAX's log, in a few words."""
    text = " ".join(log)
    tasks = (re.search(r"stopped sending heartbeats\):\s*([\d\s,]+?)\s*The tasks", text)
             or re.search(r"Task (\d+) heartbeat timeout", text))
    if tasks or "heartbeat timeout" in text:
        which = f"process {', '.join(tasks.group(1).split())}" if tasks else "a process"
        return f"{which} stopped sending heartbeats (it died or was killed); the run is abandoned"
    if re.search(r"Socket closed|leader task|Failed to send RPC to coordination service|Connection refused", text):
        return "lost the coordinator (process 0 died, or its host is unreachable); the run is abandoned"
    if re.search(r"Shutdown::|Shutdown barrier", text):
        return "the processes did not finish together (a shutdown barrier timed out); the run is abandoned"
    if re.search(r"DEADLINE_EXCEEDED|timed out", text):
        return "timed out waiting for the other processes (did every one start? --init-timeout); the run is abandoned"
    if code < 0:
        return f"the process was ended by signal {signal.Signals(-code).name}"
    return "the distributed runtime failed (GI_ORACLE_DEBUG=1 shows its log)"


def start(args, argv, configure=None):
    """The command line's hook, before JAX starts: None to run the command here (no distributed
    run, or this is the child), else the exit code of the supervised child. `configure()` sets the
    runtime up in the child, before jax.distributed starts JAX (which then reads no more flags)."""
    if args.command == "bench":
        if getattr(args, "what", None) not in ("render", "radiosity"):
            return None
        flags, rest = parse_options([o for o in args.options if o != "--"])
        for name, value in vars(flags).items():
            setattr(args, name, value)
        args.options = rest
    elif not hasattr(args, "coordinator"):
        return None
    if not requested(args):
        return None
    check(args)
    if alone(args):
        return None  # one process: the command runs here, as without the flags
    from gi_oracle import timings

    if CHILD not in os.environ:
        timings.not_reported()  # the child runs the command and reports its stages
        label = f"process {args.process_id} of {args.num_processes}" if args.process_id is not None else "process"
        return supervise(sys.argv[1:] if argv is None else list(argv), args.command, label)
    out, err = (int(fd) for fd in os.environ.pop(CHILD).split(","))  # not for this child's own children
    _child[0] = True
    sys.stdout = open(out, "w", buffering=1, closefd=False)
    sys.stderr = open(err, "w", buffering=1, closefd=False)
    if configure is not None:
        configure()
    from gi_oracle.reference.execution import processes

    processes.initialize(args.coordinator, args.num_processes, args.process_id,
                         heartbeat_timeout=args.heartbeat_timeout, initialization_timeout=args.init_timeout)
    if processes.index() != 0:
        args.no_progress = True
        timings.not_reported()  # process 0 reports the command's stages
        if args.command == "bench":  # process 0 reports the figures
            sys.stdout = open(os.devnull, "w")
    return None


def finish(code) -> int:
    """In a child that failed: end now, before JAX's shutdown barrier waits for peers that may be
    gone (its message is printed); else the code."""
    if _child[0] and code:
        sys.stderr.flush()
        sys.stdout.flush()
        os._exit(code)
    return code


def one_line(error) -> str | None:
    """The message of a failed distributed run, else None. A runtime error of JAX's in a child (a
    lost peer seen by a barrier or a collective) goes to the supervisor's log, and the child ends
    with LOST: the supervisor says why in one line, whether this or JAX's abort came first."""
    if type(error).__name__ == "ProcessesError":
        return str(error)
    if type(error).__name__ in ("JaxRuntimeError", "XlaRuntimeError") and _child[0]:
        os.write(2, f"{type(error).__name__}: {error}\n".encode(errors="replace"))
        os._exit(LOST)
    return None


def writes() -> bool:
    """Whether this process writes the outputs: process 0 of a distributed run, or the only one."""
    if not _child[0]:
        return True
    from gi_oracle.reference.execution import processes

    return processes.is_root()
