"""The class at a glance: `grade --class` writes DIR/index.html, one self-contained page that opens
from disk: how many passed and the score histogram, each diagnosis with how many students got it
and who, every student's image as a small thumbnail beside the reference's with the diagnosis under
it, and a table that sorts and filters. Thumbnails are degraded as the student reports' reference
is (a quarter of the resolution, 16 levels: `reports.reference_png`), so the page holds nothing
that grades well if a student gets hold of it. Student text (names, messages) is escaped; the
page's one script is its own (sorting and the filter), and it loads nothing.
"""

import base64
import html
import os

BINS = 10  # the histogram's bars: scores 0-10, 10-20, ..., 90-100 (100 in the last)
THUMB_SUFFIX = ".thumb.png"

_SCRIPT = """
document.querySelectorAll("table.sortable").forEach(function (table) {
 table.querySelectorAll("th").forEach(function (th, col) {  // (the column within its own table)
  th.addEventListener("click", function () {
    var body = th.closest("table").tBodies[0], rows = Array.from(body.rows);
    var up = th.dataset.order !== "up"; th.dataset.order = up ? "up" : "down";
    rows.sort(function (a, b) {
      var x = a.cells[col].dataset.sort || a.cells[col].textContent, y = b.cells[col].dataset.sort || b.cells[col].textContent;
      var nx = parseFloat(x), ny = parseFloat(y);
      var c = (isNaN(nx) || isNaN(ny)) ? x.localeCompare(y) : nx - ny;
      return up ? c : -c;
    });
    rows.forEach(function (r) { body.appendChild(r); });
  });
 });
});
document.getElementById("filter").addEventListener("input", function (e) {
  var q = e.target.value.toLowerCase();
  document.querySelectorAll("[data-search]").forEach(function (el) {
    el.style.display = el.dataset.search.toLowerCase().indexOf(q) >= 0 ? "" : "none";
  });
});
"""


def _score(row):
    try:
        return float(row["score"])
    except (TypeError, ValueError):
        return None  # not graded (the grader, not the student, failed)


def histogram(rows):
    """Counts of graded students per score bin (BINS bins over 0-100, 100 in the last)."""
    counts = [0] * BINS
    for row in rows:
        s = _score(row)
        if s is not None:
            counts[min(int(s // (100 / BINS)), BINS - 1)] += 1
    return counts


def diagnosis_counts(rows):
    """{diagnosis: [students]} of the rows, most frequent first."""
    found = {}
    for row in rows:
        for d in filter(None, str(row.get("diagnoses") or "").split(";")):
            found.setdefault(d, []).append(row["student"])
    return dict(sorted(found.items(), key=lambda item: (-len(item[1]), item[0])))


def _img(data, alt, width=None):
    if data is None:
        return f"<div class='noimg'>{html.escape(alt)}</div>"
    style = f" style='width:{width}px'" if width else ""
    return (f"<img src='data:image/png;base64,{base64.b64encode(data).decode('ascii')}' alt='{html.escape(alt)}'"
            f"{style}>")


def _thumb(folder, stem):
    path = os.path.join(folder, stem + THUMB_SUFFIX)
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError:
        return None


def class_page(rows, stems, folder, reference_png, title="gi-oracle grade --class"):
    """The page's HTML. rows: the summary's rows (student, passed, score, diagnoses, error); stems:
    {student: the name of their report files in `folder`}; reference_png: the reference's thumbnail."""
    esc = html.escape
    graded = [r for r in rows if _score(r) is not None]
    passed = sum(1 for r in graded if r.get("passed") is True or r.get("passed") == "True")
    counts = histogram(rows)
    top = max(counts + [1])
    bars = "".join(
        f"<div class='bar' data-bin='{k * 100 // BINS}-{(k + 1) * 100 // BINS}' data-count='{n}'>"
        f"<span style='height:{120 * n / top:.0f}px'></span><em>{n}</em><small>{k * 100 // BINS}</small></div>"
        for k, n in enumerate(counts))
    link = lambda student: f"<a href='{esc(stems.get(student, ''))}.html'>{esc(student)}</a>"
    diagnoses = "".join(
        f"<tr data-diagnosis='{esc(d)}' data-count='{len(who)}'><td>{esc(d)}</td><td>{len(who)}</td>"
        f"<td>{', '.join(link(s) for s in who)}</td></tr>" for d, who in diagnosis_counts(rows).items())
    order = sorted(rows, key=lambda r: (_score(r) if _score(r) is not None else -1, str(r["student"])))
    cells = []
    for r in order:
        student, stem = r["student"], stems.get(r["student"], "")
        words = str(r.get("diagnoses") or "").replace(";", ", ") or ("passed" if _score(r) == 100 else "")
        score = "not graded" if _score(r) is None else f"{_score(r):.0f}"
        cells.append(f"<figure data-search='{esc(student)} {esc(words)}' data-student='{esc(student)}'>"
                     f"<a href='{esc(stem)}.html'>{_img(_thumb(folder, stem), 'no image')}</a>"
                     f"<figcaption><b>{esc(student)}</b> {esc(score)}<br>{esc(words or str(r.get('error') or ''))}"
                     "</figcaption></figure>")
    table = "".join(
        f"<tr data-search='{esc(r['student'])} {esc(str(r.get('diagnoses') or ''))}'><td>{link(r['student'])}</td>"
        f"<td data-sort='{_score(r) if _score(r) is not None else -1}'>"
        f"{'not graded' if _score(r) is None else f'{_score(r):.2f}'}</td>"
        f"<td>{'yes' if r.get('passed') is True or r.get('passed') == 'True' else 'no'}</td>"
        f"<td>{esc(str(r.get('diagnoses') or '').replace(';', ', '))}</td><td>{esc(str(r.get('error') or ''))}</td></tr>"
        for r in sorted(rows, key=lambda r: str(r["student"])))
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'">
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; color: #222; max-width: 1600px; }}
#histogram {{ display: flex; align-items: flex-end; gap: 6px; height: 170px; }}
.bar {{ display: flex; flex-direction: column; align-items: center; width: 48px; }}
.bar span {{ display: block; width: 40px; background: #4a7bd0; }} .bar small {{ color: #666; }}
#grid {{ display: flex; flex-wrap: wrap; gap: 10px; }} figure {{ margin: 0; width: 140px; font-size: .85em; }}
figure img, .noimg {{ width: 128px; image-rendering: pixelated; }} .noimg {{ height: 96px; background: #eee; }}
table {{ border-collapse: collapse; margin: 1em 0; }} td, th {{ border: 1px solid #ccc; padding: .3em .6em; }}
th {{ cursor: pointer; background: #f3f3f3; }}
</style></head><body>
<h1>{esc(title)}</h1>
<p id="passed" data-passed="{passed}" data-students="{len(rows)}" data-graded="{len(graded)}">
{passed} of {len(rows)} students passed{'' if len(graded) == len(rows) else f' ({len(rows) - len(graded)} not graded)'}.</p>
<h2>Scores</h2><div id="histogram">{bars}</div>
<h2>Diagnoses</h2>
<table id="diagnoses" class="sortable"><thead><tr><th>diagnosis</th><th>students</th><th>who</th></tr></thead>
<tbody>{diagnoses}</tbody></table>
<h2>Images</h2><p><input id="filter" placeholder="filter by name or diagnosis"></p>
<div id="grid"><figure><div>{_img(reference_png, 'the reference')}</div><figcaption><b>the reference</b>
(reduced)</figcaption></figure>{''.join(cells)}</div>
<h2>Students</h2>
<table id="students" class="sortable"><thead><tr><th>student</th><th>score</th><th>passed</th><th>diagnoses</th>
<th>error</th></tr></thead><tbody>{table}</tbody></table>
<script>{_SCRIPT}</script>
</body></html>
"""


def write_class_page(rows, stems, folder, reference_png, title="gi-oracle grade --class"):
    """DIR/index.html (written whole: reports._write_text); returns its path."""
    from .reports import _write_text

    path = os.path.join(folder, "index.html")
    _write_text(path, class_page(rows, stems, folder, reference_png, title))
    return path


def check_class_page(rows, reports, title="gi-oracle check --class"):
    """The page of `check --class`: how many passed, then functions × students, each cell the laws that
    held of the function's laws, a failed cell linking to the student's report (its counterexample).
    rows: the summary's rows; reports: {student: (the report's file name in the page's folder, its JSON)}."""
    esc = html.escape
    functions = []
    for _, report in reports.values():
        for name in (report or {}).get("functions", {}):
            if name not in functions:
                functions.append(name)
    passed = sum(1 for r in rows if r.get("passed") is True)
    head = "".join(f"<th>{esc(f)}</th>" for f in functions)
    body = []
    for r in sorted(rows, key=lambda r: str(r["student"])):
        file, report = reports.get(r["student"], (None, None))
        cells = []
        for name in functions:
            fn = ((report or {}).get("functions") or {}).get(name)
            if not fn or fn.get("passed") is None:
                cells.append("<td class='absent' data-status='absent'>–</td>")
                continue
            laws = [p for p in fn.get("properties", []) if p.get("required", True)]
            held = sum(1 for p in laws if p.get("passed"))
            failed = [p["name"] for p in laws if p.get("status") == "failed"]
            # (no law judged: a required function not defined, or one that failed before any law)
            text = f"{held}/{len(laws)}" if laws else ("not defined" if fn.get("status") == "absent" else "failed")
            if fn.get("passed"):
                cells.append(f"<td class='ok' data-status='passed' data-held='{held}' data-laws='{len(laws)}'>{text}</td>")
            else:
                title_text = esc("failed: " + ", ".join(failed)) if failed else esc(fn.get("status", "failed"))
                cells.append(f"<td class='bad' data-status='failed' data-held='{held}' data-laws='{len(laws)}' "
                             f"title='{title_text}'><a href='{esc(file)}'>{text}</a></td>")
        score = f"{r.get('score', '')}/{r.get('max_score', '')}" if r.get("max_score") not in ("", None) else "–"
        body.append(f"<tr data-search='{esc(str(r['student']))}' data-student='{esc(str(r['student']))}'>"
                    f"<td>{esc(str(r['student']))}</td><td>{esc(score)}</td>{''.join(cells)}"
                    f"<td>{esc(str(r.get('error') or ''))}</td></tr>")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; style-src 'unsafe-inline'; script-src 'unsafe-inline'">
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; }} td, th {{ border: 1px solid #ccc; padding: .3em .6em; text-align: center; }}
th {{ cursor: pointer; background: #f3f3f3; }} .ok {{ background: #d8f3dc; }} .bad {{ background: #ffd6d6; }}
.absent {{ color: #999; }}
</style></head><body>
<h1>{esc(title)}</h1>
<p id="passed" data-passed="{passed}" data-students="{len(rows)}">{passed} of {len(rows)} students passed.
Each cell: the laws that held of the function's laws; a red cell links to the report with its counterexample.</p>
<p><input id="filter" placeholder="filter by name"></p>
<table id="functions" class="sortable"><thead><tr><th>student</th><th>score</th>{head}<th>error</th></tr></thead>
<tbody>{''.join(body)}</tbody></table>
<script>{_SCRIPT}</script>
</body></html>
"""
