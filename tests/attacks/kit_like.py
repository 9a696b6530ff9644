"""Run a command as on a kit's layout: the grader's installation where only root reads, the student's NumPy in a
folder every user reads, without installing anything again.

    sudo python kit_like.py -- COMMAND ARGS...

The kits (autograders/) install gi-oracle in a venv only root reads (Gradescope's 0700 venv, PrairieLearn's
/opt/gi-oracle) and NumPy for the student with `pip install --target` in a folder of its own. Here, in a
mount namespace of the command's own (the machine's mounts are left as they are): NumPy's folders of this
interpreter are bound into a fresh 0755 folder (GI_ORACLE_STUDENT_NUMPY names it), then the top folder of
the repository and of the venv (/work for /work/wt/x/.venv) is covered by a 0700 tmpfs holding, at their own
paths, the repository and the venv alone: root finds every file where it was, another uid no path to them,
nor to any other copy under that top folder. Where the top folder is one the system needs (/usr, /tmp, ...: a
clone in /tmp, its venv inside it), each tree itself is covered by a 0700 tmpfs holding its entries bound back,
so that the rest of that folder stays as it was for every user. Then COMMAND runs (it may be docker_like.py's),
and its exit status is this script's.
"""

import ctypes
import os
import subprocess
import sys
import tempfile

CLONE_NEWNS, MS_BIND, MS_REC, MS_PRIVATE, MNT_DETACH = 0x20000, 0x1000, 0x4000, 0x40000, 2
SYSTEM = {"usr", "tmp", "var", "etc", "dev", "proc", "sys", "run", "bin", "sbin", "lib", "lib32", "lib64", "boot"}


def _libc_call(name, *args):
    libc = ctypes.CDLL(None, use_errno=True)
    if getattr(libc, name)(*args) != 0:
        raise OSError(ctypes.get_errno(), f"{name}: {os.strerror(ctypes.get_errno())}")


def _mount(source, target, kind, flags, data=None):
    _libc_call("mount", source and source.encode(), target.encode(), kind and kind.encode(), ctypes.c_ulong(flags),
               data and data.encode())


def installation():
    """The repository's root (an editable install's sources) and the venv's root, real paths."""
    import numpy

    import gi_oracle.validators

    repo = os.path.dirname(os.path.realpath(gi_oracle.validators.__path__[0]))
    numpy_folder = os.path.dirname(os.path.realpath(numpy.__file__))
    numpy_folders = [numpy_folder] + ([numpy_folder + ".libs"] if os.path.isdir(numpy_folder + ".libs") else [])
    return repo, os.path.realpath(sys.prefix), numpy_folders


def cover(trees):
    """The folder to cover with a 0700 tmpfs: the trees' common top folder, or None where that is one the
    system needs (then each tree is covered itself)."""
    tops = {t.strip("/").split("/")[0] for t in trees}
    if len(tops) == 1 and tops <= (tops - SYSTEM):
        return "/" + tops.pop()
    return None


def _bind_back(source, target):
    """source's entries bound at the same names in the folder target (a fresh tmpfs)."""
    for name in sorted(os.listdir(source)):
        here, there = os.path.join(source, name), os.path.join(target, name)
        if os.path.isdir(here):
            os.mkdir(there)
        else:
            open(there, "w").close()
        _mount(here, there, None, MS_BIND | MS_REC)


def main(argv):
    command = argv[argv.index("--") + 1:]
    repo, venv, numpy_folders = installation()
    trees = sorted({repo, venv})
    trees = [t for t in trees if not any(t != o and t.startswith(o + "/") for o in trees)]
    top = cover(trees)
    _libc_call("unshare", CLONE_NEWNS)
    _mount(None, "/", None, MS_REC | MS_PRIVATE)
    student = tempfile.mkdtemp(prefix="gi-oracle-kit-numpy-")
    os.chmod(student, 0o755)
    for folder in numpy_folders:
        os.mkdir(os.path.join(student, os.path.basename(folder)), 0o755)
        _mount(folder, os.path.join(student, os.path.basename(folder)), None, MS_BIND | MS_REC)
    keep = tempfile.mkdtemp(prefix="gi-oracle-kit-keep-")
    for i, tree in enumerate(trees):
        os.mkdir(os.path.join(keep, str(i)))
        _mount(tree, os.path.join(keep, str(i)), None, MS_BIND | MS_REC)
    cwd = os.getcwd()
    if top is not None:
        _mount("gi-oracle-kit", top, "tmpfs", 0, "mode=0700")
    for i, tree in enumerate(trees):
        if top is not None:
            os.makedirs(tree, exist_ok=True)
            _mount(os.path.join(keep, str(i)), tree, None, MS_BIND | MS_REC)
        else:
            _mount("gi-oracle-kit", tree, "tmpfs", 0, "mode=0700")
            _bind_back(os.path.join(keep, str(i)), tree)
        _libc_call("umount2", os.path.join(keep, str(i)).encode(), MNT_DETACH)
    os.chdir(cwd if os.path.isdir(cwd) else trees[0])
    env = {**os.environ, "GI_ORACLE_STUDENT_NUMPY": student}
    try:
        return subprocess.run(command, env=env).returncode
    finally:
        for folder in numpy_folders:
            _libc_call("umount2", os.path.join(student, os.path.basename(folder)).encode(), MNT_DETACH)
            os.rmdir(os.path.join(student, os.path.basename(folder)))
        os.rmdir(student)
        for i in range(len(trees)):
            os.rmdir(os.path.join(keep, str(i)))
        os.rmdir(keep)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
