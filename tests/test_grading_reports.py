"""benchmarks.reports and `gi-oracle grade`: Gradescope's fields, the HTML page, the command's exit
codes, JSON and class mode."""

import argparse
import base64
import csv
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest

from gi_oracle.cli import errors, grade as cmd_grade
from gi_oracle.benchmarks import reports
from gi_oracle.benchmarks.grading import GradeOptions, Reference, compare
from gi_oracle.images import write_image
from builders import REF_SPP, mc, per_sample_variance, planted_grader, synthetic_image


@pytest.fixture(scope="module")
def truth():
    return synthetic_image()


@pytest.fixture(scope="module")
def reference(truth):
    return Reference(mc(truth, REF_SPP, seed=1), (per_sample_variance(truth) / REF_SPP).astype(np.float32), REF_SPP)


@pytest.fixture(scope="module")
def failed(truth, reference):
    return compare(mc(truth, 16, seed=2)[::-1], reference)


@pytest.fixture(scope="module")
def passed(truth, reference):
    return compare(mc(truth, 16, seed=3), reference)


# --- Gradescope -----------------------------------------------------------------------------

GRADESCOPE_TOP = {"score": (int, float), "max_score": (int, float), "output": str, "visibility": str, "tests": list}
GRADESCOPE_TEST = {"name": str, "score": (int, float), "max_score": (int, float), "status": str, "output": str,
                   "visibility": str}
VISIBILITY = {"visible", "hidden", "after_due_date", "after_published"}


def validate_gradescope(doc):
    """Gradescope's results.json field list: required fields with their types and allowed values."""
    for key, types in GRADESCOPE_TOP.items():
        assert key in doc and isinstance(doc[key], types), key
    assert doc["visibility"] in VISIBILITY
    assert 0 <= doc["score"] <= doc["max_score"]
    for test in doc["tests"]:
        for key, types in GRADESCOPE_TEST.items():
            assert key in test and isinstance(test[key], types), (key, test)
        assert test["status"] in ("passed", "failed")
        assert test["visibility"] in VISIBILITY
        assert 0 <= test["score"] <= test["max_score"]
    assert sum(t["score"] for t in doc["tests"]) == pytest.approx(doc["score"], abs=0.05)


@pytest.mark.parametrize("which", ["failed", "passed"])
def test_gradescope_results_validate(tmp_path, request, which):
    result = request.getfixturevalue(which)
    reports.write_gradescope(result, tmp_path / "results.json")
    doc = json.loads((tmp_path / "results.json").read_text())
    validate_gradescope(doc)
    assert (doc["score"] == 100) == (which == "passed")
    assert all(t["status"] == "passed" for t in doc["tests"]) == (which == "passed")


def test_failed_result_explains_itself(failed):
    assert not failed.passed and "vertical_flip" in failed.diagnoses
    assert "upside down" in reports.summary_text(failed)


# --- HTML -----------------------------------------------------------------------------------

def test_html_report_is_self_contained_with_three_images(tmp_path, failed):
    from PIL import Image as PILImage

    reports.write_html(failed, tmp_path / "r.html", title="student <x>")
    page = (tmp_path / "r.html").read_text()
    assert "student &lt;x&gt;" in page and "FAILED" in page and "upside down" in page
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(images) == 3  # submission, reference, error heat map
    h, w = failed.reference.shape[:2]
    sizes = [PILImage.open(io.BytesIO(base64.b64decode(data))).size for data in images]
    # the submission as it is; the reference and the error map reduced (nothing in them grades well)
    assert sizes == [(w, h)] + [(-(-w // reports.REFERENCE_REDUCTION), -(-h // reports.REFERENCE_REDUCTION))] * 2
    for check in failed.checks:
        assert check.name in page
    assert "http" not in page.replace("http-equiv", "")  # nothing fetched from elsewhere


def _images_in(page):
    """Every image a page carries inline (data: URIs of any type), decoded by Pillow."""
    from PIL import Image as PILImage

    found = re.findall(r"data:image/[A-Za-z0-9.+-]+;base64,([A-Za-z0-9+/=\s]+)", page)
    assert found
    return [PILImage.open(io.BytesIO(base64.b64decode(data))).convert("RGB") for data in found]


def _handed_in(image, size):
    """What a student makes of an image pulled out of the report: upsampled to the scene's size
    (nearest, bilinear, bicubic), as the 8-bit PNG it is and decoded to linear radiance."""
    from PIL import Image as PILImage

    from gi_oracle.images import Image, srgb_decode

    for resample in (PILImage.NEAREST, PILImage.BILINEAR, PILImage.BICUBIC):
        code = np.asarray(image.resize(size, resample), np.float64) / 255
        linear = srgb_decode(code).astype(np.float32)
        yield resample, linear
        yield resample, Image(rgb=linear, variance=None, encoding="srgb", bits=8, format="png", has_alpha=False,
                              channels=("R", "G", "B"), dtype="uint8")


def _report_images_fail(reference, garbage, tmp_path):
    report = compare(garbage, reference, options=GradeOptions(metrics=False))
    reports.write_html(report, tmp_path / "r.html")
    h, w = reference.rgb.shape[:2]
    for k, image in enumerate(_images_in((tmp_path / "r.html").read_text())):
        for resample, candidate in _handed_in(image, (w, h)):
            result = compare(candidate, reference, options=GradeOptions(metrics=False))
            assert not result.passed and result.score < 90, (k, resample, result.score, result.diagnoses)


def test_nothing_in_a_report_grades_well_synthetic(truth, reference, tmp_path):
    """Issue 18: the report carried the reference at full resolution; handed in, it scored 100."""
    noise = np.random.default_rng(50).random(truth.shape).astype(np.float32)
    _report_images_fail(reference, noise, tmp_path / "path")  # Monte Carlo reference
    _report_images_fail(Reference(truth, None, 1, "whitted"), noise, tmp_path / "whitted")  # deterministic


@pytest.mark.slow
def test_nothing_in_a_report_grades_well_oracle(tmp_path):
    """The oracle's own references: Whitted's 1980 scene (shipped) and the path-traced Cornell box."""
    from gi_oracle.benchmarks.grading import reference_from_file, reference_provider
    from gi_oracle.scenes import load_scene, scene_from_dict

    whitted = reference_from_file(Path(__file__).parent / "references" / "whitted_1980.exr")
    rng = np.random.default_rng(51)
    _report_images_fail(whitted, rng.random(whitted.rgb.shape).astype(np.float32), tmp_path / "whitted")
    raw = load_scene("cornell_box").raw
    raw["camera"].update(width=48, height=48)
    (tmp_path / "box").mkdir()
    scene = tmp_path / "box" / "cornell_48.json"
    scene.write_text(json.dumps(raw))
    box = reference_provider(str(scene), "path", spp=64, cache=tmp_path / "cache")
    _report_images_fail(box, rng.random(box.rgb.shape).astype(np.float32), tmp_path / "box")


def test_a_tick_only_with_full_points(passed):
    """Issue 19: a ✓ stood beside a check that earned 0.53 of 15 points."""
    import dataclasses

    from gi_oracle.benchmarks.grading import Check

    checks = [dataclasses.replace(c) for c in passed.checks]
    checks[-1] = Check("noise", True, 0.53, 15, "partial")
    checks[-2] = Check("no_systematic_defect", False, 0, 15, "none")
    page = reports.html_report(dataclasses.replace(passed, checks=checks))
    rows = {name: row for row, name in re.findall(r"(<tr class='[a-z]+'><td>[^<]*</td><td>([a-z_]+)</td>.*?</tr>)", page)}
    assert "✓" in rows["unbiased"] and "✓" not in rows["noise"] and "◐" in rows["noise"]
    assert "0.53 / 15 (partial)" in rows["noise"] and "✗" in rows["no_systematic_defect"]


def test_heat_map_runs_from_dark_to_bright():
    m = reports.heat_map(np.array([[0.0, 0.5, 1.0]]))
    assert m.dtype == np.uint8 and m.shape == (1, 3, 3)
    assert m[0, 0].sum() < m[0, 1].sum() < m[0, 2].sum()


# --- The command ----------------------------------------------------------------------------

def grade_cli(*argv):
    """`gi-oracle grade ARGV` with the exit codes of docs/command_line.md §Exit codes."""
    parser = argparse.ArgumentParser()
    cmd_grade.add_arguments(parser)
    try:
        return cmd_grade.run(parser.parse_args([str(a) for a in argv]))
    except Exception as e:
        code = errors.exit_code(e)
        if code is None:
            raise
        return code


@pytest.fixture(scope="module")
def files(tmp_path_factory, truth, reference):
    d = tmp_path_factory.mktemp("grade")
    write_image(d / "ref.exr", reference.rgb, variance=reference.variance, metadata={"spp": REF_SPP})
    write_image(d / "good.exr", mc(truth, 16, seed=4))
    write_image(d / "good.png", mc(truth, 16, seed=5))
    write_image(d / "flipped.pfm", mc(truth, 16, seed=6)[:, ::-1])
    (d / "broken.exr").write_bytes(b"\x76\x2f\x31\x01 broken")
    return d


def test_cli_pass_writes_every_report(files, tmp_path, capsys):
    code = grade_cli("--image", files / "good.exr", "--reference", files / "ref.exr", "--json", tmp_path / "r.json",
                     "--gradescope", tmp_path / "g.json", "--report", tmp_path / "r.html", "--no-metrics")
    assert code == 0, capsys.readouterr().out
    doc = json.loads((tmp_path / "r.json").read_text())
    assert set(doc) == {"passed", "score", "metrics", "diagnoses", "checks"}
    assert doc["passed"] is True and doc["score"] == 100 and doc["diagnoses"] == []
    validate_gradescope(json.loads((tmp_path / "g.json").read_text()))
    assert (tmp_path / "r.html").read_text().startswith("<!DOCTYPE html>")
    assert "PASSED" in capsys.readouterr().out


def test_cli_png_passes_and_flipped_fails(files, tmp_path):
    assert grade_cli("--image", files / "good.png", "--reference", files / "ref.exr", "--no-metrics") == 0
    assert grade_cli("--image", files / "flipped.pfm", "--reference", files / "ref.exr", "--json",
                     tmp_path / "f.json", "--no-metrics") == 1
    doc = json.loads((tmp_path / "f.json").read_text())
    assert doc["passed"] is False and "horizontal_flip" in doc["diagnoses"]


def test_cli_unusable_input_exits_2(files, tmp_path):
    # a student's unusable image is graded 0 with its reason, exit 1 (issue 19, item 3); the
    # teacher's own unusable input stays exit 2
    assert grade_cli("--image", files / "broken.exr", "--reference", files / "ref.exr") == 1
    assert grade_cli("--image", tmp_path / "absent.png", "--reference", files / "ref.exr") == 1
    assert grade_cli("--image", files / "good.exr", "--reference", tmp_path / "absent.exr") == 2
    assert grade_cli("--image", files / "good.exr", "--reference", files / "ref.exr", "--out", tmp_path) == 2
    with pytest.raises(SystemExit):  # argparse: --image or --class is required
        grade_cli("--reference", files / "ref.exr")


def test_cli_class_grades_every_student(files, tmp_path, truth):
    folder = tmp_path / "class"
    (folder / "alice").mkdir(parents=True)
    write_image(folder / "alice" / "render.exr", mc(truth, 16, seed=7))
    (folder / "bob").mkdir()
    write_image(folder / "bob" / "out.png", mc(truth, 16, seed=8)[::-1])
    (folder / "carol").mkdir()  # handed in nothing
    (folder / "dave.ppm").write_bytes(b"P6\n1 1\n255\n")  # truncated
    write_image(folder / "erin.pfm", mc(truth, 16, seed=9) * 2.0)
    out = tmp_path / "grades"
    code = grade_cli("--class", folder, "--reference", files / "ref.exr", "--out", out, "--jobs", 2, "--no-metrics")
    assert code == 1
    rows = {r["student"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    assert set(rows) == {"alice", "bob", "carol", "dave", "erin"}
    assert rows["alice"]["passed"] == "True" and float(rows["alice"]["score"]) == 100
    assert rows["bob"]["passed"] == "False" and "vertical_flip" in rows["bob"]["diagnoses"]
    assert "no image" in rows["carol"]["error"] and "dave.ppm" in rows["dave"]["error"]
    assert "exposure_scale" in rows["erin"]["diagnoses"]
    for student in ("alice", "bob", "erin"):
        assert json.loads((out / f"{student}.json").read_text())["passed"] == (student == "alice")
        assert (out / f"{student}.html").is_file()


# --- Hostile submissions: refused in one line, or costing only their own student's grade ---------

def test_cli_refuses_hostile_images_in_one_line(files, tmp_path):
    """Each file is graded 0 (exit 1) with one line naming it on stderr, in a fresh process, fast and
    without allocating."""
    import subprocess
    import sys
    from pathlib import Path

    script = ("import contextlib, io, json, resource, sys; sys.path.insert(0, sys.argv[1]); from pathlib import Path\n"
              "from builders import hostile_images\nfrom gi_oracle.cli import main\nfrom gi_oracle.benchmarks import grading\n"
              "out = []\nbefore = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
              "for name, path in hostile_images(Path(sys.argv[2])).items():\n"
              "    err = io.StringIO()\n"
              "    with contextlib.redirect_stderr(err):\n"
              "        code = main(['grade', '--image', str(path), '--reference', sys.argv[3], '--no-metrics'])\n"
              "    out.append([name, code, err.getvalue()])\n"
              "print(json.dumps([out, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before]))\n")
    run = subprocess.run([sys.executable, "-c", script, str(Path(__file__).parent), str(tmp_path),
                          str(files / "ref.exr")], capture_output=True, text=True, timeout=300, check=True)
    results, peak_kib = json.loads(run.stdout.splitlines()[-1])  # after each grade's own summary
    assert len(results) == 8
    for name, code, err in results:
        assert code == 1 and err.count("\n") == 1 and name in err and "internal error" not in err, (name, err)
    # what grading the eight files added to the peak (imports excluded): the 13000² PNG alone
    # decoded as floats would be 2 GB
    assert peak_kib < 600 << 10


def test_cli_refuses_a_submission_of_another_size(files, tmp_path, truth):
    write_image(tmp_path / "small.exr", mc(truth, 16, seed=4)[:-2])
    assert grade_cli("--image", tmp_path / "small.exr", "--reference", files / "ref.exr", "--no-metrics") == 1


def test_cli_refuses_a_reference_that_is_one_value(files, tmp_path, truth):
    black = np.zeros_like(truth)
    black[:2, :2] = 5.0  # an emitter, seen, and nothing lit
    write_image(tmp_path / "blank_ref.exr", black)
    write_image(tmp_path / "black.exr", np.zeros_like(truth))
    assert grade_cli("--image", tmp_path / "black.exr", "--reference", tmp_path / "blank_ref.exr") == 2


@pytest.mark.slow  # ~30 s: five fresh worker pools and a hang waited out
def test_class_survives_submissions_that_crash_flood_or_hang(files, tmp_path, truth):
    """Two good students graded beside five that kill their worker, exit it, flood its memory, hang
    in Python and hang where no signal reaches: the good ones pass, each bad one fails with its reason."""
    from gi_oracle.cli.grade import grade_in_workers

    ref_file = tmp_path / "ref.npz"
    np.savez(ref_file, rgb=mc(truth, REF_SPP, seed=1), spp=np.int64(REF_SPP),
             variance=(per_sample_variance(truth) / REF_SPP).astype(np.float32))
    good = write_image(tmp_path / "good.exr", mc(truth, 16, seed=4))
    options = {"metrics": False}
    names = ["alice", "crash", "exit", "flood", "hang", "stuck", "bob"]
    tasks = [(name, good, "", str(ref_file), "path", "synthetic", options, str(tmp_path)) for name in names]
    rows = grade_in_workers(tasks, jobs=2, time_limit=4.0, memory_limit=2 << 30, worker=planted_grader,
                            kill_after=8.0)
    by = {r["student"]: r for r in rows}
    assert set(by) == set(names)
    for name in ("alice", "bob"):  # in flight beside a crash, retried alone, graded
        assert by[name]["passed"] is True and by[name]["score"] == 100, by[name]
    for name in ("crash", "exit", "flood", "hang", "stuck"):
        assert by[name]["passed"] is False and by[name]["score"] == 0, by[name]
    assert "worker died" in by["crash"]["error"] and "worker died" in by["exit"]["error"]
    assert "memory" in by["flood"]["error"]
    assert "longer than 4 s" in by["hang"]["error"] and "longer than 4 s" in by["stuck"]["error"]


def test_cli_class_gives_hostile_files_a_row_each(files, tmp_path, truth):
    """A FIFO, a link to /dev/zero and a PNG claiming 13000² in a class folder: each is its
    student's failed row with the reason, and the others are graded."""
    import os

    from builders import png_claiming

    folder = tmp_path / "class"
    folder.mkdir()
    write_image(folder / "alice.exr", mc(truth, 16, seed=7))
    os.mkfifo(folder / "frank.png")
    os.symlink("/dev/zero", folder / "gina.exr")
    png_claiming(folder / "hank.png", 13000, 13000)
    out = tmp_path / "grades"
    assert grade_cli("--class", folder, "--reference", files / "ref.exr", "--out", out, "--jobs", 2,
                     "--no-metrics") == 1
    rows = {r["student"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    assert rows["alice"]["passed"] == "True"
    assert "FIFO" in rows["frank"]["error"] and "device" in rows["gina"]["error"]
    assert "13000×13000" in rows["hank"]["error"] and "the scene asks for 96×72" in rows["hank"]["error"]
    assert all(float(rows[s]["score"]) == 0 for s in ("frank", "gina", "hank"))


def test_csv_cells_cannot_carry_escape_codes_or_formulas(tmp_path):
    rows = [reports.csv_row("=HYPERLINK(\"http://x\")", "\x1b[2J\x1b[32mPASS.png", None, "e" * 2000),
            reports.csv_row("bob\rmallory", "bob.png", None, "@SUM(A1)")]
    reports.write_csv(rows, tmp_path / "s.csv")
    text = (tmp_path / "s.csv").read_text()
    assert "\x1b" not in text and "\r" not in text.replace("\r\n", "")
    cells = list(csv.DictReader(open(tmp_path / "s.csv")))
    assert cells[0]["student"].startswith("'=") and cells[0]["file"].startswith("\\x1b[2J")
    assert len(cells[0]["error"]) == reports.MAX_CELL and cells[1]["error"] == "'@SUM(A1)"
    assert cells[1]["student"] == "bob\\rmallory"


def test_gradescope_passes_a_test_only_with_full_points(passed):
    """Issue 33: Gradescope showed a test as passed with 0/15 or 3.11/15 points."""
    import dataclasses

    from gi_oracle.benchmarks.grading import Check

    checks = [dataclasses.replace(c) for c in passed.checks]
    checks[-1] = Check("noise", True, 3.11, 15, "partial")
    checks[-2] = Check("no_systematic_defect", True, 0.0, 15, "none")
    tests = {t["name"]: t for t in reports.gradescope(dataclasses.replace(passed, checks=checks))["tests"]}
    assert tests["noise"]["status"] == "failed" and tests["noise"]["score"] == 3.11
    assert tests["no systematic defect"]["status"] == "failed"
    assert tests["unbiased"]["status"] == "passed" and tests["unbiased"]["score"] == tests["unbiased"]["max_score"]


def test_a_capped_score_says_so(passed):
    """Issue 33: a failed grade was capped at 95 without a word."""
    import dataclasses

    from gi_oracle.benchmarks.grading import FAILED_CAP, Check

    checks = [dataclasses.replace(c) for c in passed.checks]
    checks[-1] = Check("noise", False, 12.0, 15, "noisy")  # 97 points earned, but the grade fails
    capped = dataclasses.replace(passed, checks=checks, passed=False, score=FAILED_CAP)
    assert "capped: the checks earned 97 points, but a failed grade scores at most 95/100." in capped.explain()
    assert not any(line.startswith("capped") for line in passed.explain())  # nothing capped, nothing said
    checks[2] = Check("unbiased", False, 0.0, 50, "biased")  # 47 points earned: under the cap, nothing to say
    under = dataclasses.replace(passed, checks=checks, passed=False, score=47.0)
    assert not any(line.startswith("capped") for line in under.explain())


def test_a_monte_carlo_report_draws_the_noise_against_spp(truth, reference, passed):
    """Issue 35: the student's equivalent spp on the oracle's noise curve, the least spp that passes marked."""
    page = reports.html_report(passed)
    svg = re.search(r"<svg id='noise'[^>]*data-spp='([^']+)' data-sigma='([^']+)'>(.*?)</svg>", page, flags=re.S)
    assert svg, "no noise chart"
    assert float(svg.group(1)) == pytest.approx(passed.metrics["equivalent_spp"], rel=1e-5)
    assert float(svg.group(2)) == pytest.approx(passed.metrics["noise_sigma_relative"], rel=1e-5)
    assert "id='yours'" in svg.group(3) and "id='least'" in svg.group(3) and "2 spp needed" in svg.group(3)
    noisy = compare(mc(truth, 1, seed=9), reference, options=GradeOptions(min_spp=8))
    assert "8 spp needed" in reports.html_report(noisy)


def test_a_deterministic_grade_has_no_noise_chart(truth):
    flat = Reference(truth, None, None, "whitted", "deterministic")
    assert "<svg id='noise'" not in reports.html_report(compare(truth, flat))
