"""gi-oracle grade: score a student's image against the oracle and say what is wrong (contract §5, §7).

  gi-oracle grade --image SUBMISSION (--scene SCENE [--method M] | --reference REF.exr)
                  [--json R.json] [--gradescope results.json] [--report report.html]
  gi-oracle grade --class FOLDER (--scene SCENE [--method M] | --reference REF.exr) [--out DIR] [--jobs N]

Exit 0 when the grade passes, 1 when it fails (for a class: when any student fails), 2 when the
input is unusable. A class folder holds one sub-folder or one image file per student; the grades
go to DIR (default FOLDER-grades next to FOLDER): summary.csv and STUDENT.json / STUDENT.html.
"""

import os
from pathlib import Path

from .errors import UsageError

IMAGE_EXTENSIONS = (".exr", ".pfm", ".hdr", ".pic", ".png", ".ppm", ".pgm", ".pnm", ".tif", ".tiff", ".bmp",
                    ".tga", ".jpg", ".jpeg")


def add_arguments(parser):
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--image", metavar="SUBMISSION", help="the student's image (EXR, PFM, PNG, PPM, HDR)")
    what.add_argument("--class", dest="class_folder", metavar="FOLDER",
                      help="grade every student in FOLDER (one sub-folder or image file each)")
    against = parser.add_mutually_exclusive_group(required=True)
    against.add_argument("--scene", help="scene file or bundled scene name: the oracle renders the reference")
    against.add_argument("--reference", metavar="REF.exr", help="a reference image instead of a scene")
    parser.add_argument("--method", default="whitted", choices=("whitted", "distribution", "path", "radiosity"),
                        help="rendering method of the reference (default whitted)")
    parser.add_argument("--spp", type=int, default=None,
                        help="samples per pixel of the oracle's reference (default 256 for Monte Carlo methods); "
                             "with --reference: the reference's spp if its file does not say")
    parser.add_argument("--seed", type=int, default=0, help="seed of the reference render (default 0)")
    parser.add_argument("--min-spp", type=float, default=2.0,  # = GradeOptions.min_spp
                        help="least equivalent samples per pixel before an image is too noisy (default %(default)g)")
    parser.add_argument("--json", metavar="R.json", help="write the grade as JSON (contract §7)")
    parser.add_argument("--gradescope", metavar="results.json", help="write Gradescope's results.json")
    parser.add_argument("--report", metavar="report.html", help="write a self-contained HTML report")
    parser.add_argument("--out", metavar="DIR", help="with --class: where the reports go (default FOLDER-grades)")
    parser.add_argument("--csv", metavar="summary.csv", help="with --class: the summary (default DIR/summary.csv)")
    parser.add_argument("--jobs", type=int, default=None, help="with --class: parallel processes (default: cores)")
    parser.add_argument("--cache", metavar="DIR", help="reference cache (default $GI_ORACLE_CACHE or ~/.cache/gi-oracle)")
    parser.add_argument("--no-metrics", action="store_true", help="skip SSIM, FLIP and ΔE2000 (faster)")


def run(args):
    from gi_oracle.benchmarks import grading, reports

    options = grading.GradeOptions(min_spp=args.min_spp, metrics=not args.no_metrics)
    if args.spp is not None and args.spp < 1:
        raise UsageError("--spp must be at least 1")
    if args.class_folder is None:
        for flag in ("out", "csv", "jobs"):
            if getattr(args, flag) is not None:
                raise UsageError(f"--{flag} goes with --class")
        return _grade_single(args, options, grading, reports)
    if args.json or args.gradescope or args.report:
        raise UsageError("with --class, the reports go to --out DIR (one per student); "
                         "--json/--gradescope/--report are for one --image")
    return _grade_class(args, options, grading, reports)


def _reference(args, grading):
    if args.reference:
        return grading.reference_from_file(args.reference, args.spp), None
    ref = grading.reference_provider(args.scene, args.method, None, spp=args.spp, seed=args.seed, cache=args.cache,
                                     progress=True)
    variants = grading.scene_variants(args.scene, args.method, spp=args.spp, seed=args.seed, cache=args.cache)
    return ref, variants


def _grade_single(args, options, grading, reports):
    from gi_oracle.images import read_image

    submission = read_image(args.image)  # unreadable → ImageError (exit 2), before any rendering
    ref, variants = _reference(args, grading)
    result = grading.compare(submission, ref, variants=variants, options=options, label=args.image)
    title = f"gi-oracle grade: {Path(args.image).name} against {ref.label}"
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


# --- A class --------------------------------------------------------------------------------

def find_submissions(folder, exclude=()):
    """[(student, image path or None, problem)]: each sub-folder (its image) or image file in `folder`."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UsageError(f"{folder}: no such folder")
    out = []
    excluded = {Path(e).resolve() for e in exclude}
    for entry in sorted(folder.iterdir(), key=lambda p: p.name):
        if entry.name.startswith(".") or entry.resolve() in excluded:
            continue
        if entry.is_dir():
            images = sorted((p for p in entry.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS
                             and not p.name.startswith(".")),
                            key=lambda p: (IMAGE_EXTENSIONS.index(p.suffix.lower()), len(p.parts), p.name))
            if images:
                out.append((entry.name, images[0], ""))
            else:
                out.append((entry.name, None, "no image file in the folder"))
        elif entry.is_file() and entry.suffix.lower() in IMAGE_EXTENSIONS:
            out.append((entry.stem, entry, ""))
    if not out:
        raise UsageError(f"{folder}: no student sub-folders or image files")
    return out


def _grade_class(args, options, grading, reports):
    import concurrent.futures as cf
    import dataclasses
    import multiprocessing
    import tempfile

    import numpy as np
    from gi_oracle.progress import progress

    folder = Path(args.class_folder)
    out = Path(args.out) if args.out else folder.resolve().parent / f"{folder.resolve().name}-grades"
    students = find_submissions(folder, exclude=[out])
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
        tasks = [(student, str(path) if path else None, problem, ref_file, ref.method, ref.label,
                  dataclasses.asdict(options), str(out)) for student, path, problem in students]
        jobs = max(1, min(args.jobs or os.cpu_count() or 1, len(tasks)))
        rows = []
        bar = progress(total=len(tasks), desc="grading", unit="student")
        if jobs == 1:
            for task in tasks:
                rows.append(grade_student(task))
                bar.update()
        else:
            ctx = multiprocessing.get_context("spawn")  # no fork of a process that may hold JAX
            with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
                for future in cf.as_completed([pool.submit(grade_student, t) for t in tasks]):
                    rows.append(future.result())
                    bar.update()
        bar.close()
    rows.sort(key=lambda r: r["student"])
    summary = Path(args.csv) if args.csv else out / "summary.csv"
    reports.write_csv(rows, summary)
    passed = sum(bool(r["passed"]) for r in rows)
    print(f"{passed} of {len(rows)} students passed; summary in {summary}, reports in {out}")
    return 0 if passed == len(rows) else 1


def grade_student(task):
    """One student, in a worker process: grade, write STUDENT.json and STUDENT.html, return the CSV row."""
    import numpy as np

    from gi_oracle.benchmarks import grading, reports

    student, path, problem, ref_file, method, label, options, out = task
    if path is None:
        return reports.csv_row(student, "", None, problem)
    with np.load(ref_file, allow_pickle=False) as z:
        ref = grading.Reference(z["rgb"], z["variance"] if "variance" in z.files else None,
                                int(z["spp"]) or None, method, label)
        variants = {name: z[f"variant_{name}"] for name in grading.VARIANTS if f"variant_{name}" in z.files}
    try:
        result = grading.compare(grading.read_image(path), ref, variants=variants or None,
                                 options=grading.GradeOptions(**options), label=student)
    except (grading.ImageError, grading.GradingError) as e:
        return reports.csv_row(student, path, None, str(e))
    except Exception as e:  # one broken submission must not stop the class
        return reports.csv_row(student, path, None, f"internal error: {type(e).__name__}: {e}")
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in student)
    reports.write_json(result, os.path.join(out, f"{safe}.json"))
    reports.write_html(result, os.path.join(out, f"{safe}.html"), title=f"gi-oracle grade: {student}")
    return reports.csv_row(student, path, result)
