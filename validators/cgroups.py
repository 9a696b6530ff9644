"""Cgroups made for one sandbox: a limit on the memory and the process count of all its processes together.

cgroup v2 where this process's cgroup delegates the memory and pids controllers to children (a
systemd user slice often does not), else cgroup v1's memory and pids hierarchies (root, or a
container that mounts them writable). Nothing is made where neither works: the sandbox then caps
each process alone and says so (`enforced`).
"""

import os
import re
import signal
import time


def _mounts():
    """(fstype, mount point, root inside the hierarchy, super options) of each cgroup mount."""
    out = []
    try:
        with open("/proc/self/mountinfo", encoding="utf-8") as f:
            for line in f:
                left, _, right = line.partition(" - ")
                fields, tail = left.split(), right.split()
                if len(tail) >= 3 and tail[0] in ("cgroup", "cgroup2"):
                    out.append((tail[0], fields[4], fields[3], tail[2].split(",")))
    except OSError:
        pass
    return out


def _own_cgroups():
    """controller ('' for v2) → this process's cgroup path."""
    out = {}
    try:
        with open("/proc/self/cgroup", encoding="utf-8") as f:
            for line in f:
                _, controllers, path = line.rstrip("\n").split(":", 2)
                for c in (controllers.split(",") if controllers else [""]):
                    out[c] = path
    except OSError:
        pass
    return out


def _inside(mount_point, root, path):
    if root != "/" and path.startswith(root):
        path = path[len(root):]
    return os.path.join(mount_point, path.lstrip("/"))


def _write(path, text):
    with open(path, "w") as f:
        f.write(text)


class Cgroups:
    """Child cgroups made for one sandbox (v2, else v1 memory and pids): limits on all its processes together.

    `enforced` says which of "memory", "processes" the kernel enforces for the sandbox as a whole.
    """

    _count = 0

    def __init__(self, limits, overhead=0):
        self.overhead = overhead  # processes of the sandbox itself (bubblewrap's two)
        self.folders = []  # the cgroups made, each removed by `remove`
        self.procs = []  # their cgroup.procs files, which LAUNCH joins
        self.enforced = set()
        self._memory_events = None
        Cgroups._count += 1
        name = f"gi-oracle-sandbox-{os.getpid()}-{Cgroups._count}"
        own = _own_cgroups()
        wanted = {"memory": limits.memory_mb > 0, "processes": limits.processes > 0}
        for fstype, point, root, options in _mounts():
            if fstype == "cgroup2" and "" in own:
                self._v2(_inside(point, root, own[""]), name, limits, wanted)
        for fstype, point, root, options in _mounts():
            for controller, what in (("memory", "memory"), ("pids", "processes")):
                if fstype == "cgroup" and controller in options and wanted[what] and what not in self.enforced \
                        and controller in own:
                    self._v1(_inside(point, root, own[controller]), name, controller, limits)

    def _make(self, parent, name):
        _remove_stale(parent)
        folder = os.path.join(parent, name)
        try:
            os.mkdir(folder)
        except OSError:
            return None
        self.folders.append(folder)
        return folder

    def _v2(self, parent, name, limits, wanted):
        try:
            with open(os.path.join(parent, "cgroup.subtree_control"), encoding="utf-8") as f:
                available = f.read().split()
        except OSError:
            return
        if not ({"memory", "pids"} & set(available)):
            return
        folder = self._make(parent, name)
        if folder is None:
            return
        try:
            if "memory" in available and wanted["memory"]:
                _write(os.path.join(folder, "memory.max"), str(limits.memory_mb << 20))
                try:
                    _write(os.path.join(folder, "memory.swap.max"), "0")
                except OSError:
                    pass
                self.enforced.add("memory")
                self._memory_events = ("v2", os.path.join(folder, "memory.events"))
            if "pids" in available and wanted["processes"]:
                _write(os.path.join(folder, "pids.max"), str(limits.processes + self.overhead))
                self.enforced.add("processes")
            self.procs.append(os.path.join(folder, "cgroup.procs"))
        except OSError:
            self.enforced -= {"memory", "processes"}

    def _v1(self, parent, name, controller, limits):
        folder = self._make(parent, name)
        if folder is None:
            return
        try:
            if controller == "memory":
                _write(os.path.join(folder, "memory.limit_in_bytes"), str(limits.memory_mb << 20))
                try:
                    _write(os.path.join(folder, "memory.memsw.limit_in_bytes"), str(limits.memory_mb << 20))
                except OSError:
                    pass
                self._memory_events = ("v1", os.path.join(folder, "memory.oom_control"))
                self.enforced.add("memory")
            else:
                _write(os.path.join(folder, "pids.max"), str(limits.processes + self.overhead))
                self.enforced.add("processes")
            self.procs.append(os.path.join(folder, "cgroup.procs"))
        except OSError:
            pass

    def pids(self):
        found = set()
        for procs in self.procs:
            try:
                with open(procs, encoding="utf-8") as f:
                    found.update(int(p) for p in f.read().split())
            except (OSError, ValueError):
                pass
        return found

    def kill(self, timeout=5.0):
        """SIGKILL every process in the cgroups until none is left (each fork is bounded by pids.max)."""
        deadline = time.monotonic() + timeout
        while True:
            pids = self.pids() - {os.getpid()}
            if not pids or time.monotonic() > deadline:
                return not pids
            for pid in pids:
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
            time.sleep(0.01)

    def out_of_memory(self):
        """True when the memory limit was hit since the cgroup was made."""
        if self._memory_events is None:
            return False
        kind, path = self._memory_events
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except OSError:
            return False
        counts = dict(line.split()[:2] for line in text.splitlines() if len(line.split()) >= 2)
        return int(counts.get("oom_kill", "0")) > 0

    def remove(self):
        self.kill()
        for folder in reversed(self.folders):
            for _ in range(50):
                try:
                    os.rmdir(folder)
                    break
                except FileNotFoundError:
                    break
                except OSError:
                    time.sleep(0.02)
        self.folders, self.procs = [], []


def _remove_stale(parent):
    """Remove the empty cgroups a grader that died (SIGKILL, a crash) left behind."""
    try:
        names = os.listdir(parent)
    except OSError:
        return
    for name in names:
        match = re.fullmatch(r"gi-oracle-sandbox-(\d+)-\d+", name)
        if match is None:
            continue
        try:
            os.kill(int(match.group(1)), 0)
            continue  # its grader still runs
        except ProcessLookupError:
            pass
        except OSError:
            continue
        try:
            os.rmdir(os.path.join(parent, name))  # refused while a process is still in it
        except OSError:
            pass
