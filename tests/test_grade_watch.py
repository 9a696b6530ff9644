"""`gi-oracle grade --watch IMAGE`: one warm process grades the image each time it is written, says
what changed since the last grade, keeps a report page that reloads itself, and Ctrl-C ends it with
nothing left running (issue 35)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from builders import next_line, output_lines
from gi_oracle.cli import main
from gi_oracle.images import read_image, write_image
from gi_oracle.scenes.loader import resolve_scene_path


def test_five_writes_give_five_verdicts_and_say_what_changed(tmp_path, monkeypatch):
    monkeypatch.setenv("GI_ORACLE_CACHE", str(tmp_path / "cache"))
    raw = json.loads(resolve_scene_path("shadows").read_text())
    raw["camera"].update(width=40, height=30)
    scene = tmp_path / "shadows.json"
    scene.write_text(json.dumps(raw))
    image, report = tmp_path / "render.exr", tmp_path / "report.html"
    assert main(["render", str(scene), "-o", str(image), "--no-progress"]) == 0
    good = read_image(image).rgb
    env = dict(os.environ, GI_ORACLE_CACHE=str(tmp_path / "cache"))
    proc = subprocess.Popen([sys.executable, "-m", "gi_oracle", "grade", "--watch", str(image), "--scene", str(scene),
                             "--report", str(report)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, start_new_session=True)
    lines, seen = output_lines(proc), []
    try:
        verdicts = [next_line(lines, seen, ("PASSED", "FAILED"))]  # the image already there
        for img in (good[::-1], good, good * 0.5, good):
            time.sleep(0.05)
            write_image(image, np.ascontiguousarray(img))
            verdicts.append(next_line(lines, seen, ("PASSED", "FAILED")))
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(timeout=60)
    assert code == 0, seen
    assert len(verdicts) == 5, seen
    assert verdicts[0].startswith("PASSED 100/100") and "vertical_flip" in verdicts[1]
    assert verdicts[2].startswith("PASSED") and "vertical_flip" in verdicts[2].split("[")[1] and "gone" in verdicts[2]
    assert "exposure_scale" in verdicts[3] and "exposure_scale is gone" in verdicts[4]
    assert any("score_if_fixed: fix exposure_scale and you get 100/100" in line for line in seen), seen
    assert '<meta http-equiv="refresh"' in report.read_text()
    assert subprocess.run(["pgrep", "-s", str(proc.pid)], capture_output=True).stdout == b""  # nothing left running


def test_the_verdict_comes_before_what_fixing_is_worth(tmp_path):
    """grade --watch grades with score_if_fixed put off, so the verdict is printed after one grade, not
    two; GradeResult.worth_fixing() then gives what the default grade gives."""
    from builders import mc, synthetic_image, synthetic_reference
    from gi_oracle.benchmarks.grading import GradeOptions, compare

    truth = synthetic_image()
    reference = synthetic_reference(truth)
    dim = np.asarray(mc(truth, 16, seed=3) * 0.5, np.float32)
    now = compare(dim, reference, options=GradeOptions(metrics=False))
    later = compare(dim, reference, options=GradeOptions(metrics=False, score_if_fixed=False))
    assert later.diagnoses == now.diagnoses == ["exposure_scale"] and later.score == now.score
    assert later.score_if_fixed is None and "score_if_fixed" not in later.to_json()
    assert later.worth_fixing() == now.score_if_fixed == 100 and later.to_json()["score_if_fixed"] == 100
    assert later.explain() == now.explain()
