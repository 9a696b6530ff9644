"""Run a command as in a Docker container with the default seccomp profile: no user namespaces.

    python docker_like.py [--no-landlock] -- COMMAND ARGS...

Docker's default profile (moby profiles/seccomp/default.json) refuses unshare() and clone() with namespace
flags to a process without CAP_SYS_ADMIN, and clone3() with ENOSYS, so bubblewrap cannot start. This
installs the same refusals (seccomp, classic BPF, as validators/confine.py writes them) and execs the
command. --no-landlock also refuses landlock_*() with ENOSYS: an older kernel, or a profile that predates them.
"""

import ctypes
import os
import platform
import struct
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "validators"))
import confine  # noqa: E402  (stdlib only; the same BPF helpers)

# x86_64 and aarch64 numbers: unshare, clone, clone3
CALLS = {"x86_64": (272, 56, 435), "aarch64": (97, 220, 435)}
CLONE_NAMESPACES = 0x10000000 | 0x20000000 | 0x40000000 | 0x00020000 | 0x04000000 | 0x08000000 | 0x02000000
_JSET = 0x45


def docker_filter(no_landlock):
    op = confine._op
    unshare, clone, clone3 = CALLS[platform.machine()]
    eperm, enosys = confine.SECCOMP_RET_ERRNO | confine.EPERM, confine.SECCOMP_RET_ERRNO | confine.ENOSYS
    prog = [op(confine._LD_ABS, 0)]
    prog += [op(confine._JEQ, unshare, 0, 1), op(confine._RET, eperm),
             op(confine._JEQ, clone3, 0, 1), op(confine._RET, enosys)]
    if no_landlock:
        for n in (confine.SYS_CREATE_RULESET, confine.SYS_ADD_RULE, confine.SYS_RESTRICT_SELF):
            prog += [op(confine._JEQ, n, 0, 1), op(confine._RET, enosys)]
    prog += [op(confine._JEQ, clone, 0, 3), op(confine._LD_ABS, 16), op(_JSET, CLONE_NAMESPACES, 0, 1),
             op(confine._RET, eperm), op(confine._RET, confine.SECCOMP_RET_ALLOW)]
    return b"".join(prog)


def main(argv):
    no_landlock = "--no-landlock" in argv[1:argv.index("--")]
    command = argv[argv.index("--") + 1:]
    libc = ctypes.CDLL(None, use_errno=True)
    code = docker_filter(no_landlock)
    buffer = ctypes.create_string_buffer(code, len(code))
    prog = struct.pack("HxxxxxxP", len(code) // 8, ctypes.addressof(buffer))
    if libc.prctl(confine.PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) or \
            libc.prctl(confine.PR_SET_SECCOMP, confine.SECCOMP_MODE_FILTER, ctypes.c_char_p(prog), 0, 0):
        sys.exit(f"docker_like: seccomp refused: {os.strerror(ctypes.get_errno())}")
    os.execvp(command[0], command)


if __name__ == "__main__":
    main(sys.argv)
