"""The class pages (issue 35) in a real browser: Chromium inside QtWebEngine, headless
(tests/browser_probe.py, one process per page). `grade --class` of a class of 40 (correct work,
each planted defect, noise, an unreadable file, missing images) and `check --class` of a few
students, each page opened from disk (file://) as a teacher would: what the DOM shows is what
summary.csv says, every link leads to a file, the page asks for nothing it does not ship and throws
no error, its sort and filter work, and its screenshot at 1280 px holds the histogram and the grid.

PyQt6-WebEngine is in the test extra: without it these tests fail (they do not skip). Set
GI_ORACLE_SCREENSHOTS=DIR to keep the screenshots (DIR/class_page.png, DIR/check_page.png).
"""

import csv
import fcntl
import html
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np
import pytest

from gi_oracle.cli import main
from gi_oracle.images import read_image, write_image
from gi_oracle.scenes.loader import resolve_scene_path

HERE = Path(__file__).resolve().parent
PROBE = HERE / "browser_probe.py"
WIDTH = 1280
BINS = 10  # the page's histogram: 0-10, ..., 90-100 (benchmarks.class_page.BINS)
HTML_NAME = "<script>alert(1)<_script>"  # a student name that is markup: shown as text, never run


def require_browser():
    """Fail (not skip) without PyQt6-WebEngine: it is in the test extra."""
    try:
        found = importlib.util.find_spec("PyQt6.QtWebEngineWidgets") is not None
    except ImportError:
        found = False
    if not found:
        pytest.fail("PyQt6-WebEngine cannot be imported: the class pages are tested in a real browser "
                    "(Chromium in QtWebEngine); it is in the test extra: pip install -e '.[test]'", pytrace=False)


def open_in_browser(page, tmp, facts_js, then_js=None, name="page", screenshot=True):
    """The probe's report of `page` (see tests/browser_probe.py) and the screenshot's path (None
    without `screenshot`): the page opened at WIDTH px, as tall as its content, `facts_js` evaluated
    before the screenshot and `then_js` after it. Fails, not skips, without PyQt6-WebEngine."""
    require_browser()
    tmp = Path(tmp)
    scratch = {key: tmp / key.lower() for key in ("TMPDIR", "XDG_RUNTIME_DIR", "XDG_CACHE_HOME", "XDG_CONFIG_HOME",
                                                  "XDG_DATA_HOME")}
    for folder in scratch.values():
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    (tmp / f"{name}.js").write_text(facts_js, encoding="utf-8")
    command = [sys.executable, str(PROBE), str(page), str(tmp / f"{name}.json"), "--js", str(tmp / f"{name}.js"),
               "--width", str(WIDTH), "--height", "900", "--full-page"]
    if screenshot:
        command += ["--png", str(tmp / f"{name}.png")]
    if then_js is not None:
        (tmp / f"{name}.then.js").write_text(then_js, encoding="utf-8")
        command += ["--then", str(tmp / f"{name}.then.js")]
    env = {**os.environ, **{key: str(folder) for key, folder in scratch.items()}}
    proc = subprocess.run(command, capture_output=True, text=True, timeout=180, env=env)
    if proc.returncode == 3:  # installed, but its import fails (a system library missing: libnss3, libxkbcommon...)
        pytest.fail(f"PyQt6-WebEngine is installed but cannot be imported:\n{proc.stderr[-4000:]}", pytrace=False)
    report_file = tmp / f"{name}.json"
    assert report_file.is_file(), f"the probe wrote no report (exit {proc.returncode}):\n{proc.stderr[-4000:]}"
    report = json.loads(report_file.read_text(encoding="utf-8"))
    assert proc.returncode == 0 and report["ok"], (report["error"], proc.stderr[-4000:])
    for key in ("facts", "then"):
        assert not (isinstance(report[key], dict) and "stack" in report[key]), report[key]  # the script threw
    if not screenshot:
        return report, None
    shot = tmp / f"{name}.png"
    keep = os.environ.get("GI_ORACLE_SCREENSHOTS")
    if keep:
        os.makedirs(keep, exist_ok=True)
        shutil.copyfile(shot, os.path.join(keep, f"{name}.png"))
    return report, shot


def target(href):
    """The file a file:// link leads to (its query and fragment aside)."""
    url = urlparse(href)
    assert url.scheme == "file", href
    return Path(unquote(url.path))


def requested_only_its_own_files(report, folder):
    """Every request the page made was for a file:// URL inside `folder` (data: URLs never reach the
    interceptor), none was refused, and the console holds no error."""
    assert not report["blocked"], report["blocked"]
    urls = [r["url"] for r in report["requests"]] + list(report["facts"]["resources"])
    assert urls, "the page itself was not seen loading"
    for url in urls:
        assert url.startswith("file://"), url
        assert target(url).resolve().is_relative_to(folder.resolve()) and target(url).is_file(), url
    errors = [c for c in report["console"] if c["level"] == "error"]
    assert not errors, errors


def screenshot_colours(shot, box=None):
    from PIL import Image

    image = Image.open(shot).convert("RGB")
    if box is not None:
        image = image.crop(tuple(round(v) for v in (box["left"], box["top"], box["right"], box["bottom"])))
    return image.size, image.getcolors(1 << 24)


def inside(box, size):
    """box (a getBoundingClientRect, in CSS px = screenshot px at devicePixelRatio 1) lies within an
    image of `size`, at a size that is not zero."""
    width, height = size
    return (box["width"] > 0 and box["height"] > 0 and box["left"] >= 0 and box["top"] >= 0
            and box["right"] <= width and box["bottom"] <= height)


# JavaScript shared by both pages' scripts (the body of a function: see browser_probe.py)
HELPERS = r"""
const all = (sel, root) => Array.from((root || document).querySelectorAll(sel));
const box = el => { if (!el) return null; const r = el.getBoundingClientRect();
  return {left: r.left, top: r.top + window.scrollY, right: r.right, bottom: r.bottom + window.scrollY,
          width: r.width, height: r.height}; };
const shown = el => el.getClientRects().length > 0 && getComputedStyle(el).display !== 'none';
const text = el => el ? el.textContent.trim() : null;
const layout = () => ({inner_width: window.innerWidth, inner_height: window.innerHeight,
  scroll_width: document.documentElement.scrollWidth, scroll_height: document.documentElement.scrollHeight,
  dpr: window.devicePixelRatio});
"""


# --- grade --class --------------------------------------------------------------------------------


def _plant(good, rng):
    """40 submissions: {student: image array, or bytes (the file as handed in), or None (nothing)}."""
    h, w, _ = good.shape
    noisy = lambda strength: good * rng.exponential(1.0, good.shape).astype(np.float32) ** strength
    kinds = [("correct", good)] * 8 + [
        ("correct-png", ("png", good)), ("correct-png", ("png", good)),
        ("vertical-flip", good[::-1]), ("vertical-flip", good[::-1]), ("vertical-flip", good[::-1]),
        ("horizontal-flip", good[:, ::-1]), ("horizontal-flip", good[:, ::-1]),
        ("gamma", good ** (1 / 2.2)), ("gamma", good ** (1 / 2.2)), ("gamma", good ** (1 / 2.2)),
        ("dark", good * 0.5), ("dark", good * 0.5), ("bright", good * 2.0),
        ("bgr", good[..., ::-1]), ("bgr", good[..., ::-1]),
        ("shifted", np.roll(good, 2, axis=1)), ("shifted", np.roll(good, 3, axis=0)),
        ("tone-mapped", good / (1 + good)), ("tone-mapped", good / (1 + good)),
        ("noisy", noisy(1.0)), ("noisy", noisy(0.5)), ("noisy", noisy(2.0)),
        ("flip-and-gamma", good[::-1] ** (1 / 2.2)),
        ("black", np.zeros_like(good)),
        ("wrong-size", good[: h // 2, : w // 2]),
        ("unreadable", b"not an image"), ("unreadable", b"\x89PNG\r\n\x1a\n truncated"),
        ("missing", None), ("missing", None),
    ]
    images = {f"s{k:02d}-{kind}": image for k, (kind, image) in enumerate(kinds)}
    images.update({HTML_NAME: good, "Zoë Ünal": good[::-1], "a b": good * 0.5})  # unsafe file names: hashed stems
    assert len(images) == 40
    return images


def once(tmp_path_factory, name, build):
    """The folder where build(folder) ran: once per test session, whichever xdist worker asks first;
    the others wait for it (a class graded and opened once, not once per worker)."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # the session's folder, shared by its workers (pytest-N/popen-gwK)
    folder = base / name
    with open(base / f"{name}.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # let go when the file is closed
        if not (folder / "built").is_file():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
            build(folder)
            (folder / "built").touch()
    return folder


def opened(root, name):
    """(the pages' folder, summary.csv's rows, the browser's report, the screenshot) of once(...)."""
    with open(root / "out" / "summary.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    report = json.loads((root / "browser" / f"{name}.json").read_text(encoding="utf-8"))
    return root / "out", rows, report, root / "browser" / f"{name}.png"


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    """(the grades' folder, summary.csv's rows, the browser's report, the screenshot)."""
    require_browser()  # before the class is graded
    return opened(once(tmp_path_factory, "class-page-browser", grade_and_open), "class_page")


def grade_and_open(root):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GI_ORACLE_CACHE", str(root / "cache"))
        raw = json.loads(resolve_scene_path("shadows").read_text())
        raw["camera"].update(width=64, height=48)  # small: 40 students graded in seconds
        scene = root / "shadows.json"
        scene.write_text(json.dumps(raw))
        assert main(["render", str(scene), "-o", str(root / "good.exr"), "--no-progress"]) == 0
        good = read_image(root / "good.exr").rgb
        folder = root / "class"
        for student, image in _plant(good, np.random.default_rng(35)).items():
            (folder / student).mkdir(parents=True)
            if isinstance(image, bytes):
                (folder / student / "render.exr").write_bytes(image)
            elif isinstance(image, tuple):
                write_image(folder / student / "render.png", np.ascontiguousarray(image[1]))
            elif image is not None:
                write_image(folder / student / "render.exr", np.ascontiguousarray(image, dtype=np.float32))
        out = root / "out"
        assert main(["grade", "--class", str(folder), "--scene", str(scene), "--out", str(out), "--no-metrics"]) == 1
    with open(out / "summary.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    open_in_browser(out / "index.html", root / "browser", CLASS_FACTS, class_actions(rows), name="class_page")


CLASS_FACTS = HELPERS + r"""
return {
  title: document.title,
  passed: Object.assign({}, document.getElementById('passed').dataset),
  passed_text: text(document.getElementById('passed')),
  bars: all('#histogram .bar').map(b => ({bin: b.dataset.bin, count: b.dataset.count,
                                        shown: text(b.querySelector('em')),
                                        height: b.querySelector('span').getBoundingClientRect().height})),
  bar_colour: getComputedStyle(document.querySelector('#histogram .bar span')).backgroundColor,
  diagnoses: all('#diagnoses tbody tr').map(tr => ({name: tr.dataset.diagnosis, count: tr.dataset.count,
    cells: Array.from(tr.cells, text), who: all('a', tr).map(text)})),
  figures: all('#grid figure[data-student]').map(f => ({student: f.dataset.student, caption: text(f.querySelector('b')),
    href: f.querySelector('a') && f.querySelector('a').href, image: !!f.querySelector('img'), shown: shown(f)})),
  reference_shown: !!document.querySelector('#grid figure:not([data-student]) img'),
  rows: all('#students tbody tr').map(tr => Array.from(tr.cells, text)),
  links: all('a').map(a => a.href),
  images: Array.from(document.images, i => ({complete: i.complete, width: i.naturalWidth, src: i.src.slice(0, 22)})),
  resources: performance.getEntriesByType('resource').map(e => e.name),
  scripts: document.scripts.length,
  histogram: box(document.getElementById('histogram')),
  grid: box(document.getElementById('grid')),
  layout: layout(),
};
"""


def class_actions(rows):
    """After the screenshot: sort the diagnoses by clicking a header twice, then type into the filter
    (the students table's headers: test_the_students_table_sorts_by_each_column)."""
    students = [r["student"] for r in rows]
    diagnosed = sorted({d for r in rows for d in r["diagnoses"].split(";") if d})
    queries = {"name": "s07-correct", "word": "noisy", "diagnosis": diagnosed[0] if diagnosed else "",
               "upper": "S0", "nothing": "no-such-student-xyz", "cleared": ""}
    assert "s07-correct" in students
    return HELPERS + r"""
const column = (table, k) => all('#' + table + ' tbody tr').map(tr => text(tr.cells[k]));
const header = (table, k) => all('#' + table + ' thead th')[k];
const order = {};
header('diagnoses', 1).click(); order.diagnoses_up = column('diagnoses', 1);
header('diagnoses', 1).click(); order.diagnoses_down = column('diagnoses', 1);
const filter = document.getElementById('filter');
const type = q => { filter.value = q; filter.dispatchEvent(new Event('input', {bubbles: true}));
  return {figures: all('#grid figure[data-student]').filter(shown).map(f => f.dataset.student),
          rows: all('#students tbody tr').filter(shown).map(tr => text(tr.cells[0])),
          reference: shown(document.querySelector('#grid figure:not([data-student])'))}; };
const queries = """ + json.dumps(queries) + r""";
const search = {};
for (const [key, q] of Object.entries(queries)) search[key] = {query: q, ...type(q)};
return {order: order, search: search};
"""


def _score(row):
    return float(row["score"]) if row["score"] not in ("", None) else None


def _students(rows):
    """The rows that are students (not entries of the class folder skipped with a reason)."""
    return [r for r in rows if not r["error"].startswith("skipped: ")]


def test_every_student_is_on_the_page_as_text(graded):
    _, rows, report, _ = graded
    facts, students = report["facts"], sorted(r["student"] for r in _students(rows))
    assert len(students) == 40 and HTML_NAME in students
    assert sorted(f["student"] for f in facts["figures"]) == students
    assert sorted(f["caption"] for f in facts["figures"]) == students  # the name as the browser shows it
    assert sorted(row[0] for row in facts["rows"]) == students
    assert all(f["shown"] for f in facts["figures"]) and facts["reference_shown"]
    assert facts["scripts"] == 1  # the page's own: the student's name is text, not a script
    assert facts["passed"]["students"] == "40"
    passed = sum(r["passed"] == "True" for r in _students(rows))
    assert facts["passed"]["passed"] == str(passed)
    assert facts["passed_text"].startswith(f"{passed} of 40 students passed")
    # an image that could be read has its thumbnail, decoded by the browser; one that could not, none
    readable = {r["student"] for r in _students(rows) if "unreadable" not in r["diagnoses"].split(";")
                and r["error"] == ""}
    assert {f["student"] for f in facts["figures"] if f["image"]} >= readable
    assert all(i["complete"] and i["width"] > 0 and i["src"] == "data:image/png;base64," for i in facts["images"])


def test_the_histogram_counts_the_summarys_scores(graded):
    _, rows, report, _ = graded
    expected = [0] * BINS
    for r in _students(rows):
        if _score(r) is not None:
            expected[min(int(_score(r) // (100 / BINS)), BINS - 1)] += 1
    bars = report["facts"]["bars"]
    assert [b["bin"] for b in bars] == [f"{k * 10}-{k * 10 + 10}" for k in range(BINS)]
    assert [int(b["count"]) for b in bars] == expected and sum(expected) == 40
    assert [int(b["shown"]) for b in bars] == expected  # the numbers the teacher reads
    assert sum(1 for n in expected if n) >= 3, expected  # the class is spread over the scores
    # the bars as drawn: as tall as their counts (the tallest 120 px), none for an empty bin
    top = max(expected)
    for bar, n in zip(bars, expected):
        assert abs(bar["height"] - 120 * n / top) <= 1, (bar, n)


def test_each_diagnosis_count_is_the_summarys(graded):
    _, rows, report, _ = graded
    counted = {}
    for r in _students(rows):
        for d in filter(None, r["diagnoses"].split(";")):
            counted.setdefault(d, []).append(r["student"])
    shown = report["facts"]["diagnoses"]
    assert {d["name"]: int(d["count"]) for d in shown} == {d: len(who) for d, who in counted.items()}
    for d in shown:
        assert d["cells"][0] == d["name"] and d["cells"][1] == d["count"]
        assert sorted(d["who"]) == sorted(counted[d["name"]])
    assert len(counted["unreadable"]) >= 2 and "vertical_flip" in counted, counted  # the planted defects


def test_every_link_leads_to_a_file_beside_the_page(graded):
    out, rows, report, _ = graded
    links = report["facts"]["links"]
    # each student's name in the table, their figure, and each diagnosis they have
    assert len(links) >= 80
    for href in links:
        path = target(href)
        assert path.parent == out.resolve() and path.is_file(), href
    by_student = {f["student"]: target(f["href"]) for f in report["facts"]["figures"]}
    for student, path in by_student.items():  # their own report
        assert f"gi-oracle grade: {html.escape(student)}" in path.read_text(encoding="utf-8"), student
    assert len(set(by_student.values())) == 40  # no two students share a report


def test_the_page_asks_for_nothing_it_does_not_ship_and_throws_nothing(graded):
    out, _, report, _ = graded
    requested_only_its_own_files(report, out)
    assert [target(r["url"]).name for r in report["requests"]] == ["index.html"]  # the images are inline


def test_the_diagnoses_table_sorts(graded):
    order = graded[2]["then"]["order"]
    up, down = [int(n) for n in order["diagnoses_up"]], [int(n) for n in order["diagnoses_down"]]
    assert up == sorted(up) and down == sorted(up, reverse=True) and len(up) >= 3


STUDENTS_SORTED = HELPERS + r"""
const rows = () => all('#students tbody tr');
const compare = (x, y) => { const nx = parseFloat(x), ny = parseFloat(y);
  return isNaN(nx) || isNaN(ny) ? x.localeCompare(y) : nx - ny; };
const inOrder = (keys, sign) => keys.every((key, i) => i === 0 || sign * compare(keys[i - 1], key) <= 0);
const sorted = {};
all('#students thead th').forEach((th, k) => {
  const key = tr => tr.cells[k].dataset.sort || tr.cells[k].textContent;
  th.click(); const up = rows().map(key);
  th.click(); const down = rows().map(key);
  sorted[text(th)] = {up: up, down: down, up_in_order: inOrder(up, 1), down_in_order: inOrder(down, -1)};
});
return sorted;
"""


def test_the_students_table_sorts_by_each_column(graded, tmp_path):
    """Each header of the students table, clicked twice: its column in order, then in reverse order
    (numbers as numbers: the score's cell sorts by its data-sort, -1 when not graded)."""
    out, rows, _, _ = graded
    report, _ = open_in_browser(out / "index.html", tmp_path, STUDENTS_SORTED, name="students_sorted",
                                screenshot=False)
    errors = [c["message"] for c in report["console"] if c["level"] == "error"]
    sorted_by = report["facts"]
    assert list(sorted_by) == ["student", "score", "passed", "diagnoses", "error"]
    scores = [float(s) for s in sorted_by["score"]["up"]]
    assert scores == sorted(scores) and len(scores) == 40, (sorted_by["score"]["up"], errors)
    assert [float(s) for s in sorted_by["score"]["down"]] == sorted(scores, reverse=True), errors
    for column, order in sorted_by.items():
        assert order["up_in_order"] and order["down_in_order"], (column, order, errors)
    assert not errors, errors


def test_the_filter_finds_by_name_and_by_diagnosis(graded):
    _, rows, report, _ = graded
    search = report["then"]["search"]
    students = _students(rows)
    for key, found in search.items():
        q = found["query"].lower()
        expected = sorted(r["student"] for r in students
                          if q in r["student"].lower() or q in r["diagnoses"].replace(";", ", ").lower())
        assert sorted(found["rows"]) == sorted(found["figures"]) == expected, key
        assert found["reference"]  # the reference stays to compare with
    assert search["name"]["figures"] == search["name"]["rows"] == ["s07-correct"]
    assert {r["student"] for r in students if r["student"].endswith("-noisy")} <= set(search["word"]["figures"])
    assert search["diagnosis"]["query"] and search["diagnosis"]["figures"]
    assert search["nothing"]["figures"] == search["nothing"]["rows"] == []
    assert len(search["cleared"]["figures"]) == len(search["cleared"]["rows"]) == 40


def test_the_screenshot_at_1280_px_holds_the_histogram_and_the_grid(graded):
    _, _, report, shot = graded
    facts = report["facts"]
    assert facts["layout"]["dpr"] == 1 and facts["layout"]["inner_width"] == WIDTH
    assert facts["layout"]["scroll_width"] <= WIDTH  # nothing runs off the page's right side
    size, colours = screenshot_colours(shot)
    assert size[0] == WIDTH and size[1] == report["viewport"]["height"] == report["screenshot"]["height"]
    assert not report["screenshot"]["uniform"] and len(colours) > 200, len(colours)
    assert inside(facts["histogram"], size) and inside(facts["grid"], size), (facts["histogram"], facts["grid"], size)
    # the bars as painted: the histogram's box holds the bars' blue; the grid's, the thumbnails' colours
    blue = tuple(int(v) for v in facts["bar_colour"][facts["bar_colour"].index("(") + 1:-1].split(","))
    _, in_histogram = screenshot_colours(shot, facts["histogram"])
    assert sum(n for n, c in in_histogram if max(abs(a - b) for a, b in zip(c, blue)) <= 2) > 1000
    _, in_grid = screenshot_colours(shot, facts["grid"])
    assert len(in_grid) > 100


# --- check --class --------------------------------------------------------------------------------

CHECKED = (("ann", "correct.py"), ("ben", "bug_reflect_sign.py"), ("dee", "bug_refract_never_none.py"))


@pytest.fixture(scope="module")
def checked(tmp_path_factory):
    require_browser()
    return opened(once(tmp_path_factory, "check-page-browser", check_and_open), "check_page")


def check_and_open(root):
    folder = root / "class"
    for name, module in CHECKED:
        (folder / name).mkdir(parents=True)
        shutil.copyfile(HERE / "students" / module, folder / name / "raytracer.py")
    (folder / "cy").mkdir()  # no module
    out = root / "out"
    assert main(["check", "--class", str(folder), "--functions", "reflect,refract", "--max-examples", "20",
                 "--out", str(out)]) == 1
    open_in_browser(out / "index.html", root / "browser", CHECK_FACTS, CHECK_ACTIONS, name="check_page")


CHECK_FACTS = HELPERS + r"""
return {
  functions: all('#functions thead th').map(text),
  passed: Object.assign({}, document.getElementById('passed').dataset),
  rows: all('#functions tbody tr').map(tr => ({student: tr.dataset.student, name: text(tr.cells[0]),
    cells: all('td[data-status]', tr).map(td => ({status: td.dataset.status, held: td.dataset.held,
      laws: td.dataset.laws,
      shown: text(td), href: td.querySelector('a') && td.querySelector('a').href,
      colour: getComputedStyle(td).backgroundColor}))})),
  links: all('a').map(a => a.href),
  resources: performance.getEntriesByType('resource').map(e => e.name),
  table: box(document.getElementById('functions')),
  layout: layout(),
};
"""

CHECK_ACTIONS = HELPERS + r"""
const names = () => all('#functions tbody tr').map(tr => tr.dataset.student);
const header = all('#functions thead th');
const order = {};
header[0].click(); order.up = names();
header[0].click(); order.down = names();
header[1].click(); order.score = all('#functions tbody tr').map(tr => text(tr.cells[1]));
const filter = document.getElementById('filter');
filter.value = 'ann'; filter.dispatchEvent(new Event('input', {bubbles: true}));
const found = all('#functions tbody tr').filter(shown).map(tr => tr.dataset.student);
return {order: order, found: found};
"""


def test_the_check_page_shows_functions_by_students(checked):
    out, rows, report, _ = checked
    facts = report["facts"]
    by = {r["student"]: r for r in rows}
    assert facts["functions"] == ["student", "score", "reflect", "refract", "error"]
    assert sorted(r["student"] for r in facts["rows"]) == sorted(by) == ["ann", "ben", "cy", "dee"]
    assert all(r["name"] == r["student"] for r in facts["rows"])
    assert facts["passed"] == {"passed": str(sum(r["passed"] == "True" for r in rows)), "students": "4"}
    for row in facts["rows"]:
        failed = [name for name, cell in zip(("reflect", "refract"), row["cells"]) if cell["status"] == "failed"]
        assert failed == list(filter(None, by[row["student"]]["functions_failed"].split(";"))), row
        for cell in row["cells"]:
            if cell["status"] == "absent":
                assert cell["href"] is None and cell["shown"] == "–"
                continue
            if cell["laws"] == "0":  # no law judged: a required function not defined, or failed before any law
                assert cell["status"] == "failed" and cell["shown"] in ("not defined", "failed"), cell
            else:
                assert cell["shown"] == f"{cell['held']}/{cell['laws']}"
            assert (cell["status"] == "passed") == (cell["href"] is None)
            if cell["status"] == "passed":
                assert cell["held"] == cell["laws"] != "0"
            else:  # a law that failed, or a function not defined (no laws checked: 0/0)
                assert int(cell["held"]) < int(cell["laws"]) or cell["laws"] == "0"
            # green and red as the browser paints them
            assert cell["colour"] == ("rgb(216, 243, 220)" if cell["status"] == "passed" else "rgb(255, 214, 214)")
    cells = {r["student"]: [c["status"] for c in r["cells"]] for r in facts["rows"]}
    assert cells["ann"] == ["passed", "passed"] and cells["cy"] == ["absent", "absent"]
    assert "failed" in cells["ben"] and "failed" in cells["dee"]


def test_the_check_pages_failures_link_to_their_counterexamples(checked):
    out, _, report, _ = checked
    links = report["facts"]["links"]
    assert len(links) >= 2
    for row in report["facts"]["rows"]:
        for name, cell in zip(("reflect", "refract"), row["cells"]):
            if cell["href"]:
                path = target(cell["href"])
                assert path.parent == out.resolve() and path.is_file(), cell["href"]
                failing = json.loads(path.read_text(encoding="utf-8"))["functions"][name]
                assert failing["passed"] is False  # the report shows this function failing
    assert sorted(links) == sorted(c["href"] for r in report["facts"]["rows"] for c in r["cells"] if c["href"])
    requested_only_its_own_files(report, out)


def test_the_check_page_sorts_filters_and_fits_1280_px(checked):
    _, _, report, shot = checked
    then, facts = report["then"], report["facts"]
    assert then["order"]["up"] == ["ann", "ben", "cy", "dee"] and then["order"]["down"] == ["dee", "cy", "ben", "ann"]
    assert then["found"] == ["ann"]
    assert facts["layout"]["scroll_width"] <= WIDTH and facts["layout"]["dpr"] == 1
    size, colours = screenshot_colours(shot)
    assert size[0] == WIDTH and not report["screenshot"]["uniform"] and len(colours) > 20
    assert inside(facts["table"], size), (facts["table"], size)
    _, in_table = screenshot_colours(shot, facts["table"])
    painted = {c for _, c in in_table}
    assert (216, 243, 220) in painted and (255, 214, 214) in painted  # a green cell and a red one on screen
