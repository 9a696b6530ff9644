#!/usr/bin/env python3
"""A page opened in a real browser, headless: Chromium inside QtWebEngine (PyQt6-WebEngine), with
no display, no GPU and no sandbox (the tests run as root in containers). A helper of
tests/test_class_page_browser.py, not a test module (pytest collects test_*.py only).

    python tests/browser_probe.py PAGE.html REPORT.json [--png SHOT.png] [--js FACTS.js]
        [--then ACTIONS.js] [--width 1280] [--height 900] [--full-page] [--timeout 60]

Loads PAGE.html from disk (file://) and, once it has loaded:

1. with --full-page, makes the view as tall as the page (at most MAX_HEIGHT px), so that the
   screenshot holds all of it;
2. evaluates FACTS.js, the body of a function whose return value (anything JSON can hold) is the
   report's "facts": what the page's DOM says before anyone touches it (default: DOM_FACTS);
3. polls view.grab() until a frame is painted (not one colour) and has not changed for --quiet-ms,
   and saves it as SHOT.png;
4. evaluates ACTIONS.js (the same kind of function body: click, type, then read the DOM again),
   whose value is the report's "then".

REPORT.json: ok, load_ok, error, facts, then, viewport {width, height}, requests (every URL the
page asked for, seen by a QWebEngineUrlRequestInterceptor; data: URLs never reach it), blocked (the
requests refused: any scheme but file, data and qrc, so a page that reaches for the network is
seen doing it and gets nothing), console (every console message, uncaught JS errors at level
"error"), screenshot {path, saved, width, height, uniform, polls, changes_ms, settle_ms}, timings.
A script that throws gives {"error": ..., "stack": ...} in place of its value.

Exit status 0 when the page loaded and the screenshot (if asked for) was saved, 1 otherwise (the
report says why), 3 when PyQt6-WebEngine cannot be imported. QtWebEngine can be started once per
process: run this as a subprocess, one page each. Point TMPDIR, XDG_RUNTIME_DIR and the XDG_*
folders at a temporary folder: the profile is off the record (no cache, no cookies on disk).
"""

import argparse
import json
import os
import sys
import time

T0 = time.monotonic()
MAX_HEIGHT = 12000  # px of a --full-page view (Chromium's largest texture is 16384)

# Before Qt is imported: no display, no GPU, no sandbox (which refuses to run as root).
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("QTWEBENGINE_DISABLE_SANDBOX", "1")
os.environ.setdefault("QTWEBENGINE_CHROMIUM_FLAGS",
                      "--no-sandbox --disable-gpu --disable-gpu-compositing --disable-dev-shm-usage --no-first-run")
os.environ.setdefault("QT_QUICK_BACKEND", "software")
os.environ.setdefault("QT_LOGGING_RULES", "qt.webenginecontext.debug=false")
if "XDG_RUNTIME_DIR" not in os.environ:  # else Qt warns and makes /tmp/runtime-root
    import atexit
    import shutil
    import tempfile

    _runtime = tempfile.mkdtemp(prefix="qtwe-runtime-")
    os.environ["XDG_RUNTIME_DIR"] = _runtime
    atexit.register(shutil.rmtree, _runtime, True)

try:
    from PyQt6 import sip
    from PyQt6.QtCore import QCoreApplication, Qt, QTimer, QUrl
    from PyQt6.QtWebEngineCore import (QWebEnginePage, QWebEngineProfile, QWebEngineSettings,
                                       QWebEngineUrlRequestInterceptor)
except ImportError as e:
    print(f"browser_probe: PyQt6-WebEngine cannot be imported ({e}); it is in the test extra: "
          "pip install 'PyQt6>=6.7' 'PyQt6-WebEngine>=6.7'", file=sys.stderr)
    sys.exit(3)

# Software GL and shared contexts: asked for before the QApplication exists.
QCoreApplication.setAttribute(Qt.ApplicationAttribute.AA_ShareOpenGLContexts)
QCoreApplication.setAttribute(Qt.ApplicationAttribute.AA_UseSoftwareOpenGL)

from PyQt6.QtWebEngineWidgets import QWebEngineView  # noqa: E402
from PyQt6.QtWidgets import QApplication  # noqa: E402

DOM_FACTS = r"""
return {
  title: document.title,
  hrefs: Array.from(document.querySelectorAll('a'), a => a.href),
  images: Array.from(document.images, i => ({complete: i.complete, naturalWidth: i.naturalWidth})),
  resources: performance.getEntriesByType('resource').map(e => e.name),
  scroll_height: document.documentElement.scrollHeight,
  inner_width: window.innerWidth,
};
"""

LEVELS = {
    QWebEnginePage.JavaScriptConsoleMessageLevel.InfoMessageLevel: "info",
    QWebEnginePage.JavaScriptConsoleMessageLevel.WarningMessageLevel: "warning",
    QWebEnginePage.JavaScriptConsoleMessageLevel.ErrorMessageLevel: "error",
}


def wrapped(body):
    """A function body as one expression whose value is a JSON string: its return value, or the error."""
    return ("(() => { try { const value = (function () {\n" + body + "\n})();"
            " return JSON.stringify({value: value === undefined ? null : value}); }"
            " catch (e) { return JSON.stringify({error: String(e), stack: String(e && e.stack)}); } })()")


def unwrapped(result):
    try:
        got = json.loads(result)
    except (TypeError, ValueError):
        return {"error": f"the script gave no JSON: {result!r}"}
    return got["value"] if "value" in got else got


class Interceptor(QWebEngineUrlRequestInterceptor):
    """Every request, recorded; any but file:, data: and qrc: refused."""

    ALLOW = {"file", "data", "qrc"}

    def __init__(self):
        super().__init__()
        self.requests, self.blocked = [], []

    def interceptRequest(self, info):
        url = info.requestUrl()
        self.requests.append({"url": url.toString(), "method": bytes(info.requestMethod().data()).decode(),
                              "type": info.resourceType().name})
        if url.scheme() not in self.ALLOW:
            info.block(True)
            self.blocked.append(url.toString())


class Page(QWebEnginePage):
    def __init__(self, profile, parent=None):
        super().__init__(profile, parent)
        self.console = []

    def javaScriptConsoleMessage(self, level, message, line, source):
        self.console.append({"level": LEVELS.get(level, str(level)), "message": message, "line": line,
                             "source": source})


def _bytes(image):
    return image.constBits().asstring(image.sizeInBytes())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("page")
    ap.add_argument("report")
    ap.add_argument("--png", help="where the screenshot goes (none without it)")
    ap.add_argument("--js", help="a file: the body of a function whose value is the report's facts")
    ap.add_argument("--then", help="a file: the same, evaluated after the screenshot (clicks, typing)")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=900)
    ap.add_argument("--full-page", action="store_true", help="make the view as tall as the page")
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--poll-ms", type=int, default=50)
    ap.add_argument("--quiet-ms", type=int, default=1000,
                    help="the screenshot is the first frame unchanged this long (not one colour)")
    ap.add_argument("--settle-max-ms", type=int, default=15000,
                    help="after this long, take the frame there is (a blank page stays blank)")
    args = ap.parse_args(argv)
    facts_js = wrapped(open(args.js, encoding="utf-8").read() if args.js else DOM_FACTS)
    then_js = wrapped(open(args.then, encoding="utf-8").read()) if args.then else None

    app = QApplication([sys.argv[0]])
    profile = QWebEngineProfile(app)  # no name: off the record
    interceptor = Interceptor()
    profile.setUrlRequestInterceptor(interceptor)
    page = Page(profile, app)
    settings = page.settings()
    settings.setAttribute(QWebEngineSettings.WebAttribute.LocalContentCanAccessFileUrls, True)
    # remote requests reach the interceptor (which records and refuses them) instead of being
    # dropped unseen by Chromium
    settings.setAttribute(QWebEngineSettings.WebAttribute.LocalContentCanAccessRemoteUrls, True)
    settings.setAttribute(QWebEngineSettings.WebAttribute.ShowScrollBars, False)
    view = QWebEngineView()
    view.setPage(page)
    view.setAttribute(Qt.WidgetAttribute.WA_DontShowOnScreen, True)
    view.resize(args.width, args.height)
    view.show()

    report = {"ok": False, "load_ok": None, "error": None, "facts": None, "then": None,
              "viewport": {"width": args.width, "height": args.height}, "requests": interceptor.requests,
              "blocked": interceptor.blocked, "console": page.console, "screenshot": None, "timings": {}}
    done = {"finished": False}

    def mark(name):
        report["timings"][name] = round(time.monotonic() - T0, 3)

    def finish(code, error=None):
        if done["finished"]:
            return
        done["finished"] = True
        if error and not report["error"]:
            report["error"] = error
        watchdog.stop()
        mark("total_s")
        with open(args.report, "w", encoding="utf-8") as f:
            json.dump(report, f, indent=1)
        app.exit(code)

    watchdog = QTimer(singleShot=True, interval=int(args.timeout * 1000))
    watchdog.timeout.connect(lambda: finish(1, f"timed out after {args.timeout:g} s"))
    watchdog.start()
    page.renderProcessTerminated.connect(
        lambda status, code: finish(1, f"the render process ended ({status.name}, {code})"))

    def frames_then(then):  # a couple of frames drawn, then `then`
        page.runJavaScript("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(1))))",
                           lambda _=None: QTimer.singleShot(args.poll_ms, then))

    def on_load(ok):
        report["load_ok"] = ok
        mark("load_s")
        if not ok:
            return finish(1, "the page did not load (loadFinished(False))")
        if args.full_page:
            page.runJavaScript("document.documentElement.scrollHeight", sized)
        else:
            facts()

    def sized(height):
        height = max(args.height, min(int(height or 0), MAX_HEIGHT))
        view.resize(args.width, height)
        report["viewport"]["height"] = height
        frames_then(facts)

    def facts():
        page.runJavaScript(facts_js, got_facts)

    def got_facts(result):
        mark("facts_s")
        report["facts"] = unwrapped(result)
        if args.png:
            frames_then(poll)
        else:
            actions()

    state = {"previous": None, "polls": 0, "start": None, "since": None, "changes": []}

    def poll():
        # Right after loadFinished view.grab() is still one colour, and after a resize it is the old
        # frame: the compositor's new frame has not reached the widget. Even then the tiles arrive in
        # turn (a page as tall as 3,500 px: two or three frames over 700 ms, each apart by up to
        # 350 ms, identical grabs between). The frame taken is the first that is not one colour and
        # has not changed for --quiet-ms.
        now = time.monotonic()
        state["start"] = state["start"] or now
        state["polls"] += 1
        pixmap = view.grab()
        data = _bytes(pixmap.toImage())
        uniform = data == data[:4] * (len(data) // 4)
        if data != state["previous"]:
            state["since"] = now
            state["changes"].append(round((now - state["start"]) * 1000))
        state["previous"] = data
        quiet_ms = (now - state["since"]) * 1000
        waited_ms = (now - state["start"]) * 1000
        if (quiet_ms >= args.quiet_ms and not uniform) or waited_ms >= args.settle_max_ms:
            saved = pixmap.save(args.png, "PNG")
            report["screenshot"] = {"path": args.png, "saved": saved, "width": pixmap.width(),
                                    "height": pixmap.height(), "uniform": uniform, "polls": state["polls"],
                                    "changes_ms": state["changes"], "settle_ms": round(waited_ms)}
            mark("screenshot_s")
            if not saved:
                return finish(1, f"could not save {args.png}")
            actions()
        else:
            QTimer.singleShot(args.poll_ms, poll)

    def actions():
        if then_js is None:
            return ended()
        page.runJavaScript(then_js, got_then)

    def got_then(result):
        mark("then_s")
        report["then"] = unwrapped(result)
        frames_then(ended)  # errors thrown by the handlers reach the console before the report is written

    def ended():
        report["ok"] = True
        finish(0)

    page.loadFinished.connect(on_load)
    mark("qapp_s")
    page.load(QUrl.fromLocalFile(os.path.abspath(args.page)))
    code = app.exec()
    # Torn down in order, children before owners: left to the garbage collector, the profile goes
    # while its page lives, and the process segfaults at exit after the work is done.
    profile.setUrlRequestInterceptor(None)
    for obj in (view, page, profile, app):
        sip.delete(obj)
    return code


if __name__ == "__main__":
    sys.exit(main())
