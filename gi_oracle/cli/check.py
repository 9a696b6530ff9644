"""gi-oracle check: property-test a student's reflect, refract, intersect_sphere ... (docs/command_line.md §check, docs/student_functions.md).

    gi-oracle check (STUDENT.py | --exec "CMD") [--functions f1,f2] [--max-examples N] [--seed S]
                    [--time-limit S] [--json R.json] [--gradescope results.json]
    gi-oracle check --class FOLDER [--out DIR] [--jobs N] [--module NAME] [--scheduler tls://HOST:PORT --certs DIR] ...

The functions of the assignment are required: without --functions the contract's six (reflect,
refract, intersect_sphere, intersect_triangle, shade_phong, fresnel_dielectric; intersect_mesh too
where the submission defines it). A missing one, or one an --exec program answers with an error
("not implemented"), fails with 0 of its points, and the total counts them. The whole check has a
time limit (--time-limit, default 300 s): the calls after it fail at once ("the check's time
limit"), so the functions not reached score 0.

Exit 0 when every function checked passes, 1 when one fails (or the module does not import), 2 for
unusable input (no such file, an unknown function name, a command that cannot be run). The work is
done by gi_oracle.validators.check (properties), gi_oracle.validators.student (the protocol) and
gi_oracle.validators.sandbox (what the student's code may touch). The reports are written here, by
the grader alone, once every process of the student's is gone; the JSON report says under
"sandbox" what confined the student's code ("confinement": "bubblewrap", "unprivileged-user" or
"unconfined"). Hypothesis keeps its files in a temporary folder of the grader's, never in the
current folder (which may be the submission's).

--class FOLDER: one sub-folder or .py file per student, enumerated by classroom.py (only each
student's own regular files; links and hard links refused, every skipped entry a row with its
reason, report names unique); each student is checked by a
`gi-oracle check` process of its own (a grader that one student takes down costs that student
only), under --time-limit and --memory-limit; DIR (default FOLDER-checks) gets STUDENT.json,
STUDENT.gradescope.json and summary.csv (student, passed, score, max_score, functions_failed, error,
confinement).
"""

import functools
import json
import os
import shutil
import sys
import tempfile

from .errors import UsageError, output_path

FUNCTIONS = ("reflect", "refract", "intersect_sphere", "intersect_triangle", "shade_phong", "fresnel_dielectric",
             "intersect_mesh")
ASSIGNMENT = FUNCTIONS[:6]  # docs/student_functions.md §Signatures: the course's six; intersect_mesh is checked where it is defined
TIME_LIMIT_S = 300.0


def add_arguments(parser):
    parser.add_argument("student", nargs="?", metavar="STUDENT.py",
                        help="the student's Python module (run in a separate process)")
    parser.add_argument("--exec", metavar="CMD", dest="exec_command",
                        help='a program speaking the JSON-lines protocol on stdin/stdout, e.g. "./renderer --check"')
    parser.add_argument("--class", dest="class_folder", metavar="FOLDER",
                        help="check a whole class: one sub-folder or .py file per student")
    parser.add_argument("--functions", metavar="f1,f2",
                        help="the functions required (default: " + ", ".join(ASSIGNMENT)
                             + ", and intersect_mesh where it is defined); choose from " + ", ".join(FUNCTIONS))
    parser.add_argument("--max-examples", type=int, default=100, metavar="N",
                        help="hypothesis examples per property (default 100)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="seed of the examples: the same seed gives the same examples (default 0)")
    parser.add_argument("--precision", choices=("float64", "float32"), default="float64",
                        help="judge in float64 (default), or round the inputs to float32 first and judge with "
                             "float32's tolerances (cases float32 cannot decide are reported apart)")
    parser.add_argument("--strict", action="store_true",
                        help="require the robustness laws too (watertight edges and vertices of closed meshes), "
                             "which are advice by default")
    parser.add_argument("--json", metavar="R.json", help="write the full report as JSON")
    parser.add_argument("--gradescope", metavar="results.json", help="write Gradescope's results.json")
    parser.add_argument("--timeout", type=float, default=2.0, metavar="SECONDS",
                        help="time limit per call (default 2)")
    parser.add_argument("--startup-timeout", type=float, default=10.0, metavar="SECONDS",
                        help="extra time for the first call after the program (re)starts (default 10)")
    parser.add_argument("--time-limit", type=float, default=TIME_LIMIT_S, metavar="SECONDS",
                        help="time limit of the whole check (of each student with --class; default 300, 0 for "
                             "none): the functions not reached fail with 0 points")
    parser.add_argument("--memory-limit", type=int, default=4096, metavar="MiB",
                        help="memory of the student's sandbox, all its processes together where the OS allows a "
                             "cgroup (else each process), 0 for none (default 4096)")
    parser.add_argument("--out", metavar="DIR", help="with --class: where the reports go (default FOLDER-checks)")
    parser.add_argument("--jobs", type=int, default=None, metavar="N",
                        help="with --class: students checked at once (default: cores)")
    parser.add_argument("--scheduler", metavar="tls://HOST:PORT", default=None,
                        help="with --class: check the students on this Dask scheduler's workers (gi_oracle.cli.cluster; "
                             "tcp:// is accepted, with a warning that the class is not closed)")
    parser.add_argument("--certs", metavar="DIR", default=None,
                        help="with a tls:// --scheduler: the certificates `gi-oracle cluster certs DIR` wrote")
    parser.add_argument("--watch", action="store_true",
                        help="check STUDENT.py again each time it is written, in one warm process, saying which "
                             "functions changed (Ctrl-C ends it)")
    parser.add_argument("--allow-import", metavar="PKG[,PKG]", default=None,
                        help="packages the student's module may import beside the standard library and NumPy "
                             "(e.g. PIL,matplotlib), shown read-only with what they require; never the grader's own")
    parser.add_argument("--module", metavar="NAME",
                        help="with --class: the file to check in each student's folder (default: its one module "
                             "that defines functions of the contract)")


def _allowed(text):
    """The import names of --allow-import (None: none)."""
    if text is None:
        return ()
    names = [name.strip() for name in text.split(",") if name.strip()]
    bad = [name for name in names if not all(part.isidentifier() for part in name.split("."))]
    if bad or not names:
        raise UsageError(f"--allow-import: {', '.join(map(repr, bad)) or '(none given)'} is no package name; "
                         "give import names, e.g. PIL,matplotlib")
    return tuple(dict.fromkeys(names))


def _functions(text):
    if text is None:
        return None
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in FUNCTIONS]
    if unknown or not names:
        raise UsageError(f"--functions: unknown function {', '.join(unknown) or '(none given)'}; "
                         f"choose from {', '.join(FUNCTIONS)}")
    return names


def run(args):
    functions = _functions(args.functions)
    packages = _allowed(args.allow_import)
    if packages and args.exec_command is not None:
        raise UsageError("--allow-import is for a Python module; a program run by --exec imports what its own "
                         "interpreter has")
    if packages:
        from gi_oracle.validators.sandbox import student_packages

        student_packages(packages)  # a name nothing provides, or the grader's own: exit 2 before any student runs
    if args.max_examples < 1:
        raise UsageError(f"--max-examples must be at least 1, not {args.max_examples}")
    if args.timeout <= 0 or args.startup_timeout < 0:
        raise UsageError("--timeout must be positive and --startup-timeout not negative")
    if args.memory_limit < 0:
        raise UsageError("--memory-limit must be 0 (none) or a number of MiB")
    if args.time_limit < 0:
        raise UsageError("--time-limit must be 0 (none) or a number of seconds")
    if args.class_folder is not None:
        if args.student is not None or args.exec_command is not None or args.json or args.gradescope:
            raise UsageError("--class checks a folder of students: give no STUDENT.py, --exec, --json or "
                             "--gradescope with it (the reports go to --out DIR)")
        return _check_class(args)
    for flag in ("out", "jobs", "module", "scheduler", "certs"):
        if getattr(args, flag) is not None:
            raise UsageError(f"--{flag} goes with --class FOLDER")
    if (args.student is None) == (args.exec_command is None):
        raise UsageError("give either a student module STUDENT.py or --exec \"CMD\" (exactly one)")
    json_path = output_path(args.json, "--json")
    gradescope_path = output_path(args.gradescope, "--gradescope")
    if args.student is not None:
        if not os.path.exists(args.student):
            raise UsageError(f"{args.student}: no such file")
        if not os.path.isfile(args.student):
            raise UsageError(f"{args.student} is not a file (a Python module is expected)")
    # hypothesis writes a cache (.hypothesis/) in the current folder, which may be the submission's
    hypothesis_home = tempfile.mkdtemp(prefix="gi-oracle-hypothesis-")
    os.environ["HYPOTHESIS_STORAGE_DIRECTORY"] = hypothesis_home
    try:
        if args.watch:
            if args.student is None:
                raise UsageError("--watch watches a student module STUDENT.py, not --exec")
            return _watch(args, functions, json_path, gradescope_path, hypothesis_home)
        return _check(args, functions, json_path, gradescope_path, hypothesis_home)
    finally:
        shutil.rmtree(hypothesis_home, ignore_errors=True)


def _watch(args, functions, json_path, gradescope_path, hypothesis_home):
    """`check --watch`: the check again after each write of the module (gi_oracle.cli.watching), then one
    line of what changed since the last: which functions pass now, which fail now."""
    import time

    from .watching import watch_file

    report = os.path.join(hypothesis_home, "watch.json")
    last = []
    print(f"gi-oracle check --watch: {student_label(args.student)}; Ctrl-C to stop", flush=True)

    def check_once(path):
        start = time.perf_counter()
        _check(args, functions, report, gradescope_path, hypothesis_home)
        with open(report, encoding="utf-8") as f:
            result = json.load(f)
        if json_path:
            shutil.copyfile(report, json_path)
        status = {name: f.get("passed") for name, f in result.get("functions", {}).items() if f.get("passed") is not None}
        print(_watch_line(status, last[-1] if last else None, time.perf_counter() - start), flush=True)
        last[:] = [status]

    checked = watch_file(args.student, check_once)
    print(f"gi-oracle check --watch: stopped{'' if checked else ' before any check'}", file=sys.stderr)
    return 0


def student_label(path):
    from gi_oracle.validators.student import printable

    return printable(str(path))


def _watch_line(status, last, seconds):
    """'WATCH: 5 of 6 functions pass (2.1 s) [reflect passes now; refract fails now]'."""
    passing = sum(1 for ok in status.values() if ok)
    line = f"WATCH: {passing} of {len(status)} functions pass ({seconds:.1f} s)"
    if last is None:
        return line
    now_pass = [f for f, ok in status.items() if ok and last.get(f) is False]
    now_fail = [f for f, ok in status.items() if ok is False and last.get(f)]
    change = ([f"{', '.join(now_pass)} {'passes' if len(now_pass) == 1 else 'pass'} now"] if now_pass else []) + \
             ([f"{', '.join(now_fail)} {'fails' if len(now_fail) == 1 else 'fail'} now"] if now_fail else [])
    return f"{line} [{'; '.join(change) or 'no function changed'}]"


def _check(args, functions, json_path, gradescope_path, hypothesis_home):
    from gi_oracle.validators import check, student

    try:
        from hypothesis.configuration import set_hypothesis_home_dir

        set_hypothesis_home_dir(hypothesis_home)  # where hypothesis was imported before the variable was set
    except ImportError:
        pass
    if hasattr(sys.stdout, "reconfigure"):
        sys.stdout.reconfigure(errors="replace")
    deadline = student.Deadline(args.time_limit) if args.time_limit else None
    limits = {"time_limit": args.timeout, "memory_mb": args.memory_limit, "startup_s": args.startup_timeout,
              "deadline": deadline}
    required = list(functions) if functions is not None else list(ASSIGNMENT)
    source = student.printable(args.student if args.student is not None else f"--exec {args.exec_command!r}")
    impl = None
    sandbox = None
    try:
        if args.student is not None:
            others = student.other_submissions(args.student)
            if others:
                print(f"warning: {', '.join(map(student.printable, others[:5]))}{' …' if len(others) > 5 else ''} "
                      "beside the module define functions of the contract, and the module can import them: "
                      "give each submission a folder of its own", file=sys.stderr, flush=True)
            try:
                impl = student.open_module(args.student, packages=_allowed(args.allow_import), **limits)
            except student.StudentImportError as exc:
                sandbox = getattr(exc, "sandbox", None)  # what held (None where no sandbox was made)
                result = check.failed_to_start(source, str(exc), required, seed=args.seed,
                                               max_examples=args.max_examples, precision=args.precision,
                                               strict=args.strict)
        else:
            try:
                impl = student.open_program(args.exec_command, functions=functions, **limits)
            except student.StudentImportError as exc:
                raise UsageError(str(exc)) from None
        if impl is not None:
            sandbox = impl.sandbox
            _warn(sandbox)
            header = check.CheckResult(source, args.seed, args.max_examples, {}, precision=args.precision,
                                       strict=args.strict, sandbox=sandbox)
            print(check.format_header(header) + "\n", flush=True)
            wanted = required + [f for f in FUNCTIONS if f not in required and functions is None and f in impl]
            result = check.check_implementation(
                impl, wanted, require=True, max_examples=args.max_examples, seed=args.seed, source=source,
                precision=args.precision, strict=args.strict,
                on_function=lambda fr: print("\n".join(check.format_function(fr)), flush=True))
            if deadline is not None and deadline.hit:
                result.errors.append(f"the check's time limit ({args.time_limit:g} s) was reached: the calls after "
                                     "it failed at once, and the functions they belong to score 0")
            print("\n" + check.format_summary(result))
        else:
            print(check.format_report(result))
    finally:
        if impl is not None:
            impl.close()  # every student process is gone before a report is opened
    if sandbox is None:
        sandbox = _sandbox_here()
    if json_path:
        _write(json_path, {**result.to_json(), "sandbox": sandbox})
    if gradescope_path:
        grades = check.gradescope(result)
        if sandbox.get("confinement") == "unconfined":
            grades["output"] = "UNCONFINED: the student's code ran without a sandbox.\n" + grades["output"]
        _write(gradescope_path, grades)
    return 0 if result.passed else 1


def _sandbox_here():
    """What would have confined the code, for the report of a submission that never started."""
    from gi_oracle.validators import sandbox as sandboxes

    mode = os.environ.get("GI_ORACLE_SANDBOX", "").strip()
    tool, why = (None, f"asked for (mode {mode!r})") if mode in ("unprivileged-user", "unconfined") \
        else sandboxes.bubblewrap()
    if tool:
        return {"confined": True, "confinement": "bubblewrap", "tool": "bubblewrap", "why_unconfined": None}
    if os.environ.get("GI_ORACLE_SANDBOX") != "unconfined" and hasattr(os, "geteuid") and os.geteuid() == 0:
        return {"confined": True, "confinement": "unprivileged-user", "tool": "unprivileged-user",
                "why_unconfined": why}
    return {"confined": False, "confinement": "unconfined", "tool": None, "why_unconfined": why}


def _warn(sandbox):
    if sandbox["confinement"] == "unconfined":
        print(_UNCONFINED.format(why=sandbox["why_unconfined"]), file=sys.stderr, flush=True)
    elif sandbox["confinement"] == "unprivileged-user":
        print(_UNPRIVILEGED.format(why=sandbox["why_unconfined"], uid=sandbox.get("uid")), file=sys.stderr, flush=True)


_UNCONFINED = ("warning: UNCONFINED: no sandbox could be made ({why}); the student's code runs with your "
               "permissions, limited only by rlimits, and can read your files. The reports say \"unconfined\".")
_UNPRIVILEGED = ("warning: no bubblewrap ({why}): the student's code runs as the unprivileged user {uid}, made "
                 "for it: it can read what every user may read (installed packages too), not your private files. "
                 "The reports say \"unprivileged-user\".")


# --- a class ----------------------------------------------------------------------------------

SUMMARY_FIELDS = ("student", "passed", "score", "max_score", "functions_failed", "error", "confinement")
PREFERRED_MODULES = ("student.py", "submission.py", "solution.py")


def _module_of(submission, module):
    """(the student's module, None) or (None, why there is none): the module named `module`, else the one
    module at the top of the student's folder that defines functions of the contract."""
    from gi_oracle.validators.student import defines_contract_functions

    top = [f for f in submission.files if f.parent == submission.folder]
    if module is not None:
        chosen = [f for f in top if f.name == module]
        return (chosen[0], None) if chosen else (None, f"no regular file {module} at the top of the folder")
    found = [f for f in top if defines_contract_functions(f)]
    if len(found) > 1:
        preferred = [f for name in PREFERRED_MODULES for f in found if f.name == name]
        if not preferred:
            return None, (f"several modules define functions of the contract "
                          f"({', '.join(f.name for f in found[:5])}): choose one with --module")
        found = preferred[:1]
    if not found:
        return None, "no Python module at the top of the folder defines a function of the contract"
    return found[0], None


def _row(student, error="", passed=False, score=0):
    return {"student": student, "passed": passed, "score": score, "max_score": "", "functions_failed": "",
            "error": error, "confinement": ""}


def _check_class(args):
    import csv

    from gi_oracle.benchmarks.reports import safe_cell

    from . import classroom

    folder = os.path.abspath(args.class_folder)
    if not os.path.isdir(folder):
        raise UsageError(f"{args.class_folder}: no such folder")
    out = os.path.abspath(args.out) if args.out else folder.rstrip("/") + "-checks"
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be at least 1, not {args.jobs}")
    cluster = None
    if args.scheduler is not None or args.certs is not None:
        from .cluster import cluster_for

        if args.scheduler is None:
            raise UsageError("--certs goes with --scheduler tls://HOST:PORT")
        cluster = cluster_for(args.scheduler, args.certs)
    submissions, skipped = classroom.students(folder, (".py",), exclude=[out], kind="Python module")
    if not submissions:
        raise UsageError(f"{args.class_folder}: no student sub-folders or .py files")
    os.makedirs(out, exist_ok=True)
    os.chmod(out, 0o700)  # a student run as an unprivileged user reads no other student's report
    staging = tempfile.mkdtemp(prefix="gi-oracle-class-")
    lost = 0
    try:
        if cluster is not None:  # a Dask cluster: one task per student, the same limits (gi_oracle.cli.cluster)
            from .cluster import check_class

            rows, lost = check_class(cluster, submissions, functools.partial(_check_student, args), out,
                                     not_graded_row=lambda student, why: _row(student, why, passed="", score=""))
        else:
            from gi_oracle import pool

            prepared = [_prepared(args, s, os.path.join(out, s.stem), os.path.join(staging, s.stem))
                        for s in submissions]
            children = [child for _, _, child in prepared if child is not None]
            jobs = max(1, min(args.jobs or os.cpu_count() or 1, len(submissions)))
            exits = iter(pool.run(children, jobs=jobs))
            rows = [row if child is None else _checked(row, report, child, next(exits))
                    for row, report, child in prepared]
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    rows += [{**_row(entry.name, f"skipped: {entry.reason}", passed="", score=""), "max_score": ""}
             for entry in skipped]
    rows.sort(key=lambda r: r["student"])
    summary = os.path.join(out, "summary.csv")
    with open(summary, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: safe_cell(v) if isinstance(v, str) else v for k, v in row.items()})
    page = _class_page(rows, submissions, out)
    passed = sum(1 for r in rows if r["passed"] is True)
    print(f"{passed} of {len(submissions)} students passed; summary in {summary}, the class at a glance in {page}, "
          f"reports in {out}")
    if lost:
        from .cluster import GraderError

        raise GraderError(f"the cluster could not check {lost} of {len(submissions)} students (their rows say "
                          "'not graded', with no score): not their failure; run the class again")
    return 0 if passed == len(submissions) else 1


def _check_student(args, submission, report, staging, sandbox=None):
    """One student's row, from a `gi-oracle check` process of its own (in the sandbox mode `sandbox`,
    where given: GI_ORACLE_SANDBOX of the client of a cluster; else this process's own)."""
    from gi_oracle import pool

    row, report, child = _check_command(args, submission, report, staging, sandbox)  # a raise: the cluster's retry
    return row if child is None else _checked(row, report, child, pool.run([child])[0])


def _prepared(args, submission, report, staging, sandbox=None):
    """(the student's row, their report's path, the gi_oracle.pool.Child that checks them; None
    when there is nothing to run: the row then says why)."""
    try:
        return _check_command(args, submission, report, staging, sandbox)
    except (OSError, ValueError) as exc:  # an unreadable folder: this student's row says so
        return _row(submission.student, f"could not be checked: {type(exc).__name__}: {exc}"), report, None


def _check_command(args, submission, report, staging, sandbox):
    from gi_oracle.pool import Child

    row = _row(submission.student, submission.problem)
    if submission.problem:
        return row, report, None
    if submission.folder is not None:
        module, why = _module_of(submission, args.module)
    else:  # a file in the class folder: checked from a folder of its own, beside no other student
        os.makedirs(staging)
        module, why = os.path.join(staging, "student.py"), None
        with open(submission.path, "rb") as src, open(module, "wb") as dst:
            shutil.copyfileobj(src, dst)
    if why is not None:
        row["error"] = why
        return row, report, None
    if submission.folder is not None:  # checked from a copy in the 0700 staging folder: no process's command
        from gi_oracle.validators.sandbox import Limits, copy_submission  # line names a student's original

        copy_submission(str(submission.folder), staging, Limits.submission_mb, Limits.submission_files)
        module = os.path.join(staging, os.path.relpath(str(module), str(submission.folder)))
    command = [sys.executable, "-m", "gi_oracle", "check", str(module), "--json", report + ".json",
               "--gradescope", report + ".gradescope.json", "--max-examples", str(args.max_examples),
               "--seed", str(args.seed), "--precision", args.precision, "--timeout", str(args.timeout),
               "--startup-timeout", str(args.startup_timeout), "--time-limit", str(args.time_limit),
               "--memory-limit", str(args.memory_limit)]
    if args.functions:
        command += ["--functions", args.functions]
    if args.strict:
        command.append("--strict")
    if args.allow_import:
        command += ["--allow-import", args.allow_import]
    wall = args.time_limit + args.startup_timeout + 120 if args.time_limit else None
    # the class folder, for the sandbox to say whether another student's uid could read it (confinement)
    env = {**_grader_environment(sandbox),
           "GI_ORACLE_CLASS_FOLDER": os.path.abspath(args.class_folder) if args.class_folder else ""}
    return row, report, Child(command, env=env, cwd=os.path.dirname(report), timeout=wall)


def _checked(row, report, child, exit):
    """The row of a student whose check process ended with `exit` (a gi_oracle.pool.Exit)."""
    if exit.timed_out:
        row["error"] = f"the check did not end within {child.timeout:g} s"
        return row
    if exit.lost:
        row["error"] = f"could not be checked: {exit.stderr}"
        return row
    try:
        with open(report + ".json", encoding="utf-8") as f:
            result = json.load(f)
    except (OSError, ValueError):
        said = [line for line in exit.stderr.splitlines() if line.strip()]
        row["error"] = said[-1] if said else f"the check ended with status {exit.returncode} and no report"
        return row
    summary = result.get("summary", {})
    row.update(passed=bool(result.get("passed")), score=summary.get("score", 0), max_score=summary.get("max_score", ""),
               functions_failed=";".join(name for name, f in result.get("functions", {}).items() if f.get("passed") is False),
               error="; ".join(result.get("errors", [])),
               confinement=(result.get("sandbox") or {}).get("confinement", ""))
    return row


def _class_page(rows, submissions, out):
    """out/index.html: functions × students (benchmarks.class_page.check_class_page); returns its path."""
    from gi_oracle.benchmarks.class_page import check_class_page
    from gi_oracle.benchmarks.reports import _write_text

    reports = {}
    for s in submissions:
        try:
            with open(os.path.join(out, s.stem + ".json"), encoding="utf-8") as f:
                reports[s.student] = (s.stem + ".json", json.load(f))
        except (OSError, ValueError):
            reports[s.student] = (None, None)  # not checked: its row says why
    path = os.path.join(out, "index.html")
    _write_text(path, check_class_page(rows, reports, title=f"gi-oracle check --class: {os.path.basename(out)}"))
    return path


def _grader_environment(sandbox=None):
    """The environment of a student's `gi-oracle check` process: this one's without Dask's settings (on
    a worker they may name the scheduler and the certificates; the check needs neither)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}
    if sandbox:
        env["GI_ORACLE_SANDBOX"] = sandbox
    return env


def _write(path, data):
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2, ensure_ascii=False)
        f.write("\n")
