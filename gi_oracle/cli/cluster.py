"""A class graded on a Dask cluster: one task per student (`grade|check --class ... --scheduler tcp://HOST:PORT`).

Needs the `cluster` extra (`pip install -e ".[cluster]"`: `distributed` and the `dask` command) on
the client and on every worker, with the same gi-oracle. docs/clusters.md shows how to start a
scheduler and workers by hand and on SLURM (dask-jobqueue).

Each student is one task. The task gets the student's file and the reference as bytes (the
reference scattered once to every worker), writes them to a temporary folder of its worker and
grades them there by the same function, in the same supervised worker process, under the same
time and memory limits as a local run (grade.grade_in_workers with one student): a submission that
crashes, floods memory or hangs costs its own grade, never the Dask worker. The task returns the CSV
row and the student's report files; the client writes them as results arrive. A task whose worker
dies (a node lost, a worker killed) is run again on another worker by the scheduler (Dask's
`allowed-failures`, 3 by default), so the summary is the one a local run writes.

`check --class` sends each student's modules (the .py files of their folder, or the one file) the
same way; the worker rebuilds them in a folder of its own and checks them by check.py's own
per-student function, which runs `gi-oracle check` in a process of its own with the same sandbox
and limits; the row and the two reports come back to the client.

Workers must be allowed to start processes: start them with DASK_DISTRIBUTED__WORKER__DAEMON=False
(a nanny's worker is a daemon process otherwise, and a daemon may not have children).
"""

import hashlib
import os
import tempfile
from pathlib import Path

from .errors import UsageError

CONNECT_TIMEOUT_S = 30


class ClusterError(UsageError):
    """The scheduler cannot be reached or used (exit 2, one line)."""


def client_for(scheduler, timeout=None):
    """A dask.distributed Client of the scheduler at tcp://HOST:PORT (connecting for
    $GI_ORACLE_CLUSTER_TIMEOUT seconds at most, default 30)."""
    if timeout is None:
        timeout = float(os.environ.get("GI_ORACLE_CLUSTER_TIMEOUT") or CONNECT_TIMEOUT_S)
    try:
        from distributed import Client
    except ImportError:
        raise ClusterError("--scheduler needs dask.distributed: pip install 'gi-oracle[cluster]'") from None
    try:
        return Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError) as e:
        raise ClusterError(f"--scheduler {scheduler}: cannot connect ({type(e).__name__}: {e})") from None


def run_tasks(scheduler, function, items, on_result, *, shared=None, name="gi-oracle"):
    """function(item, shared) for every item as one Dask task each on the scheduler's workers;
    on_result(k, result, error) in the client as each task ends (error: None, or why the task
    could not run: it killed every worker it was given, or raised). `shared` goes to every worker
    once (scattered)."""
    from distributed import as_completed
    from distributed.client import FutureCancelledError

    with client_for(scheduler) as client:
        everywhere = client.scatter(shared, broadcast=True, hash=False) if shared is not None else None
        token = hashlib.sha1(os.urandom(8)).hexdigest()[:8]
        futures = {client.submit(function, item, everywhere, key=f"{name}-{token}-{k}", pure=False): k
                   for k, item in enumerate(items)}
        for future in as_completed(futures):
            k = futures[future]
            try:
                result, error = future.result(), None
            except FutureCancelledError:
                result, error = None, "the task was cancelled"
            except Exception as e:  # KilledWorker (it took down every worker it ran on), or a raise
                result, error = None, f"{type(e).__name__}: {e}"
            on_result(k, result, error)


def _grade_on_worker(item, shared):
    """On a Dask worker: one student's grade by the local run's supervisor (grade.grade_in_workers)."""
    reference, time_limit, memory_limit, grade_in_workers = shared
    student, name, data, problem, method, label, options, original, stem = item
    with tempfile.TemporaryDirectory(prefix="gi-oracle-task-") as tmp:
        tmp = Path(tmp)
        ref_file = tmp / "reference.npz"
        ref_file.write_bytes(reference)
        path = None
        if data is not None:
            (tmp / "submission").mkdir()
            path = tmp / "submission" / name
            path.write_bytes(data)
        out = tmp / "out"
        out.mkdir()
        task = (student, str(path) if path else None, problem, str(ref_file), method, label, options, str(out))
        task += (stem,) if stem is not None else ()
        row = grade_in_workers([task], jobs=1, time_limit=time_limit, memory_limit=memory_limit)[0]
        files = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    if path is not None:  # messages name the student's file as the client knows it, not this copy
        row = {k: v.replace(str(path), original) if isinstance(v, str) else v for k, v in row.items()}
        files = {k: v.replace(str(path).encode(), original.encode()) for k, v in files.items()}
    return row, files


def grade_class(scheduler, tasks, *, grade_in_workers, failed_row, time_limit, memory_limit, on_row=None):
    """The CSV rows of a class's tasks (grade.grade_student's tuples), graded on the scheduler's
    workers, each by `grade_in_workers` (the local run's, given by grade.py: this module does not
    import it) with one student; each student's reports are written to the task's folder by this
    process as they arrive; `failed_row(student, path, reason)` for a task the cluster could not run."""
    if not tasks:
        return []
    ref_file = tasks[0][3]
    reference = Path(ref_file).read_bytes()
    items = []
    for task in tasks:
        student, path, problem, _, method, label, options, out = task[:8]
        stem = task[8] if len(task) > 8 else None  # the report's unique stem (classroom.students)
        data = None
        if path is not None:
            try:
                data = _submission_bytes(path)
            except OSError as e:
                problem, path = f"cannot read the submission: {e.strerror or e}", None
        items.append((student, Path(path).name if path else None, data, problem, method, label, options,
                      str(path or ""), stem))
    rows = [None] * len(tasks)

    def arrived(k, result, error):
        student, path, out = tasks[k][0], tasks[k][1], tasks[k][7]
        if error is not None:
            rows[k] = failed_row(student, path, f"the cluster could not grade this submission ({error})")
        else:
            row, files = result
            for name, content in files.items():
                Path(out, name).write_bytes(content)
            row["file"] = str(path or "")
            rows[k] = row
        if on_row:
            on_row(rows[k])

    run_tasks(scheduler, _grade_on_worker, items, arrived, shared=(reference, time_limit, memory_limit, grade_in_workers),
              name="gi-oracle-grade")
    return rows


MAX_SUBMISSION_BYTES = 1 << 30  # larger than any image the header checks let through (16.8 Mpx float32 RGBA)


def _submission_bytes(path):
    """A submission's bytes, read only if it is a regular file of a sane size (the worker checks
    its header as a local run does)."""
    st = os.stat(path)
    import stat

    if not stat.S_ISREG(st.st_mode):
        raise OSError(0, "not a regular file")
    if st.st_size > MAX_SUBMISSION_BYTES:
        raise OSError(0, f"{st.st_size} bytes, more than any gradable image")
    with open(path, "rb") as f:
        return f.read()


def check_class(scheduler, submissions, check_student, out, *, failed_row):
    """The summary rows of `check --class` (one per classroom.Submission) from the scheduler's workers:
    `check_student(submission, report, staging)` (check.py's, its options bound) runs on a worker over
    a copy of the student's modules; the reports it writes there are written to `out` here as results
    arrive; `failed_row(student, reason)` for a task the cluster could not run."""
    items = []
    for s in submissions:
        files, problem = {}, s.problem
        if not problem:
            base = s.folder if s.folder is not None else s.path.parent
            try:
                files = {str(Path(f).relative_to(base)): _submission_bytes(f) for f in s.files}
            except (OSError, ValueError) as e:
                problem = f"cannot read the submission: {getattr(e, 'strerror', None) or e}"
        items.append((s.student, s.stem, s.folder is not None, files, problem))
    rows = [None] * len(items)

    def arrived(k, result, error):
        if error is not None:
            rows[k] = failed_row(items[k][0], f"the cluster could not check this submission ({error})")
            return
        row, reports = result
        for name, content in reports.items():
            Path(out, name).write_bytes(content)
        rows[k] = row

    if items:
        run_tasks(scheduler, _check_on_worker, items, arrived, shared=check_student, name="gi-oracle-check")
    return rows


def _check_on_worker(item, check_student):
    """On a Dask worker: one student's check, over their modules rebuilt in a temporary folder."""
    from .classroom import Submission

    student, stem, in_folder, files, problem = item
    with tempfile.TemporaryDirectory(prefix="gi-oracle-task-") as tmp:
        tmp = Path(tmp)
        folder = tmp / "submission"
        folder.mkdir()
        paths = []
        for name, data in files.items():
            path = (folder / name).resolve()
            if folder.resolve() not in path.parents:  # names come from the client's walk; never outside
                continue
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
            paths.append(path)
        out = tmp / "out"
        out.mkdir()
        submission = Submission(student, stem, paths[0] if paths else None, tuple(paths),
                                folder.resolve() if in_folder else None, problem)
        row = check_student(submission, str(out / stem), str(tmp / "staging" / stem))
        reports = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    return row, reports
