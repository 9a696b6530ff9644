"""A class graded on a Dask cluster: one task per student (`grade|check --class ... --scheduler tls://HOST:PORT`),
and the cluster's own command (`gi-oracle cluster certs DIR`: its TLS certificates).

Needs the `cluster` extra (`pip install -e ".[cluster]"`: `distributed`, the `dask` command and
`cryptography`) on the client and on every worker, with the same gi-oracle. docs/clusters.md shows
how to start a scheduler and workers by hand and on SLURM (dask-jobqueue).

A closed cluster. A scheduler at tls://HOST:PORT talks only to holders of a certificate signed by
the class's own CA (mutual TLS, distributed.security.Security with require_encryption), made by
`gi-oracle cluster certs DIR` (the CA's key is never written) and given here by `--certs DIR`: the
key is the teacher's alone (0600, refused otherwise). A student's code, run on a worker by the
sandbox as a process of the worker's, gets none of it (no address or credential in its
environment or argv; the key unreadable to its uid), so it cannot run code on the workers or cancel
a classmate's task. A tcp:// scheduler is still accepted (docs/command_line.md §cluster), with a warning on stderr
that the class is not closed: anyone who reaches its port may use it.

Each student is one task. The task gets the student's file and the reference as bytes (the
reference scattered once to every worker), writes them to a temporary folder of its worker and
grades them there by the same function as a local run, in a child process of gi_oracle.pool
(grade.grade_in_subprocess; subprocess, not multiprocessing, which a nanny's daemon worker may not use), under
the same time and memory limits: a submission that crashes, floods memory or hangs costs its own
grade, never the Dask worker. The task returns the CSV row and the student's report files; the
client writes them as results arrive.

Only a student's own failure costs its grade. A task whose worker dies (a node lost, a worker
killed) is run again on another worker by the scheduler (Dask's `allowed-failures`, 3 by default),
one that raised is run again (`retries`), one cancelled from elsewhere is submitted again; a task
that still cannot finish is no verdict on the student: its row says "not graded" (no pass, no
score) and the command ends with exit 2 (GraderError), asking for the class to be run again.

`check --class` sends each student's modules (the .py files of their folder, or the one file) the
same way; the worker rebuilds them in a folder of its own and checks them by check.py's own
per-student function, which runs `gi-oracle check` in a process of its own with the same sandbox
(the client's GI_ORACLE_SANDBOX, where set) and limits; the row and the two reports come back.
"""

import hashlib
import os
import stat
import sys
import tempfile
from pathlib import Path
from typing import NamedTuple

from .errors import UsageError

CONNECT_TIMEOUT_S = 30
SCHEMES = ("tcp", "tls")
CA_FILE, CERT_FILE, KEY_FILE = "ca.pem", "cluster.pem", "cluster.key"
CERT_DAYS = 365
TASK_RETRIES = 2  # a task that raised (a worker's full disk, a grader's bug) is run this many times more
RESUBMITS = 2  # a task cancelled from elsewhere is submitted again this many times


class ClusterError(UsageError):
    """The scheduler cannot be reached or used (exit 2, one line)."""


class GraderError(ClusterError):
    """The cluster could not finish some students' tasks: not their failure; run the class again (exit 2)."""


class Cluster(NamedTuple):
    """A scheduler's address and the credentials to reach it (None for tcp://)."""

    address: str
    security: object = None


NOT_CLOSED = ("warning: --scheduler {address}: the class is not closed: a tcp:// scheduler authenticates no one, "
              "so anyone who reaches its port (a student's code too, where its sandbox lets it reach the network) "
              "can run code on the workers and cancel the class's tasks; use tls:// with certificates "
              "(gi-oracle cluster certs DIR, then --certs DIR; docs/clusters.md)")


def cluster_for(address, certs=None) -> Cluster:
    """The cluster of `--scheduler ADDRESS [--certs DIR]`, checked before any work starts: tls:// needs
    the certificates of `gi-oracle cluster certs`, with a key only its owner reads; tcp:// is
    accepted (client_for then warns, once connected, that the class is not closed)."""
    scheme = address.split("://", 1)[0] if "://" in address else ""
    if scheme not in SCHEMES or not address.split("://", 1)[1]:
        raise ClusterError(f"--scheduler must be tls://HOST:PORT (or tcp://HOST:PORT), not {address!r}")
    if scheme == "tcp":
        if certs is not None:
            raise ClusterError(f"--certs goes with a tls:// scheduler, not {address}")
        return Cluster(address)
    if certs is None:
        raise ClusterError(f"--scheduler {address}: give --certs DIR, the folder `gi-oracle cluster certs DIR` wrote")
    files = [os.path.join(certs, name) for name in (CA_FILE, CERT_FILE, KEY_FILE)]
    missing = [f for f in files if not os.path.isfile(f)]
    if missing:
        raise ClusterError(f"--certs {certs}: no {missing[0]} (make the folder with `gi-oracle cluster certs DIR`)")
    mode = stat.S_IMODE(os.stat(files[2]).st_mode)
    if mode & 0o077:
        raise ClusterError(f"--certs {certs}: {files[2]} may be read by others (mode {mode:o}): chmod 600 it, "
                           "and give every machine's copy the same mode")
    try:
        from distributed.security import Security
    except ImportError:
        raise ClusterError("--scheduler needs dask.distributed: pip install 'gi-oracle[cluster]'") from None
    return Cluster(address, Security(tls_ca_file=files[0], tls_client_cert=files[1], tls_client_key=files[2],
                                     require_encryption=True))


def client_for(cluster, timeout=None):
    """A dask.distributed Client of the cluster (a Cluster, or a tcp:// address), connecting for
    $GI_ORACLE_CLUSTER_TIMEOUT seconds at most, default 30; connected to a cluster without
    credentials, a warning on stderr that the class is not closed."""
    if isinstance(cluster, str):
        cluster = Cluster(cluster)
    if timeout is None:
        timeout = float(os.environ.get("GI_ORACLE_CLUSTER_TIMEOUT") or CONNECT_TIMEOUT_S)
    try:
        from distributed import Client
    except ImportError:
        raise ClusterError("--scheduler needs dask.distributed: pip install 'gi-oracle[cluster]'") from None
    import logging

    # its reconnection log ("Failed to reconnect to scheduler"): the run says what happened in one line
    logging.getLogger("distributed.client").setLevel(logging.CRITICAL)
    try:
        client = Client(cluster.address, timeout=timeout, security=cluster.security)
    except (OSError, TimeoutError) as e:
        raise ClusterError(f"--scheduler {cluster.address}: cannot connect ({type(e).__name__}: {e})") from None
    if cluster.security is None:
        print(NOT_CLOSED.format(address=cluster.address), file=sys.stderr, flush=True)
    return client


def run_tasks(cluster, function, items, on_result, *, shared=None, name="gi-oracle"):
    """function(item, shared) for every item as one Dask task each on the cluster's workers;
    on_result(k, result, None) in the client as each task ends, and on_result(k, None, why) for a
    task the cluster could not finish (its workers died, it raised on every try, it was cancelled
    more often than it was submitted again, or the scheduler went away): never the student's
    failure. `shared` goes to every worker once (scattered). Returns the number of such tasks."""
    from distributed import as_completed
    from distributed.client import CancelledError

    with client_for(cluster) as client:
        everywhere = client.scatter(shared, broadcast=True, hash=False) if shared is not None else None
        token = hashlib.sha1(os.urandom(8)).hexdigest()[:8]
        tries = [0] * len(items)

        def submit(k):
            return client.submit(function, items[k], everywhere, key=f"{name}-{token}-{k}-{tries[k]}", pure=False,
                                 retries=TASK_RETRIES)

        futures = {submit(k): k for k in range(len(items))}
        lost = 0
        running = as_completed(futures)
        for future in running:
            k = futures.pop(future)
            try:
                result, error = future.result(), None
            except CancelledError:  # by another client (a shutdown, a cancel), or the scheduler is gone
                if tries[k] < RESUBMITS and client.status == "running":
                    if everywhere is not None and everywhere.status != "finished":  # the shared data cancelled too
                        everywhere = client.scatter(shared, broadcast=True, hash=False)
                    tries[k] += 1
                    again = submit(k)
                    futures[again] = k
                    running.add(again)
                    continue
                result, error = None, "the task was cancelled from outside this run"
            except Exception as e:  # KilledWorker (it took down every worker it ran on), or a raise on every try
                result, error = None, f"{type(e).__name__}: {e}"
            lost += error is not None
            on_result(k, result, error)
    return lost


def not_graded(what, error):
    """The words of a row the cluster could not finish: no verdict on the student."""
    return (f"not graded: the cluster could not {what} this submission ({error}); not the student's failure: "
            "run the class again")


def _grade_on_worker(item, shared):
    """On a Dask worker: one student's grade by the local run's own supervision of one student, in a
    child process of gi_oracle.pool (grade.grade_in_subprocess: a nanny's worker is a daemon)."""
    reference, time_limit, memory_limit, grade_one = shared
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
        row = grade_one(task, time_limit=time_limit, memory_limit=memory_limit)
        files = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    if path is not None:  # messages name the student's file as the client knows it, not this copy
        row = {k: v.replace(str(path), original) if isinstance(v, str) else v for k, v in row.items()}
        files = {k: v.replace(str(path).encode(), original.encode()) for k, v in files.items()}
    return row, files


def grade_class(cluster, tasks, *, grade_one, not_graded_row, time_limit, memory_limit, on_row=None):
    """(the CSV rows of a class's tasks (grade.grade_student's tuples), how many the cluster could not
    grade), graded on the cluster's workers, each by `grade_one(task, time_limit=, memory_limit=)`
    (the local run's, given by grade.py: this module does not import it); each student's reports are
    written to the task's folder by this process as they arrive; `not_graded_row(student, path,
    reason)` for a task the cluster could not finish."""
    if not tasks:
        return [], 0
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
            rows[k] = not_graded_row(student, path, not_graded("grade", error))
        else:
            row, files = result
            for name, content in files.items():
                Path(out, name).write_bytes(content)
            row["file"] = str(path or "")
            rows[k] = row
        if on_row:
            on_row(rows[k])

    lost = run_tasks(cluster, _grade_on_worker, items, arrived, shared=(reference, time_limit, memory_limit, grade_one),
                     name="gi-oracle-grade")
    return rows, lost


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


def check_class(cluster, submissions, check_student, out, *, not_graded_row):
    """(the summary rows of `check --class`, one per classroom.Submission, from the cluster's workers,
    how many the cluster could not check): `check_student(submission, report, staging, sandbox=)`
    (check.py's, its options bound) runs on a worker over a copy of the student's modules, in the
    sandbox mode this process was given (GI_ORACLE_SANDBOX, else the worker's own); the reports it
    writes there are written to `out` here as results arrive; `not_graded_row(student, reason)` for a
    task the cluster could not finish."""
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
            rows[k] = not_graded_row(items[k][0], not_graded("check", error))
            return
        row, reports = result
        for name, content in reports.items():
            Path(out, name).write_bytes(content)
        rows[k] = row

    lost = 0
    if items:
        sandbox = os.environ.get("GI_ORACLE_SANDBOX", "").strip() or None
        lost = run_tasks(cluster, _check_on_worker, items, arrived, shared=(check_student, sandbox),
                         name="gi-oracle-check")
    return rows, lost


def _check_on_worker(item, shared):
    """On a Dask worker: one student's check, over their modules rebuilt in a temporary folder."""
    from .classroom import Submission

    check_student, sandbox = shared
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
        row = check_student(submission, str(out / stem), str(tmp / "staging" / stem), sandbox=sandbox)
        reports = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    return row, reports


# --- `gi-oracle cluster certs DIR`: the class's own CA and one certificate for every machine ---------

def add_arguments(parser):
    sub = parser.add_subparsers(dest="what", metavar="WHAT", required=True)
    certs = sub.add_parser("certs", help="write the TLS certificates of a closed cluster to DIR (docs/clusters.md)",
                           description="Write DIR/ca.pem, DIR/cluster.pem and DIR/cluster.key (0600): a CA of the "
                                       "class's own (its key is never written) and one certificate for the "
                                       "scheduler, the workers and gi-oracle's client.")
    certs.add_argument("folder", metavar="DIR", help="a new or empty folder (made 0700)")
    certs.add_argument("--days", type=int, default=CERT_DAYS, help="validity in days (default %(default)s)")


def run(args):
    if args.days < 1:
        raise UsageError(f"--days must be at least 1, not {args.days}")
    files = write_certificates(args.folder, days=args.days)
    print(f"wrote {', '.join(str(f) for f in files)}; start the scheduler and workers with them "
          f"(docs/clusters.md) and give --certs {args.folder} to grade|check --class --scheduler tls://HOST:PORT")
    return 0


def write_certificates(folder, *, days=CERT_DAYS):
    """A CA made here (its key dropped once it has signed) and one key and certificate signed by it,
    for mutual TLS between the scheduler, the workers and the client (distributed checks the chain,
    not the host name). The key is written 0600 by its creator, in a folder made 0700."""
    import datetime

    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise ClusterError("gi-oracle cluster certs needs cryptography: pip install 'gi-oracle[cluster]'") from None
    folder = Path(folder)
    paths = [folder / name for name in (CA_FILE, CERT_FILE, KEY_FILE)]
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise UsageError(f"{folder}: give a new or empty folder (certificates already there are not replaced)")
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    now = datetime.datetime.now(datetime.timezone.utc)
    ca_key, key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())

    def name(text):
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, text)])

    def certificate(subject, public_key, *, ca):
        builder = (x509.CertificateBuilder().subject_name(name(subject)).issuer_name(name("gi-oracle class CA"))
                   .public_key(public_key).serial_number(x509.random_serial_number())
                   .not_valid_before(now - datetime.timedelta(minutes=5))
                   .not_valid_after(now + datetime.timedelta(days=days))
                   .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
                   .add_extension(x509.SubjectKeyIdentifier.from_public_key(public_key), critical=False)
                   .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                                  critical=False))
        if ca:
            builder = builder.add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False, False),
                                            critical=True)
        else:
            builder = builder.add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                                   ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
        return builder.sign(ca_key, hashes.SHA256()).public_bytes(serialization.Encoding.PEM)

    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    contents = (certificate("gi-oracle class CA", ca_key.public_key(), ca=True),
                certificate("gi-oracle cluster", key.public_key(), ca=False), pem)
    for path, data, mode in zip(paths, contents, (0o644, 0o644, 0o600)):
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(path, mode)  # whatever the umask
    return paths
