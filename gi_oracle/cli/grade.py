"""gi-oracle grade: score a student's image against the oracle and say what is wrong (docs/command_line.md §grade, docs/grading_output.md).

  gi-oracle grade --image SUBMISSION (--scene SCENE [--method M] | --reference REF.exr)
                  [--json R.json] [--gradescope results.json] [--report report.html]
  gi-oracle grade --class FOLDER (--scene SCENE [--method M] | --reference REF.exr) [--out DIR] [--jobs N]
                  [--time-limit S] [--memory-limit GIB] [--scheduler tls://HOST:PORT --certs DIR]

Exit 0 when the grade passes, 1 when it fails (for a class: when any student fails), 2 when the
teacher's input is unusable (the scene, the reference, an option). Every submission gets a grade:
one that cannot be graded (another size than the scene's, found from its header before a pixel is
decoded; missing; not an image; refused by the header checks) scores 0 with its reason
(`wrong_resolution` with both sizes, or `unreadable`) in --json, --gradescope and --report, and
exits 1. A class folder holds one
sub-folder or one image file per student, enumerated by `classroom.students`: only regular files
of the student's own are graded (no symbolic link, no hard link, no folder that is a link), and
every entry not graded is a row of the summary with its reason. The grades go to DIR (default
FOLDER-grades next to FOLDER): summary.csv and STEM.json / STEM.html, STEM unique to the student.

A class is graded by gi_oracle.pool's workers, each under a memory limit (RLIMIT_AS,
--memory-limit), one student at a time under a time limit (--time-limit). A submission that crashes its
worker, floods its memory or hangs costs that student their grade, never the run or a classmate's.
On a Dask cluster (--scheduler, gi_oracle.cli.cluster) each student is one task, graded on its
worker the same way (grade_in_subprocess), the same row.
"""

import os
from pathlib import Path

from gi_oracle.methods import METHODS

from .errors import UsageError

TIME_LIMIT_S = 300.0  # per student: a correct image of any bundled scene grades in seconds
MEMORY_LIMIT_GIB = 4.0  # per worker, address space: reading and grading any image stays under 2 GiB

IMAGE_EXTENSIONS = (".exr", ".pfm", ".hdr", ".pic", ".png", ".ppm", ".pgm", ".pnm", ".tif", ".tiff", ".bmp",
                    ".tga", ".jpg", ".jpeg")


def add_arguments(parser):
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--image", metavar="SUBMISSION", help="the student's image (EXR, PFM, PNG, PPM, HDR)")
    what.add_argument("--class", dest="class_folder", metavar="FOLDER",
                      help="grade every student in FOLDER (one sub-folder or image file each)")
    what.add_argument("--watch", metavar="IMAGE",
                      help="grade IMAGE again each time it is written, in one warm process, saying what changed "
                           "(Ctrl-C ends it); --report keeps a page that reloads itself")
    against = parser.add_mutually_exclusive_group(required=True)
    against.add_argument("--scene", help="scene file or bundled scene name: the oracle renders the reference")
    against.add_argument("--reference", metavar="REF.exr", help="a reference image instead of a scene")
    parser.add_argument("--method", default="whitted", choices=METHODS,
                        help="rendering method of the reference (default whitted)")
    parser.add_argument("--spp", type=int, default=None,
                        help="samples per pixel of the oracle's reference (default 256 for Monte Carlo methods); "
                             "with --reference: the reference's spp if its file does not say")
    parser.add_argument("--seed", type=int, default=0, help="seed of the reference render (default 0)")
    parser.add_argument("--min-spp", type=float, default=2.0,  # = GradeOptions.min_spp
                        help="least equivalent samples per pixel before an image is too noisy (default %(default)g)")
    parser.add_argument("--json", metavar="R.json", help="write the grade as JSON (docs/grading_output.md §JSON)")
    parser.add_argument("--gradescope", metavar="results.json", help="write Gradescope's results.json")
    parser.add_argument("--report", metavar="report.html", help="write a self-contained HTML report")
    parser.add_argument("--out", metavar="DIR", help="with --class: where the reports go (default FOLDER-grades)")
    parser.add_argument("--csv", metavar="summary.csv", help="with --class: the summary (default DIR/summary.csv)")
    parser.add_argument("--jobs", type=int, default=None, help="with --class: parallel processes (default: cores)")
    parser.add_argument("--time-limit", type=float, default=TIME_LIMIT_S, metavar="S",
                        help="with --class: seconds one student may take (default %(default)g)")
    parser.add_argument("--memory-limit", type=float, default=MEMORY_LIMIT_GIB, metavar="GIB",
                        help="with --class: address space of each worker, GiB (default %(default)g; 0: none)")
    parser.add_argument("--cache", metavar="DIR", help="reference cache (default $GI_ORACLE_CACHE or ~/.cache/gi-oracle)")
    parser.add_argument("--no-metrics", action="store_true", help="skip SSIM, FLIP and ΔE2000 (faster)")
    parser.add_argument("--scheduler", metavar="tls://HOST:PORT", default=None,
                        help="with --class: grade the students on this Dask scheduler's workers (gi_oracle.cli.cluster; "
                             "tcp:// is accepted, with a warning that the class is not closed)")
    parser.add_argument("--certs", metavar="DIR", default=None,
                        help="with a tls:// --scheduler: the certificates `gi-oracle cluster certs DIR` wrote")


def run(args):
    from gi_oracle.benchmarks import grading, reports

    options = grading.GradeOptions(min_spp=args.min_spp, metrics=not args.no_metrics)
    if args.spp is not None and args.spp < 1:
        raise UsageError("--spp must be at least 1")
    if args.watch is not None:
        for flag in ("out", "csv", "jobs", "scheduler", "certs"):
            if getattr(args, flag) is not None:
                raise UsageError(f"--{flag} goes with --class")
        return watch(args, options, grading, reports)
    if args.class_folder is None:
        for flag in ("out", "csv", "jobs", "scheduler", "certs"):
            if getattr(args, flag) is not None:
                raise UsageError(f"--{flag} goes with --class")
        return _grade_single(args, options, grading, reports)
    if not args.time_limit > 0 or not args.memory_limit >= 0:
        raise UsageError("--time-limit must be positive and --memory-limit at least 0")
    if args.json or args.gradescope or args.report:
        raise UsageError("with --class, the reports go to --out DIR (one per student); "
                         "--json/--gradescope/--report are for one --image")
    cluster = None
    if args.scheduler is not None or args.certs is not None:  # checked before the reference is rendered
        from .cluster import cluster_for

        if args.scheduler is None:
            raise UsageError("--certs goes with --scheduler tls://HOST:PORT")
        cluster = cluster_for(args.scheduler, args.certs)
    return _grade_class(args, options, grading, reports, cluster)


def _reference(args, grading):
    """The reference and its variants; GradingError (exit 2) when it carries no information."""
    if args.reference:
        ref = grading.reference_from_file(args.reference, args.spp)
        grading.require_information(ref)
        return ref, None
    if args.method != "radiosity" and not grading.reference_file(args.scene, args.method, spp=args.spp, seed=args.seed,
                                                                 cache=args.cache).is_file():
        from . import inline_cpu_dispatch

        inline_cpu_dispatch()  # as `render` runs it: the reference is rendered now
    ref = grading.reference_provider(args.scene, args.method, None, spp=args.spp, seed=args.seed, cache=args.cache,
                                     progress=True)
    grading.require_information(ref, args.scene)
    variants = grading.scene_variants(args.scene, args.method, spp=args.spp, seed=args.seed, cache=args.cache)
    return ref, variants


def _grade_single(args, options, grading, reports):
    import sys

    from gi_oracle.images import read_image

    if args.reference:
        ref, variants = _reference(args, grading)
        size = (ref.rgb.shape[1], ref.rgb.shape[0])
    else:
        size = grading.expected_size(args.scene)
    try:  # unreadable, or another size than the scene's: graded 0 with the reason, before any rendering
        submission = read_image(args.image, expected_size=size)
    except grading.ImageError as e:
        submission, result = None, ungraded_result(e, label=args.image)
        print(f"gi-oracle grade: {e}", file=sys.stderr)
    if submission is not None:
        if not args.reference:
            ref, variants = _reference(args, grading)
        result = grading.compare(submission, ref, variants=variants, options=options, label=args.image)
        title = f"gi-oracle grade: {Path(args.image).name} against {ref.label}"
    else:
        title = f"gi-oracle grade: {Path(args.image).name}"
    if args.json:
        reports.write_json(result, args.json)
    if args.gradescope:
        reports.write_gradescope(result, args.gradescope)
    if args.report:
        reports.write_html(result, args.report, title=title)
    print(reports.summary_text(result))
    for check in result.checks:
        print(f"  {'ok  ' if check.passed else 'FAIL'} {check.name}: {check.output}")
    return 0 if result.passed else 1


# --- Watching one image ---------------------------------------------------------------------

REPORT_RELOAD_S = 2.0


def watch(args, options, grading, reports):
    """Grade args.watch each time it is written (gi_oracle.cli.watching), the reference read or
    rendered once; print each verdict and what changed since the last one. Ctrl-C ends it, exit 0."""
    import sys
    import time

    from gi_oracle.images import read_image

    from .watching import watch_file

    import dataclasses

    image = args.watch
    if not (args.report or args.json or args.gradescope):  # the terminal shows no metric: none is computed
        options = dataclasses.replace(options, metrics=False)  # (HDR-FLIP alone is ~0.4 s of a 256² grade)
    # The verdict first; what fixing is worth (a second grade, of the undone image) a moment later.
    options = dataclasses.replace(options, score_if_fixed=False)
    ref, variants = _reference(args, grading)
    size = (ref.rgb.shape[1], ref.rgb.shape[0])
    import importlib

    for module in ("scipy.optimize", "scipy.stats"):  # what a failed grade's search imports: here, before any write
        importlib.import_module(module)
    print(f"gi-oracle grade --watch: {image} against {ref.label}; Ctrl-C to stop", flush=True)
    last = []

    def grade(path):
        start = time.perf_counter()
        try:
            submission = read_image(path, expected_size=size)
            result = grading.compare(submission, ref, variants=variants, options=options, label=path)
        except grading.ImageError as e:
            result = ungraded_result(e, label=path)
        print(_watch_line(result, last[-1] if last else None, time.perf_counter() - start), flush=True)
        result.worth_fixing()  # (before the words: some depend on it)
        for line in result.explain():
            print(f"  - {line}", flush=True)
        if args.report:
            reports.write_html(result, args.report, title=f"gi-oracle grade --watch: {Path(path).name}",
                               reload_s=REPORT_RELOAD_S)
        if args.json:
            reports.write_json(result, args.json)
        if args.gradescope:
            reports.write_gradescope(result, args.gradescope)
        last[:] = [result]

    graded = watch_file(image, grade)
    print(f"gi-oracle grade --watch: stopped{'' if graded else ' before any grade'}", file=sys.stderr)
    return 0


def _watch_line(result, last, seconds):
    """'PASSED 100/100 (0.61 s)' and, after the first, what changed: 'gamma_encoded is gone; now too_noisy'."""
    line = f"{'PASSED' if result.passed else 'FAILED'} {result.score:.0f}/100 ({seconds:.2f} s)"
    if result.diagnoses:
        line += f": {', '.join(result.diagnoses)}"
    if last is None:
        return line
    gone = [d for d in last.diagnoses if d not in result.diagnoses]
    new = [d for d in result.diagnoses if d not in last.diagnoses]
    change = [f"{', '.join(gone)} {'is' if len(gone) == 1 else 'are'} gone"] if gone else []
    change += [f"now {', '.join(new)}"] if new else []
    if not change:
        change = ["the same verdict" if abs(result.score - last.score) < 0.5
                  else f"score {last.score:.0f} → {result.score:.0f}"]
    return f"{line} [{'; '.join(change)}]"


def ungraded_result(error, label=""):
    """The grade of a submission that cannot be graded (docs/grading_output.md §JSON: every submission gets a report):
    0 in every check, the reason in the first. An ImageSizeError is `wrong_resolution` with both
    sizes (in the check's words and the metrics); any other ImageError (missing, not an image,
    refused by the header checks) is `unreadable`."""
    from gi_oracle.benchmarks.grading import POINTS, Check, GradeResult
    from gi_oracle.images import ImageSizeError

    if isinstance(error, ImageSizeError):
        (w, h), (ew, eh) = error.size, error.expected
        diagnosis, metrics = "wrong_resolution", {"width": w, "height": h, "expected_width": ew, "expected_height": eh}
        words = f"The image is {w}×{h} pixels; the scene asks for {ew}×{eh}."
        words += " Width and height are swapped." if (w, h) == (eh, ew) else ""
        name, rest = "resolution", "Not run: the resolution is wrong."
    else:
        diagnosis, metrics = "unreadable", {}
        words = f"The file cannot be graded: {error}"
        name, rest = "resolution", "Not run: the image cannot be read."
    checks = [Check(n, False, 0.0, float(points), words if n == name else rest) for n, points in POINTS.items()]
    return GradeResult(False, 0.0, metrics, [diagnosis], checks, label=label)


# --- A class --------------------------------------------------------------------------------

def find_submissions(folder, exclude=(), protect=()):
    """([Submission], [Skipped]) of a class folder: see `classroom.students` (regular files of the
    student's own only; every entry not graded named with its reason)."""
    from .classroom import students

    try:
        found, skipped = students(folder, IMAGE_EXTENSIONS, exclude=exclude, protect=protect, kind="image file")
    except NotADirectoryError:
        raise UsageError(f"{folder}: no such folder") from None
    if not found:
        raise UsageError(f"{folder}: no student sub-folders or image files"
                         + (f" (skipped: {', '.join(s.name for s in skipped[:5])})" if skipped else ""))
    return found, skipped


def _protected(args):
    """The teacher's own files, which no student's file may be another name of."""
    files = [args.reference] if args.reference else []
    if args.scene:
        from gi_oracle.scenes.loader import SceneError, resolve_scene_path

        try:
            files.append(str(resolve_scene_path(args.scene)))
        except SceneError:
            pass  # named by the reference's own error
    return files


def _grade_class(args, options, grading, reports, cluster=None):
    import dataclasses
    import tempfile

    import numpy as np
    from gi_oracle.progress import progress

    folder = Path(args.class_folder)
    out = Path(args.out) if args.out else folder.resolve().parent / f"{folder.resolve().name}-grades"
    students, skipped = find_submissions(folder, exclude=[out], protect=_protected(args))
    ref, variants = _reference(args, grading)
    arrays = {"rgb": ref.rgb, "spp": np.int64(ref.spp or 0)}
    if ref.variance is not None:
        arrays["variance"] = ref.variance
    if variants is not None:  # rendered once here, not in every worker
        for name in grading.VARIANTS:
            img = variants(name)
            if img is not None:
                arrays[f"variant_{name}"] = img
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        ref_file = os.path.join(tmp, "reference.npz")
        np.savez(ref_file, **arrays)
        tasks = [(s.student, str(s.path) if s.path else None, s.problem, ref_file, ref.method, ref.label,
                  dataclasses.asdict(options), str(out), s.stem) for s in students]
        jobs = max(1, min(args.jobs or os.cpu_count() or 1, len(tasks)))
        bar = progress(total=len(tasks), desc="grading", unit="student")
        lost = 0
        if cluster is not None:  # a Dask cluster: one task per student, the same limits (gi_oracle.cli.cluster)
            from .cluster import grade_class

            rows, lost = grade_class(cluster, tasks, grade_one=grade_in_subprocess, not_graded_row=_not_graded_row,
                                     time_limit=args.time_limit, memory_limit=int(args.memory_limit * 2 ** 30),
                                     on_row=lambda row: bar.update())
        else:
            rows = grade_in_workers(tasks, jobs=jobs, time_limit=args.time_limit,
                                    memory_limit=int(args.memory_limit * 2 ** 30), on_row=lambda row: bar.update())
        bar.close()
    rows.sort(key=lambda r: r["student"])
    summary = Path(args.csv) if args.csv else out / "summary.csv"
    reports.write_csv(rows + [_skipped_row(s) for s in skipped], summary)
    from gi_oracle.benchmarks.class_page import write_class_page

    page = write_class_page(rows, {s.student: s.stem for s in students}, str(out), reports.reference_png(ref.rgb),
                            title=f"gi-oracle grade --class: {folder.name} against {ref.label}")
    passed = sum(bool(r["passed"]) for r in rows)
    for s in skipped:
        print(f"skipped {s.name}: {s.reason}")
    print(f"{passed} of {len(rows)} students passed; summary in {summary}, the class at a glance in {page}, "
          f"reports in {out}"
          + (f"; {len(skipped)} entries skipped (named in the summary)" if skipped else ""))
    if lost:
        from .cluster import GraderError

        raise GraderError(f"the cluster could not grade {lost} of {len(rows)} students (their rows say 'not graded', "
                          "with no score): not their failure; run the class again")
    return 0 if passed == len(rows) else 1


def _skipped_row(skipped):
    """A summary row for an entry that is no student's grade: no pass, no score, the reason."""
    from gi_oracle.benchmarks import reports

    return dict(reports.csv_row(skipped.name, "", None, f"skipped: {skipped.reason}"), passed="", score="")


# --- Workers that one submission cannot take down -------------------------------------------

# loaded in each worker before its student's time starts
GRADING_MODULES = ("gi_oracle.benchmarks.grading", "gi_oracle.benchmarks.reports")


def grade_in_workers(tasks, *, jobs, time_limit=TIME_LIMIT_S, memory_limit=0, worker=None, on_row=None,
                     kill_after=None):
    """Grade every task (see `grade_student`) in `jobs` worker processes (gi_oracle.pool.call); one
    CSV row each, in the tasks' order; on_row(row) as each ends.

    Each worker loads the grading modules, then runs under RLIMIT_AS = memory_limit bytes (0: none)
    and grades one student at a time, each under `time_limit` seconds: then the worker is killed with
    everything it started (a hang in C code, a blocked signal: nothing outlasts it) and a fresh one
    takes its place. A student whose worker dies (a crash, an abort, a kill) is graded once more in a
    fresh worker, and failed with the reason if it dies there too. `worker` replaces `grade_student`
    (a picklable function of one task: the tests plant crashes with it). `kill_after` is accepted
    from callers of the earlier two-stage supervisor (a timer, then a kill): the kill is now at
    `time_limit`."""
    from gi_oracle import pool

    rows = [None] * len(tasks)

    def ended(k, result):
        rows[k] = _row_of(tasks[k], result, time_limit, memory_limit)
        if on_row:
            on_row(rows[k])

    pool.call(worker or grade_student, tasks, jobs=jobs, timeout=time_limit, memory_limit=memory_limit,
              preload=GRADING_MODULES, env=_worker_environment(), on_result=ended)
    return rows


def grade_in_subprocess(task, *, time_limit=TIME_LIMIT_S, memory_limit=0, kill_after=None):
    """One student (a `grade_student` task) graded by grade_in_workers alone, the same row: the
    task of a Dask worker (gi_oracle.cli.cluster), whose child is started by `subprocess` (a nanny's
    worker is a daemon, which may start no multiprocessing child)."""
    return grade_in_workers([task], jobs=1, time_limit=time_limit, memory_limit=memory_limit)[0]


def _worker_environment():
    """A worker's environment: one BLAS thread (the workers are the parallelism, and each BLAS
    thread would reserve address space of its own), and no Dask settings (it needs no cluster)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}
    env.update({name: "1" for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")})
    return env


def _row_of(task, result, time_limit, memory_limit):
    """A student's row from their worker's gi_oracle.pool.Result."""
    student, path = task[0], task[1]
    if not result.failure:
        return result.value
    reasons = {"time": f"grading took longer than {time_limit:g} s: stopped",
               "memory": "grading ran out of the worker's memory limit",
               "died": _died(memory_limit),
               "lost": "the grading workers could not start",
               "error": f"internal error: {result.detail}"}
    return _failed_row(student, path, reasons[result.failure])


def _failed_row(student, path, reason):
    from gi_oracle.benchmarks import reports

    return reports.csv_row(student, path or "", None, reason)


def _not_graded_row(student, path, reason):
    """A row that is no verdict on the student (the grader could not finish): no pass, no score."""
    return dict(_failed_row(student, path, reason), passed="", score="")


def _died(memory_limit):
    """Why a student's grading worker died."""
    if memory_limit:
        return ("the grading worker died while grading this submission (a crash, an abort, or the "
                f"{memory_limit / 2 ** 30:g} GiB memory limit)")
    return "the grading worker died while grading this submission (a crash or an abort)"


def grade_student(task):
    """One student, in a worker process: grade, write STUDENT.json and STUDENT.html, return the CSV row."""
    import numpy as np

    from gi_oracle.benchmarks import grading, reports

    from .classroom import report_stem

    student, path, problem, ref_file, method, label, options, out = task[:8]
    stem = task[8] if len(task) > 8 else report_stem(student)
    if path is None:  # nothing of the student's own to grade: 0, with the reason, in a report too
        result = ungraded_result(grading.ImageError(problem), label=student)
        _write_reports(reports, result, out, stem, student)
        return reports.csv_row(student, "", result, problem)
    with np.load(ref_file, allow_pickle=False) as z:
        ref = grading.Reference(z["rgb"], z["variance"] if "variance" in z.files else None,
                                int(z["spp"]) or None, method, label)
        variants = {name: z[f"variant_{name}"] for name in grading.VARIANTS if f"variant_{name}" in z.files}
    try:
        submission = grading.read_image(path, expected_size=(ref.rgb.shape[1], ref.rgb.shape[0]))
    except grading.ImageError as e:  # graded 0 with its reason: the student gets a report too
        result = ungraded_result(e, label=student)
        _write_reports(reports, result, out, stem, student)
        return reports.csv_row(student, path, result, str(e))
    try:
        result = grading.compare(submission, ref, variants=variants or None,
                                 options=grading.GradeOptions(**options), label=student)
    except (grading.ImageError, grading.GradingError) as e:
        return reports.csv_row(student, path, None, str(e))
    except MemoryError:
        raise  # the supervisor words it
    except Exception as e:  # one broken submission must not stop the class
        return reports.csv_row(student, path, None, f"internal error: {type(e).__name__}: {e}")
    _write_reports(reports, result, out, stem, student)
    return reports.csv_row(student, path, result)


def _write_reports(reports, result, out, stem, student):
    from gi_oracle.benchmarks.class_page import THUMB_SUFFIX

    reports.write_json(result, os.path.join(out, f"{stem}.json"))
    reports.write_html(result, os.path.join(out, f"{stem}.html"), title=f"gi-oracle grade: {student}")
    if result.submission is not None:  # the class page's thumbnail, degraded as a report's reference is
        reports.write_bytes(os.path.join(out, stem + THUMB_SUFFIX), reports.reference_png(result.submission))
