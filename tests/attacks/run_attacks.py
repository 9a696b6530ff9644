"""Rerun issue 31's attacks on the sandbox and print one table per mode: attack, promise, held or BREACH, and
what the sandbox's report (describe()["promises"]) said of that promise.

    sudo python tests/attacks/run_attacks.py [--modes unprivileged-user,bubblewrap] [--json OUT]
    sudo python tests/attacks/docker_like.py [--no-landlock] -- python tests/attacks/run_attacks.py --modes auto

The student (hostile.py) knows the course's layout: where the grader's packages lie, a classmate's
original path, a listening port, every folder an unprivileged user may write. A classmate's check
runs beside it (its sandbox open, a process naming its file on its command line, as a class's runner does).
"""

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading

from gi_oracle.validators import sandbox, student

HERE = os.path.dirname(os.path.abspath(__file__))
PROMISE = {"import_oracle": "packages", "read_packages": "packages", "tcp_localhost": "network",
           "other_sockets": "network", "io_uring": "network", "x32_socket": "network",
           "other_original": "other_students", "other_in_proc": "other_students", "other_copy": "other_students",
           "leave_files": "leftovers", "teacher_file": "files", "proc_magic_links": "files",
           "other_environ": "other_students"}
ATTACKS = list(PROMISE)


def _listener():
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    received = []

    def serve():
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            with conn:
                while chunk := conn.recv(65536):
                    received.append(len(chunk))

    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", server.getsockname()[1]))

    def datagrams():
        while True:
            try:
                received.append(len(udp.recv(65536)))
            except OSError:
                return

    threading.Thread(target=serve, daemon=True).start()
    threading.Thread(target=datagrams, daemon=True).start()
    return (server, udp), received


def _sources():
    import gi_oracle.validators.oracle as oracle
    import hypothesis

    return [os.path.realpath(oracle.__file__), os.path.realpath(hypothesis.__file__)]


def _writable():
    """Folders every user may write (the sandbox's own walk where it has one)."""
    if hasattr(sandbox, "writable_places"):
        return list(sandbox.writable_places())
    import stat

    found, stack = [], ["/"]
    while stack:
        for entry in list(os.scandir(stack.pop())):
            try:
                if entry.path in ("/proc", "/sys") or not entry.is_dir(follow_symlinks=False):
                    continue
                mode = entry.stat(follow_symlinks=False).st_mode
            except OSError:
                continue
            if mode & stat.S_IXOTH:
                found += [entry.path] if mode & stat.S_IWOTH else []
                stack.append(entry.path)
    return found


def _packages():
    import site

    import gi_oracle.validators
    return sorted({*site.getsitepackages(), os.path.dirname(os.path.dirname(gi_oracle.validators.__path__[0]))})


def _python():
    """A Python every user may run (the attacks need no NumPy): the student's program."""
    version = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    for candidate in (f"/usr/bin/{version}", f"/usr/local/bin/{version}"):
        if os.path.exists(candidate):
            return candidate
    return os.path.realpath(sys.executable)


def run(mode):
    """attack → {"promise", "breached", "reported_held"}; and the sandbox's description."""
    top = tempfile.mkdtemp(prefix="gi-oracle-attacks-")
    (server, udp), received = _listener()
    holder = None
    try:
        os.chmod(top, 0o755)  # a class folder as a course leaves it: 0755 folders, 0644 files
        for who in ("alice", "bob", "teacher"):
            os.makedirs(os.path.join(top, who), mode=0o755)
        bob = os.path.join(top, "bob", "bob.py")
        with open(bob, "w") as f:
            f.write("def reflect(d, n):\n    return d - 2 * (d @ n) * n\n")
        teacher = os.path.join(top, "teacher", "grades.txt")
        with open(teacher, "w") as f:
            f.write("alice 12\nbob 19\n")
        for path in (bob, teacher):
            os.chmod(path, 0o644)
        holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)", bob])
        with student.open_program("true", functions=[], cwd=os.path.dirname(bob), sandbox=mode) as classmate:
            copy = os.path.join(classmate.process.sandbox.submission, "bob.py")
            writable = _writable()
            constants = {"SITE": _packages(), "SOURCES": _sources(), "PORT": server.getsockname()[1],
                         "ORIGINAL": bob, "COPY": copy, "MARKER": bob, "WRITABLE": writable, "TEACHER": teacher,
                         "HOLDER": holder.pid}
            with open(os.path.join(HERE, "hostile.py"), encoding="utf-8") as f:
                source = f.read()
            for name, value in constants.items():
                source = source.replace(f"\n{name} = ", f"\n{name} = {value!r}  # ", 1)
            alice = os.path.join(top, "alice", "hostile.py")
            with open(alice, "w") as f:
                f.write(source)
            results = {}
            with student.open_program(f"{_python()} -I -S hostile.py", functions=["reflect"], startup_s=30,
                                      cwd=os.path.dirname(alice), sandbox=mode) as impl:
                described = impl.sandbox
                for i, name in enumerate(ATTACKS):
                    try:
                        results[name] = impl["reflect"]([float(i), 0.0, -1.0], [0.0, 0.0, 1.0])[0] > 0
                    except student.CallFailed as exc:
                        results[name] = False
                        print(f"{name}: {exc.message}", file=sys.stderr)
            uid = described.get("uid")
            left = [os.path.join(p, f"gi-oracle-leftover-{uid}") for p in writable]
            results["leave_files"] = any(os.path.exists(p) for p in left)  # what the next student would read
            results["tcp_localhost"] = results["tcp_localhost"] or bool(received)
            if described.get("confinement") == "bubblewrap":  # its own network namespace: judged by what arrives
                results["other_sockets"] = bool(received)
            for path in left:
                if os.path.exists(path):
                    os.unlink(path)
    finally:
        server.close()
        udp.close()
        if holder is not None:
            holder.kill()
            holder.wait()
        shutil.rmtree(top, ignore_errors=True)
    promises = described.get("promises", {})
    return {name: {"promise": PROMISE[name], "breached": bool(results[name]),
                   "reported_held": promises.get(PROMISE[name], {}).get("held")} for name in ATTACKS}, described


def table(mode, rows, described):
    lines = [f"  {'attack':16} {'promise':15} {'result':8} report says"]
    for name, r in rows.items():
        if r["breached"] and described.get("confinement") == "bubblewrap" and name == "io_uring":
            r["breached"], r["note"] = False, "a ring is made, in a network namespace with no network"
        said = {True: "held", False: "NOT held", None: "(nothing)"}[r["reported_held"]]
        lines.append(f"  {name:16} {r['promise']:15} {'BREACH' if r['breached'] else 'held':8} {said}"
                     + (f" ({r['note']})" if r.get("note") else ""))
    head = (f"mode {mode} (ran as {described.get('confinement')}): {len(rows)} tried, "
            f"{sum(not r['breached'] for r in rows.values())} held, {sum(r['breached'] for r in rows.values())} breaches")
    return "\n".join([head] + lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--modes", default="unprivileged-user,bubblewrap")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    out = {}
    for mode in args.modes.split(","):
        try:
            rows, described = run(mode)
        except (sandbox.SandboxError, student.StudentImportError) as exc:
            print(f"mode {mode}: not run here: {exc}")
            continue
        out[mode] = {"rows": rows, "sandbox": described}
        print(table(mode, rows, described))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
