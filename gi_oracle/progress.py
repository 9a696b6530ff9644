"""Progress of long work: a live bar on a terminal, at most one line per stage anywhere else.

On a terminal (stderr is a TTY) this is tqdm's bar, updated in place. Off a terminal (a log file,
CI, a pipe) carriage-return updates would pile up in the log, so the bar is replaced by one line
when the stage ends: "radiosity form factors: 1247 in 3.2 s". Every command and library function
that shows progress goes through `progress(...)`; `enabled=False` shows nothing at all.

    with progress(total=n, desc="render", unit="px") as bar:
        for chunk in chunks:
            ...
            bar.update(len(chunk))
"""

import sys
import time


def on_terminal(stream=None) -> bool:
    """Whether `stream` (default stderr) is an interactive terminal."""
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a closed or replaced stream
        return False


class _Quiet:
    """Shows nothing: the bar of `enabled=False`."""

    def __init__(self, total=None, desc=""):
        self.total, self.desc, self.n = total, desc, 0

    def update(self, n=1):
        self.n += n

    def set_postfix_str(self, text):
        pass

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class _Summary(_Quiet):
    """Off a terminal: one line when the stage closes (nothing for a stage that did no work)."""

    def __init__(self, total=None, desc="", unit="", stream=None):
        super().__init__(total, desc)
        self.unit, self.stream, self.start, self.closed = unit, stream, time.perf_counter(), False

    def close(self):
        if self.closed:
            return
        self.closed = True
        if self.n <= 0:
            return
        seconds = time.perf_counter() - self.start
        unit = f" {self.unit}" if self.unit else ""
        stream = sys.stderr if self.stream is None else self.stream
        print(f"{self.desc}: {self.n:g}{unit} in {seconds:.1f} s", file=stream, flush=True)


def progress(total=None, desc="", unit="it", *, enabled=True, unit_scale=False, leave=False, stream=None):
    """A progress bar with tqdm's `update`/`close`/`set_postfix_str` and context-manager protocol.

    enabled=False: nothing. On a terminal: tqdm. Elsewhere: a single summary line at the end."""
    if not enabled:
        return _Quiet(total, desc)
    if not on_terminal(stream):
        return _Summary(total, desc, unit, stream)
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, unit_scale=unit_scale, leave=leave, file=stream)
