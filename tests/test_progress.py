"""gi_oracle.progress: a live bar on a terminal, one line per stage off it (a log holds no "\\r")."""

import io
import os
import subprocess
import sys

from gi_oracle.progress import on_terminal, progress


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_off_a_terminal_one_line_per_stage():
    log = io.StringIO()
    with progress(total=1000, desc="render", unit="px", stream=log) as bar:
        for _ in range(100):
            bar.update(10)
    text = log.getvalue()
    assert "\r" not in text
    assert text.count("\n") == 1
    assert text.startswith("render: 1000 px in ")


def test_a_stage_that_did_nothing_says_nothing():
    log = io.StringIO()
    progress(total=10, desc="idle", stream=log).close()
    assert log.getvalue() == ""


def test_disabled_shows_nothing_anywhere():
    for stream in (io.StringIO(), _Terminal()):
        bar = progress(total=10, desc="quiet", stream=stream, enabled=False)
        bar.update(10)
        bar.close()
        assert stream.getvalue() == ""


def test_on_a_terminal_a_live_bar():
    tty = _Terminal()
    assert on_terminal(tty) and not on_terminal(io.StringIO())
    with progress(total=4, desc="bar", stream=tty) as bar:
        for _ in range(4):
            bar.update(1)
    assert "\r" in tty.getvalue()  # tqdm redraws in place
    assert "bar:" in tty.getvalue() and "/4" in tty.getvalue()


def test_render_log_holds_no_carriage_return(tmp_path):
    # enough pixels for several tiles, so that a bar would be shown on a terminal
    out = tmp_path / "img.pfm"
    env = dict(os.environ, GI_ORACLE_CACHE=str(tmp_path / "cache"))
    run = subprocess.run([sys.executable, "-m", "gi_oracle", "render", "shadows", "-o", str(out),
                          "--width", "160", "--height", "120"],
                         capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr
    assert out.stat().st_size > 160 * 120 * 12
    assert "\r" not in run.stderr and "\r" not in run.stdout
    assert len(run.stderr.splitlines()) <= 3, run.stderr
