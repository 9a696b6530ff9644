"""Where a command's time goes ($GI_ORACLE_TIMINGS, gi_oracle.timings): the stages a render reports."""

import json
import os
import subprocess
import sys
import time

import pytest

from gi_oracle import timings


def test_inner_work_is_a_stage_of_its_own_taken_off_the_stage_it_ran_in():
    marks = [("command line", 1.0), ("render", 3.0), ("write", 3.5)]
    inner = [("programs", 1.5, 2.0), ("programs", 2.2, 2.6)]
    found = timings.stages(start=0.0, marks=marks, inner=inner)
    assert [name for name, _ in found] == ["command line", "programs", "render", "write"]
    assert [seconds for _, seconds in found] == pytest.approx([1.0, 0.9, 1.1, 0.5])
    assert sum(seconds for _, seconds in found) == pytest.approx(3.5)  # the stages tile the command


def test_nothing_is_recorded_or_written_without_the_variable(tmp_path, monkeypatch):
    monkeypatch.delenv(timings.ENV, raising=False)
    monkeypatch.chdir(tmp_path)  # where a file of a default name would go
    timings.begin()
    timings.mark("command line")
    with timings.within("programs"):
        pass
    assert timings.stages() == []
    timings.write()
    assert list(tmp_path.iterdir()) == []


def test_a_file_that_cannot_be_written_is_said_and_the_command_stands(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(timings.ENV, str(tmp_path / "no-folder" / "t.json"))
    timings.begin()
    timings.mark("command line")
    timings.write()
    assert "cannot write" in capsys.readouterr().err
    timings.begin()


def test_a_render_command_reports_its_stages_in_order_within_its_wall_time(tmp_path):
    report = tmp_path / "t.json"
    env = dict(os.environ, GI_ORACLE_TIMINGS=str(report))
    command = [sys.executable, "-m", "gi_oracle", "render", "cornell_box", "--method", "whitted", "--width", "16",
               "--height", "16", "--no-progress", "-o", str(tmp_path / "out.exr")]
    t0 = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, timeout=600, env=env)
    wall = time.perf_counter() - t0
    assert done.returncode == 0, done.stderr
    found = json.loads(report.read_text())
    names = [name for name, _ in found["stages"]]
    assert names == ["command line", "JAX and the runtime", "modules", "scene", "programs", "render", "write"]
    seconds = dict(found["stages"])
    assert all(s >= 0 for s in seconds.values())
    assert seconds["programs"] > 0  # the whitted program was loaded or compiled
    assert sum(seconds.values()) == pytest.approx(found["total_s"], abs=1e-3)
    assert 0 < found["total_s"] < wall
