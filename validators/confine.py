"""LAUNCH: how a sandboxed program is started (validators/sandbox.py runs this file's text as `python -I -S -c`).

    python -I -S -c LAUNCH CONFIG PROGRAM ARGS...

It joins the cgroups named in CONFIG, sets the rlimits, and, for the unprivileged-user mode:
builds a Landlock ruleset (as root, so that every path can be opened), drops to the claimed uid,
sets PR_SET_NO_NEW_PRIVS, restricts itself to the ruleset and installs a seccomp filter, then
becomes PROGRAM (os.execv). No Python code of the grader runs in a forked child of the grader.

- Landlock (Linux 5.13+, ABI probed): reads and execution beneath `read` (minus the folders in
  `hidden`, which are left out by allowing their siblings: Landlock only ever allows), everything
  beneath `write`; reads beneath /proc/PID, PID this process's (`own_proc`), which the program keeps
  (execv keeps the pid): /proc/self and /proc/thread-self lead there, so a runtime reads its own exe,
  maps, status and fd (as bubblewrap's fresh /proc shows them), and no other process's entries. The
  magic links in it (root, cwd, exe, fd/N) lead nowhere new: Landlock judges the file reached, by its
  own path. A child the program forks has a pid of its own, which no rule names (a Landlock domain
  only narrows): its /proc/self is refused, its parent's readable; with ABI 4+ no TCP bind or connect; with ABI 6+ no signal and no abstract unix
  socket outside the sandbox.
- seccomp (classic BPF, no library): socket() and socketpair() for AF_UNIX only (the protocol is
  pipes; a program's runtime may want a unix socket), no io_uring, no x32 system call and no other
  architecture's (int 0x80), so that the filter has no way round it.

Where a step cannot be taken (a kernel without Landlock, a seccomp policy that refuses seccomp()),
LAUNCH goes on without it, unless CONFIG's `required` names the promise: then it says why on stderr
and exits with REFUSED (a probe, CONFIG's `probe`, prints what held and runs nothing).
It imports the standard library only: it runs before the uid can read anything else.
"""

import ctypes
import json
import os
import platform
import resource
import struct
import sys

REFUSED = 125

# -- seccomp ---------------------------------------------------------------------------------------------

PR_SET_NO_NEW_PRIVS, PR_SET_SECCOMP, SECCOMP_MODE_FILTER = 38, 22, 2
SECCOMP_RET_ALLOW, SECCOMP_RET_ERRNO = 0x7FFF0000, 0x00050000
EPERM, ENOSYS = 1, 38
AF_UNIX = 1
X32_SYSCALL_BIT = 0x40000000
# machine → (AUDIT_ARCH, socket, socketpair, io_uring_setup, io_uring_enter, io_uring_register)
ARCHES = {"x86_64": (0xC000003E, 41, 53, 425, 426, 427), "aarch64": (0xC00000B7, 198, 199, 425, 426, 427)}
_LD_ABS, _JEQ, _JGE, _RET = 0x20, 0x15, 0x35, 0x06


def _op(code, k, jt=0, jf=0):
    return struct.pack("HBBI", code, jt, jf, k)


def no_network_filter(machine=None):
    """The BPF program: AF_UNIX sockets only, no io_uring, the native ABI only."""
    arch, socket, socketpair, *uring = ARCHES[machine or platform.machine()]
    deny, refuse = SECCOMP_RET_ERRNO | EPERM, SECCOMP_RET_ERRNO | ENOSYS
    prog = [_op(_LD_ABS, 4), _op(_JEQ, arch, 1, 0), _op(_RET, refuse),  # seccomp_data.arch
            _op(_LD_ABS, 0)]  # seccomp_data.nr
    if arch == ARCHES["x86_64"][0]:
        prog += [_op(_JGE, X32_SYSCALL_BIT, 0, 1), _op(_RET, refuse)]
    prog += [_op(_JEQ, n, 0, 1) + _op(_RET, refuse) for n in uring]
    prog += [_op(_JEQ, socket, 1, 0), _op(_JEQ, socketpair, 0, 3),
             _op(_LD_ABS, 16), _op(_JEQ, AF_UNIX, 1, 0),  # args[0], the family (low 32 bits)
             _op(_RET, deny), _op(_RET, SECCOMP_RET_ALLOW)]
    return b"".join(prog)


def install_no_network(libc):
    """Install the filter on this thread (and what it execs). None, or why not."""
    if platform.machine() not in ARCHES:
        return f"no seccomp filter is written for {platform.machine()}"
    code = no_network_filter()
    buffer = ctypes.create_string_buffer(code, len(code))
    prog = struct.pack("HxxxxxxP", len(code) // 8, ctypes.addressof(buffer))
    if libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
        return f"prctl(PR_SET_NO_NEW_PRIVS) failed: {os.strerror(ctypes.get_errno())}"
    if libc.prctl(PR_SET_SECCOMP, SECCOMP_MODE_FILTER, ctypes.c_char_p(prog), 0, 0) != 0:
        return f"seccomp refused the filter: {os.strerror(ctypes.get_errno())}"
    return None


# -- Landlock --------------------------------------------------------------------------------------------

SYS_CREATE_RULESET, SYS_ADD_RULE, SYS_RESTRICT_SELF = 444, 445, 446  # the same on every architecture
LANDLOCK_CREATE_RULESET_VERSION, LANDLOCK_RULE_PATH_BENEATH = 1, 1
FS_EXECUTE, FS_WRITE_FILE, FS_READ_FILE, FS_READ_DIR = 1, 2, 4, 8
FS_ALL = {1: (1 << 13) - 1, 2: (1 << 14) - 1, 3: (1 << 15) - 1}  # ABI → every access right it handles
FS_ALL_LATER = (1 << 16) - 1  # ABI 5+: with IOCTL_DEV
NET_BIND_TCP, NET_CONNECT_TCP = 1, 2
SCOPE_ABSTRACT_UNIX_SOCKET, SCOPE_SIGNAL = 1, 2
FILE_MASK = FS_EXECUTE | FS_WRITE_FILE | FS_READ_FILE | (1 << 14) | (1 << 15)  # what a rule on a file may allow


def landlock_abi(libc):
    abi = libc.syscall(SYS_CREATE_RULESET, None, 0, LANDLOCK_CREATE_RULESET_VERSION)
    return abi if abi > 0 else 0


def _allowed(read, hidden):
    """Paths whose whole trees may be read: `read` minus the `hidden` trees (each hidden tree's siblings,
    down the path to it, stand in for its parent). Links are left out: what they lead to is judged."""
    hidden = sorted({os.path.normpath(h) for h in hidden})
    out = []

    def cover(path):
        if path in hidden:
            return
        inner = [h for h in hidden if h.startswith(path.rstrip("/") + "/")]
        if not inner:
            out.append(path)
            return
        try:
            names = sorted(os.listdir(path))
        except OSError:
            return
        for name in names:
            child = os.path.join(path, name)
            if not os.path.islink(child):
                cover(child)

    for path in read:
        cover(os.path.normpath(path))
    return out


def build_ruleset(libc, abi, read, hidden, write):
    """A Landlock ruleset fd: read and execute beneath the allowed trees, everything beneath `write`."""
    handled = FS_ALL.get(abi, FS_ALL_LATER)
    attr = struct.pack("Q", handled)
    if abi >= 4:
        attr += struct.pack("Q", NET_BIND_TCP | NET_CONNECT_TCP)
    if abi >= 6:
        attr += struct.pack("Q", SCOPE_ABSTRACT_UNIX_SOCKET | SCOPE_SIGNAL)
    fd = libc.syscall(SYS_CREATE_RULESET, ctypes.c_char_p(attr), len(attr), 0)
    if fd < 0:
        raise OSError(ctypes.get_errno(), f"landlock_create_ruleset: {os.strerror(ctypes.get_errno())}")
    reading = FS_EXECUTE | FS_READ_FILE | FS_READ_DIR
    for paths, rights in ((_allowed(read, hidden), reading), (write, handled)):
        for path in paths:
            try:
                target = os.open(path, os.O_PATH | os.O_CLOEXEC)
            except OSError:
                continue
            try:
                allowed = rights if os.path.isdir(path) else rights & FILE_MASK
                rule = struct.pack("=Qi", allowed, target)
                if libc.syscall(SYS_ADD_RULE, fd, LANDLOCK_RULE_PATH_BENEATH, ctypes.c_char_p(rule), 0) != 0:
                    raise OSError(ctypes.get_errno(), f"landlock_add_rule({path}): {os.strerror(ctypes.get_errno())}")
            finally:
                os.close(target)
    return fd


def main(argv):
    config = json.loads(argv[1])
    libc = ctypes.CDLL(None, use_errno=True)
    for procs in config.get("cgroups", []):
        with open(procs, "w") as f:
            f.write(str(os.getpid()))
    for name, (soft, hard) in config.get("rlimits", {}).items():
        try:
            resource.setrlimit(getattr(resource, name), (soft, hard))
        except (ValueError, OSError):
            pass
    required, held, why = set(config.get("required", [])), [], {}
    ruleset = None
    rules = config.get("landlock")
    if rules:
        abi = landlock_abi(libc)
        if not abi:
            why["files"] = f"the kernel offers no Landlock ({os.strerror(ctypes.get_errno())})"
        else:
            try:
                own = [f"/proc/{os.getpid()}"] if rules.get("own_proc") else []
                ruleset = build_ruleset(libc, abi, rules["read"] + own, rules["hidden"], rules["write"])
            except OSError as exc:
                why["files"] = str(exc)
    if config.get("user"):
        os.umask(0o077)
        os.setgroups([])
        os.setgid(config["user"][1])
        os.setuid(config["user"][0])
    if ruleset is not None:
        if libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0 or libc.syscall(SYS_RESTRICT_SELF, ruleset, 0) != 0:
            why["files"] = f"landlock_restrict_self: {os.strerror(ctypes.get_errno())}"
        else:
            held.append(f"landlock{landlock_abi(libc)}")
        os.close(ruleset)
    if config.get("seccomp"):
        failed = install_no_network(libc)
        if failed:
            why["network"] = failed
        else:
            held.append("seccomp")
    refused = sorted(required & set(why))
    if refused:
        print("; ".join(f"{name}: {why[name]}" for name in refused), file=sys.stderr)
        sys.stderr.flush()
        os._exit(REFUSED)
    if config.get("probe"):  # say what held, and run nothing
        print(json.dumps({"held": held, "why": why}))
        sys.stdout.flush()
        os._exit(0)
    os.execv(argv[2], argv[2:])


if __name__ == "__main__":
    main(sys.argv)
