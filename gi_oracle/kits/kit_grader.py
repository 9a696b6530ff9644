"""One submission on a course platform: find the student's file, grade it with gi-oracle, and always
leave a results file the platform can show (Gradescope's results.json, PrairieLearn's).

Copied into every kit beside its `kit.json`; run by the kit's shell script as

    python3 kit_grader.py KIT_DIR SUBMISSION_DIR RESULTS_FILE

It uses the standard library alone and runs gi-oracle as a separate process (the command in
$GI_ORACLE, else `gi-oracle`), with GI_ORACLE_CACHE pointing at the kit's baked cache: the
reference and its diagnosis variants are read, never rendered. Whatever happens to that process (a
refusal, a crash, a time-out, no results written), the student gets a score and a reason they can
act on: a missing file names the file expected, a wrong size says so, a time-out says how long.
"""

import collections
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MESSAGE_LIMIT = 4000  # characters of gi-oracle's words kept in a result: a student's file can make them long
# The walk of a submission, bounded as `--class` bounds a student's folder (gi_oracle/cli/classroom.py):
MAX_DEPTH = 16  # folders inside the submission: a hand-in needs two or three
MAX_ENTRIES = 10_000  # entries looked at
MAX_BYTES = 4 << 30  # bytes of the regular files looked at (a 4K float EXR is 0.1 GB)


def main(argv):
    if len(argv) != 4:
        print("usage: kit_grader.py KIT_DIR SUBMISSION_DIR RESULTS_FILE", file=sys.stderr)
        return 2
    kit, submission, results = (Path(a).absolute() for a in argv[1:4])  # gi-oracle runs in a folder of its own
    started = time.monotonic()
    try:
        config = json.loads((kit / "kit.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        config = {"platform": "gradescope" if "autograder" in str(results) else "prairielearn", "points": 100}
        outcome = Outcome.broken(f"the kit is damaged: {kit / 'kit.json'}: {e}")
    else:
        try:
            outcome = grade(config, kit, submission)
        except Exception as e:  # the kit's own fault: still a results file, and the teacher's words
            outcome = Outcome.broken(f"the autograder kit met an internal error ({type(e).__name__}: {e})")
    outcome.seconds = time.monotonic() - started
    write_results(config, outcome, results)
    print(outcome.summary())
    return 0


class Outcome:
    """What a submission earned: gi-oracle's Gradescope-format grade, or a score of 0 and the reason."""

    def __init__(self, grade=None, reason=None, gradable=True, log=""):
        self.grade, self.reason, self.gradable, self.log, self.seconds = grade, reason, gradable, log, 0.0

    @classmethod
    def zero(cls, reason, log=""):
        return cls(reason=reason, log=log)

    @classmethod
    def broken(cls, reason, log=""):
        """The kit cannot grade at all (not the student's doing): PrairieLearn then counts no attempt."""
        return cls(reason=reason, gradable=False, log=log)

    def fraction(self):
        if self.grade is None:
            return 0.0
        score, top = float(self.grade.get("score", 0)), float(self.grade.get("max_score") or 0)
        return min(1.0, max(0.0, score / top)) if top > 0 else 0.0

    def summary(self):
        return (f"gi-oracle kit: score {100 * self.fraction():.1f} % ({self.seconds:.1f} s)"
                + (f": {self.reason}" if self.reason else ""))


# --- Finding the student's file ----------------------------------------------------------------

def find_file(submission, stem=None, extensions=(), name=None):
    """(path, None) for the submission's file, or (None, the reason a student can act on).

    Image kits: a file `stem.EXT` with EXT among `extensions` (the first in that order when several);
    code kits: the file `name`, or the one Python module handed in. The submission is walked by
    `walk`: without recursion, never through a link, within MAX_DEPTH, MAX_ENTRIES and MAX_BYTES."""
    if not submission.is_dir() or submission.is_symlink():
        return None, "nothing was handed in (the submission folder is missing)"
    entries, notes = walk(submission)
    files = sorted(entries, key=lambda e: (e.depth, str(e.path)))
    if stem is not None:
        order = {ext: k for k, ext in enumerate(extensions)}
        found = [e for e in files if e.path.stem.lower() == stem.lower() and e.path.suffix.lower() in order]
        found.sort(key=lambda e: (order[e.path.suffix.lower()], e.depth))
        wanted = f"{stem}{extensions[0]} (or {stem} with another image extension: {', '.join(extensions[1:6])} …)"
    else:
        found = [e for e in files if (e.path.name == name if name else e.path.suffix == ".py")]
        wanted = name or "one Python module (a .py file)"
        if not name and len({e.path.name for e in found}) > 1:
            names = ", ".join(sorted({e.path.name for e in found})[:8])
            return None, f"hand in one Python module, not several ({names}): the kit cannot tell which to check"
    if not found:
        seen = ", ".join(str(e.path.relative_to(submission)) for e in files if e.kind == "file")[:300] or "no files"
        return None, (f"no file {wanted} in your submission (it holds: {seen}); hand it in under that name"
                      + "".join(f"; {note}" for note in notes))
    entry = found[0]
    if entry.kind != "file":
        return None, f"{entry.path.name} is not a regular file (a link or a folder): hand in the file itself"
    return entry.path, None


class Entry:
    """One entry of a submission: its path, how deep it lies (0 at the top) and its kind
    ('file', 'folder', 'link' or 'other'), read without following a link."""

    def __init__(self, path, depth, kind):
        self.path, self.depth, self.kind = path, depth, kind


def walk(submission):
    """([Entry], [note]) of a submission folder, breadth first (the top level before what lies
    deeper, so a file beside a deep tree is found), iteratively, never following a link; hidden
    entries and __MACOSX are left out. The walk stops at MAX_ENTRIES entries or MAX_BYTES of
    regular files and does not go more than MAX_DEPTH folders deep: each bound reached is a note."""
    entries, notes, size, seen = [], [], 0, 0
    queue = collections.deque([(submission, 0)])
    deep = False
    while queue:
        folder, depth = queue.popleft()
        try:
            with os.scandir(folder) as it:
                listing = sorted(it, key=lambda e: e.name)
        except OSError as e:
            notes.append(f"{_relative(folder, submission)} could not be listed ({e.strerror})")
            continue
        for item in listing:
            if item.name.startswith(".") or item.name == "__MACOSX":
                continue
            seen += 1
            if seen > MAX_ENTRIES:
                notes.append(f"it holds more than {MAX_ENTRIES} entries: the rest were not looked at")
                return entries, notes
            try:
                mode = item.stat(follow_symlinks=False).st_mode
                length = item.stat(follow_symlinks=False).st_size
            except OSError:
                continue
            path = Path(item.path)
            if stat.S_ISDIR(mode):
                entries.append(Entry(path, depth, "folder"))
                if depth + 1 > MAX_DEPTH:
                    deep = True
                else:
                    queue.append((path, depth + 1))
            elif stat.S_ISREG(mode):
                size += length
                if size > MAX_BYTES:
                    notes.append(f"its files hold more than {_bytes(MAX_BYTES)}: the rest were not looked at")
                    return entries, notes
                entries.append(Entry(path, depth, "file"))
            else:
                entries.append(Entry(path, depth, "link" if stat.S_ISLNK(mode) else "other"))
    if deep:
        notes.append(f"folders nested more than {MAX_DEPTH} deep were not searched")
    return entries, notes


def _bytes(n):
    return f"{n / (1 << 30):g} GiB" if n >= 1 << 30 else f"{n} bytes"


def _relative(path, root):
    text = str(Path(path).relative_to(root)) if Path(path) != Path(root) else "the submission folder"
    return text if len(text) <= 120 else text[:60] + "…" + text[-60:]


# --- Grading -----------------------------------------------------------------------------------

def grade(config, kit, submission):
    command = gi_oracle_command()
    if command is None:
        return Outcome.broken("gi-oracle is not installed in this grader (setup.sh did not run, or failed): "
                              "tell your teacher")
    with tempfile.TemporaryDirectory(prefix="gi-oracle-kit-") as tmp:
        tmp = Path(tmp)
        if config["kind"] == "image":
            path, problem = find_file(submission, stem=config["image"], extensions=config["extensions"])
            if problem:
                return Outcome.zero(problem)
            args = ["grade", "--image", str(path), "--scene", str(kit / config["scene"]),
                    "--method", config["method"], *config["grade_args"]]
        else:
            path, problem = find_file(submission, name=config.get("module"))
            if problem:
                return Outcome.zero(problem)
            # the module alone in a folder of its own (with the modules beside it, which it may import):
            # the kit and the results are not beside it
            folder = tmp / "submission"
            folder.mkdir()
            for sibling in walk(submission)[0]:
                if sibling.kind == "file" and sibling.path.parent == path.parent and sibling.path.suffix == ".py":
                    shutil.copyfile(sibling.path, folder / sibling.path.name)
            args = ["check", str(folder / path.name), *config["check_args"]]
        report = tmp / "results.json"
        env = dict(os.environ, GI_ORACLE_CACHE=str(kit / "cache"),
                   JAX_COMPILATION_CACHE_DIR=str(tmp / "jax"))  # nothing is written into the kit
        code, out, err, timed_out = run(command + args + ["--gradescope", str(report)], env,
                                        float(config.get("time_limit", 600)), cwd=tmp)
        log = _cap(out + ("\n" + err if err.strip() else ""))
        if timed_out:
            return Outcome.zero(f"grading took longer than {config.get('time_limit', 600):g} s and was stopped "
                                "(a function that never returns, or an image far too large?)", log)
        grade_json = _read_json(report)
        if grade_json is not None and code in (0, 1):
            return Outcome(grade=grade_json, log=log)
        reason = _last_line(err).replace(f"{path.parent}{os.sep}", "")  # the student's own file name
        reason = reason or f"gi-oracle stopped with exit code {code} and no words"
        if "internal error" in reason or code not in (0, 1, 2):
            return Outcome.zero(f"your file could not be graded: {reason}", log)
        return Outcome.zero(reason, log)


def gi_oracle_command():
    """$GI_ORACLE (a command, split on spaces), else `gi-oracle` on PATH; None when neither runs."""
    given = os.environ.get("GI_ORACLE", "").split()
    if given:
        return given
    found = shutil.which("gi-oracle")
    return [found] if found else None


def run(command, env, limit, cwd):
    """(exit code, stdout, stderr, timed out) of `command`, its whole process group killed at `limit` s."""
    try:
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                env=env, cwd=cwd, start_new_session=True)
    except OSError as e:
        return 127, "", f"cannot run {command[0]}: {e}", False
    try:
        out, err = proc.communicate(timeout=limit)
        return proc.returncode, _text(out), _text(err), False
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        out, err = proc.communicate()
        return proc.returncode, _text(out), _text(err), True


def _text(data):
    return data.decode("utf-8", errors="replace")


def _cap(text):
    return text if len(text) <= MESSAGE_LIMIT else text[:MESSAGE_LIMIT] + "\n… (cut)"


def _last_line(text):
    lines = [line.strip() for line in text.splitlines() if line.strip() and not line.startswith("warning:")]
    if not lines:
        return ""
    line = lines[-1]
    for prefix in ("gi-oracle grade: ", "gi-oracle check: "):
        if line.startswith(prefix):
            line = line[len(prefix):]
    return _cap(line)


def _read_json(path):
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("score"), (int, float)) else None


# --- The platforms' result files ---------------------------------------------------------------

def write_results(config, outcome, path):
    points = float(config.get("points", 100))
    data = (prairielearn(outcome, points) if config.get("platform") == "prairielearn"
            else gradescope(outcome, points))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _scaled_tests(outcome, points):
    """gi-oracle's tests, their points scaled so that the whole is `points`; one failed test on a zero."""
    if outcome.grade is None:
        return [{"name": "submission", "score": 0.0, "max_score": points, "status": "failed",
                 "output": outcome.reason}]
    top = float(outcome.grade.get("max_score") or 0) or 1.0
    return [{"name": str(t.get("name", "check")), "score": round(points * float(t.get("score", 0)) / top, 2),
             "max_score": round(points * float(t.get("max_score", 0)) / top, 2),
             "status": t.get("status", "failed"), "output": str(t.get("output", ""))}
            for t in outcome.grade.get("tests", [])]


def gradescope(outcome, points):
    """Gradescope's results.json: score out of `points`, the tests, gi-oracle's words as output."""
    words = outcome.reason if outcome.grade is None else str(outcome.grade.get("output", ""))
    tests = [dict(t, visibility="visible") for t in _scaled_tests(outcome, points)]
    return {"score": round(points * outcome.fraction(), 2), "max_score": points, "output": words,
            "visibility": "visible", "stdout_visibility": "hidden", "execution_time": round(outcome.seconds, 2),
            "tests": tests}


def prairielearn(outcome, points):
    """PrairieLearn's results.json: gradable, score in [0, 1], message, tests with points."""
    words = outcome.reason if outcome.grade is None else str(outcome.grade.get("output", ""))
    tests = [{"name": t["name"], "points": t["score"], "max_points": t["max_score"], "output": t["output"],
              "message": "" if t["status"] == "passed" else t["output"].splitlines()[0] if t["output"] else ""}
             for t in _scaled_tests(outcome, points)]
    return {"gradable": outcome.gradable, "score": round(outcome.fraction(), 4), "message": words,
            "output": outcome.log, "tests": tests}


if __name__ == "__main__":
    sys.exit(main(sys.argv))
