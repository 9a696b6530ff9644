"""`gi-oracle check --watch STUDENT.py`: one warm process checks the module each time it is written
and says which functions changed; Ctrl-C ends it with nothing left running (issue 35)."""

import os
import signal
import subprocess
import sys

from builders import next_line, output_lines

STUDENTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "students")


def test_each_write_is_checked_and_the_changed_functions_named(tmp_path):
    module = tmp_path / "student" / "raytracer.py"
    module.parent.mkdir()
    buggy = open(os.path.join(STUDENTS, "bug_reflect_sign.py")).read()
    correct = open(os.path.join(STUDENTS, "correct.py")).read()
    module.write_text(buggy)
    proc = subprocess.Popen([sys.executable, "-m", "gi_oracle", "check", str(module), "--functions", "reflect",
                             "--max-examples", "20", "--watch"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    lines, seen = output_lines(proc), []
    try:
        first = next_line(lines, seen, ("WATCH:",))
        module.write_text(correct)
        fixed = next_line(lines, seen, ("WATCH:",))
        module.write_text(buggy)
        broken = next_line(lines, seen, ("WATCH:",))
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(timeout=60)
    assert code == 0, seen[-20:]
    assert first.startswith("WATCH: 0 of 1 functions pass")
    assert fixed.startswith("WATCH: 1 of 1 functions pass") and "[reflect passes now]" in fixed
    assert broken.startswith("WATCH: 0 of 1 functions pass") and "[reflect fails now]" in broken
    assert subprocess.run(["pgrep", "-s", str(proc.pid)], capture_output=True).stdout == b""  # nothing left running
