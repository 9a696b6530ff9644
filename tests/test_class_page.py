"""The class at a glance (issue 35): `grade --class` writes DIR/index.html, whose histogram and
diagnosis counts are summary.csv's, which shows every student and links to their reports, loads
nothing from outside, escapes student text, and whose thumbnails do not grade well when handed in.
Read from its DOM by html.parser (no browser here to open it)."""

import base64
import csv
import io
import json
import os
from html.parser import HTMLParser

import numpy as np
import pytest

from gi_oracle.cli import main
from gi_oracle.images import read_image, write_image
from gi_oracle.scenes.loader import resolve_scene_path


class Page(HTMLParser):
    """The page's bars, diagnosis rows, figures, links and every src/href."""

    def __init__(self):
        super().__init__()
        self.bars, self.diagnoses, self.students, self.links, self.sources, self.images = {}, {}, [], [], [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "data-bin" in a:
            self.bars[a["data-bin"]] = int(a["data-count"])
        if "data-diagnosis" in a:
            self.diagnoses[a["data-diagnosis"]] = int(a["data-count"])
        if tag == "figure" and "data-student" in a:
            self.students.append(a["data-student"])
        if tag == "a":
            self.links.append(a["href"])
        for key in ("src", "href"):
            if key in a:
                self.sources.append(a[key])
        if tag == "img" and a.get("src", "").startswith("data:image/png;base64,"):
            self.images.append(base64.b64decode(a["src"].split(",", 1)[1]))


@pytest.fixture(scope="module")
def graded_class(tmp_path_factory):
    root = tmp_path_factory.mktemp("class-page")
    os.environ["GI_ORACLE_CACHE"] = str(root / "cache")
    raw = json.loads(resolve_scene_path("shadows").read_text())
    raw["camera"].update(width=64, height=48)
    scene = root / "shadows.json"
    scene.write_text(json.dumps(raw))
    assert main(["render", str(scene), "-o", str(root / "good.exr"), "--no-progress"]) == 0
    good = read_image(root / "good.exr").rgb
    rng = np.random.default_rng(3)
    images = {"alice": good, "bob": good[::-1], "carol": good ** (1 / 2.2), "dave": good * 0.5,
              "erin": good * rng.exponential(1.0, good.shape).astype(np.float32), "fay": good[:, ::-1],
              "<script>alert(1)<_script>": good}
    folder = root / "class"
    for name, img in images.items():
        (folder / name).mkdir(parents=True)
        write_image(folder / name / "render.exr", np.ascontiguousarray(img))
    (folder / "gus").mkdir()
    (folder / "gus" / "render.exr").write_bytes(b"not an image")
    (folder / "hal").mkdir()  # nothing handed in
    main(["grade", "--class", str(folder), "--scene", str(scene), "--out", str(root / "out")])
    text = (root / "out" / "index.html").read_text(encoding="utf-8")
    page = Page()
    page.feed(text)
    with open(root / "out" / "summary.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    return root, text, page, rows, scene


def test_the_histogram_and_the_diagnoses_count_what_the_summary_says(graded_class):
    _, _, page, rows, _ = graded_class
    scores = [float(r["score"]) for r in rows if r["score"] != ""]
    expected = [0] * 10
    for s in scores:
        expected[min(int(s // 10), 9)] += 1
    assert list(page.bars.values()) == expected and sum(expected) == len(rows) == 9
    counted = {}
    for r in rows:
        for d in filter(None, r["diagnoses"].split(";")):
            counted[d] = counted.get(d, 0) + 1
    assert page.diagnoses == counted and counted["unreadable"] == 2 and counted["vertical_flip"] == 1


def test_every_student_is_shown_and_every_link_resolves(graded_class):
    root, _, page, rows, _ = graded_class
    assert sorted(page.students) == sorted(r["student"] for r in rows)
    local = [link for link in page.links if not link.startswith("data:")]
    assert local and all((root / "out" / link).is_file() for link in local), local


def test_the_page_loads_nothing_and_escapes_student_text(graded_class):
    _, text, page, _, _ = graded_class
    assert all(s.startswith("data:image/png;base64,") or s.endswith(".html") for s in page.sources), page.sources
    assert "<script>alert(1)" not in text and "&lt;script&gt;alert(1)&lt;_script&gt;" in text
    assert text.count("<script>") == 1  # the page's own sorting and filter


def test_no_thumbnail_grades_well_when_handed_in(graded_class, tmp_path):
    root, _, page, _, scene = graded_class
    from PIL import Image

    assert len(page.images) == 8  # the reference and the seven images that could be read
    for k, png in enumerate(page.images):
        code = np.asarray(Image.open(io.BytesIO(png)).convert("RGB").resize((64, 48), Image.NEAREST))
        (tmp_path / f"{k}.png").write_bytes(b"")
        Image.fromarray(code).save(tmp_path / f"{k}.png")
        assert main(["grade", "--image", str(tmp_path / f"{k}.png"), "--scene", str(scene)]) == 1


class Cells(HTMLParser):
    """The check page's rows: student → [(status, held, laws, link)] and every src/href."""

    def __init__(self):
        super().__init__()
        self.rows, self.student, self.cell, self.sources = {}, None, None, []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "tr" and "data-student" in a:
            self.student = a["data-student"]
            self.rows[self.student] = []
        if tag == "td" and "data-status" in a:
            self.cell = [a["data-status"], a.get("data-held"), a.get("data-laws"), None]
            self.rows[self.student].append(self.cell)
        if tag == "a" and self.cell is not None:
            self.cell[3] = a["href"]
        for key in ("src", "href"):
            if key in a:
                self.sources.append(a[key])


def test_the_check_class_page_shows_functions_by_students(tmp_path):
    students = os.path.join(os.path.dirname(os.path.abspath(__file__)), "students")
    folder = tmp_path / "class"
    for name, module in (("ann", "correct.py"), ("ben", "bug_reflect_sign.py")):
        (folder / name).mkdir(parents=True)
        (folder / name / "raytracer.py").write_text(open(os.path.join(students, module)).read())
    (folder / "cy").mkdir()  # no module
    out = tmp_path / "out"
    main(["check", "--class", str(folder), "--functions", "reflect,refract", "--max-examples", "20",
          "--out", str(out)])
    page = Cells()
    page.feed((out / "index.html").read_text(encoding="utf-8"))
    with open(out / "summary.csv", encoding="utf-8") as f:
        rows = {r["student"]: r for r in csv.DictReader(f)}
    assert set(page.rows) == set(rows) == {"ann", "ben", "cy"}
    assert [c[0] for c in page.rows["ann"]] == ["passed", "passed"] and page.rows["ann"][0][1] == page.rows["ann"][0][2]
    reflect = page.rows["ben"][0]
    assert reflect[0] == "failed" and int(reflect[1]) < int(reflect[2]) and (out / reflect[3]).is_file()
    report = json.loads((out / reflect[3]).read_text())
    assert report["functions"]["reflect"]["passed"] is False  # the link leads to the failing report
    assert [c[0] for c in page.rows["ben"]].count("failed") == len(rows["ben"]["functions_failed"].split(";"))
    assert all(c[0] == "absent" for c in page.rows["cy"])
    assert all(not s.startswith(("http:", "https:", "//")) for s in page.sources)
