"""Watching one file: `grade --watch` and `check --watch` call `on_write(path)` each time the file
is written, once its size and time have held still for SETTLE_S (a renderer or an editor still
writing it); the file there at the start counts as written. Ctrl-C sets a flag: the call under way
finishes (its reports written whole), then the watch ends. Nothing runs after it returns."""

import os
import signal
import time

POLL_S = 0.1  # how often the file's size and time are read
SETTLE_S = 0.3  # ... and how long they must stay put before the file is taken


def _stamp(path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size, st.st_ino


def watch_file(path, on_write):
    """Call on_write(path) after each write of `path` until Ctrl-C; returns how many calls were made."""
    seen, changed_at = _stamp(path), time.monotonic()
    pending, calls = seen is not None, 0  # a file already there is taken at once
    stop = []
    before = signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    try:
        while not stop:
            now = _stamp(path)
            if now != seen:
                seen, changed_at, pending = now, time.monotonic(), now is not None
            if pending and time.monotonic() - changed_at >= SETTLE_S:
                pending = False
                on_write(path)
                calls += 1
            time.sleep(POLL_S)
    finally:
        signal.signal(signal.SIGINT, before)
    return calls
