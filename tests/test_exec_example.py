"""The C program of docs/student_functions.md §Protocol, compiled from the page itself, passes
`check --exec` for reflect and is found to offer nothing else (issue 33, item 7)."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from gi_oracle.cli import main

DOCS = Path(__file__).resolve().parents[1] / "docs" / "student_functions.md"


def test_the_documented_c_program_passes_check_exec(tmp_path, monkeypatch, capsys):
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        pytest.skip("no C compiler on this machine")
    source = re.search(r"```c\n(.*?)```", DOCS.read_text(encoding="utf-8"), flags=re.S).group(1)
    (tmp_path / "reflect.c").write_text(source)
    subprocess.run([compiler, "-O2", "-o", str(tmp_path / "reflect"), str(tmp_path / "reflect.c")], check=True)
    monkeypatch.chdir(tmp_path)
    assert main(["check", "--exec", "./reflect", "--functions", "reflect"]) == 0
    assert "PASS: 1 of 1 functions pass" in capsys.readouterr().out
    assert main(["check", "--exec", "./reflect"]) == 1  # the other five are absent: probed, not offered
    out = capsys.readouterr().out
    assert "reflect                PASS" in out and "not offered: the probe call answered 'unknown function" in out
