"""Where one `gi-oracle` command's time goes, when $GI_ORACLE_TIMINGS names a file to write it to.

    GI_ORACLE_TIMINGS=t.json gi-oracle render cornell_box --method path -o out.exr

writes {"stages": [[name, seconds], ...], "total_s": ...} once the command is done: the stages in the
order they ran, from the import of `gi_oracle.timings` (the first of the oracle's modules that
`gi_oracle.cli` imports) to the last one's end. A render's are

- "command line": the arguments parsed (the subcommands' modules imported);
- "JAX and the runtime": the process set up (XLA's flags, the compilation cache), JAX imported;
- "modules": the oracle's modules the command needs;
- "scene": the scene read, checked and placed;
- "programs": compiled programs loaded from the program folder, or compiled (`gi_oracle.runtime.programs`);
  timed inside the render and taken off it;
- "render": the render itself;
- "write": the image written.

What the process spends before `gi_oracle.cli` is imported (the interpreter's start) and after the
file is written (the exit) is the caller's wall time less `total_s`: `gi-oracle bench render` reports
it as "interpreter start and exit" beside the stages of Mitsuba 3's own whole command. Without the
variable nothing is recorded and nothing written. A run of several processes (jax.distributed)
writes one report, process 0's.
"""

import contextlib
import os
import sys
import time

ENV = "GI_ORACLE_TIMINGS"

_clock = time.perf_counter
_start = _clock()
_marks = []  # (stage, its end)
_inner = []  # (name, start, end): work timed inside a stage, reported apart from it
_reporting = True  # False: another process of this command writes the report (not_reported)


def begin():
    """A command begins: its stages are its own (a second command in one process, `main(argv)`
    called again, starts the clock afresh; the first counts from this module's import)."""
    global _start, _reporting
    if _marks or _inner:
        _start = _clock()
    _marks.clear()
    _inner.clear()
    _reporting = True  # each command decides (not_reported) whether it reports


def not_reported():
    """This process's stages are not the command's, and it writes nothing: a distributed run's
    supervisor (its child runs the command) and its processes other than 0 (process 0 reports, as
    it writes the image). One file, written by the process that did the work."""
    global _reporting
    _reporting = False


def enabled(environ=os.environ) -> bool:
    return _reporting and bool(environ.get(ENV, "").strip())


def mark(stage):
    """The stage `stage` ends now (it began where the previous one ended)."""
    if enabled():
        _marks.append((stage, _clock()))


@contextlib.contextmanager
def within(name):
    """Time the work of the block as `name`, a stage of its own taken off the stage it runs in."""
    if not enabled():
        yield
        return
    started = _clock()
    try:
        yield
    finally:
        _inner.append((name, started, _clock()))


def stages(start=None, marks=None, inner=None):
    """[(name, seconds)]: each marked stage less the inner work timed in it, each inner name (summed
    over the stage) placed before the stage it ran in."""
    start = _start if start is None else start
    marks = _marks if marks is None else marks
    inner = _inner if inner is None else inner
    result, began = [], start
    for stage, end in marks:
        taken = {}
        for name, a, b in inner:
            if began <= a and b <= end:
                taken[name] = taken.get(name, 0.0) + (b - a)
        result.extend(taken.items())
        result.append((stage, (end - began) - sum(taken.values())))
        began = end
    merged = {}
    for name, seconds in result:  # a name met again (programs in two stages) is one entry, where it came first
        merged[name] = merged.get(name, 0.0) + seconds
    return list(merged.items())


def write(environ=os.environ):
    """Write the stages to $GI_ORACLE_TIMINGS (nothing when it is unset; a file that cannot be written
    is said on stderr, and the command's own result stands)."""
    if not enabled(environ):
        return
    import json  # only when asked for: every command imports this module at its start

    path = environ[ENV].strip()
    found = stages()
    report = {"stages": [[name, round(seconds, 4)] for name, seconds in found],
              "total_s": round(_marks[-1][1] - _start, 4) if _marks else 0.0}
    try:
        with open(path, "w") as f:
            json.dump(report, f)
    except OSError as e:
        print(f"gi-oracle: {ENV}: cannot write {path}: {e.strerror or e}", file=sys.stderr)
