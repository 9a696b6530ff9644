"""A class folder, enumerated so that no student can hand in someone else's file (`grade --class`,
`check --class`).

A class folder holds one entry per student: a sub-folder (the student's name) or a single file of
an accepted kind (the name without its suffix). `students(folder, suffixes)` walks it without
following a single link and returns the students and every entry it skipped, each with a reason,
so that a summary can name them all. What is graded is only what the student wrote:

- **Regular files only.** A symbolic link is never followed and never graded, wherever it points
  (inside the student's folder too: a link is not a file the student made, and a link within the
  folder today is a link out of it after the next copy). A student folder that is itself a link is
  refused; so is a FIFO, a device or a socket (refused by its mode, never opened).
- **No hard links.** A file with more than one name (st_nlink > 1) is refused: another name of it
  may be another student's file or the teacher's answer key, which no check on paths can see. The
  reason names the other name where it lies in the class folder or among the `protect`ed files
  (the reference, the scene), found by (st_dev, st_ino).
- **Bounded.** The walk is iterative (no recursion), at most MAX_DEPTH folders deep and MAX_FILES
  entries per student; a folder that cannot be listed is skipped with its error. No student's
  folder can stop the walk of the others.
- **Unique report names.** Each student gets a file-name stem of their own for reports: their name
  where it is a safe file name, else the safe characters and a short hash of the name (`a b` and
  `a_b` never share `a_b.json`); a file whose name without suffix is also a folder's keeps its
  suffix in its student name (`heidi/` and `heidi.exr` are `heidi` and `heidi.exr`).

Hidden entries (a leading dot) and files of other kinds (`ivan.zip`, `notes.txt`) are skipped with
a reason, never silently.
"""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path
from typing import NamedTuple

MAX_DEPTH = 16  # folders inside a student's folder: a hand-in needs two or three
MAX_FILES = 10_000  # entries looked at in one student's folder
MAX_NAME_SHOWN = 120  # characters of an entry's name in a reason (a 1,500-folder path is 3 kB)


class Submission(NamedTuple):
    """One student of a class folder.

    student: the name in the summary; stem: a file-name stem for their reports, unique in the class;
    path: the real path of the file to grade (the first of `files`), None when there is none;
    files: every regular file of an accepted kind in the student's entry, best first (suffix order,
    then the shallowest, then by name); folder: the real path of the student's folder (None for a
    single-file submission); problem: why there is nothing to grade ('' when `path` is set)."""

    student: str
    stem: str
    path: Path | None
    files: tuple
    folder: Path | None
    problem: str


class Skipped(NamedTuple):
    """An entry of the class folder that is not graded: its name relative to the folder and why."""

    name: str
    reason: str


def students(folder, suffixes, *, exclude=(), protect=(), kind="file") -> tuple[list, list]:
    """([Submission], [Skipped]) of a class folder, sorted by name.

    suffixes: the accepted file suffixes, best first (e.g. ('.exr', '.png')), lower case; kind: what
    such a file is called in a reason ("image file", "Python module").
    exclude: paths inside the folder that are not students (the grades' own folder): left out silently.
    protect: files outside the students' reach (the reference image, the scene): a hard link to one
    is named as such. Raises FileNotFoundError/NotADirectoryError when `folder` is no folder."""
    folder = Path(folder)
    if not folder.is_dir():
        raise NotADirectoryError(f"{folder}: no such folder")
    suffixes = tuple(s.lower() for s in suffixes)
    excluded = {_identity(p) for p in exclude} - {None}
    owners = {}  # (st_dev, st_ino) → the names it has in the class and among the protected files
    for p in protect:
        key = _identity(p)
        if key is not None:
            owners.setdefault(key, []).append(f"the teacher's {Path(p).name}")

    found, skipped = [], []
    for entry in _listing(folder, "", skipped):
        name = entry.name
        if name.startswith("."):
            skipped.append(Skipped(name, "a hidden entry (its name starts with a dot): not a student"))
            continue
        try:
            st = entry.stat(follow_symlinks=False)
        except OSError as e:
            skipped.append(Skipped(name, f"cannot be read ({e.strerror})"))
            continue
        if (st.st_dev, st.st_ino) in excluded:
            continue
        if stat.S_ISLNK(st.st_mode):
            if _looks_like_student(name, entry, suffixes):
                found.append((name, None, (), None, f"{_link_words(entry.path)}: refused (only the student's "
                                                        "own regular files are graded)"))
            else:
                skipped.append(Skipped(name, _link_words(entry.path)))
        elif stat.S_ISDIR(st.st_mode):
            files, inner = _walk(Path(entry.path), name, suffixes, owners, st)
            skipped += inner
            real = Path(os.path.realpath(entry.path))
            if files:
                found.append((name, files[0][0], tuple(f for f, _ in files), real, ""))
            else:
                found.append((name, None, (), real, _Empty(kind, suffixes, tuple(inner))))
        elif Path(name).suffix.lower() in suffixes:
            if not stat.S_ISREG(st.st_mode):
                found.append((name, None, (), None, f"is {_kind(st.st_mode)}, not a regular file: refused unread"))
                continue
            problem = _hard_link_problem(st, name, owners)
            path = Path(os.path.realpath(entry.path))
            found.append((name, None if problem else path, () if problem else (path,), None, problem))
        else:
            kind = "a file" if stat.S_ISREG(st.st_mode) else _kind(st.st_mode)
            suffix = Path(name).suffix or "no suffix"
            skipped.append(Skipped(name, f"{kind} of another kind ({suffix}): a student is a folder or a file "
                                         f"ending in {', '.join(suffixes)}"))
    found = [(n, p, f, d, _worded(problem, owners)) for n, p, f, d, problem in found]
    skipped = [Skipped(n, _worded(reason, owners)) for n, reason in skipped]
    return _named(found), sorted(skipped)


def _identity(path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_dev, st.st_ino)


def _listing(folder, shown, skipped):
    """The entries of one folder, sorted by name; an unreadable folder is one Skipped, no entries."""
    try:
        with os.scandir(folder) as it:
            return sorted(it, key=lambda e: e.name)
    except OSError as e:
        skipped.append(Skipped(_short(shown or str(folder)), f"the folder cannot be listed ({e.strerror})"))
        return []


def _walk(top, name, suffixes, owners, top_stat):
    """([(real path, sort key)], [Skipped]) of a student's folder, iteratively, never following a link."""
    files, skipped, seen = [], [], 0
    stack = [(top, name, 0)]
    visited = {(top_stat.st_dev, top_stat.st_ino)}
    while stack:
        folder, shown, depth = stack.pop()
        for entry in _listing(folder, shown, skipped):
            seen += 1
            if seen > MAX_FILES:
                skipped.append(Skipped(_short(name), f"more than {MAX_FILES} entries: the rest were not looked at"))
                return _ranked(files, suffixes), skipped
            rel = f"{shown}/{entry.name}"
            try:
                st = entry.stat(follow_symlinks=False)
            except OSError as e:
                skipped.append(Skipped(_short(rel), f"cannot be read ({e.strerror})"))
                continue
            if entry.name.startswith("."):
                if Path(entry.name).suffix.lower() in suffixes or stat.S_ISLNK(st.st_mode):
                    skipped.append(Skipped(_short(rel), "a hidden entry (its name starts with a dot): not graded"))
                continue  # .git, .DS_Store: nothing a student hands in on purpose
            if stat.S_ISLNK(st.st_mode):
                skipped.append(Skipped(_short(rel), _link_words(entry.path)))
            elif stat.S_ISDIR(st.st_mode):
                if depth + 1 > MAX_DEPTH:
                    skipped.append(Skipped(_short(rel), f"folders nested more than {MAX_DEPTH} deep: not searched"))
                elif (st.st_dev, st.st_ino) not in visited:
                    visited.add((st.st_dev, st.st_ino))
                    stack.append((Path(entry.path), rel, depth + 1))
            elif Path(entry.name).suffix.lower() not in suffixes:
                continue  # the student's notes and sources: not what is graded, and no risk
            elif not stat.S_ISREG(st.st_mode):
                skipped.append(Skipped(_short(rel), f"is {_kind(st.st_mode)}, not a regular file: refused unread"))
            else:
                problem = _hard_link_problem(st, rel, owners)
                if problem:
                    skipped.append(Skipped(_short(rel), problem))
                else:
                    files.append((Path(os.path.realpath(entry.path)), depth, entry.name))
    return _ranked(files, suffixes), skipped


def _ranked(files, suffixes):
    key = lambda f: (suffixes.index(f[0].suffix.lower()), f[1], f[2])
    return [(path, key((path, depth, n))) for path, depth, n in sorted(files, key=key)]


class _HardLink(NamedTuple):
    """A file with several names, worded once every name in the class is known."""

    key: tuple
    name: str
    links: int


def _hard_link_problem(st, name, owners):
    """'' for a file with one name; else a _HardLink (st_nlink > 1: another name of it may be
    anyone's file, seen or not)."""
    owners.setdefault((st.st_dev, st.st_ino), []).append(name)
    return _HardLink((st.st_dev, st.st_ino), name, st.st_nlink) if st.st_nlink > 1 else ""


class _Empty(NamedTuple):
    """A student's folder without a file to grade, worded with what was skipped in it."""

    kind: str
    suffixes: tuple
    skipped: tuple


def _worded(problem, owners):
    if isinstance(problem, _Empty):
        why = f"no {problem.kind} in the folder (a regular file ending in {', '.join(problem.suffixes)})"
        if problem.skipped:
            why += "; skipped: " + "; ".join(f"{s.name}: {_worded(s.reason, owners)}" for s in problem.skipped[:3])
            why += f" (and {len(problem.skipped) - 3} more)" if len(problem.skipped) > 3 else ""
        return why
    if not isinstance(problem, _HardLink):
        return problem
    others = [n for n in owners.get(problem.key, []) if n != problem.name]
    where = ("the same file as " + ", ".join(_short(n) for n in others[:3]) if others else
             "its other names lie outside the student's folder")
    return (f"a hard link ({problem.links} names; {where}): refused, only a file of the student's own "
            f"is graded")


def _looks_like_student(name, entry, suffixes):
    return Path(name).suffix.lower() in suffixes or _is_dir_target(entry.path)


def _is_dir_target(path):
    try:
        return stat.S_ISDIR(os.stat(path).st_mode)
    except OSError:
        return False


def _link_words(path):
    """'a symbolic link to TARGET (what it is)', never following it further than a stat."""
    try:
        target = os.readlink(path)
    except OSError:
        target = "?"
    try:
        what = _kind(os.stat(path).st_mode)
    except OSError as e:
        what = "a loop" if e.errno == 40 else f"nothing readable: {e.strerror}"
    return f"a symbolic link to {_short(target)} ({what})"


def _kind(mode):
    return ("a folder" if stat.S_ISDIR(mode) else "a regular file" if stat.S_ISREG(mode) else
            "a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else
            "a socket" if stat.S_ISSOCK(mode) else "not a file")


def _short(text):
    return text if len(text) <= MAX_NAME_SHOWN else text[:MAX_NAME_SHOWN // 2] + "…" + text[-MAX_NAME_SHOWN // 2:]


def _named(found):
    """Submissions with student names and report stems that no two students share."""
    def plain(n):
        return Path(n).stem if Path(n).suffix else n

    count = {}
    for name, *_ in found:
        count[plain(name)] = count.get(plain(name), 0) + 1
    out, stems = [], set()
    for name, path, files, folder, problem in found:
        student = plain(name) if count[plain(name)] == 1 else name  # heidi/ and heidi.exr stay apart
        stem = report_stem(student)
        while stem.casefold() in stems:  # a name chosen to collide with another's hash
            stem = report_stem(stem + "'")
        stems.add(stem.casefold())
        out.append(Submission(student, stem, path, files, folder, problem))
    return sorted(out, key=lambda s: s.student)


def report_stem(student):
    """A file-name stem for a student's reports: the name where it is safe as it is, else its safe
    characters and 8 hex digits of its SHA-256 (so `a b` is `a_b-1b5e0c3a`, never `a_b`)."""
    safe = "".join(c if c.isascii() and (c.isalnum() or c in "-_.") else "_" for c in student)[:80].lstrip(".")
    if safe == student and safe:
        return safe
    return f"{safe or 'student'}-{hashlib.sha256(student.encode('utf-8', 'surrogateescape')).hexdigest()[:8]}"
