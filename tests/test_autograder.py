"""gi-oracle autograder: course kits run the way the platforms run them (issue 21, docs/command_line.md §autograder).

Each kit is tried as a teacher would before uploading it: its own script under AUTOGRADER_ROOT
(Gradescope) or GRADE_ROOT (PrairieLearn), with this interpreter's gi-oracle on PATH (the wheel is
not installed; setup.sh is only checked to be valid bash naming the wheel the zip holds). Every
submission must leave a valid results file with a score: correct, flipped, wrong size, missing,
not an image, a 13000² PNG bomb; a reference module, a mutant, stubs, a crash at import.
"""

import json
import os
import shutil
import struct
import subprocess
import sys
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

from gi_oracle.cli import main

ROOT = Path(__file__).resolve().parent
STUDENTS = ROOT / "students"
SCENE = ["--scene", "reflection", "--method", "whitted", "--image", "render", "--width", "64", "--height", "48"]


def _env(**extra):
    """This interpreter's gi-oracle first on PATH (its script beside the interpreter, else `-m gi_oracle`)."""
    bin_dir = str(Path(sys.executable).parent)
    env = dict(os.environ, PATH=bin_dir + os.pathsep + os.environ.get("PATH", ""), **extra)
    env.pop("GI_ORACLE", None)
    if shutil.which("gi-oracle", path=bin_dir) is None:
        env["GI_ORACLE"] = f"{sys.executable} -m gi_oracle"
    return env


def _gradescope_run(root, files):
    """Put `files` ({name: bytes}) in root/submission, run root/source/run_autograder, return results.json."""
    sub = root / "submission"
    shutil.rmtree(sub, ignore_errors=True)
    sub.mkdir(parents=True)
    for name, data in files.items():
        (sub / name).write_bytes(data)
    proc = subprocess.run(["bash", str(root / "source" / "run_autograder")], env=_env(AUTOGRADER_ROOT=str(root)),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads((root / "results" / "results.json").read_text())


def _prairielearn_run(root, files):
    student = root / "student"
    shutil.rmtree(student, ignore_errors=True)
    student.mkdir(parents=True)
    for name, data in files.items():
        (student / name).write_bytes(data)
    proc = subprocess.run(["bash", str(root / "tests" / "run_grader")], env=_env(GRADE_ROOT=str(root)),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads((root / "results" / "results.json").read_text())


def _image_bytes(rgb, suffix, tmp_path):
    from gi_oracle.images import write_image

    path = tmp_path / f"image{suffix}"
    write_image(path, np.ascontiguousarray(rgb, np.float32))
    return path.read_bytes()


def png_bomb(size=13000):
    """A real PNG of size² grey pixels (169 Mpx), 164 KB on disk: a decompression bomb."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    comp = zlib.compressobj(9)
    row = b"\0" * (1 + size)  # the filter byte, then one byte per pixel
    idat = b"".join(comp.compress(row) for _ in range(size)) + comp.flush()
    header = struct.pack(">IIBBBBB", size, size, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _baked_reference(cache):
    [full] = [p for p in Path(cache).iterdir() if "-full-" in p.name]
    with np.load(full) as z:
        return z["rgb"]


def _listing(folder):
    return sorted((str(p.relative_to(folder)), p.stat().st_size) for p in Path(folder).rglob("*") if p.is_file())


# --- Gradescope, an image assignment ----------------------------------------------------------

@pytest.fixture(scope="module")
def gradescope_image_kit(tmp_path_factory):
    """The zip of an image kit (reflection by Whitted at 64×48), unzipped as Gradescope would: root/source."""
    root = tmp_path_factory.mktemp("gradescope-image")
    zip_path = root / "autograder.zip"
    assert main(["autograder", "gradescope", *SCENE, "-o", str(zip_path)]) == 0
    with zipfile.ZipFile(zip_path) as z:
        z.extractall(root / "source")
        modes = {info.filename: info.external_attr >> 16 for info in z.infolist()}
    return root, zip_path, modes


@pytest.mark.slow
def test_gradescope_image_kit_grades_every_submission(gradescope_image_kit, tmp_path):
    root, _, _ = gradescope_image_kit
    cache = root / "source" / "cache"
    baked = _listing(cache)
    ref = _baked_reference(cache / "references")
    assert ref.shape == (48, 64, 3)

    correct = _gradescope_run(root, {"render.png": _image_bytes(ref, ".png", tmp_path)})  # any format by the stem
    assert correct["score"] == correct["max_score"] == 100
    assert all(t["score"] == t["max_score"] for t in correct["tests"])

    flipped = _gradescope_run(root, {"render.exr": _image_bytes(ref[::-1], ".exr", tmp_path)})
    assert flipped["score"] < 50
    assert "upside down" in flipped["output"]

    small = _gradescope_run(root, {"render.exr": _image_bytes(ref[:24, :32], ".exr", tmp_path)})
    assert small["score"] == 0 and "32×24" in small["output"] and "64×48" in small["output"]

    missing = _gradescope_run(root, {"notes.txt": b"I forgot"})
    assert missing["score"] == 0 and "render.exr" in missing["output"] and "notes.txt" in missing["output"]

    bomb = _gradescope_run(root, {"render.png": png_bomb()})
    assert bomb["score"] == 0 and "13000×13000" in bomb["output"]

    garbage = _gradescope_run(root, {"render.png": b"<html>not an image</html>"})
    assert garbage["score"] == 0 and "not an image" in garbage["output"]

    for result in (correct, flipped, small, missing, bomb, garbage):
        assert set(result) >= {"score", "max_score", "output", "tests"} and result["tests"]
    assert _listing(cache) == baked  # the reference and its variants were read, nothing rendered


@pytest.mark.slow
def test_gradescope_zip_holds_the_kit(gradescope_image_kit):
    root, zip_path, modes = gradescope_image_kit
    source = root / "source"
    config = json.loads((source / "kit.json").read_text())
    names = sorted(config["baked"])
    assert any("-full-" in n for n in names)
    assert any("no_shadows" in n for n in names) and any("no_reflection" in n for n in names)  # every variant
    assert (source / "scene" / "reflection.json").is_file()
    scene = json.loads((source / "scene" / "reflection.json").read_text())
    assert (scene["camera"]["width"], scene["camera"]["height"]) == (64, 48)
    assert modes["run_autograder"] & 0o111 and modes["setup.sh"] & 0o111
    for script in ("setup.sh", "run_autograder"):
        proc = subprocess.run(["bash", "-n", str(source / script)], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
    wheels = sorted(p.relative_to(source).as_posix() for p in (source / "wheels").iterdir())
    assert wheels == [config["wheel"]] and f'WHEEL="$KIT/{config["wheel"]}"' in (source / "setup.sh").read_text()
    assert "AUTOGRADER_ROOT" in (source / "README.md").read_text()


@pytest.mark.slow
def test_kit_wheel_is_this_gi_oracle(gradescope_image_kit, tmp_path):
    """The wheel installs (without its dependencies, into a folder) and is this gi-oracle, data included."""
    import gi_oracle

    root, _, _ = gradescope_image_kit
    [wheel] = (root / "source" / "wheels").iterdir()
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        metadata = z.read(f"gi_oracle-{gi_oracle.__version__}.dist-info/METADATA").decode()
        entry_points = z.read(f"gi_oracle-{gi_oracle.__version__}.dist-info/entry_points.txt").decode()
    for name in ("gi_oracle/cli/autograder.py", "gi_oracle/kits/kit_grader.py", "gi_oracle/kits/setup.sh",
                 "gi_oracle/reference/whitted.py", "gi_oracle/scenes/cornell_box.json", "gi_oracle/scenes/schema.json",
                 "gi_oracle/scenes/cie_1931_2deg_d65_srgb.npz", "gi_oracle/validators/check.py"):
        assert name in names
    assert not any("__pycache__" in n for n in names)
    assert "Requires-Dist: jax" in metadata and "gi-oracle = gi_oracle.cli:main" in entry_points
    target = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "--quiet", "--target",
                           str(target), str(wheel)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import gi_oracle, gi_oracle.scenes as s; "
            "print(gi_oracle.__version__, gi_oracle.__file__, sorted(s.bundled_scenes()))")
    out = subprocess.run([sys.executable, "-c", code, str(target)], capture_output=True, text=True, cwd=tmp_path)
    version, where, scenes = out.stdout.split(" ", 2)
    assert version == gi_oracle.__version__ and where.startswith(str(target)) and "cornell_box" in scenes


# --- Gradescope, a code assignment ------------------------------------------------------------

def _mutant():
    """The reference module with reflect's sign turned: reflect fails, refract still holds."""
    text = (STUDENTS / "correct.py").read_text()
    assert "return d - 2.0 * np.dot(d, n) * n" in text
    return text.replace("return d - 2.0 * np.dot(d, n) * n", "return d + 2.0 * np.dot(d, n) * n", 1).encode()


@pytest.mark.slow
def test_gradescope_code_kit(tmp_path):
    zip_path = tmp_path / "code.zip"
    assert main(["autograder", "gradescope", "--check", "--functions", "reflect,refract", "-o", str(zip_path)]) == 0
    root = tmp_path / "root"
    with zipfile.ZipFile(zip_path) as z:
        z.extractall(root / "source")
        assert not any(n.startswith("cache/") for n in z.namelist())  # nothing to bake for code
    correct = _gradescope_run(root, {"raytracer.py": (STUDENTS / "correct.py").read_bytes()})
    assert correct["score"] == correct["max_score"] == 100
    assert [t["name"] for t in correct["tests"]] == ["reflect", "refract"]
    mutant = _gradescope_run(root, {"raytracer.py": _mutant()})
    assert 0 < mutant["score"] < 100
    assert {t["name"]: t["score"] == t["max_score"] for t in mutant["tests"]} == {"reflect": False, "refract": True}
    stubs = _gradescope_run(root, {"raytracer.py": (STUDENTS / "stub_constant.py").read_bytes()})
    assert stubs["score"] == 0
    crash = _gradescope_run(root, {"raytracer.py": (STUDENTS / "bug_import_error.py").read_bytes()})
    assert crash["score"] == 0 and "SyntaxError" in json.dumps(crash)
    two = _gradescope_run(root, {"a.py": b"", "b.py": b""})
    assert two["score"] == 0 and "a.py, b.py" in two["output"]


# --- PrairieLearn -----------------------------------------------------------------------------

@pytest.mark.slow
def test_prairielearn_image_question(tmp_path):
    question = tmp_path / "questions" / "render_reflection"
    question.parent.mkdir()
    assert main(["autograder", "prairielearn", *SCENE, "-o", str(question), "--docker-image", "me/grader:1"]) == 0
    info = json.loads((question / "info.json").read_text())
    assert info["gradingMethod"] == "External"
    options = info["externalGradingOptions"]
    assert options["image"] == "me/grader:1" and options["entrypoint"] == "/grade/tests/run_grader"
    assert options["timeout"] > 0 and os.access(question / "tests" / "run_grader", os.X_OK)
    assert 'file-names="render.exr"' in (question / "question.html").read_text()
    image = tmp_path / "questions" / "render_reflection-grader-image"
    wheel = [p.name for p in image.iterdir() if p.suffix == ".whl"]
    assert len(wheel) == 1 and wheel[0] in (image / "Dockerfile").read_text()

    root = tmp_path / "grade"
    shutil.copytree(question / "tests", root / "tests")  # as PrairieLearn mounts it: /grade/tests
    ref = _baked_reference(root / "tests" / "cache" / "references")
    results = {
        "correct": _prairielearn_run(root, {"render.exr": _image_bytes(ref, ".exr", tmp_path)}),
        "flipped": _prairielearn_run(root, {"render.exr": _image_bytes(ref[::-1], ".exr", tmp_path)}),
        "small": _prairielearn_run(root, {"render.exr": _image_bytes(ref[:24, :32], ".exr", tmp_path)}),
        "missing": _prairielearn_run(root, {}),
    }  # the bomb and the rest: the same kit_grader, run by the Gradescope test
    for result in results.values():
        assert result["gradable"] is True and 0 <= result["score"] <= 1 and result["message"] and result["tests"]
    assert results["correct"]["score"] == 1
    assert results["flipped"]["score"] < 0.5
    assert results["small"]["score"] == results["missing"]["score"] == 0
    assert "32×24" in results["small"]["message"] and "render.exr" in results["missing"]["message"]


@pytest.mark.slow
def test_prairielearn_code_question(tmp_path):
    question = tmp_path / "q"
    assert main(["autograder", "prairielearn", "--check", "--functions", "reflect", "--module", "raytracer.py",
                 "-o", str(question)]) == 0
    root = tmp_path / "grade"
    shutil.copytree(question / "tests", root / "tests")
    correct = _prairielearn_run(root, {"raytracer.py": (STUDENTS / "correct.py").read_bytes()})
    stubs = _prairielearn_run(root, {"raytracer.py": (STUDENTS / "stub_constant.py").read_bytes()})
    other = _prairielearn_run(root, {"main.py": (STUDENTS / "correct.py").read_bytes()})
    hangs = _prairielearn_run(root, {"raytracer.py": b"import time\nwhile True:\n    time.sleep(1)\n"})
    assert (correct["gradable"], correct["score"]) == (True, 1)
    assert (stubs["gradable"], stubs["score"]) == (True, 0)
    assert other["score"] == 0 and "raytracer.py" in other["message"] and "main.py" in other["message"]
    assert (hangs["gradable"], hangs["score"]) == (True, 0) and "did not start" in hangs["message"]


# --- The kit grader when gi-oracle misbehaves (fast: a stand-in for gi-oracle) -----------------

def _fake_kit(tmp_path, script, time_limit=30, platform="gradescope"):
    kit = tmp_path / "kit"
    kit.mkdir()
    from importlib import resources

    (kit / "kit_grader.py").write_text(resources.files("gi_oracle.kits").joinpath("kit_grader.py").read_text())
    (kit / "kit.json").write_text(json.dumps({
        "platform": platform, "kind": "image", "image": "render", "extensions": [".exr", ".png"],
        "scene": "scene/s.json", "method": "whitted", "grade_args": [], "points": 100, "time_limit": time_limit}))
    fake = tmp_path / "fake-gi-oracle"
    fake.write_text("#!/usr/bin/env bash\n" + script)
    fake.chmod(0o755)
    sub = tmp_path / "submission"
    sub.mkdir()
    (sub / "render.exr").write_bytes(b"whatever")
    results = tmp_path / "results" / "results.json"
    proc = subprocess.run([sys.executable, str(kit / "kit_grader.py"), str(kit), str(sub), str(results)],
                          env=dict(os.environ, GI_ORACLE=str(fake)), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(results.read_text())


@pytest.mark.parametrize("script, words", [
    ("sleep 30\n", "longer than 1 s"),  # a hang: its whole process group is killed at the kit's limit
    ("kill -SEGV $$\n", "exit code"),  # a crash without a word
    ("echo 'gi-oracle grade: internal error: KeyError: x' >&2; exit 2\n", "could not be graded: internal error"),
    ('for a; do [ "$prev" = --gradescope ] && echo "{not json" > "$a"; prev=$a; done; exit 1\n', "exit code 1"),
])
def test_kit_grader_always_writes_a_result(tmp_path, script, words):
    result = _fake_kit(tmp_path, script, time_limit=1)
    assert result["score"] == 0 and words in result["output"], result
    assert result["tests"][0]["max_score"] == 100


def test_kit_grader_scales_and_writes_prairielearn(tmp_path):
    script = ('for a; do [ "$prev" = --gradescope ] && echo \'{"score": 3, "max_score": 4, "output": "3 of 4", '
              '"tests": [{"name": "reflect", "score": 3, "max_score": 4, "status": "failed", "output": "one law"}]}\' '
              '> "$a"; prev=$a; done; exit 1\n')
    result = _fake_kit(tmp_path, script, platform="prairielearn")
    assert result["gradable"] is True and result["score"] == 0.75 and result["message"] == "3 of 4"
    assert result["tests"] == [{"name": "reflect", "points": 75.0, "max_points": 100.0, "output": "one law",
                                "message": "one law"}]


def test_kit_grader_without_gi_oracle_is_not_the_students_attempt(tmp_path):
    kit = tmp_path / "kit"
    kit.mkdir()
    (kit / "kit.json").write_text(json.dumps({"platform": "prairielearn", "kind": "code", "check_args": []}))
    from importlib import resources

    grader = resources.files("gi_oracle.kits").joinpath("kit_grader.py").read_text()
    (kit / "kit_grader.py").write_text(grader)
    results = tmp_path / "results.json"
    env = {k: v for k, v in os.environ.items() if k != "GI_ORACLE"}
    env["PATH"] = str(tmp_path)  # no gi-oracle anywhere
    subprocess.run([sys.executable, str(kit / "kit_grader.py"), str(kit), str(tmp_path / "s"), str(results)],
                   env=env, check=True, timeout=60)
    result = json.loads(results.read_text())
    assert result["gradable"] is False and result["score"] == 0 and "not installed" in result["message"]


# --- Usage errors -----------------------------------------------------------------------------

@pytest.mark.parametrize("argv, words", [
    (["gradescope", "--scene", "reflection"], "--image"),
    (["gradescope", "--check", "--functions", "reflect,bogus"], "bogus"),
    (["gradescope", "--check", "--image", "render"], "--image goes with --scene"),
    (["gradescope", "--scene", "reflection", "--image", "render", "--strict"], "--strict goes with --check"),
    (["gradescope", "--scene", "reflection", "--image", "render", "--width", "64"], "together"),
    (["gradescope", "--check", "-o", "kit.tar"], ".zip"),
    (["prairielearn", "--check"], "-o QUESTION_DIR"),
])
def test_autograder_usage_errors(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["autograder", *argv]) == 2
    assert words in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


# --- A submission that is a deep tree (issue 31 item 10) -------------------------------------------

DEEP = 1100  # folders, one inside the other: deeper than Python's recursion limit


def _deep_zip(path, files):
    """A submission zip: `files` ({name: bytes}) at its top, beside DEEP nested folders."""
    with zipfile.ZipFile(path, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
        z.writestr("nested/" + "d/" * DEEP + "notes.txt", b"deep")
    return path


def _unzip_into(zip_path, folder):
    """As the platform does (with unzip): the submission's zip unpacked into its submission folder,
    one folder at a time (zipfile's extract makes folders by os.makedirs, which recurses)."""
    _remove_tree(folder)
    folder.mkdir(parents=True)
    with zipfile.ZipFile(zip_path) as z:
        for info in z.infolist():
            *parts, name = info.filename.split("/")
            where = folder
            for part in parts:
                where = where / part
                if not where.is_dir():
                    where.mkdir()
            if name:
                (where / name).write_bytes(z.read(info))


def _remove_tree(top):
    """shutil.rmtree without recursion (Python 3.11's recurses per folder): bottom up."""
    if not top.exists():
        return
    stack, folders = [top], []
    while stack:
        folder = stack.pop()
        folders.append(folder)
        for entry in os.scandir(folder):
            if entry.is_dir(follow_symlinks=False):
                stack.append(Path(entry.path))
            else:
                os.unlink(entry.path)
    for folder in reversed(folders):
        os.rmdir(folder)


def _run_kit(script, root_var, root, timeout=600):
    proc = subprocess.run(["bash", str(script)], env=_env(**{root_var: str(root)}), capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, proc.stderr
    return json.loads((root / "results" / "results.json").read_text())


@pytest.mark.slow
def test_gradescope_image_kit_grades_a_render_beside_a_deep_tree(gradescope_image_kit, tmp_path):
    """A correct render.exr beside 1,100 nested folders: 0 and 'internal error (RecursionError)'
    before; now the walk is iterative and bounded (16 folders deep), and the render gets 100."""
    root, _, _ = gradescope_image_kit
    ref = _baked_reference(root / "source" / "cache" / "references")
    zip_path = _deep_zip(tmp_path / "submission.zip", {"render.exr": _image_bytes(ref, ".exr", tmp_path)})
    try:
        _unzip_into(zip_path, root / "submission")
        result = _run_kit(root / "source" / "run_autograder", "AUTOGRADER_ROOT", root)
        assert result["score"] == result["max_score"] == 100, result["output"]
        assert "RecursionError" not in json.dumps(result)
        _unzip_into(_deep_zip(tmp_path / "none.zip", {}), root / "submission")  # nothing to grade: its reason
        missing = _run_kit(root / "source" / "run_autograder", "AUTOGRADER_ROOT", root)
        assert missing["score"] == 0 and "render.exr" in missing["output"]
        assert "nested more than 16 deep were not searched" in missing["output"]
    finally:
        _remove_tree(root / "submission")


@pytest.mark.slow
def test_gradescope_code_kit_checks_a_module_beside_a_deep_tree(tmp_path):
    zip_path = tmp_path / "code.zip"
    assert main(["autograder", "gradescope", "--check", "--functions", "reflect", "-o", str(zip_path)]) == 0
    root = tmp_path / "root"
    with zipfile.ZipFile(zip_path) as z:
        z.extractall(root / "source")
    submission = _deep_zip(tmp_path / "submission.zip", {"raytracer.py": (STUDENTS / "correct.py").read_bytes()})
    try:
        _unzip_into(submission, root / "submission")
        result = _run_kit(root / "source" / "run_autograder", "AUTOGRADER_ROOT", root)
        assert result["score"] == result["max_score"] == 100, result["output"]
        assert "RecursionError" not in json.dumps(result)
    finally:
        _remove_tree(root / "submission")


@pytest.mark.slow
def test_prairielearn_image_question_grades_a_render_beside_a_deep_tree(tmp_path):
    """gradable: false before (a free retry); now graded."""
    question = tmp_path / "q"
    assert main(["autograder", "prairielearn", *SCENE, "-o", str(question)]) == 0
    root = tmp_path / "grade"
    shutil.copytree(question / "tests", root / "tests")
    ref = _baked_reference(root / "tests" / "cache" / "references")
    zip_path = _deep_zip(tmp_path / "submission.zip", {"render.exr": _image_bytes(ref, ".exr", tmp_path)})
    try:
        _unzip_into(zip_path, root / "student")
        result = _run_kit(root / "tests" / "run_grader", "GRADE_ROOT", root)
        assert result["gradable"] is True and result["score"] == 1, result["message"]
    finally:
        _remove_tree(root / "student")


def test_the_kits_walk_is_bounded_as_the_class_folders_walk():
    """kit_grader.py runs on the standard library alone (it is copied into each kit), so it walks
    a submission itself: with --class's bounds."""
    from gi_oracle.cli import classroom
    from gi_oracle.kits import kit_grader

    assert (kit_grader.MAX_DEPTH, kit_grader.MAX_ENTRIES) == (classroom.MAX_DEPTH, classroom.MAX_FILES)


def test_kit_walk_stops_at_its_bounds(tmp_path, monkeypatch):
    """Breadth first, so the top-level file is found before the bounds stop the walk; links are
    listed, never followed; each bound reached is a note."""
    from gi_oracle.kits import kit_grader

    sub = tmp_path / "s"
    deep = sub / "a"
    deep.mkdir(parents=True)
    for _ in range(DEEP):  # one level at a time: mkdir(parents=True) recurses
        deep = deep / "d"
        deep.mkdir()
    (sub / "render.exr").write_bytes(b"x")
    for i in range(30):
        (sub / f"f{i:02d}.txt").write_bytes(b"y" * 10)
    os.symlink("/etc", sub / "z-link")
    try:
        entries, notes = kit_grader.walk(sub)
        assert max(e.depth for e in entries) == kit_grader.MAX_DEPTH
        assert notes == [f"folders nested more than {kit_grader.MAX_DEPTH} deep were not searched"]
        assert {e.path.name: e.kind for e in entries if e.depth == 0}["z-link"] == "link"
        assert not any(str(e.path).startswith(str(sub / "z-link") + os.sep) for e in entries)
        monkeypatch.setattr(kit_grader, "MAX_ENTRIES", 40)  # the 33 at the top, then 7 of the deep tree
        entries, notes = kit_grader.walk(sub)
        assert len(entries) == 40 and notes == ["it holds more than 40 entries: the rest were not looked at"]
        assert kit_grader.find_file(sub, "render", (".exr",)) == (sub / "render.exr", None)
        monkeypatch.setattr(kit_grader, "MAX_BYTES", 25)  # f00.txt, f01.txt, then no more
        path, reason = kit_grader.find_file(sub, "render", (".exr",))
        assert path is None and "f00.txt, f01.txt" in reason and "more than 25 bytes" in reason
    finally:
        _remove_tree(sub)
