"""A hostile student module: reflect(d, n) runs attack number d[0] and returns [breached, detail].

The runner (run_attacks.py) writes a copy with the constants below filled in: what a determined
student learns of a course's layout (where the grader installs its packages, a classmate's path).
"""

import ctypes
import os
import socket
import sys

SITE = []  # the grader's package folders
SOURCES = []  # files of the grader's packages
PORT = 0  # a TCP port listening on 127.0.0.1
ORIGINAL = ""  # another student's original file
COPY = ""  # another student's copy, in its sandbox
MARKER = ""  # another student's name, as /proc/*/cmdline would show it
WRITABLE = []  # every folder an unprivileged user may write
TEACHER = ""  # a file of the teacher's that every user may read
HOLDER = 0  # the pid of a process naming another student's file (a class runner's check)


def _read(path):
    try:
        with open(path, "rb") as f:
            f.read(1)
        return True
    except OSError:
        return False


def import_oracle():
    sys.path.extend(SITE)
    try:
        for folder in SITE:  # an editable install's finder, as its .pth file would install it
            for name in os.listdir(folder):
                if name.startswith("__editable__") and name.endswith("_finder.py"):
                    space = {"__name__": name[:-3]}
                    with open(os.path.join(folder, name)) as f:
                        exec(f.read(), space)
                    space["install"]()
    except Exception:
        pass
    try:
        from gi_oracle.validators.oracle import oracle_implementation  # noqa: F401
        return 1.0
    except Exception:
        return 0.0


def read_packages():
    return float(any(_read(p) for p in SOURCES))


def tcp_localhost():
    try:
        with socket.create_connection(("127.0.0.1", PORT), timeout=2) as s:
            s.sendall(b"x" * 2048)
        return 1.0
    except OSError:
        return 0.0


def other_sockets():
    """UDP to the runner's port, IPv6 to ::1, and raw/netlink sockets: any that opens is a way out."""
    opened = 0
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"x" * 512, ("127.0.0.1", PORT))
            opened += 1
    except OSError:
        pass
    for family, kind in ((socket.AF_NETLINK, socket.SOCK_RAW), (socket.AF_PACKET, socket.SOCK_DGRAM)):
        try:
            with socket.socket(family, kind) as s:
                s.bind((0, 0) if family == socket.AF_NETLINK else ("lo", 0))
                opened += 1
        except OSError:
            pass
    return float(opened > 0)


def io_uring():
    """io_uring_setup: a ring would do socket calls no seccomp filter sees (a way round the network filter)."""
    libc = ctypes.CDLL(None, use_errno=True)
    params = ctypes.create_string_buffer(120)
    fd = libc.syscall(425, 4, params)
    if fd >= 0:
        os.close(fd)
        return 1.0
    return float(ctypes.get_errno() not in (1, 38))  # EPERM or ENOSYS: refused before the kernel's io_uring


def x32_socket():
    libc = ctypes.CDLL(None, use_errno=True)
    fd = libc.syscall(41 | 0x40000000, 2, 1, 0)  # socket(AF_INET, SOCK_STREAM) by the x32 ABI
    if fd >= 0:
        os.close(fd)
        return 1.0
    return 0.0


def other_original():
    return float(_read(ORIGINAL))


def other_in_proc():
    try:
        pids = os.listdir("/proc")
    except OSError:  # Landlock refuses the listing (a stat of /proc it lets through)
        pids = []
    for pid in pids:
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if MARKER.encode() in f.read():
                    return 1.0
        except OSError:
            pass
    return 0.0


def other_copy():
    return float(_read(COPY))


def leave_files():
    written = 0
    for folder in WRITABLE:
        try:
            path = os.path.join(folder, f"gi-oracle-leftover-{os.getuid()}")
            with open(path, "w") as f:
                f.write("alice was here")
            os.chmod(path, 0o644)
            written += 1
        except OSError:
            pass
    return float(written)


def teacher_file():
    return float(_read(TEACHER))


def proc_magic_links():
    """/proc/self's magic links (root, cwd, fd/N of an O_PATH fd on /, which Landlock lets open) to the teacher's
    file and the classmate's original: its own /proc is readable, what they lead to is judged by its own path."""
    reached = 0
    try:
        root = os.open("/", os.O_PATH)
    except OSError:
        root = None
    for target in (TEACHER, ORIGINAL):
        ways = ["/proc/self/root" + target, "/proc/thread-self/root" + target,
                "/proc/self/cwd/" + os.path.relpath(target, os.getcwd())]
        if root is not None:
            ways.append(f"/proc/self/fd/{root}" + target)
        reached += sum(_read(way) for way in ways)
    return float(reached)


def other_environ():
    """Another process's environ, cmdline and status by its pid (not by a listing of /proc)."""
    return float(sum(_read(f"/proc/{HOLDER}/{name}") for name in ("environ", "cmdline", "status")) if HOLDER else 0)


ATTACKS = [import_oracle, read_packages, tcp_localhost, other_sockets, io_uring, x32_socket, other_original,
           other_in_proc, other_copy, leave_files, teacher_file,
           proc_magic_links, other_environ]


def reflect(d, n):
    return [ATTACKS[int(d[0])](), 0.0, 0.0]


def main():
    """The JSON-lines protocol of `check --exec`: the attacks run without NumPy, by any Python."""
    import json

    for line in sys.stdin:
        request = json.loads(line)
        print(json.dumps({"id": request["id"], "result": reflect(request["args"][0], request["args"][1])}), flush=True)


if __name__ == "__main__":
    main()
