"""Grading reports: the JSON of docs/grading_output.md §JSON, Gradescope's results.json, one HTML page per student,
and a CSV summary for a class.

Gradescope's format (https://gradescope-autograders.readthedocs.io/en/latest/specs/): top-level
`score`, `max_score`, `output`, `visibility`, `tests`: [{name, score, max_score, status
('passed' | 'failed'), output, visibility}]. The HTML page is self-contained: the images are
inline base64 PNGs, so it can be mailed or uploaded as one file.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import os

import numpy as np

from gi_oracle.images import srgb_encode

from .grading import GradeResult

CSV_FIELDS = ("student", "file", "passed", "score", "diagnoses", "rmse", "relmse", "ssim", "flip",
              "mean_delta_e2000", "equivalent_spp", "error")


# --- JSON -----------------------------------------------------------------------------------

def write_json(result: GradeResult, path):
    _write_text(path, json.dumps(result.to_json(), indent=2, allow_nan=False) + "\n")


# --- Gradescope -----------------------------------------------------------------------------

def gradescope(result: GradeResult, *, visibility="visible", max_score=100.0):
    """Gradescope's results.json as a dict; the tests are the grade's checks, scaled to max_score.
    A test's status follows its points: "passed" with full points only (Gradescope shows a passed
    test in green, which 0 of 15 points is not)."""
    scale = max_score / 100.0
    tests = [{"name": c.name.replace("_", " "), "score": round(c.score * scale, 2),
              "max_score": round(c.max_score * scale, 2), "status": "passed" if _full(c) else "failed",
              "output": c.output, "visibility": visibility} for c in result.checks]
    return {"score": round(result.score * scale, 2), "max_score": float(max_score),
            "output": summary_text(result), "visibility": visibility, "tests": tests}


def _full(check):
    return bool(check.passed) and check.score >= check.max_score


def write_gradescope(result: GradeResult, path, **kwargs):
    _write_text(path, json.dumps(gradescope(result, **kwargs), indent=2, allow_nan=False) + "\n")


def summary_text(result: GradeResult):
    head = f"{'PASSED' if result.passed else 'FAILED'}: {result.score:.0f}/100"
    lines = [head] + [f"- {line}" for line in result.explain()]
    return "\n".join(lines)


# --- HTML -----------------------------------------------------------------------------------

_MAGMA = np.array([[0.001, 0.000, 0.014], [0.231, 0.060, 0.439], [0.550, 0.161, 0.506],
                   [0.868, 0.288, 0.409], [0.994, 0.624, 0.427], [0.987, 0.991, 0.750]])


def heat_map(error):
    """(H, W) error in [0, 1] → (H, W, 3) uint8 through a magma-like colour map."""
    e = np.clip(np.nan_to_num(np.asarray(error, np.float64)), 0, 1) * (len(_MAGMA) - 1)
    i = np.minimum(e.astype(int), len(_MAGMA) - 2)
    f = (e - i)[..., None]
    return np.rint(255 * ((1 - f) * _MAGMA[i] + f * _MAGMA[i + 1])).astype(np.uint8)


def display_png(rgb):
    """Linear radiance → sRGB 8-bit PNG bytes (clipped, as a viewer shows it)."""
    return png_bytes(np.rint(srgb_encode(np.nan_to_num(rgb)) * 255).astype(np.uint8))


REFERENCE_REDUCTION = 4  # the reference is shown at a quarter of its width and height ...
REFERENCE_LEVELS = 16  # ... in 16 levels of sRGB per channel: enough to see, nothing to hand in


def reduced(rgb, factor=REFERENCE_REDUCTION):
    """The mean of each factor×factor tile (the last partial tiles included)."""
    rgb = np.nan_to_num(np.asarray(rgb, np.float64))
    h, w = rgb.shape[:2]
    by, bx = -(-h // factor), -(-w // factor)
    pad = [(0, by * factor - h), (0, bx * factor - w)] + [(0, 0)] * (rgb.ndim - 2)
    ones = np.pad(np.ones((h, w) + rgb.shape[2:]), pad)
    sums = np.pad(rgb, pad).reshape(by, factor, bx, factor, *rgb.shape[2:]).sum(axis=(1, 3))
    return sums / ones.reshape(by, factor, bx, factor, *rgb.shape[2:]).sum(axis=(1, 3))


def reference_png(rgb):
    """The reference as a student's report shows it: a quarter of the resolution, 16 sRGB levels.
    The student's page must hold nothing that grades well when handed in (an upsampled copy of
    this fails the grade: tests/test_grading_reports.py pulls every image out of a report)."""
    v = srgb_encode(np.clip(reduced(rgb), 0, 1))
    steps = REFERENCE_LEVELS - 1
    return png_bytes(np.rint(np.rint(v * steps) / steps * 255).astype(np.uint8))


def png_bytes(code):
    from PIL import Image as PILImage

    buf = io.BytesIO()
    PILImage.fromarray(np.ascontiguousarray(code), "RGB").save(buf, format="PNG")
    return buf.getvalue()


def _img_tag(png, alt, width):
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(alt)}" '
            f'style="width:{width}px"><figcaption>{html.escape(alt)}</figcaption></figure>')


def html_report(result: GradeResult, title="gi-oracle grade", reload_s=None):
    """One self-contained HTML page: verdict, diagnoses in words, the submission, the reference
    (reduced: `reference_png`) and an error heat map (reduced too: with a flat image it would map
    the reference), each check in words, the metrics."""
    esc = html.escape
    verdict = "passed" if result.passed else "failed"
    figures = ""
    if result.submission is not None and result.reference is not None:
        h, w = result.reference.shape[:2]
        width = int(min(480, max(240, w)))
        figures = "".join([
            _img_tag(display_png(result.submission), "your image", width),
            _img_tag(reference_png(result.reference), "the reference (reduced)", width),
            _img_tag(png_bytes(heat_map(reduced(result.error_map))), "error (FLIP: black none, yellow large; reduced)",
                     width),
        ])
    diag = "".join(f"<li><b>{esc(d)}</b>: {esc(result.sentence(d))}</li>" for d in result.diagnoses)
    diag = f"<ul>{diag}</ul>" if diag else "<p>None: nothing is wrong.</p>"
    rows = "".join(
        f"<tr class='{_mark(c)[1]}'><td>{_mark(c)[0]}</td><td>{esc(c.name)}</td>"
        f"<td>{c.score:g} / {c.max_score:g}{' (partial)' if _mark(c)[1] == 'partial' else ''}</td>"
        f"<td>{esc(c.output)}</td></tr>" for c in result.checks)
    if result.score_if_fixed is not None:
        diag += (f"<p class='fix'>Fix {esc(', '.join(result.fixed))} and you get "
                 f"<b>{result.score_if_fixed:.0f} / 100</b>.</p>")
    metrics = "".join(f"<tr><td>{esc(k)}</td><td>{_fmt(v)}</td></tr>" for k, v in result.metrics.items())
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">{_reload(reload_s)}<title>{esc(title)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; max-width: 1600px; color: #222; }}
.verdict {{ font-size: 1.4em; padding: .4em .8em; display: inline-block; border-radius: 6px; }}
.passed {{ background: #d8f3dc; }} .failed {{ background: #ffd6d6; }}
figure {{ display: inline-block; margin: 0 1em 1em 0; }}
img {{ image-rendering: pixelated; border: 1px solid #999; }}
table {{ border-collapse: collapse; margin: 1em 0; }} td, th {{ border: 1px solid #ccc; padding: .3em .6em; vertical-align: top; }}
tr.ok td:first-child {{ color: #1b7f3b; }} tr.bad td:first-child {{ color: #b00020; }}
tr.partial td:first-child {{ color: #b86e00; }} .fix {{ font-weight: 500; }}
</style></head><body>
<h1>{esc(title)}</h1>
<p class="verdict {verdict}">{verdict.upper()} — {result.score:.0f} / 100</p>
<h2>What is wrong</h2>{diag}
<h2>Images</h2>{figures}{noise_chart(result)}
<h2>Checks</h2><table><tr><th></th><th>check</th><th>points</th><th>what it found</th></tr>{rows}</table>
<h2>Metrics</h2><table>{metrics}</table>
<p><small>Images are shown sRGB-encoded and clipped to [0, 1]; the reference and the error map at a quarter of the
resolution (the reference in 16 levels); the comparison itself is in linear radiance at full resolution.</small></p>
</body></html>
"""


def _mark(check):
    """(symbol, class): ✓ only with full points, ◐ for partial points, ✗ for none."""
    if _full(check):
        return "✓", "ok"
    return ("◐", "partial") if check.score > 0 else ("✗", "bad")


def _fmt(v):
    if v is None:
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.4g}"


def noise_chart(result, width=420, height=220):
    """For a Monte Carlo grade, an SVG of the oracle's noise against its samples per pixel,
    σ(n) = σ_yours · √(n_yours / n) (the student's image has the oracle's noise at n_yours, its
    equivalent spp), with the student's image on the curve and the least spp that passes marked.
    Empty where the grade measured no equivalent spp (a deterministic method, an ungraded image)."""
    m = result.metrics
    n, sigma = m.get("equivalent_spp"), m.get("noise_sigma_relative")
    least = m.get("min_spp")
    if not all(isinstance(v, (int, float)) and np.isfinite(v) and v > 0 for v in (n, sigma, least)):
        return ""  # a deterministic method (no min_spp), or no noise measured
    lo, hi = 0.5, max(4096.0, 4 * n)
    pad_l, pad_b, pad_t, pad_r = 56, 36, 12, 12
    s_lo, s_hi = sigma * np.sqrt(n / hi), sigma * np.sqrt(n / lo)
    x = lambda v: pad_l + (width - pad_l - pad_r) * (np.log(v) - np.log(lo)) / (np.log(hi) - np.log(lo))
    y = lambda v: pad_t + (height - pad_t - pad_b) * (np.log(s_hi) - np.log(v)) / (np.log(s_hi) - np.log(s_lo))
    curve = " ".join(f"{x(v):.1f},{y(sigma * np.sqrt(n / v)):.1f}" for v in np.geomspace(lo, hi, 48))
    ticks = "".join(f"<line x1='{x(v):.1f}' y1='{height - pad_b}' x2='{x(v):.1f}' y2='{height - pad_b + 4}' "
                    f"stroke='#444'/><text x='{x(v):.1f}' y='{height - pad_b + 16}' text-anchor='middle'>{v:g}</text>"
                    for v in (1, 4, 16, 64, 256, 1024, 4096) if lo <= v <= hi)
    need = (
        f"<line id='least' x1='{x(least):.1f}' y1='{pad_t}' x2='{x(least):.1f}' y2='{height - pad_b}' "
        f"stroke='#c33' stroke-dasharray='4 3'/><text x='{x(least) + 4:.1f}' y='{pad_t + 12}' fill='#c33'>"
        f"{least:g} spp needed</text>")
    at_least = " or more" if m.get("equivalent_spp_at_least") else ""
    return (f"<h2>Noise</h2><p>Your image's noise is the oracle's at {n:.3g}{at_least} samples per pixel "
            f"(σ = {100 * sigma:.3g} % of the mean radiance).</p>"
            f"<svg id='noise' width='{width}' height='{height}' "
            f"font-size='11' font-family='system-ui, sans-serif' data-spp='{n:.6g}' data-sigma='{sigma:.6g}'>"
            f"<line x1='{pad_l}' y1='{height - pad_b}' x2='{width - pad_r}' y2='{height - pad_b}' stroke='#444'/>"
            f"<line x1='{pad_l}' y1='{pad_t}' x2='{pad_l}' y2='{height - pad_b}' stroke='#444'/>{ticks}"
            f"<text x='{(width + pad_l) / 2:.0f}' y='{height - 4}' text-anchor='middle'>samples per pixel of the "
            f"oracle</text><text x='12' y='{(height - pad_b) / 2:.0f}' transform='rotate(-90 12 "
            f"{(height - pad_b) / 2:.0f})' text-anchor='middle'>noise σ (log)</text>"
            f"<polyline points='{curve}' fill='none' stroke='#4a7bd0' stroke-width='2'/>{need}"
            f"<circle id='yours' cx='{x(n):.1f}' cy='{y(sigma):.1f}' r='5' fill='#e89b2a'/>"
            f"<text x='{x(n) + 8:.1f}' y='{y(sigma) - 8:.1f}'>your image</text></svg>")


def _reload(seconds):
    """A page that reloads itself every `seconds` (grade --watch keeps it current), or none."""
    return "" if seconds is None else f'<meta http-equiv="refresh" content="{float(seconds):g}">'


def write_html(result: GradeResult, path, title="gi-oracle grade", reload_s=None):
    _write_text(path, html_report(result, title, reload_s))


# --- CSV (a class) --------------------------------------------------------------------------

def csv_row(student, file, result: GradeResult | None, error=""):
    row = {"student": student, "file": str(file), "passed": False, "score": 0, "diagnoses": "", "error": error}
    if result is not None:
        row.update(passed=bool(result.passed), score=round(float(result.score), 2),
                   diagnoses=";".join(result.diagnoses))
        for key in ("rmse", "relmse", "ssim", "flip", "mean_delta_e2000", "equivalent_spp"):
            v = result.metrics.get(key)
            row[key] = "" if v is None or not np.isfinite(v) else f"{float(v):.6g}"
    return row


def write_csv(rows, path):
    """The class summary; student-chosen text (folder and file names, messages that quote them)
    is made safe for a terminal and a spreadsheet (`safe_cell`)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: safe_cell(v) if isinstance(v, str) else v for k, v in row.items()})


MAX_CELL = 500  # characters of one CSV cell


def safe_cell(text, limit=MAX_CELL):
    """Control characters as escapes (no terminal escape code survives), at most `limit`
    characters, and a leading quote before =, +, -, @ (a spreadsheet would run the cell as a formula)."""
    text = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)
    if len(text) > limit:
        text = text[:limit - 1] + "…"
    return "'" + text if text[:1] in ("=", "+", "-", "@") else text


def write_bytes(path, data):
    """A binary file written whole (a thumbnail of the class page)."""
    _write_text(path, data)


def _write_text(path, text):
    """Write a report whole or not at all (a reader, or a page reloading itself, never sees half of one)."""
    from gi_oracle.cache import write_whole

    write_whole(path, text if isinstance(text, bytes) else text.encode("utf-8"), mode=0o666)
